//! The iceoryx2 service variant mimic uses: iceoryx2's own `ipc::Service` in every part but one,
//! the event trigger, which is a futex in the listener's shared management segment instead of a
//! Unix-datagram socket.
//!
//! Why: the controller's event wake-up is the longest part of state → action, and on this VM a
//! futex wakes it 9–13 µs sooner at p50 and 10–15 µs sooner at p99 than the datagram socket
//! with `ppoll` did, in the full system (BENCHMARKS.md, "a futex as the event's trigger"): the
//! sender's kernel path is one `futex` call instead of a socket send (buffer allocation,
//! queueing, the poll wait-queue callback), and the woken side returns from `futex` without a
//! `recvfrom` to drain the socket.
//!
//! # How it works
//! iceoryx2's event (`iceoryx2_cal::event::common::EventImpl`) keeps the notified event ids in a
//! bit set in a shared segment the listener creates, and a notification state that makes a
//! notifier skip the trigger while the listener has not yet collected the last one. The trigger is
//! the part that wakes the listener. Ours ([`FutexTrigger`]) adds two counters to that segment:
//! `notifications`, which a notifier increments before `FUTEX_WAKE`, and `sleepers`, so a
//! notifier makes no system call when the listener is not asleep. The listener remembers the last
//! count it saw and sleeps in `FUTEX_WAIT` only while the count is unchanged; the kernel compares
//! and sleeps atomically, so a notification between the check and the sleep is never lost.
//!
//! # What can go wrong
//! - There is no file descriptor, so these listeners cannot be used in an iceoryx2 `WaitSet` or in
//!   `poll`; [`super::Waiter`] uses `Listener::timed_wait`, which is this trigger's `FUTEX_WAIT`.
//! - Processes built with `ipc::Service` and processes built with [`MimicService`] must not share
//!   a namespace: the event segments have the same names and different layouts.
//! - [`MimicService`] implements `iceoryx2::service::internal::ServiceInternal`, a trait iceoryx2
//!   hides from its documentation; the workspace pins iceoryx2 to 0.10.0 exactly so an update
//!   that changes it fails to compile instead of misbehaving.
//! - A process killed while a listener sleeps leaves `sleepers` above zero; notifiers then make
//!   one needless `FUTEX_WAKE` per notification until the segment is removed with the dead node.

use core::fmt::Debug;
use core::mem::MaybeUninit;
use core::ptr::NonNull;
use core::sync::atomic::{AtomicU32, Ordering};
use core::time::Duration;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::prelude::{FileName, Path};
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_lock_free::mpmc::counting_bit_set::RelocatableCountingBitSet;
use iceoryx2_cal::dynamic_storage::{self, DynamicStorage};
use iceoryx2_cal::event::common::EventImpl;
use iceoryx2_cal::event::event_state::EventState;
use iceoryx2_cal::event::trigger::{Configuration, HandlerInterface, State, WaiterInterface};
use iceoryx2_cal::event::{ListenerCreateError, ListenerWaitError, NotifierNotifyError, NotifierOpenError};
use iceoryx2_cal::named_concept::{NamedConceptPathHintRemoveError, NamedConceptRemoveError};
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::{
    arc_sync_policy, bag, hash, monitoring, reactor, resizable_shared_memory, serialize, shared_memory, static_storage,
    zero_copy_connection,
};

/// `ipc::Service` (iceoryx2 0.10.0, `src/service/ipc.rs`) with the futex event trigger: same
/// shared-memory storages, payload pools, connections, monitoring and single-threaded ports.
#[derive(Debug, Clone)]
pub struct MimicService {}

/// The event of [`MimicService`]: iceoryx2's counting bit set and management segment, woken by a
/// futex.
pub type FutexEvent = EventImpl<RelocatableCountingBitSet, FutexMgmt, FutexStorage, FutexTrigger, FutexSleeper>;

/// The listener's shared management segment, as iceoryx2's recommended event keeps it.
pub type FutexStorage = dynamic_storage::posix_shared_memory::Storage<State<RelocatableCountingBitSet, FutexMgmt>>;

impl iceoryx2::service::Service for MimicService {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> = dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = FutexEvent;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> = arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

// Every method has a default; `ipc::Service` implements it the same way.
impl iceoryx2::service::internal::ServiceInternal<MimicService> for MimicService {}

/// The futex trigger's part of the listener's shared segment.
#[derive(Debug)]
#[repr(C)]
pub struct FutexMgmt {
    /// Incremented by every notifier that triggers; the futex word.
    notifications: AtomicU32,
    /// Listener threads inside `FUTEX_WAIT` (0 or 1: ports are single-threaded).
    sleepers: AtomicU32,
}

// SAFETY: two atomics, no pointers: valid in any process that maps the segment.
unsafe impl ZeroCopySend for FutexMgmt {}

/// The notifier's side: a pointer to the listener's [`FutexMgmt`], which the notifier's
/// `EventImpl` handle keeps mapped for as long as this lives.
#[derive(Debug)]
pub struct FutexTrigger {
    mgmt: NonNull<FutexMgmt>,
}

// SAFETY: only atomics are reached through the pointer, and the mapping outlives the trigger.
unsafe impl Send for FutexTrigger {}
// SAFETY: as for Send.
unsafe impl Sync for FutexTrigger {}

impl Abandonable for FutexTrigger {
    unsafe fn abandon_in_place(_this: NonNull<Self>) {}
}

impl<E: EventState, S: DynamicStorage<State<E, FutexMgmt>>> HandlerInterface<E, FutexMgmt, S> for FutexTrigger {
    fn open(_name: &FileName, _config: &Configuration, mgmt: &FutexMgmt) -> Result<Self, NotifierOpenError> {
        Ok(FutexTrigger { mgmt: NonNull::from(mgmt) })
    }

    fn notify(&self) -> Result<(), NotifierNotifyError> {
        // SAFETY: see the struct; the segment stays mapped while the notifier lives.
        let mgmt = unsafe { self.mgmt.as_ref() };
        // SeqCst pairs with the sleeper's increment of `sleepers` before its FUTEX_WAIT: either
        // the sleeper sees the new count and does not sleep, or this load sees the sleeper.
        mgmt.notifications.fetch_add(1, Ordering::SeqCst);
        if mgmt.sleepers.load(Ordering::SeqCst) == 0 {
            return Ok(());
        }
        match futex_wake(&mgmt.notifications) {
            Ok(()) => Ok(()),
            Err(_) => Err(NotifierNotifyError::InternalFailure),
        }
    }
}

/// The listener's side: the segment it created and the last notification count it collected.
#[derive(Debug)]
pub struct FutexSleeper {
    mgmt: NonNull<FutexMgmt>,
    seen: AtomicU32,
}

// SAFETY: as for FutexTrigger; the listener's EventImpl owns the segment.
unsafe impl Send for FutexSleeper {}
// SAFETY: as for Send.
unsafe impl Sync for FutexSleeper {}

impl Abandonable for FutexSleeper {
    unsafe fn abandon_in_place(_this: NonNull<Self>) {}
}

impl FutexSleeper {
    fn mgmt(&self) -> &FutexMgmt {
        // SAFETY: the listener's EventImpl keeps the segment mapped while the sleeper lives.
        unsafe { self.mgmt.as_ref() }
    }

    /// Marks every notification so far as collected.
    fn collect(&self) {
        self.seen.store(self.mgmt().notifications.load(Ordering::Acquire), Ordering::Relaxed);
    }

    /// Sleeps until a notification not yet collected arrives or `timeout` passes (`None`: no
    /// limit). Returns early, with `Ok`, on a spurious wake-up; the caller reads the bit set
    /// either way.
    fn sleep(&self, timeout: Option<Duration>) -> Result<(), ListenerWaitError> {
        let mgmt = self.mgmt();
        let seen = self.seen.load(Ordering::Relaxed);
        mgmt.sleepers.fetch_add(1, Ordering::SeqCst);
        let outcome = if mgmt.notifications.load(Ordering::SeqCst) != seen {
            Ok(())
        } else {
            futex_wait(&mgmt.notifications, seen, timeout)
        };
        mgmt.sleepers.fetch_sub(1, Ordering::SeqCst);
        self.collect();
        match outcome {
            Ok(()) => Ok(()),
            Err(libc::EAGAIN | libc::ETIMEDOUT) => Ok(()),
            Err(libc::EINTR) => Err(ListenerWaitError::InterruptSignal),
            Err(_) => Err(ListenerWaitError::InternalFailure),
        }
    }
}

impl<E: EventState, S: DynamicStorage<State<E, FutexMgmt>>> WaiterInterface<E, FutexMgmt, S> for FutexSleeper {
    const IS_FILE_DESCRIPTOR_BASED: bool = false;

    unsafe fn remove(_name: &FileName, _config: &Configuration) -> Result<bool, NamedConceptRemoveError> {
        // Nothing of its own outside the management segment, which EventImpl removes.
        Ok(true)
    }

    fn remove_path_hint(_value: &Path) -> Result<(), NamedConceptPathHintRemoveError> {
        Ok(())
    }

    fn create(
        _name: &FileName,
        _config: &Configuration,
        mgmt: &mut MaybeUninit<FutexMgmt>,
    ) -> Result<Self, ListenerCreateError> {
        let mgmt = mgmt.write(FutexMgmt { notifications: AtomicU32::new(0), sleepers: AtomicU32::new(0) });
        Ok(FutexSleeper { mgmt: NonNull::from(&*mgmt), seen: AtomicU32::new(0) })
    }

    fn try_wait(&self) -> Result<(), ListenerWaitError> {
        self.collect();
        Ok(())
    }

    fn timed_wait(&self, timeout: Duration) -> Result<(), ListenerWaitError> {
        self.sleep(Some(timeout))
    }

    fn blocking_wait(&self) -> Result<(), ListenerWaitError> {
        self.sleep(None)
    }

    fn empty_buffer(&self) -> Result<(), ListenerWaitError> {
        self.collect();
        Ok(())
    }
}

/// `FUTEX_WAIT` on a word in shared memory (not `FUTEX_PRIVATE_FLAG`: the notifier is another
/// process): `Err(errno)` for `EAGAIN` (the word was not `expected`), `ETIMEDOUT`, `EINTR`.
fn futex_wait(word: &AtomicU32, expected: u32, timeout: Option<Duration>) -> Result<(), libc::c_int> {
    let relative = timeout.map(|t| libc::timespec {
        tv_sec: libc::time_t::try_from(t.as_secs()).unwrap_or(libc::time_t::MAX),
        tv_nsec: t.subsec_nanos() as libc::c_long,
    });
    let relative_ptr = relative.as_ref().map_or(core::ptr::null(), |t| t as *const libc::timespec);
    // SAFETY: FUTEX_WAIT on a live, aligned u32 with a valid (or null) relative timeout.
    let rc = unsafe {
        libc::syscall(libc::SYS_futex, word.as_ptr(), libc::FUTEX_WAIT, expected, relative_ptr, 0usize, 0u32)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error().raw_os_error().unwrap_or(libc::EIO))
    }
}

/// `FUTEX_WAKE` of every sleeper on `word`.
fn futex_wake(word: &AtomicU32) -> Result<(), libc::c_int> {
    // SAFETY: FUTEX_WAKE on a live, aligned u32; the other arguments are ignored.
    let rc = unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAKE,
            i32::MAX,
            core::ptr::null::<libc::timespec>(),
            0usize,
            0u32,
        )
    };
    if rc >= 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error().raw_os_error().unwrap_or(libc::EIO))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::prelude::SemanticString;
    use std::time::Instant;

    fn name() -> FileName {
        FileName::new(b"futex_event_test").unwrap()
    }

    fn config() -> Configuration {
        Configuration { suffix: name(), prefix: name(), path_hint: Path::new(b"/tmp").unwrap() }
    }

    /// A sleeper and a trigger on one segment (here ordinary memory, which FUTEX_WAIT accepts).
    fn pair(mgmt: &mut MaybeUninit<FutexMgmt>) -> (FutexSleeper, FutexTrigger) {
        let sleeper = <FutexSleeper as WaiterInterface<_, _, FutexStorage>>::create(&name(), &config(), mgmt).unwrap();
        // SAFETY: written by create just above.
        let trigger = <FutexTrigger as HandlerInterface<_, _, FutexStorage>>::open(&name(), &config(), unsafe {
            mgmt.assume_init_ref()
        })
        .unwrap();
        (sleeper, trigger)
    }

    fn notify(trigger: &FutexTrigger) {
        <FutexTrigger as HandlerInterface<RelocatableCountingBitSet, FutexMgmt, FutexStorage>>::notify(trigger)
            .unwrap();
    }

    fn timed_wait(sleeper: &FutexSleeper, timeout: Duration) -> Result<(), ListenerWaitError> {
        <FutexSleeper as WaiterInterface<RelocatableCountingBitSet, FutexMgmt, FutexStorage>>::timed_wait(
            sleeper, timeout,
        )
    }

    #[test]
    fn a_notification_sent_before_the_sleep_is_not_lost_and_is_collected_once() {
        let mut mgmt = MaybeUninit::uninit();
        let (sleeper, trigger) = pair(&mut mgmt);
        notify(&trigger);
        let start = Instant::now();
        assert_eq!(timed_wait(&sleeper, Duration::from_secs(20)), Ok(()));
        assert!(start.elapsed() < Duration::from_secs(10), "slept {:?} on a pending notification", start.elapsed());
        // Collected: the next wait sleeps its whole timeout.
        let start = Instant::now();
        assert_eq!(timed_wait(&sleeper, Duration::from_millis(30)), Ok(()));
        assert!(start.elapsed() >= Duration::from_millis(25), "returned after {:?}", start.elapsed());
    }

    #[test]
    fn a_sleeper_is_woken_by_a_notification_from_another_thread_and_leaves_no_sleeper_count() {
        let mut mgmt = MaybeUninit::uninit();
        let (sleeper, trigger) = pair(&mut mgmt);
        let start = Instant::now();
        std::thread::scope(|scope| {
            scope.spawn(|| {
                std::thread::sleep(Duration::from_millis(100));
                notify(&trigger);
            });
            assert_eq!(timed_wait(&sleeper, Duration::from_secs(20)), Ok(()));
        });
        let waited = start.elapsed();
        assert!(waited >= Duration::from_millis(50) && waited < Duration::from_secs(10), "woke after {waited:?}");
        assert_eq!(sleeper.mgmt().sleepers.load(Ordering::SeqCst), 0);
        assert_eq!(sleeper.mgmt().notifications.load(Ordering::SeqCst), 1);
    }
}

//! Event-driven waiting: a Listener on one topic's event service, with a timeout, that stops on
//! SIGINT/SIGTERM.
//!
//! Why a Listener and not a WaitSet: iceoryx2 0.10's `WaitSet::wait_and_process_once_with_timeout`
//! allocates a `Vec` of triggered descriptors per call, which the hard loop must not do. A
//! process that must wait for two topics (the plant in lockstep: the action, then the expert's
//! acknowledgement) waits on them one after the other: notifications are latched in each
//! listener, so none is lost and the total wait is the later of the two.
//!
//! How a wait sleeps depends on the event's trigger ([`super::IpcService`]):
//! - iceoryx2's own, a Unix-datagram socket (the default): `ppoll` on the listener's socket, then
//!   `Listener::try_wait` to collect, two system calls per wake-up (one `ppoll`, one `recvfrom`);
//!   iceoryx2's own `Listener::timed_wait` switches the socket to blocking mode and sets its
//!   receive timeout on every call and its drain switches it back, seven system calls per
//!   wake-up, each one more kernel path a cold wake-up runs through. The socket stays
//!   non-blocking for good.
//! - the futex trigger (feature `futex-event`, `super::futex_event`): `Listener::timed_wait`,
//!   one `futex` call when nothing is pending and none when a notification already is. That
//!   trigger has no file descriptor, which is why a WaitSet could not be used with it even if it
//!   did not allocate.

use super::endpoints::open_event;
use super::signal::{termination_requested, termination_signal};
use super::{IpcError, IpcNode, IpcService, Namespace, Topic};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use std::time::Duration;

/// The longest single sleep of [`Waiter::sleep_until`]: how long a stop that no signal brings to
/// the sleeping thread can go unseen. Short against a launcher's grace period; long against any
/// deadline worth sleeping to.
pub const SLEEP_SLICE: Duration = Duration::from_millis(50);

/// Why [`Waiter::wait`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// One or more notifications arrived (`count` of them since the last wait): read the
    /// subscriber. It may hold nothing new (a notification for a sample already read), which is
    /// harmless.
    Notified {
        /// Notifications collected.
        count: u64,
    },
    /// The timeout passed without a notification.
    Timeout,
    /// Spin mode ([`Waiter::spin`]): no waiting was done; poll the subscriber.
    Poll,
}

/// Why a [`Waiter`] stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGINT or SIGTERM (the number), or [`super::request_termination`] (reads as SIGTERM).
    Signal(i32),
    /// The listener failed; iceoryx2's reason.
    Failed(ListenerWaitError),
}

/// Waits for a topic's wake-ups, with a timeout, and ends on a termination signal:
///
/// ```ignore
/// while let Some(wake) = waiter.wait(Duration::from_millis(100)) {
///     if let Some(state) = states.latest()? { /* tick */ }
/// }
/// log::info!("stopped: {:?}", waiter.stop_reason());
/// ```
pub struct Waiter {
    listener: Option<Sleeper>,
    _event: Option<iceoryx2::service::port_factory::event::PortFactory<IpcService>>,
    stop: Option<StopReason>,
    signal_slot: Option<usize>,
}

impl Drop for Waiter {
    fn drop(&mut self) {
        if let Some(slot) = self.signal_slot {
            super::signal::unregister_waiter_thread(slot);
        }
    }
}

impl core::fmt::Debug for Waiter {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Waiter").field("spin", &self.listener.is_none()).field("stop", &self.stop).finish()
    }
}

impl Waiter {
    /// A waiter on `topic`'s event service (opened or created). Set-up only.
    ///
    /// # Errors
    /// [`IpcError::Service`] or [`IpcError::Port`] (too many listeners on the topic).
    pub fn create(node: &IpcNode, ns: &Namespace, topic: Topic) -> Result<Self, IpcError> {
        let event = open_event(node, ns, topic)?;
        let listener = event.listener_builder().create().map_err(|e| {
            let detail = e.to_string();
            IpcError::Port {
                service: ns.event_service_name(topic),
                port: "listener",
                hint: super::hint_for(&detail),
                detail,
            }
        })?;
        // Waiter is not Send (the listener is not), so this thread is the one that will wait.
        let signal_slot = super::signal::register_waiter_thread();
        Ok(Waiter { listener: Some(Sleeper::new(listener)), _event: Some(event), stop: None, signal_slot })
    }

    /// A busy-poll waiter (the controller's `--spin` mode): [`Waiter::wait`] returns
    /// [`Wake::Poll`] at once, after checking for termination, and never sleeps. The caller polls
    /// the subscriber in its loop; lowest latency, one core at 100 %.
    pub fn spin() -> Self {
        Waiter { listener: None, _event: None, stop: None, signal_slot: None }
    }

    /// Blocks until a notification arrives or `timeout` passes; `None` once SIGINT/SIGTERM was
    /// received or the listener failed (see [`Waiter::stop_reason`]), and from then on.
    ///
    /// Tick-safe: no allocation; one `ppoll` and, once readable, one `recvfrom` (one `futex` wait
    /// with the futex trigger; nothing in spin mode; see the module documentation). SIGINT/SIGTERM interrupt the
    /// wait at once, whichever thread the kernel delivered them to (the handler forwards the
    /// signal to every thread that owns a `Waiter`, up to 16); [`super::request_termination`]
    /// is seen at the latest after `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> Option<Wake> {
        if self.stop.is_some() {
            return None;
        }
        if let Some(signal) = termination_signal() {
            self.stop = Some(StopReason::Signal(signal));
            return None;
        }
        let Some(listener) = &self.listener else {
            core::hint::spin_loop();
            return Some(Wake::Poll);
        };
        match listener.wait(timeout) {
            Ok(0) => {}
            Ok(count) => return Some(Wake::Notified { count }),
            Err(ListenerWaitError::InterruptSignal) => {
                // A signal that is not ours to act on (SIGCHLD, SIGWINCH, …) just ends this wait.
                if let Some(signal) = termination_signal() {
                    self.stop = Some(StopReason::Signal(signal));
                    return None;
                }
            }
            Err(e) => {
                self.stop = Some(StopReason::Failed(e));
                return None;
            }
        }
        // The timeout, a spurious wake-up or a foreign signal: nothing collected.
        if termination_requested() {
            return self.wait(Duration::ZERO);
        }
        Some(Wake::Timeout)
    }

    /// Collects pending notifications without blocking: `Some(count)` of them (0 if none), `None`
    /// as [`Waiter::wait`] when stopping. Tick-safe.
    pub fn drain(&mut self) -> Option<u64> {
        if self.stop.is_some() {
            return None;
        }
        if let Some(signal) = termination_signal() {
            self.stop = Some(StopReason::Signal(signal));
            return None;
        }
        let Some(listener) = &self.listener else { return Some(0) };
        match listener.drain() {
            Ok(count) => Some(count),
            Err(ListenerWaitError::InterruptSignal) => Some(0),
            Err(e) => {
                self.stop = Some(StopReason::Failed(e));
                None
            }
        }
    }

    /// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute; at once if it passed) or
    /// a notification comes, whichever is first: a reader that knows when the next sample is
    /// due (the plant's `StateMsg::deadline_ns` announces its next tick) sleeps to just before
    /// it and then polls its subscriber, so it is not asleep on the event when the sample
    /// arrives on time and the publisher's notify wakes nobody (no cross-CPU wake-up: see
    /// `plant_sim/BENCH_NOTES.md`). A sample that comes early — a restarted plant at another
    /// rate, a deadline that was wrong — wakes it at once instead of waiting for the deadline.
    ///
    /// Returns [`Wake::Timeout`] at the deadline, [`Wake::Notified`] on a notification, and
    /// `None` as [`Waiter::wait`] on SIGINT/SIGTERM. A notification already pending (for a
    /// sample read since) ends the sleep at once: call [`Waiter::drain`] first, then check the
    /// subscriber, then sleep. The sleep is cut into slices of at most [`SLEEP_SLICE`], after
    /// each of which termination is checked again, so a stop that no signal brings to this
    /// thread ([`super::request_termination`]) ends it within one slice. A spin waiter has no
    /// listener: it sleeps the same slices with `clock_nanosleep` and only the deadline or a
    /// stop ends them.
    ///
    /// Tick-safe: no allocation; one wait of [`Waiter::wait`]'s kind per slice (none if the
    /// deadline passed).
    pub fn sleep_until(&mut self, deadline_ns: u64) -> Option<Wake> {
        self.sleep_slices(deadline_ns, true)
    }

    /// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` without listening: notifications stay
    /// pending for the next [`Waiter::wait`]. For the last stretch of a sleep that must not be
    /// on the event when the sample comes (so the publisher's notify wakes nobody): listen with
    /// [`Waiter::sleep_until`] up to just before the sample is due, then nap the rest. In slices
    /// of [`SLEEP_SLICE`], as [`Waiter::sleep_until`]; `None` on SIGINT/SIGTERM. Tick-safe.
    pub fn nap_until(&mut self, deadline_ns: u64) -> Option<()> {
        self.sleep_slices(deadline_ns, false).map(|_| ())
    }

    fn sleep_slices(&mut self, deadline_ns: u64, listen: bool) -> Option<Wake> {
        let slice_ns = u64::try_from(SLEEP_SLICE.as_nanos()).unwrap_or(u64::MAX);
        loop {
            if self.stop.is_some() {
                return None;
            }
            if let Some(signal) = termination_signal() {
                self.stop = Some(StopReason::Signal(signal));
                return None;
            }
            let now = crate::messages::monotonic_ns();
            if now >= deadline_ns {
                return Some(Wake::Timeout);
            }
            let until_ns = deadline_ns.min(now.saturating_add(slice_ns));
            let listener = self.listener.as_ref().filter(|_| listen);
            let Some(listener) = listener else {
                let ts = libc::timespec {
                    tv_sec: (until_ns / 1_000_000_000) as libc::time_t,
                    tv_nsec: (until_ns % 1_000_000_000) as libc::c_long,
                };
                // SAFETY: an absolute CLOCK_MONOTONIC sleep with a valid timespec and no
                // remainder; EINTR needs no handling, the loop looks at the clock again.
                unsafe {
                    libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, core::ptr::null_mut())
                };
                continue;
            };
            match listener.wait(Duration::from_nanos(until_ns - now)) {
                Ok(0) => {}
                Ok(count) => return Some(Wake::Notified { count }),
                // A foreign signal ends the slice only; ours is seen at the loop's top.
                Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => {
                    self.stop = Some(StopReason::Failed(e));
                    return None;
                }
            }
        }
    }

    /// Why the waiter stopped, once [`Waiter::wait`] returned `None`.
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.stop
    }
}

/// A listener and the way this build sleeps on it (see the module documentation).
struct Sleeper {
    listener: Listener<IpcService>,
    /// The listener's socket (owned by the listener; valid while it lives).
    #[cfg(not(feature = "futex-event"))]
    fd: libc::c_int,
}

impl Sleeper {
    fn new(listener: Listener<IpcService>) -> Sleeper {
        #[cfg(not(feature = "futex-event"))]
        {
            use iceoryx2::prelude::FileDescriptorBased;
            // SAFETY: only read for ppoll; the listener owns and closes the descriptor, and it
            // lives as long as this Sleeper.
            let fd = unsafe { listener.file_descriptor().native_handle() };
            Sleeper { listener, fd }
        }
        #[cfg(feature = "futex-event")]
        Sleeper { listener }
    }

    /// Collects pending notifications without blocking; how many.
    #[inline]
    fn drain(&self) -> Result<u64, ListenerWaitError> {
        let mut count = 0u64;
        self.listener.try_wait(|activation| count += activation.count.max(1))?;
        Ok(count)
    }

    /// Sleeps until a notification arrives or `timeout` passes, then collects; how many
    /// notifications (0 after the timeout or a spurious wake-up).
    #[cfg(feature = "futex-event")]
    #[inline]
    fn wait(&self, timeout: Duration) -> Result<u64, ListenerWaitError> {
        let mut count = 0u64;
        self.listener.timed_wait(|activation| count += activation.count.max(1), timeout)?;
        Ok(count)
    }

    /// Sleeps until the listener's socket is readable or `timeout` passes, then collects; how
    /// many notifications (0 after the timeout, or when another reader of the socket took them).
    #[cfg(not(feature = "futex-event"))]
    #[inline]
    fn wait(&self, timeout: Duration) -> Result<u64, ListenerWaitError> {
        let mut fds = libc::pollfd { fd: self.fd, events: libc::POLLIN, revents: 0 };
        let ts = libc::timespec {
            tv_sec: libc::time_t::try_from(timeout.as_secs()).unwrap_or(libc::time_t::MAX),
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
        match unsafe { libc::ppoll(&mut fds, 1, &ts, core::ptr::null()) } {
            0 => Ok(0),
            rc if rc > 0 => self.drain(),
            _ => match std::io::Error::last_os_error().raw_os_error() {
                Some(libc::EINTR) => Err(ListenerWaitError::InterruptSignal),
                _ => Err(ListenerWaitError::InternalFailure),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::monotonic_ns;

    #[test]
    fn sleep_until_returns_at_or_after_the_deadline_and_at_once_for_a_past_one() {
        let mut waiter = Waiter::spin();
        // Longer than a slice: the slices end on the deadline, not before it.
        let deadline = monotonic_ns() + 120_000_000;
        assert_eq!(waiter.sleep_until(deadline), Some(Wake::Timeout));
        assert!(monotonic_ns() >= deadline, "woke before the deadline");
        // A deadline in the past (and 0) is not an error: no sleep.
        assert_eq!(waiter.sleep_until(deadline - 10_000_000), Some(Wake::Timeout));
        assert_eq!(waiter.sleep_until(0), Some(Wake::Timeout));
        assert_eq!(waiter.stop_reason(), None);
    }
}

//! The SIGINT/SIGTERM flag.
//!
//! What iceoryx2 0.10 does (iceoryx2-bb-posix `signal.rs`): on first use of its global
//! `SignalHandler` (the first `Node::wait`/`WaitSet` wait in `HandleTerminationRequests` mode, or
//! the first zeroed shared-memory segment) it installs a handler for SIGINT, SIGTERM and other
//! non-fatal signals that stores the last signal in an atomic, without `SA_RESTART`. From then
//! on Ctrl-C no longer kills an iceoryx2 process: it must poll. Its poll,
//! `SignalHandler::termination_requested()`, takes a mutex and *consumes* the signal (a swap),
//! and is reachable only through `Node::wait` (a `nanosleep`) or `WaitSet` (which allocates a
//! `Vec` per wait). Neither fits a hard loop.
//!
//! So [`install`] first forces iceoryx2's handler into place (`node.wait(0)`), then installs
//! ours on SIGINT and SIGTERM, which records the signal in a process-wide atomic and then calls
//! iceoryx2's handler, so `Node::wait` and `WaitSet` keep reporting the termination request.
//! [`termination_requested`] is one relaxed atomic load: tick-safe, and it does not consume.
//! Neither handler sets `SA_RESTART`, so a blocking wait returns early with an interrupt, and
//! [`crate::services::Waiter::wait`] then reports the stop.

use super::IpcNode;
use std::sync::atomic::{AtomicI32, AtomicUsize, Ordering};
use std::sync::Once;
use std::time::Duration;

/// The signal received (0: none).
static SIGNAL: AtomicI32 = AtomicI32::new(0);
/// iceoryx2's (or whoever's) previous handlers, as `sighandler_t`, for SIGINT and SIGTERM.
static PREVIOUS_INT: AtomicUsize = AtomicUsize::new(0);
static PREVIOUS_TERM: AtomicUsize = AtomicUsize::new(0);
static INSTALL: Once = Once::new();
/// Threads blocked in (or about to block in) a [`crate::services::Waiter`]: the kernel delivers a
/// process signal to any thread, so the handler forwards the first one to each waiting thread to
/// interrupt its `recv`.
static WAITER_TIDS: [AtomicI32; 16] = [const { AtomicI32::new(0) }; 16];

fn gettid() -> i32 {
    // SAFETY: gettid(2) has no arguments and cannot fail.
    unsafe { libc::syscall(libc::SYS_gettid) as i32 }
}

/// Registers the calling thread as a waiter; returns its slot (None if all are taken: the stop is
/// then seen at the wait's timeout).
pub(super) fn register_waiter_thread() -> Option<usize> {
    let tid = gettid();
    WAITER_TIDS.iter().position(|slot| slot.compare_exchange(0, tid, Ordering::AcqRel, Ordering::Relaxed).is_ok())
}

/// Frees a slot taken by [`register_waiter_thread`].
pub(super) fn unregister_waiter_thread(slot: usize) {
    if let Some(s) = WAITER_TIDS.get(slot) {
        s.store(0, Ordering::Release);
    }
}

extern "C" fn on_signal(signal: libc::c_int) {
    // Async-signal-safe: atomics, raw syscalls (gettid, getpid, tgkill) and a call through a
    // plain function pointer only.
    let first = SIGNAL.swap(signal, Ordering::AcqRel) == 0;
    if first {
        let me = gettid();
        // SAFETY: getpid/tgkill are async-signal-safe syscalls; a stale tid gets ESRCH, ignored.
        unsafe {
            let pid = libc::getpid();
            for slot in &WAITER_TIDS {
                let tid = slot.load(Ordering::Acquire);
                if tid != 0 && tid != me {
                    libc::syscall(libc::SYS_tgkill, pid, tid, signal);
                }
            }
        }
    }
    let previous = match signal {
        libc::SIGINT => PREVIOUS_INT.load(Ordering::Relaxed),
        libc::SIGTERM => PREVIOUS_TERM.load(Ordering::Relaxed),
        _ => 0,
    };
    if previous != libc::SIG_DFL && previous != libc::SIG_IGN && previous != libc::SIG_ERR {
        // SAFETY: `previous` was returned by sigaction as this signal's handler (not SA_SIGINFO:
        // checked at install), so it is an `extern "C" fn(c_int)`.
        let handler: extern "C" fn(libc::c_int) = unsafe { core::mem::transmute(previous) };
        handler(signal);
    }
}

fn install_one(signal: libc::c_int, previous_slot: &AtomicUsize) {
    // SAFETY: plain sigaction calls with zero-initialized, then filled, structs.
    unsafe {
        let mut action: libc::sigaction = core::mem::zeroed();
        action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        action.sa_flags = 0; // no SA_RESTART: a blocking wait must return on a signal
        libc::sigemptyset(&mut action.sa_mask);
        let mut previous: libc::sigaction = core::mem::zeroed();
        if libc::sigaction(signal, &action, &mut previous) != 0 {
            log::warn!("could not install the handler for signal {signal}; Ctrl-C may not stop cleanly");
            return;
        }
        let chained = if previous.sa_flags & libc::SA_SIGINFO != 0 { 0 } else { previous.sa_sigaction };
        if chained == on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t {
            return;
        }
        previous_slot.store(chained, Ordering::Relaxed);
    }
}

/// Installs the handlers once per process (idempotent).
pub(super) fn install(node: &IpcNode) {
    INSTALL.call_once(|| {
        // Make iceoryx2 install its own handler now, so it cannot later replace ours. A signal
        // already pending is consumed here: keep it.
        if node.wait(Duration::ZERO).is_err() {
            SIGNAL.store(libc::SIGTERM, Ordering::Relaxed);
        }
        install_one(libc::SIGINT, &PREVIOUS_INT);
        install_one(libc::SIGTERM, &PREVIOUS_TERM);
    });
}

/// Whether SIGINT or SIGTERM was received since start (or [`request_termination`] was called).
/// Never cleared. One atomic load: tick-safe.
#[inline]
pub fn termination_requested() -> bool {
    SIGNAL.load(Ordering::Relaxed) != 0
}

/// The signal number received (`libc::SIGINT`, `libc::SIGTERM`), or `None`. A stop asked with
/// [`request_termination`] reads as SIGTERM.
pub fn termination_signal() -> Option<i32> {
    match SIGNAL.load(Ordering::Relaxed) {
        0 => None,
        s => Some(s),
    }
}

/// Asks every loop of this process to stop, as SIGTERM would. Process-wide: do not use in a test
/// that shares its process with other IPC tests.
pub fn request_termination() {
    SIGNAL.store(libc::SIGTERM, Ordering::Relaxed);
}

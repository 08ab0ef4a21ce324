//! Optional real-time set-up of a process (the controller's hard loop, the plant's clock), each
//! step reported as granted or refused (with the OS's reason) rather than failing the start:
//! SCHED_FIFO priority, memory locking, CPU affinity and pre-faulting of the stack.
//!
//! Priority and affinity apply to the calling thread (and threads it starts later), so call
//! [`apply`] on the thread that runs the loop, before it starts. SCHED_FIFO needs root or
//! CAP_SYS_NICE; a refused step is reported, not fatal.

use serde::{Deserialize, Serialize};

/// What to ask for.
#[derive(Debug, Clone, Default)]
pub struct RtOptions {
    /// SCHED_FIFO priority (1–99).
    pub fifo_priority: Option<i32>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    pub lock_memory: bool,
    /// Pin to this CPU.
    pub cpu: Option<usize>,
    /// Touch this many KiB of stack so the tick never faults a stack page in.
    pub prefault_stack_kib: usize,
}

/// One step's outcome.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RtStep {
    /// What was asked (`sched_fifo 80`, `mlockall`, `cpu 1`, `prefault 256 KiB`).
    pub step: String,
    /// Whether the OS granted it.
    pub granted: bool,
    /// The OS's reason when refused.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

fn outcome(step: String, rc: libc::c_int) -> RtStep {
    if rc == 0 {
        RtStep { step, granted: true, reason: None }
    } else {
        RtStep { step, granted: false, reason: Some(std::io::Error::last_os_error().to_string()) }
    }
}

/// Stack left untouched below the deepest pre-faulted frame: the frames the loop itself needs
/// after the pre-fault, a signal handler's frame and the guard page, with room to spare.
pub const STACK_MARGIN_KIB: usize = 256;

/// How many KiB of stack the calling thread can pre-fault ([`RtOptions::prefault_stack_kib`]):
/// what is left between the caller's frame and the end of the thread's stack (for the main
/// thread, as far as RLIMIT_STACK lets it grow), less [`STACK_MARGIN_KIB`]. `None` when the
/// thread's stack cannot be read.
pub fn prefault_stack_limit_kib() -> Option<usize> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // A local's address: where the caller's frame is.
        let marker = 0u8;
        let sp = core::hint::black_box(&marker) as *const u8 as usize;
        // SAFETY: pthread_getattr_np fills the zeroed attribute for this thread, which is read
        // once and destroyed; glibc reports the main thread's stack as RLIMIT_STACK allows.
        let lowest = unsafe {
            let mut attr: libc::pthread_attr_t = core::mem::zeroed();
            if libc::pthread_getattr_np(libc::pthread_self(), &mut attr) != 0 {
                return None;
            }
            let mut addr: *mut libc::c_void = core::ptr::null_mut();
            let mut size: libc::size_t = 0;
            let rc = libc::pthread_attr_getstack(&attr, &mut addr, &mut size);
            libc::pthread_attr_destroy(&mut attr);
            if rc != 0 {
                return None;
            }
            addr as usize
        };
        // The stack grows down from the caller's frame towards `lowest`.
        Some((sp.saturating_sub(lowest) / 1024).saturating_sub(STACK_MARGIN_KIB))
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        None
    }
}

#[inline(never)]
fn prefault_stack(kib: usize) {
    // A VLA is not available; recurse in 16 KiB frames, writing each, and let the compiler see
    // the writes through black_box. The caller bounds `kib` by the stack that is left.
    fn touch(frames: usize) {
        let mut frame = [0u8; 16 * 1024];
        for i in (0..frame.len()).step_by(4096) {
            frame[i] = 1;
        }
        std::hint::black_box(&mut frame);
        if frames > 1 {
            touch(frames - 1);
        }
    }
    if kib >= 16 {
        touch(kib / 16);
    }
}

/// Pre-faults `kib` KiB of the calling thread's stack if it has them (see
/// [`prefault_stack_limit_kib`]); refused, naming the limit, if not: touching beyond the stack
/// would overflow it and abort the process.
fn prefault_step(kib: usize) -> RtStep {
    let step = format!("prefault {kib} KiB of stack");
    match prefault_stack_limit_kib() {
        Some(limit) if kib <= limit => {
            prefault_stack(kib);
            RtStep { step, granted: true, reason: None }
        }
        Some(limit) => RtStep {
            step,
            granted: false,
            reason: Some(format!(
                "this thread has {limit} KiB of stack left to pre-fault (its stack size, RLIMIT_STACK for \
                 the main thread, less what is in use and a {STACK_MARGIN_KIB} KiB margin)"
            )),
        },
        None => RtStep { step, granted: false, reason: Some("the thread's stack size is unknown".to_string()) },
    }
}

/// [`apply`], then one log line per step: granted (info) or refused with the OS's reason
/// (warning). What each process calls at start.
pub fn apply_and_log(opts: &RtOptions) -> Vec<RtStep> {
    let steps = apply(opts);
    for step in &steps {
        match &step.reason {
            None => log::info!("real-time set-up: {}: granted", step.step),
            Some(r) => log::warn!("real-time set-up: {}: refused ({r})", step.step),
        }
    }
    steps
}

/// Moves the calling thread to SCHED_IDLE: it runs only when no other thread of the CPU wants
/// to, and a waking thread of the normal class always preempts it. For background work that
/// must never delay the process's loop (the trainer's refits against its expert answering
/// every state). Lowering a priority needs no privilege; a refusal is reported.
pub fn lower_to_background() -> RtStep {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscall on this thread with a valid parameter struct.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) };
    let step = outcome("sched_idle".to_string(), rc);
    match &step.reason {
        None => log::info!("real-time set-up: sched_idle (this thread): granted"),
        Some(r) => log::warn!("real-time set-up: sched_idle (this thread): refused ({r})"),
    }
    step
}

/// Applies the options in a fixed order (affinity, priority, memory lock, pre-fault) and
/// reports each step.
pub fn apply(opts: &RtOptions) -> Vec<RtStep> {
    let mut steps = Vec::new();
    if let Some(cpu) = opts.cpu {
        // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET bounds-checks the index.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if cpu >= libc::CPU_SETSIZE as usize {
                -1
            } else {
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
            }
        };
        steps.push(outcome(format!("cpu {cpu}"), rc));
    }
    if let Some(priority) = opts.fifo_priority {
        let param = libc::sched_param { sched_priority: priority };
        // SAFETY: plain syscall on this thread with a valid parameter struct.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        steps.push(outcome(format!("sched_fifo {priority}"), rc));
    }
    if opts.lock_memory {
        // SAFETY: plain syscall.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        steps.push(outcome("mlockall".to_string(), rc));
    }
    if opts.prefault_stack_kib > 0 {
        steps.push(prefault_step(opts.prefault_stack_kib));
    }
    steps
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_moved_to_the_background_is_in_sched_idle_and_others_are_not() {
        let (step, policy) = std::thread::spawn(|| {
            let step = lower_to_background();
            // SAFETY: plain syscall on this thread.
            (step, unsafe { libc::sched_getscheduler(0) })
        })
        .join()
        .unwrap();
        assert!(step.granted, "{step:?}");
        assert_eq!(policy, libc::SCHED_IDLE);
        // SAFETY: plain syscall on this thread.
        assert_ne!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_IDLE, "only the calling thread moves");
    }

    #[test]
    fn every_requested_step_is_reported_granted_or_refused_with_a_reason() {
        let steps = apply(&RtOptions { fifo_priority: None, lock_memory: false, cpu: Some(0), prefault_stack_kib: 64 });
        assert_eq!(steps.len(), 2);
        assert_eq!(steps[0].step, "cpu 0");
        assert!(steps[1].granted);
        // An impossible CPU is refused, not a panic.
        let steps = apply(&RtOptions { cpu: Some(100_000), ..RtOptions::default() });
        assert!(!steps[0].granted && steps[0].reason.is_some());
    }

    #[test]
    fn a_prefault_beyond_the_threads_stack_is_refused_naming_the_limit_instead_of_overflowing_it() {
        // A thread with a 1 MiB stack (glibc may hand it a larger cached one: the limit is read
        // from the stack it really has). A megabyte more than that would overflow it.
        let steps = std::thread::Builder::new()
            .stack_size(1024 * 1024)
            .spawn(|| {
                let limit = prefault_stack_limit_kib().expect("the thread's stack is known");
                let beyond = limit + STACK_MARGIN_KIB + 1024;
                let too_much = apply(&RtOptions { prefault_stack_kib: beyond, ..RtOptions::default() });
                // Half the limit: apply's own frames sit a little deeper than this one.
                let fits = apply(&RtOptions { prefault_stack_kib: limit / 2, ..RtOptions::default() });
                (limit, beyond, too_much, fits)
            })
            .unwrap()
            .join()
            .expect("the thread did not overflow its stack");
        let (limit, beyond, too_much, fits) = steps;
        assert_eq!(too_much[0].step, format!("prefault {beyond} KiB of stack"));
        assert!(!too_much[0].granted);
        let reason = too_much[0].reason.as_deref().unwrap();
        // The limit apply computed, a few frames deeper than this test's (how much deeper
        // depends on the optimization level).
        let told: usize = reason
            .split(" KiB of stack left")
            .next()
            .and_then(|head| head.rsplit(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no limit in {reason:?}"));
        assert!((limit.saturating_sub(64)..=limit).contains(&told), "told {told} KiB, measured {limit} KiB: {reason}");
        assert!(fits[0].granted, "{fits:?}");
    }
}

//! Optional real-time set-up of a process (the controller's hard loop, the plant's clock), each
//! step reported as granted or refused (with the OS's reason) rather than failing the start:
//! SCHED_FIFO priority, memory locking, CPU affinity and pre-faulting of the stack.
//!
//! Priority and affinity apply to the calling thread (and threads it starts later), so call
//! [`apply`] on the thread that runs the loop, before it starts. SCHED_FIFO needs root or
//! CAP_SYS_NICE; a refused step is reported, not fatal.

use serde::Serialize;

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
#[derive(Debug, Clone, Serialize, PartialEq)]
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

#[inline(never)]
fn prefault_stack(kib: usize) {
    // A VLA is not available; recurse in 16 KiB frames, writing each, and let the compiler see
    // the writes through black_box.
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
        prefault_stack(opts.prefault_stack_kib);
        steps.push(RtStep {
            step: format!("prefault {} KiB of stack", opts.prefault_stack_kib),
            granted: true,
            reason: None,
        });
    }
    steps
}

#[cfg(test)]
mod tests {
    use super::*;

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
}

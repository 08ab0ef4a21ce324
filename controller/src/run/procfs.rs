//! What the loop reads of its own process off the tick: resident memory from
//! `/proc/self/status`, CPU time from getrusage and CLOCK_THREAD_CPUTIME_ID. Each is a system
//! call, never made inside a tick, and none allocates.

/// A `kB` field of `/proc/self/status` (`VmRSS`, `VmHWM`), read into a stack buffer: called
/// once per telemetry window, it must not allocate (it is still a system call, so never in the
/// tick).
pub(crate) fn proc_status_kib(field: &str) -> Option<u64> {
    use std::io::Read;
    let mut buf = [0u8; 4096];
    let mut file = std::fs::File::open("/proc/self/status").ok()?;
    let mut len = 0;
    while len < buf.len() {
        match file.read(&mut buf[len..]) {
            Ok(0) => break,
            Ok(read) => len += read,
            Err(_) => return None,
        }
    }
    let text = std::str::from_utf8(&buf[..len]).ok()?;
    let line = text.lines().find(|l| l.strip_prefix(field).is_some_and(|rest| rest.starts_with(':')))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// getrusage(`who`): `RUSAGE_SELF` (the process) or `RUSAGE_THREAD` (the calling thread).
fn rusage(who: libc::c_int) -> Option<libc::rusage> {
    // SAFETY: getrusage writes into the zeroed struct we own.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    (unsafe { libc::getrusage(who, &mut usage) } == 0).then_some(usage)
}

/// CPU time of the calling thread, ns (CLOCK_THREAD_CPUTIME_ID, exact to now, not to the last
/// scheduler tick as getrusage's): a system call, so off the tick only.
pub(crate) fn thread_cpu_ns() -> Option<u64> {
    ipc::messages::clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// CPU time the process used (user + system), seconds.
pub(crate) fn cpu_seconds() -> Option<f64> {
    let usage = rusage(libc::RUSAGE_SELF)?;
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    Some(secs(usage.ru_utime) + secs(usage.ru_stime))
}

/// Peak resident memory (VmHWM), KiB.
pub(crate) fn peak_rss_kib() -> Option<u64> {
    proc_status_kib("VmHWM")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_threads_cpu_time_grows_with_its_work_and_not_with_its_sleep() {
        let start = thread_cpu_ns().expect("CLOCK_THREAD_CPUTIME_ID");
        let wall = std::time::Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(20));
        let slept = thread_cpu_ns().unwrap() - start;
        assert!(u128::from(slept) < wall.elapsed().as_nanos() / 2, "asleep 20 ms, {slept} ns of CPU");
        // Work until 2 ms of CPU are used; they cannot take less wall time than that (less 5 %:
        // the CPU time comes from the scheduler's clock, the wall time from CLOCK_MONOTONIC).
        let (start, wall) = (thread_cpu_ns().unwrap(), std::time::Instant::now());
        let mut x = 1u64;
        while thread_cpu_ns().unwrap() - start < 2_000_000 {
            x = std::hint::black_box(x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1));
        }
        assert!(wall.elapsed().as_nanos() >= 1_900_000, "{:?}", wall.elapsed());
    }
}

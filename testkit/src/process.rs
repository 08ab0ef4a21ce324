//! The end-to-end tests' child processes: started with their output in a log file, ended with
//! SIGTERM under a hang guard.

use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Starts `program run --namespace NS args…`, its standard output and error in `log`.
///
/// # Panics
/// When the log cannot be created or the program cannot be started.
pub fn spawn_run_logged(program: &Path, ns: &str, log: &Path, args: &[&str]) -> Child {
    let out = std::fs::File::create(log).unwrap_or_else(|e| panic!("{}: {e}", log.display()));
    Command::new(program)
        .args(["run", "--namespace", ns])
        .args(args)
        .stdin(Stdio::null())
        .stdout(out.try_clone().unwrap())
        .stderr(out)
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e}", program.display()))
}

/// Sends SIGTERM to `child` and waits for it to exit; past `guard`, kills it and panics with
/// `hang` (what the test expected of it).
///
/// # Panics
/// When the signal cannot be sent, or the child outlives the guard.
pub fn sigterm_and_wait(child: &mut Child, guard: Duration, hang: &str) -> ExitStatus {
    // SAFETY: kill(2) on our own child, not yet reaped (its pid cannot have been reused).
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) }, 0, "SIGTERM to {}", child.id());
    let signalled = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if signalled.elapsed() > guard {
            let _ = child.kill();
            panic!("{hang} (hang guard)");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// SIGTERM to every child, then waits for each: a test's clean-up (a clean exit leaves no shared
/// memory behind). Never panics, so it may run in `Drop`.
pub fn sigterm_all(children: &mut [Child]) {
    for child in children.iter() {
        // SAFETY: a signal to our own child, not yet reaped.
        unsafe {
            libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
        }
    }
    for child in children.iter_mut() {
        let _ = child.wait();
    }
}

//! `controller run` refuses to start, with a message naming what is wrong, when another process
//! prepared its IPC: a service created first with looser settings, or an iceoryx2 root
//! directory that another user owns or that is open to others (that user could delete the
//! system's files and cut the controller off).

use iceoryx2::node::NodeBuilder;
use iceoryx2::prelude::ServiceName;
use ipc::messages::StateMsg;
use ipc::{IpcService, Namespace, Topic};
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// Runs `controller run` in `ns` from the working directory `cwd` (where iceoryx2 looks for
/// `config/iceoryx2.toml`) until it exits; it must exit by itself.
fn run_controller(ns: &Namespace, cwd: &Path) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_controller"))
        .args(["run", "--namespace", ns.as_str()])
        .current_dir(cwd)
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the controller binary starts");
    // Generous: a controller that started would run until signalled; this one must refuse.
    let deadline = Instant::now() + Duration::from_secs(60);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("the controller did not refuse to start: {:?}", child.wait_with_output().unwrap());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn a_state_service_created_first_with_four_publishers_makes_the_controller_refuse_to_start() {
    let ns = Namespace::unique("foreign-e2e").unwrap();
    let qos = Topic::State.qos();
    let foreign = NodeBuilder::new().config(&ipc::config()).create::<IpcService>().unwrap();
    let _service = foreign
        .service_builder(&ServiceName::new(&ns.service_name(Topic::State)).unwrap())
        .publish_subscribe::<StateMsg>()
        .history_size(qos.history_size)
        .subscriber_max_buffer_size(qos.subscriber_max_buffer_size)
        .subscriber_max_borrowed_samples(qos.subscriber_max_borrowed_samples)
        .enable_safe_overflow(true)
        .max_publishers(4)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes)
        .create()
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = run_controller(&ns, dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains(&ns.service_name(Topic::State)), "{stderr}");
    assert!(stderr.contains("max_publishers = 4") && stderr.contains("exactly 1"), "{stderr}");
}

/// An iceoryx2 root directory made by "another user" (mode 0777, and, when this test runs as
/// root, given to uid 65534) before the controller starts: it refuses, naming the directory.
/// The root is the test's own, set through iceoryx2's per-directory configuration file.
#[test]
fn an_iceoryx2_root_directory_open_to_others_makes_the_controller_refuse_to_start() {
    let ns = Namespace::unique("rootdir").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("iceoryx2");
    std::fs::create_dir(&root).unwrap();
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
    // SAFETY: geteuid has no preconditions and cannot fail.
    if unsafe { libc::geteuid() } == 0 {
        std::os::unix::fs::chown(&root, Some(65534), Some(65534)).unwrap();
    } else {
        eprintln!("note: not root, so the directory stays this user's; its mode alone must be refused");
    }
    std::fs::create_dir(dir.path().join("config")).unwrap();
    std::fs::write(dir.path().join("config/iceoryx2.toml"), format!("[global]\nroot-path = \"{}/\"\n", root.display()))
        .unwrap();
    let out = run_controller(&ns, dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains(&root.display().to_string()) && stderr.contains("mode 0777"), "{stderr}");
    assert!(stderr.contains("Remove it as its owner or as root"), "{stderr}");
    // Nothing was created in it.
    assert_eq!(std::fs::read_dir(&root).unwrap().count(), 0);
}

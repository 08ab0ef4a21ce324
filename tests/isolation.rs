//! Isolation (issue 7.5): a running system's nodes and services are all under its namespace, the
//! shared memory and sockets it uses are not world-writable, and two systems with different
//! namespaces run side by side at once without seeing each other.
//!
//! The files a run uses are found from its processes, not by guessing names (iceoryx2 names
//! segments by a hash of the service): every /dev/shm segment in `/proc/<pid>/maps` and every
//! Unix socket path behind `/proc/<pid>/fd` (via /proc/net/unix), plus the node directories of
//! its nodes under iceoryx2's root. (Since mimic's event became a futex, no socket is expected;
//! that check stays for any that comes back.) Needs the workspace's binaries built.

use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::prelude::CallbackProgression;
use iceoryx2::service::Service as _;
use ipc::{IpcService, Namespace, Topic};
use mimic::binaries::Binaries;
use std::collections::{BTreeMap, BTreeSet};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn spawn(program: &Path, args: &[&str]) -> Child {
    Command::new(program)
        .args(args)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e}", program.display()))
}

/// The iceoryx2 nodes of these processes: name by pid.
fn nodes_of(pids: &[u32]) -> BTreeMap<u32, Vec<String>> {
    let mut out: BTreeMap<u32, Vec<String>> = BTreeMap::new();
    for node in ipc::list_nodes(None).unwrap() {
        if let (Some(pid), Some(name)) = (node.pid, node.name) {
            if pids.contains(&(pid as u32)) {
                out.entry(pid as u32).or_default().push(name);
            }
        }
    }
    out
}

/// Every iceoryx2 service one of these processes' nodes is attached to, by name.
fn services_of(pids: &[u32]) -> BTreeSet<String> {
    let mut names = BTreeSet::new();
    IpcService::list(&ipc::config(), |service| {
        let attached = service.dynamic_details.as_ref().is_some_and(|d| {
            d.nodes.iter().any(|n| match n {
                NodeState::Alive(v) => {
                    v.details().as_ref().is_some_and(|d| pids.contains(&(d.process_id().value() as u32)))
                }
                _ => false,
            })
        });
        if attached {
            names.insert(service.static_details.name().as_str().to_string());
        }
        CallbackProgression::Continue
    })
    .unwrap();
    names
}

/// The /dev/shm segments and Unix socket paths these processes use, with their modes.
fn files_of(pids: &[u32]) -> BTreeMap<PathBuf, u32> {
    let mut paths = BTreeSet::new();
    let mut socket_inodes = BTreeSet::new();
    for pid in pids {
        let Ok(maps) = std::fs::read_to_string(format!("/proc/{pid}/maps")) else { continue };
        for line in maps.lines() {
            if let Some(i) = line.find("/dev/shm/") {
                paths.insert(PathBuf::from(line[i..].trim_end_matches(" (deleted)")));
            }
        }
        let Ok(fds) = std::fs::read_dir(format!("/proc/{pid}/fd")) else { continue };
        for fd in fds.flatten() {
            let Ok(target) = std::fs::read_link(fd.path()) else { continue };
            let target = target.to_string_lossy().into_owned();
            if let Some(inode) = target.strip_prefix("socket:[").and_then(|t| t.strip_suffix(']')) {
                socket_inodes.insert(inode.to_string());
            } else if target.starts_with("/dev/shm/") || target.starts_with("/tmp/iceoryx2") {
                paths.insert(PathBuf::from(target));
            }
        }
    }
    // /proc/net/unix: Num RefCount Protocol Flags Type St Inode Path
    for line in std::fs::read_to_string("/proc/net/unix").unwrap_or_default().lines().skip(1) {
        let cols: Vec<&str> = line.split_whitespace().collect();
        if cols.len() >= 8 && socket_inodes.contains(cols[6]) && !cols[7].starts_with('@') {
            paths.insert(PathBuf::from(cols[7]));
        }
    }
    paths.into_iter().filter_map(|p| std::fs::metadata(&p).ok().map(|m| (p, m.permissions().mode() & 0o7777))).collect()
}

/// The three processes of one system, started by hand with their reports.
struct System {
    ns: Namespace,
    children: Vec<Child>,
    dir: PathBuf,
}

impl System {
    /// Trainer, controller and a lockstep plant_sim for `duration` simulated seconds.
    fn start(bins: &Binaries, dir: &Path, prefix: &str, config: &str, duration: &str) -> System {
        let ns = Namespace::unique(prefix).unwrap();
        let config_path = dir.join("config.toml");
        std::fs::write(&config_path, config).unwrap();
        let c = config_path.to_str().unwrap();
        let file = |name: &str| dir.join(name).to_str().unwrap().to_string();
        let trainer = spawn(
            &bins.trainer,
            &["run", "--namespace", ns.as_str(), "--config", c, "--report", &file("trainer.json")],
        );
        let controller = spawn(
            &bins.controller,
            &["run", "--namespace", ns.as_str(), "--config", c, "--report", &file("controller.json")],
        );
        let plant = spawn(
            &bins.plant_sim,
            &[
                "run",
                "--namespace",
                ns.as_str(),
                "--config",
                c,
                "--mode",
                "lockstep",
                "--wait-trainer",
                "--duration",
                duration,
                "--report",
                &file("plant.json"),
                "--log",
                &file("plant.csv"),
            ],
        );
        System { ns, children: vec![trainer, controller, plant], dir: dir.to_path_buf() }
    }

    fn pids(&self) -> Vec<u32> {
        self.children.iter().map(Child::id).collect()
    }

    /// Waits for the plant to finish, then ends the trainer and controller with SIGTERM.
    fn finish(mut self) -> PathBuf {
        let plant = self.children.pop().unwrap();
        let out = plant.wait_with_output().unwrap();
        assert!(out.status.success(), "plant_sim in {} failed: {}", self.ns, out.status);
        for mut child in self.children.drain(..) {
            // SAFETY: a signal to our own child, not yet reaped.
            unsafe {
                libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
            }
            let status = child.wait().unwrap();
            assert!(status.success(), "{status} in {}", self.ns);
        }
        self.dir.clone()
    }
}

impl Drop for System {
    /// Ends what is still running with SIGTERM (a clean exit leaves no shared memory behind).
    fn drop(&mut self) {
        testkit::sigterm_all(&mut self.children);
    }
}

/// While a system runs, everything its processes create is under its namespace, and nothing
/// they use in /dev/shm or as a socket is writable by others.
#[test]
fn a_running_system_stays_in_its_namespace_and_its_files_are_not_world_writable() {
    let bins = Binaries::locate().expect("workspace binaries (cargo build --workspace)");
    let dir = tempfile::tempdir().unwrap();
    // Long enough to be looked at while it runs; it is stopped when the checks are done.
    let system = System::start(&bins, dir.path(), "iso", "", "200");
    let pids = system.pids();
    let ns = system.ns.as_str().to_string();

    // Wait until the three nodes and the four topics with their events are up.
    let expected: BTreeSet<String> = Topic::ALL
        .iter()
        .filter(|t| **t != Topic::Telemetry)
        .flat_map(|&t| [system.ns.service_name(t), system.ns.event_service_name(t)])
        .collect();
    let deadline = Instant::now() + Duration::from_secs(60);
    let (nodes, services) = loop {
        let nodes = nodes_of(&pids);
        let services = services_of(&pids);
        if nodes.len() == 3 && expected.is_subset(&services) {
            break (nodes, services);
        }
        assert!(Instant::now() < deadline, "the system did not come up: nodes {nodes:?}, services {services:?}");
        std::thread::sleep(Duration::from_millis(100));
    };
    for (pid, names) in &nodes {
        for name in names {
            assert!(name.starts_with(&format!("{ns}/")), "process {pid} has node {name:?} outside {ns}");
        }
    }
    let roles: BTreeSet<&str> = nodes.values().flatten().map(|n| &n[ns.len() + 1..]).collect();
    assert_eq!(roles, BTreeSet::from(["controller", "plant", "trainer"]));
    for service in &services {
        assert!(service.starts_with(&format!("{ns}/")), "a process of {ns} is attached to {service:?}");
    }

    // Files: segments, sockets, and the nodes' directories under iceoryx2's root.
    let mut files = files_of(&pids);
    assert!(files.keys().filter(|p| p.starts_with("/dev/shm")).count() >= 8, "segments found: {files:?}");
    let root = PathBuf::from(ipc::config().global.root_path().as_str());
    if let Ok(entries) = std::fs::read_dir(root.join("nodes")) {
        for entry in entries.flatten() {
            // A node directory holds the node's details file, which names the node.
            let text: String = std::fs::read_dir(entry.path())
                .into_iter()
                .flatten()
                .flatten()
                .filter_map(|f| std::fs::read(f.path()).ok())
                .map(|b| String::from_utf8_lossy(&b).into_owned())
                .collect();
            if text.contains(&format!("{ns}/")) {
                for f in std::fs::read_dir(entry.path()).into_iter().flatten().flatten() {
                    if let Ok(m) = f.metadata() {
                        files.insert(f.path(), m.permissions().mode() & 0o7777);
                    }
                }
                if let Ok(m) = entry.metadata() {
                    files.insert(entry.path(), m.permissions().mode() & 0o7777);
                }
            }
        }
    }
    // iceoryx2's machine-wide node-id counter: used at node creation, then unmapped, and created
    // world read-write by iceoryx2; ipc::create_node narrows it.
    for entry in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        if entry.file_name().to_string_lossy().ends_with(".global_mgmt") {
            files.insert(entry.path(), entry.metadata().unwrap().permissions().mode() & 0o7777);
        }
    }
    assert!(files.keys().any(|p| p.to_string_lossy().ends_with(".global_mgmt")), "{files:?}");
    let world_writable: Vec<_> = files.iter().filter(|(_, mode)| *mode & 0o002 != 0).collect();
    assert!(world_writable.is_empty(), "world-writable: {world_writable:?} (all: {files:?})");
    // Owner-only, ideally: nothing readable or writable by others at all (iceoryx2 gives its node
    // directories 0750, group-readable, by a compile-time constant; segments and sockets are 0600
    // or 0400).
    let others: Vec<_> = files.iter().filter(|(_, mode)| *mode & 0o007 != 0).collect();
    assert!(others.is_empty(), "accessible by others: {others:?}");
    drop(system);
}

/// Two complete systems with different namespaces and different references run at the same
/// time in lockstep; each finishes with its own plant's ticks answered by its own controller and
/// its own reference in its log.
#[test]
fn two_systems_side_by_side_do_not_see_each_other() {
    let bins = Binaries::locate().expect("workspace binaries (cargo build --workspace)");
    let (dir_a, dir_b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // Different references and lengths, so that a crossed wire shows in the counts and the logs.
    let a = System::start(&bins, dir_a.path(), "sideA", "[reference]\namplitude = 0.2\nperiod = 4.0\n", "6");
    let b = System::start(&bins, dir_b.path(), "sideB", "[reference]\namplitude = 0.05\nperiod = 4.0\n", "8");
    let (ns_a, ns_b) = (a.ns.clone(), b.ns.clone());
    assert_ne!(ns_a, ns_b);
    let (dir_a, dir_b) = (a.finish(), b.finish());
    for (dir, ns, samples, amplitude) in [(&dir_a, &ns_a, 300u64, 0.2), (&dir_b, &ns_b, 400, 0.05)] {
        let plant = testkit::read_report_as::<plant_sim::run::RunReport>(&dir.join("plant.json"));
        assert_eq!(plant["namespace"], ns.as_str());
        assert_eq!(plant["ticks"], samples, "{plant}");
        assert_eq!(plant["learner_ticks"], samples, "every tick answered by its own controller: {plant}");
        assert_eq!(plant["invalid_messages"]["total"], 0, "{plant}");
        let controller = testkit::read_report_as::<controller::run::RunReport>(&dir.join("controller.json"));
        // Lockstep: the controller answers exactly its own plant's samples, each once.
        assert_eq!(controller["ticks"], samples, "{controller}");
        assert_eq!(controller["missed_states"], 0, "{controller}");
        let trainer = testkit::read_report_as::<trainer::run::report::TrainerReport>(&dir.join("trainer.json"));
        assert_eq!(trainer["namespace"], ns.as_str());
        assert_eq!(trainer["states_received"], samples, "the trainer saw its own plant only: {trainer}");
        assert_eq!(trainer["invalid_messages"]["total"], 0, "{trainer}");
        // The reference in the log is this system's: ±amplitude only.
        let log = testkit::CsvLog::read(&dir.join("plant.csv"));
        let rs: BTreeSet<String> = log.texts("r0").into_iter().map(str::to_string).collect();
        let want: BTreeSet<String> = [amplitude, -amplitude].iter().map(|v: &f64| v.to_string()).collect();
        assert_eq!(rs, want, "{}", ns);
    }
}

//! `mimic run` refuses what cannot work before it starts anything, with the line that names
//! what is wrong: a configuration file that is missing or has a bad field is refused by the
//! launcher itself (exit 2, no process started); a child that refuses its arguments exits 2,
//! is not restarted, and what it printed is shown.
//!
//! Needs the workspace's binaries built (`cargo build --workspace --bins`).

use ipc::Namespace;
use std::path::Path;
use std::process::{Command, Output};

/// `mimic run` in lockstep for 2 s, its files in `out`, with `args` added.
fn mimic_run(out: &Path, ns: &Namespace, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--mode", "lockstep", "--duration", "2", "--namespace", ns.as_str(), "--out"])
        .arg(out)
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap()
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// No process was started: none of them left its output file.
fn assert_nothing_started(out: &Path, text: &str) {
    for log in ["trainer.log", "controller.log", "plant_sim.log"] {
        assert!(!out.join(log).exists(), "{log} exists: a process was started\n{text}");
    }
    assert!(!text.contains("restart"), "{text}");
}

#[test]
fn a_missing_config_file_is_one_line_naming_it_and_nothing_starts() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.toml");
    let out_dir = dir.path().join("run");
    let out =
        mimic_run(&out_dir, &Namespace::unique("launch-missing").unwrap(), &["--config", missing.to_str().unwrap()]);
    let text = text(&out);
    assert_eq!(out.status.code(), Some(2), "{text}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with(&format!("mimic run: {}: ", missing.display())), "{stderr}");
    assert!(stderr.contains("No such file"), "{stderr}");
    assert_nothing_started(&out_dir, &text);
}

#[test]
fn a_config_with_a_bad_field_is_one_line_naming_file_field_and_value_and_nothing_starts() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[plant]\nsample_period = -1.0\n").unwrap();
    let out_dir = dir.path().join("run");
    let out = mimic_run(&out_dir, &Namespace::unique("launch-bad").unwrap(), &["--config", bad.to_str().unwrap()]);
    let text = text(&out);
    assert_eq!(out.status.code(), Some(2), "{text}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        stderr.trim_end(),
        format!("mimic run: {}: plant.sample_period: -1 is not a positive number of seconds", bad.display())
    );
    assert_nothing_started(&out_dir, &text);
}

/// The state bound the receivers apply, checked at load: the launcher refuses a reference the
/// controller would refuse in every state.
#[test]
fn a_reference_beyond_the_receivers_state_range_is_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("huge.toml");
    std::fs::write(&bad, "[reference]\namplitude = 1e13\n").unwrap();
    let out_dir = dir.path().join("run");
    let out = mimic_run(&out_dir, &Namespace::unique("launch-huge").unwrap(), &["--config", bad.to_str().unwrap()]);
    let text = text(&out);
    assert_eq!(out.status.code(), Some(2), "{text}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.starts_with(&format!("mimic run: {}: reference.amplitude: ", bad.display())), "{stderr}");
    assert_nothing_started(&out_dir, &text);
}

#[test]
fn a_child_that_refuses_its_arguments_is_not_restarted_and_its_message_is_shown() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("run");
    let ns = Namespace::unique("launch-refused").unwrap();
    let out = mimic_run(&out_dir, &ns, &["--trainer-args", "--no-such-flag"]);
    let text = text(&out);
    assert!(!out.status.success(), "{text}");
    // The trainer's own (clap's) message, and why it was not started again.
    assert!(text.contains("--no-such-flag"), "{text}");
    assert!(text.contains("refused its configuration or arguments; not restarted"), "{text}");
    assert!(out_dir.join("trainer.log").exists(), "{text}");
    assert!(!out_dir.join("trainer.1.log").exists(), "a second trainer instance was started\n{text}");
    assert!(!out_dir.join("controller.log").exists(), "nothing starts after the trainer refused\n{text}");
}

/// A flag value the trainer checks against its configuration key's bounds (`--refit-every 0`,
/// `--max-samples` below its least) is a refusal too: exit 2, not restarted, message shown.
#[test]
fn a_trainer_flag_value_it_refuses_is_not_restarted_and_its_message_is_shown() {
    for (flags, words) in [
        ("--refit-every 0", "--refit-every: 0: must be at least 1 (it sets run.refit_every"),
        ("--max-samples 0", "--max-samples"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let out_dir = dir.path().join("run");
        let ns = Namespace::unique("launch-flagval").unwrap();
        let out = mimic_run(&out_dir, &ns, &["--trainer-args", flags]);
        let text = text(&out);
        assert!(!out.status.success(), "{flags}: {text}");
        assert!(text.contains(words), "{flags}: {text}");
        assert!(text.contains("refused its configuration or arguments; not restarted"), "{flags}: {text}");
        assert!(!out_dir.join("trainer.1.log").exists(), "{flags}: a second trainer instance was started\n{text}");
    }
}

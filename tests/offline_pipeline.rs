//! `mimic offline` end to end: the real trainer and controller binaries label, learn and check.
//! Needs the workspace's binaries built (`cargo test --workspace` builds them).

use std::process::Command;

#[test]
fn the_offline_pipeline_learns_the_helicopter_mpc_to_small_held_out_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["offline", "--train", "300", "--test", "200", "--seed", "7", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "mimic offline failed: {}{}", stdout, String::from_utf8_lossy(&out.stderr));
    let json = stdout.lines().find(|l| l.starts_with('{')).expect("a JSON summary line");
    let report: serde_json::Value = serde_json::from_str(json).unwrap();
    let median = report["median_input_error"].as_f64().unwrap();
    let max = report["max_input_error"].as_f64().unwrap();
    // The unconstrained helicopter MPC is inside the hypothesis class (an LQR law), so away from
    // saturation the learned policy matches it to the LMI's accuracy; a few held-out states near
    // the saturation switch differ more, but never by a sizeable part of the 48 V range.
    assert!(median < 1e-4, "median held-out input error {median} V");
    assert!(max < 0.5, "max held-out input error {max} V");
    assert!(report["learner_p50_ns"].as_f64().unwrap() > 0.0);
    for file in ["theta.json", "constraints.toml", "train_data.csv", "learner_inputs.csv"] {
        assert!(dir.path().join(file).is_file(), "{file} is left for rerunning the steps by hand");
    }
}

#[test]
fn offline_with_a_bad_config_names_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("bad.toml");
    std::fs::write(&config, "[expert]\nhorizon = 0\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["offline", "--train", "10", "--test", "10", "--out"])
        .arg(dir.path().join("o"))
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("expert.horizon"), "{stderr}");
}

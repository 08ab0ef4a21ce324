//! The offline commands, run as the real binary: what they print, what they write, and that a
//! failure names the file, line and column and leaves no (or the previous) θ file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use support::ThetaJson;

fn trainer(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trainer")).args(args).output().expect("the binary runs")
}

fn path(dir: &Path, name: &str) -> PathBuf {
    dir.join(name)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// States around the references ±0.2 rad, some far enough to saturate the input.
fn write_states(dir: &Path, with_u: bool) -> PathBuf {
    let mut text = String::from(if with_u { "x0,x1,r,u0\n" } else { "x0,x1,r\n" });
    for k in 0..40 {
        let r = if k % 2 == 0 { 0.2 } else { -0.2 };
        let x0 = -0.25 + 0.0125 * k as f64;
        let x1 = 0.3 * ((k as f64) * 0.7).sin();
        if with_u {
            text.push_str(&format!("{x0},{x1},{r},{}\n", 5.0 * ((k as f64) * 0.3).cos()));
        } else {
            text.push_str(&format!("{x0},{x1},{r}\n"));
        }
    }
    let p = path(dir, "X.csv");
    std::fs::write(&p, text).unwrap();
    p
}

fn write_box(dir: &Path) -> PathBuf {
    let p = path(dir, "C.toml");
    std::fs::write(&p, "u_min = [-24.0]\nu_max = [24.0]\n").unwrap();
    p
}

#[test]
fn expert_then_fit_writes_a_theta_that_reproduces_the_expert_and_prints_one_json_line() {
    let dir = tempfile::tempdir().unwrap();
    let states = write_states(dir.path(), false);
    let data = path(dir.path(), "D.csv");
    let out = trainer(&["expert", "--states", s(&states), "--out", s(&data)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["rows"], 40);
    let header = std::fs::read_to_string(&data).unwrap();
    assert!(header.starts_with("s0,s1,s2,s3,s4,s5,u0,value,expert\n"), "{header}");

    let theta = path(dir.path(), "THETA.json");
    let out = trainer(&["fit", "--data", s(&data), "--constraints", s(&write_box(dir.path())), "--out", s(&theta)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(stdout.lines().count(), 1);
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    // The helicopter MPC is (nearly) inside the class: the optimal loss is ~0, reached to the
    // full tolerances.
    assert_eq!(report["status"], "optimal", "{stdout}");
    for key in ["objective", "solve_time", "iterations"] {
        assert!(report[key].is_number(), "{key} in {stdout}");
    }
    let theta = learner::Theta::read_json_file(&theta).unwrap();
    assert_eq!((theta.n_s(), theta.decision_dim()), (6, 1));
    // The learned policy reproduces the expert's actions on its data.
    let rows = trainer::Dataset::read_csv(&data).unwrap();
    let c = model::ConstraintSpec::input_box(&[-24.0], &[24.0]).compile(Some(1), 6).unwrap();
    let mut policy = learner::Policy::new(c, learner::SolverSettings::default());
    policy.set_theta(&theta).unwrap();
    let mut worst = 0.0f64;
    for t in 0..rows.len() {
        let mut u = [0.0];
        policy.evaluate(rows.s(t), &mut u);
        worst = worst.max((u[0] - rows.u(t)[0]).abs());
    }
    assert!(worst < 1e-3, "largest input error {worst} V");
}

#[test]
fn regression_and_online_fits_run_from_the_same_files() {
    let dir = tempfile::tempdir().unwrap();
    let states = write_states(dir.path(), true);
    let data = path(dir.path(), "D.csv");
    let c_out = path(dir.path(), "C.toml");
    let out = trainer(&["expert", "--states", s(&states), "--out", s(&data), "--constraints-out", s(&c_out)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["rows"], 80, "one expert row and one applied-action row per state");
    for method in ["regression", "online", "inverse"] {
        let theta = path(dir.path(), &format!("{method}.json"));
        let out =
            trainer(&["fit", "--data", s(&data), "--constraints", s(&c_out), "--out", s(&theta), "--method", method]);
        assert!(out.status.success(), "{method}: {}", String::from_utf8_lossy(&out.stderr));
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(report["method"], method);
        learner::Theta::read_json_file(&theta).unwrap();
    }
}

#[test]
fn a_fit_that_does_not_solve_still_prints_its_json_line_exits_non_zero_and_writes_no_theta() {
    let dir = tempfile::tempdir().unwrap();
    let states = write_states(dir.path(), false);
    let data = path(dir.path(), "D.csv");
    assert!(trainer(&["expert", "--states", s(&states), "--out", s(&data)]).status.success());
    let theta = path(dir.path(), "THETA.json");
    std::fs::write(&theta, "previous").unwrap();
    let c = write_box(dir.path());
    let out = trainer(&["fit", "--data", s(&data), "--constraints", s(&c), "--out", s(&theta), "--max-iter", "1"]);
    assert!(!out.status.success());
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(stdout.lines().count(), 1, "{stdout}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(report["status"], "iteration_limit", "{stdout}");
    assert_eq!(report["iterations"], 1, "{stdout}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("did not solve: status iteration_limit"), "{stderr}");
    assert_eq!(std::fs::read_to_string(&theta).unwrap(), "previous");
}

/// Runs a fit that must fail: checks the message and that the previous θ file is untouched.
fn fit_fails_with(data_text: &str, constraints_text: &str, method: &str, expected: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let data = path(dir.path(), "D.csv");
    std::fs::write(&data, data_text).unwrap();
    let c = path(dir.path(), "C.toml");
    std::fs::write(&c, constraints_text).unwrap();
    let theta = path(dir.path(), "THETA.json");
    std::fs::write(&theta, "previous").unwrap();
    let out = trainer(&["fit", "--data", s(&data), "--constraints", s(&c), "--out", s(&theta), "--method", method]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    for e in expected {
        assert!(stderr.contains(e), "expected {e:?} in {stderr:?}");
    }
    assert_eq!(std::fs::read_to_string(&theta).unwrap(), "previous", "a failed fit never replaces THETA.json");
    let files: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(files.len(), 3, "no temporary file is left behind");
}

const BOX: &str = "u_min = [-1.0]\nu_max = [1.0]\n";

#[test]
fn a_nan_names_the_file_line_and_column() {
    fit_fails_with("s0,s1,u0,value\n0.1,0.2,0.3,1\n0.1,NaN,0.3,1\n", BOX, "inverse", &["D.csv:3:", "column s1", "NaN"]);
}

#[test]
fn a_wrong_field_count_names_the_line() {
    fit_fails_with(
        "s0,s1,u0\n0.1,0.2,0.3\n0.1,0.2\n",
        BOX,
        "inverse",
        &["D.csv:3:", "2 fields where the header has 3"],
    );
}

#[test]
fn a_header_without_features_is_refused() {
    fit_fails_with("a,b\n1,2\n", BOX, "inverse", &["D.csv:1:", "s0"]);
}

#[test]
fn an_empty_input_box_is_refused_with_its_field() {
    fit_fails_with("s0,u0\n0.1,0.2\n", "u_min = [1.0]\nu_max = [-1.0]\n", "inverse", &["C.toml", "u_min[0]/u_max[0]"]);
}

#[test]
fn constraints_that_admit_no_input_at_a_row_are_refused() {
    let spec = "u_min = [-1.0]\nu_max = [1.0]\nM = [[1.0]]\nW = [-2.0]\n";
    fit_fails_with("s0,u0\n0.1,0.2\n", spec, "inverse", &["D.csv:2:", "admit no input"]);
}

#[test]
fn regression_without_the_value_column_is_refused() {
    fit_fails_with("s0,u0\n0.1,0.2\n", BOX, "regression", &["D.csv", "no value"]);
}

#[test]
fn a_bad_states_file_names_its_header() {
    let dir = tempfile::tempdir().unwrap();
    let states = path(dir.path(), "X.csv");
    std::fs::write(&states, "x0,r\n0.1,0.2\n").unwrap();
    let data = path(dir.path(), "D.csv");
    let out = trainer(&["expert", "--states", s(&states), "--out", s(&data)]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("X.csv:1:") && stderr.contains("x0,x1,r"), "{stderr}");
    assert!(!data.exists());
}

#[test]
fn a_bad_line_after_blank_lines_is_named_by_its_own_line_number() {
    fit_fails_with(
        "s0,s1,u0\n0.1,0.2,0.3\n\n\n0.1,x,0.3\n",
        BOX,
        "inverse",
        &["D.csv:5:", "column s1: `x` is not a number"],
    );
    let spec = "u_min = [-1.0]\nu_max = [1.0]\nM = [[1.0]]\nW = [-2.0]\n";
    fit_fails_with("s0,u0\n\n\n0.1,0.2\n", spec, "inverse", &["D.csv:4:", "admit no input"]);
}

#[test]
fn a_huge_cell_is_echoed_short_and_a_nul_byte_is_named() {
    let huge = "7".repeat(50_000_000);
    fit_fails_with(
        &format!("s0,u0\n0.1,{huge}z\n"),
        BOX,
        "inverse",
        &["D.csv:2:", "… (50000001 bytes) is not a number"],
    );
    fit_fails_with("s0,u0\n0.1,\0\n", BOX, "inverse", &["D.csv:2: column u0: `\\0` (with a NUL byte) is not a number"]);
}

#[test]
fn a_fit_to_dash_writes_theta_to_standard_output_and_its_report_to_standard_error() {
    let dir = tempfile::tempdir().unwrap();
    let states = write_states(dir.path(), false);
    // A byte order mark and blank lines in the states file are read like in every CSV file.
    let text = std::fs::read_to_string(&states).unwrap().replacen('\n', "\n\n", 3);
    std::fs::write(&states, format!("\u{feff}{text}")).unwrap();
    let out = trainer(&["expert", "--states", s(&states), "--out", "-"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let data_text = String::from_utf8(out.stdout).unwrap();
    assert!(data_text.starts_with("s0,s1,s2,s3,s4,s5,u0,value,expert\n"), "{data_text}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stderr).unwrap();
    assert_eq!(summary["rows"], 40);

    let data = path(dir.path(), "D.csv");
    std::fs::write(&data, data_text).unwrap();
    let out = trainer(&["fit", "--data", s(&data), "--constraints", s(&write_box(dir.path())), "--out", "-"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let theta = learner::Theta::from_json_str(std::str::from_utf8(&out.stdout).unwrap(), "stdout").unwrap();
    assert_eq!((theta.n_s(), theta.decision_dim()), (6, 1));
    let report: serde_json::Value = serde_json::from_slice(&out.stderr).unwrap();
    assert_eq!(report["status"], "optimal");
    assert!(!dir.path().join("-").exists());

    let out = trainer(&["expert", "--states", s(&states), "--out", "-", "--constraints-out", "-"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--out and --constraints-out are both `-`"));
}

#[test]
fn push_refuses_a_theta_file_above_the_size_limit_before_connecting() {
    let dir = tempfile::tempdir().unwrap();
    let theta = path(dir.path(), "THETA.json");
    let mut text = String::from("{\"theta_uu\": [[4.0]], \"theta_su\": [");
    text.push_str(&"[0],".repeat(1_000_000));
    text.push_str("[0]]}");
    std::fs::write(&theta, &text).unwrap();
    let ns = format!("mimic-test-push-size-{}", std::process::id());
    let out = trainer(&["push", s(&theta), "--namespace", &ns]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    for needle in ["THETA.json", &format!("{} bytes", text.len()), "MAX_THETA_FILE_BYTES", "1048576"] {
        assert!(stderr.contains(needle), "{needle:?} in {stderr}");
    }
    assert!(!stderr.contains("namespace"), "refused before any IPC: {stderr}");
}

//! End-to-end tests of `controller eval`: the real binary on files in a temporary directory.

use learner::{Policy, SolverSettings, Theta};
use model::constraints::ConstraintSpec;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use support::ThetaJson;

/// A temporary directory with the four files of a run.
struct Case {
    dir: tempfile::TempDir,
}

impl Case {
    fn new() -> Case {
        Case { dir: tempfile::tempdir().expect("temporary directory") }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, text).expect("write fixture");
        p
    }

    /// Runs `controller eval` on T.json, C.toml, S.csv → U.csv plus `extra` arguments.
    fn eval(&self, extra: &[&str]) -> Output {
        self.eval_to(&self.path("U.csv"), extra)
    }

    /// Runs `controller eval` on T.json, C.toml, S.csv → `out` plus `extra` arguments.
    fn eval_to(&self, out: &Path, extra: &[&str]) -> Output {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_controller"));
        cmd.arg("eval")
            .arg("--theta")
            .arg(self.path("T.json"))
            .arg("--constraints")
            .arg(self.path("C.toml"))
            .arg("--states")
            .arg(self.path("S.csv"))
            .arg("--out")
            .arg(out)
            .args(extra);
        cmd.output().expect("start the controller binary")
    }
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Asserts a run failed with exit code 2 and a message that contains every `needle`.
fn assert_fails_naming(out: &Output, needles: &[&str]) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(2), "exit status {:?}, stderr: {err}", out.status);
    assert!(err.starts_with("error: "), "stderr: {err}");
    for needle in needles {
        assert!(err.contains(needle), "stderr lacks {needle:?}: {err}");
    }
}

/// U.csv as (header, inputs per row, status per row).
fn read_u(path: &Path) -> (String, Vec<Vec<f64>>, Vec<String>) {
    let log = testkit::CsvLog::read(path);
    let (mut inputs, mut statuses) = (Vec::new(), Vec::new());
    for mut cells in log.rows {
        statuses.push(cells.pop().expect("status"));
        inputs.push(cells.iter().map(|c| c.parse::<f64>().expect("a number")).collect());
    }
    (log.header.join(","), inputs, statuses)
}

fn csv_of(n_s: usize, states: &[Vec<f64>]) -> String {
    let mut text = (0..n_s).map(|k| format!("s{k}")).collect::<Vec<_>>().join(",");
    text.push('\n');
    for s in states {
        text.push_str(&s.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(","));
        text.push('\n');
    }
    text
}

/// u = clamp(u₀): exactly u₀ where the box is inactive; at the bound within 2 ulp where it is
/// active, because the solver reaches the bound through R⁻¹v in the scaled space (the learner's
/// `finish` does not snap active box rows; with θ_uu = 4 the result can be 1 ulp outside).
fn assert_saturated_law(u: f64, unconstrained: f64, expected: f64, what: &str) {
    if expected == unconstrained {
        assert_eq!(u, expected, "{what}: interior");
    } else {
        assert!((u - expected).abs() <= 2.0 * f64::EPSILON * expected.abs(), "{what}: {u} vs bound {expected}");
    }
}

/// θ_su of the helicopter-like case (n_s = 6, m = 1); θ_uu = 4 so that θ_uu⁻¹ is exact.
const HELI_SU: [f64; 6] = [0.5, 0.1, 2.0, 0.3, -1.0, 0.25];
const HELI_UU: f64 = 4.0;
const HELI_U_MAX: f64 = 24.0;

fn heli_case(n_states: usize) -> (Case, Vec<Vec<f64>>) {
    let case = Case::new();
    case.write(
        "T.json",
        r#"{"version": 7, "theta_su": [[0.5], [0.1], [2.0], [0.3], [-1.0], [0.25]], "theta_uu": [[4.0]]}"#,
    );
    case.write("C.toml", "u_min = [-24.0]\nu_max = [24.0]\n");
    // A deterministic spread: most states inside the box, many far outside on both sides.
    let states: Vec<Vec<f64>> = (0..n_states)
        .map(|i| (0..6).map(|k| (((i * 7 + k * 13) % 41) as f64 - 20.0) * (5.37 + 0.11 * k as f64)).collect())
        .collect();
    case.write("S.csv", &csv_of(6, &states));
    (case, states)
}

#[test]
fn helicopter_like_theta_with_a_box_gives_the_saturated_linear_law_exactly() {
    let (case, states) = heli_case(200);
    let out = case.eval(&[]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    assert!(out.stdout.is_empty(), "nothing on stdout without --bench");
    let (header, inputs, statuses) = read_u(&case.path("U.csv"));
    assert_eq!(header, "u0,status");
    assert_eq!(inputs.len(), states.len());
    let mut saturated = 0;
    for (i, s) in states.iter().enumerate() {
        // u = clamp(−θ_uu⁻¹ θ_suᵀ s): with θ_uu a power of two the division is exact, and the
        // sum's rounding, which depends on the order of its terms, is all that may differ.
        let dot = HELI_SU.iter().zip(s).fold(0.0, |acc, (t, x)| acc + t * x);
        let sum_rounding = 6.0 * f64::EPSILON * HELI_SU.iter().zip(s).map(|(t, x)| (t * x).abs()).sum::<f64>();
        let unconstrained = -dot / HELI_UU;
        let expected = unconstrained.clamp(-HELI_U_MAX, HELI_U_MAX);
        saturated += usize::from(expected != unconstrained);
        let what = format!("row {i}, state {s:?}");
        if expected == unconstrained {
            assert!((inputs[i][0] - unconstrained).abs() <= sum_rounding / HELI_UU, "{what}: interior");
        } else {
            assert_saturated_law(inputs[i][0], unconstrained, expected, &what);
        }
        assert_eq!(inputs[i].len(), 1);
        assert_eq!(statuses[i], "optimal");
    }
    assert!(saturated > 20 && saturated < states.len() - 20, "both regimes are exercised: {saturated}");
    assert!(stderr(&out).contains("0 not optimal"), "stderr: {}", stderr(&out));
}

#[test]
fn two_inputs_with_a_diagonal_theta_uu_and_a_box_clamp_each_input() {
    let case = Case::new();
    // θ_uu = diag(1, 4), θ_su = [[-1, 0], [0, -4], [1, 2]] ⇒ u₀ = (s0 − s2, s1 − s2/2).
    case.write(
        "T.json",
        r#"{"theta_su": [[-1.0, 0.0], [0.0, -4.0], [1.0, 2.0]], "theta_uu": [[1.0, 0.0], [0.0, 4.0]]}"#,
    );
    case.write("C.toml", "u_min = [-1.0, -2.0]\nu_max = [1.0, 0.5]\n");
    let states = vec![vec![0.25, 0.125, 0.0], vec![5.0, -5.0, 1.0], vec![-3.0, 3.0, -1.0], vec![0.5, 1.0, 1.0]];
    case.write("S.csv", &csv_of(3, &states));
    let out = case.eval(&[]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    let (header, inputs, statuses) = read_u(&case.path("U.csv"));
    assert_eq!(header, "u0,u1,status");
    for (i, s) in states.iter().enumerate() {
        let unconstrained = [s[0] - s[2], s[1] - s[2] / 2.0];
        let expected = [unconstrained[0].clamp(-1.0, 1.0), unconstrained[1].clamp(-2.0, 0.5)];
        for j in 0..2 {
            assert_saturated_law(inputs[i][j], unconstrained[j], expected[j], &format!("row {i}, u{j}"));
        }
        assert_eq!(statuses[i], "optimal");
    }
}

/// θ_uu = I, θ_su = −I ⇒ u₀ = s, and h_θ(s) is the Euclidean projection of s onto
/// {u : −1 ≤ u ≤ 1, u0 + u1 ≤ 1}.
fn two_input_rows_case() -> Case {
    let case = Case::new();
    case.write("T.json", r#"{"theta_su": [[-1.0, 0.0], [0.0, -1.0]], "theta_uu": [[1.0, 0.0], [0.0, 1.0]]}"#);
    case.write("C.toml", "u_min = [-1.0, -1.0]\nu_max = [1.0, 1.0]\nM = [[1.0, 1.0]]\nW = [1.0]\n");
    case
}

#[test]
fn two_inputs_with_a_general_row_give_the_hand_computed_projections() {
    let case = two_input_rows_case();
    // (state, projection, why)
    let cases: [([f64; 2], [f64; 2], &str); 6] = [
        ([0.2, 0.3], [0.2, 0.3], "interior"),
        ([0.8, 0.8], [0.5, 0.5], "on u0 + u1 = 1 only"),
        ([3.0, -0.5], [1.0, -0.5], "on u0 = 1 only"),
        ([2.0, 2.0], [0.5, 0.5], "on u0 + u1 = 1, box inactive (μ = 1.5)"),
        ([3.0, 0.5], [1.0, 0.0], "vertex u0 = 1, u0 + u1 = 1 (μ = 1.5, 0.5)"),
        ([-4.0, -0.5], [-1.0, -0.5], "on u0 = −1 only"),
    ];
    let states: Vec<Vec<f64>> = cases.iter().map(|c| c.0.to_vec()).collect();
    case.write("S.csv", &csv_of(2, &states));
    let out = case.eval(&[]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    let (_, inputs, statuses) = read_u(&case.path("U.csv"));
    for (i, (s, expected, why)) in cases.iter().enumerate() {
        for j in 0..2 {
            assert!((inputs[i][j] - expected[j]).abs() <= 1e-12, "{why}: s = {s:?}, u = {:?}", inputs[i]);
        }
        assert_eq!(statuses[i], "optimal", "{why}");
    }
}

#[test]
fn an_infeasible_state_is_a_row_with_its_status_not_a_failure() {
    let case = Case::new();
    case.write("T.json", r#"{"theta_su": [[-1.0, 0.0], [0.0, -1.0]], "theta_uu": [[1.0, 0.0], [0.0, 1.0]]}"#);
    // x⁺ = x + u0 must stay in [−1, 1], with |u0| ≤ 1: infeasible for |x| > 2.
    case.write(
        "C.toml",
        "u_min = [-1.0, -1.0]\nu_max = [1.0, 1.0]\n[state]\nA = [[1.0]]\nB = [[1.0, 0.0]]\nx_min = [-1.0]\nx_max = [1.0]\n",
    );
    case.write("S.csv", "s0,s1\n0.5,0.5\n5.0,0.0\n-0.5,0.25\n");
    let out = case.eval(&[]);
    let err = stderr(&out);
    assert!(out.status.success(), "stderr: {err}");
    let (_, inputs, statuses) = read_u(&case.path("U.csv"));
    assert_eq!(statuses, ["optimal", "infeasible", "optimal"]);
    // The fallback is finite and inside the box.
    assert!(inputs[1].iter().all(|u| u.is_finite() && u.abs() <= 1.0), "{:?}", inputs[1]);
    // s = (0.5, 0.5): x⁺ = 0.5 + u0 ≤ 1 ⇒ u0 ≤ 0.5, and u0 + u1 ≤ 1: u = (0.5, 0.5).
    assert!((inputs[0][0] - 0.5).abs() <= 1e-12 && (inputs[0][1] - 0.5).abs() <= 1e-12, "{:?}", inputs[0]);
    assert!(err.contains("1 not optimal") && err.contains("infeasible 1"), "stderr: {err}");
    assert!(err.contains("S.csv: line 3: infeasible"), "stderr: {err}");
}

#[test]
fn written_inputs_read_back_bit_for_bit_equal_to_the_policy() {
    let case = Case::new();
    let su = vec![vec![0.3, -1.7], vec![std::f64::consts::PI, 0.1], vec![-2.2, 0.77]];
    let uu = vec![vec![1.9, 0.35], vec![0.35, 1.3]];
    let theta = Theta::new(&su, &uu).expect("a valid theta");
    case.write("T.json", &serde_json::to_string(&theta.to_file(Some(1))).expect("json"));
    let c_text = "u_min = [-0.7, -2.0]\nu_max = [0.9, 1.1]\nM = [[1.0, -0.3]]\nW = [0.4]\n";
    case.write("C.toml", c_text);
    let states: Vec<Vec<f64>> =
        (0..50).map(|i| (0..3).map(|k| ((i * 5 + k * 3) % 17) as f64 / 7.0 - 1.1).collect()).collect();
    case.write("S.csv", &csv_of(3, &states));
    let out = case.eval(&[]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    let (_, inputs, _) = read_u(&case.path("U.csv"));

    let spec = ConstraintSpec::from_toml_str(c_text, "C.toml").expect("spec");
    let constraints = spec.compile(Some(2), 3).expect("constraints");
    let mut policy = Policy::new(constraints, SolverSettings::default());
    policy.set_theta(&theta).expect("theta installs");
    for (i, s) in states.iter().enumerate() {
        let mut u = [0.0; 2];
        policy.evaluate(s, &mut u);
        assert_eq!(inputs[i].iter().map(|x| x.to_bits()).collect::<Vec<_>>(), u.map(f64::to_bits), "row {i}");
    }
}

#[test]
fn bench_prints_one_json_line_with_the_latency_keys() {
    let (case, states) = heli_case(100);
    let out = case.eval(&["--bench", "3"]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    let stdout = String::from_utf8(out.stdout.clone()).expect("utf-8");
    assert_eq!(stdout.lines().count(), 1, "stdout: {stdout}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("valid JSON");
    for key in ["p50_ns", "p99_ns", "p999_ns", "max_ns", "mean_ns", "solves", "timer_overhead_ns"] {
        assert!(v.get(key).is_some_and(serde_json::Value::is_number), "{key} missing: {stdout}");
    }
    assert_eq!(v["solves"].as_u64(), Some(3 * states.len() as u64));
    let (p50, p99, p999, max) =
        (v["p50_ns"].as_u64(), v["p99_ns"].as_u64(), v["p999_ns"].as_u64(), v["max_ns"].as_u64());
    assert!(p50 <= p99 && p99 <= p999 && p999 <= max, "{stdout}");
    // The output is the first pass, as without --bench.
    let (_, inputs, _) = read_u(&case.path("U.csv"));
    assert_eq!(inputs.len(), states.len());
}

#[test]
fn bench_needs_at_least_one_pass() {
    let (case, _) = heli_case(3);
    let out = case.eval(&["--bench", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(!case.path("U.csv").exists());
}

// ---- bad inputs: each exits 2 and names the file and the line or field ----

#[test]
fn a_missing_theta_file_is_named() {
    let (case, _) = heli_case(3);
    std::fs::remove_file(case.path("T.json")).expect("remove");
    assert_fails_naming(&case.eval(&[]), &["T.json", "No such file"]);
}

#[test]
fn malformed_theta_json_names_the_file_and_line() {
    let (case, _) = heli_case(3);
    case.write("T.json", "{\"theta_su\": [[1.0]],\n \"theta_uu\": [[2.0]] x}\n");
    assert_fails_naming(&case.eval(&[]), &["T.json", "line 2"]);
}

#[test]
fn theta_uu_below_identity_is_refused() {
    let (case, _) = heli_case(3);
    case.write("T.json", r#"{"theta_su": [[1.0],[0.0],[0.0],[0.0],[0.0],[0.0]], "theta_uu": [[0.5]]}"#);
    assert_fails_naming(&case.eval(&[]), &["T.json", "theta_uu", "0.5"]);
}

#[test]
fn an_unknown_constraint_key_is_named() {
    let (case, _) = heli_case(3);
    case.write("C.toml", "u_min = [-24.0]\nu_maxx = [24.0]\n");
    assert_fails_naming(&case.eval(&[]), &["C.toml", "u_maxx", "line 2"]);
}

#[test]
fn u_min_with_the_wrong_number_of_inputs_is_named() {
    let (case, _) = heli_case(3);
    case.write("C.toml", "u_min = [-24.0, -1.0]\nu_max = [24.0]\n");
    assert_fails_naming(&case.eval(&[]), &["C.toml", "u_min", "2 numbers where 1 were expected", "T.json"]);
}

#[test]
fn a_wrong_state_header_names_the_expected_one() {
    let (case, _) = heli_case(3);
    case.write("S.csv", "x0,x1,x2,x3,x4,x5\n1,2,3,4,5,6\n");
    assert_fails_naming(&case.eval(&[]), &["S.csv", "line 1", "s0,s1,s2,s3,s4,s5"]);
}

#[test]
fn a_wrong_column_count_names_the_line() {
    let (case, _) = heli_case(3);
    case.write("S.csv", "s0,s1,s2,s3,s4,s5\n1,2,3,4,5,6\n1,2,3,4,5\n");
    assert_fails_naming(&case.eval(&[]), &["S.csv", "line 3", "5 columns where 6 were expected"]);
}

#[test]
fn a_nan_cell_names_the_line_and_column() {
    let (case, _) = heli_case(3);
    case.write("S.csv", "s0,s1,s2,s3,s4,s5\n1,2,3,4,5,6\n1,2,NaN,4,5,6\n");
    assert_fails_naming(&case.eval(&[]), &["S.csv", "line 3", "column s2", "NaN", "not a finite number"]);
}

#[test]
fn a_text_cell_names_the_line_and_column() {
    let (case, _) = heli_case(3);
    case.write("S.csv", "s0,s1,s2,s3,s4,s5\n1,2,3,4,5,six\n");
    assert_fails_naming(&case.eval(&[]), &["S.csv", "line 2", "column s5", "`six` is not a number"]);
}

#[test]
fn an_empty_state_file_or_a_header_alone_has_no_states() {
    let (case, _) = heli_case(3);
    case.write("S.csv", "");
    assert_fails_naming(&case.eval(&[]), &["S.csv", "empty", "s0,s1,s2,s3,s4,s5"]);
    case.write("S.csv", "s0,s1,s2,s3,s4,s5\n");
    assert_fails_naming(&case.eval(&[]), &["S.csv", "no states", "line 1"]);
}

#[test]
fn a_missing_output_directory_is_named() {
    let (case, _) = heli_case(3);
    let out_path = case.path("no_such_dir").join("U.csv");
    let out = Command::new(env!("CARGO_BIN_EXE_controller"))
        .arg("eval")
        .arg("--theta")
        .arg(case.path("T.json"))
        .arg("--constraints")
        .arg(case.path("C.toml"))
        .arg("--states")
        .arg(case.path("S.csv"))
        .arg("--out")
        .arg(&out_path)
        .output()
        .expect("start the controller binary");
    assert_fails_naming(&out, &[&out_path.display().to_string(), "no_such_dir"]);
}

#[test]
fn a_failed_run_leaves_an_existing_output_untouched_and_no_temporary_file() {
    let (case, _) = heli_case(5);
    let previous = "u0,status\n1.0,optimal\n";
    case.write("U.csv", previous);
    case.write("S.csv", "s0,s1,s2,s3,s4,s5\n1,2,3,4,5,6\n1,2,3,4,5,6,7\n");
    assert_fails_naming(&case.eval(&[]), &["S.csv", "line 3"]);
    assert_eq!(std::fs::read_to_string(case.path("U.csv")).expect("U.csv"), previous);

    // The target is a directory: refused before a temporary file is made.
    let (case, _) = heli_case(5);
    std::fs::create_dir(case.path("U.csv")).expect("mkdir");
    assert_fails_naming(&case.eval(&[]), &["U.csv", "is a directory"]);
    let names: Vec<String> = std::fs::read_dir(case.dir.path())
        .expect("list")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.ends_with(".tmp")), "left behind: {names:?}");
}

#[test]
fn a_successful_run_replaces_the_output_and_leaves_no_temporary_file() {
    let (case, states) = heli_case(10);
    case.write("U.csv", "stale\n");
    let out = case.eval(&[]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    assert_eq!(read_u(&case.path("U.csv")).1.len(), states.len());
    let mut names: Vec<String> = std::fs::read_dir(case.dir.path())
        .expect("list")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["C.toml", "S.csv", "T.json", "U.csv"]);
}

/// A gain at the θ bound (θ_su = 10¹²) on states far outside the box, and the helicopter-like θ
/// on a feature of 10¹⁷: |u₀| reaches 10²⁹, so u₀ + R⁻¹v would keep only u₀'s rounding (often
/// exactly 0). Every such state saturates at its bound and is optimal; a small one stays interior.
#[test]
fn gains_and_states_far_beyond_the_box_saturate_at_the_bound_not_at_zero() {
    let case = Case::new();
    case.write("T.json", r#"{"theta_su": [[1e12], [0.0], [0.0], [0.0], [0.0], [0.0]], "theta_uu": [[1.0]]}"#);
    case.write("C.toml", "u_min = [-24.0]\nu_max = [24.0]\n");
    let firsts = [-3e7, 1e17, -1e17, 7.7e9, -4.2e11, 2.5e-11, 1e-13];
    let states: Vec<Vec<f64>> = firsts.iter().map(|&x| vec![x, 0.0, 0.0, 0.0, 0.0, 0.0]).collect();
    case.write("S.csv", &csv_of(6, &states));
    let out = case.eval(&[]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    let (_, inputs, statuses) = read_u(&case.path("U.csv"));
    for (i, &x) in firsts.iter().enumerate() {
        let unconstrained = -(1e12 * x);
        let expected = unconstrained.clamp(-HELI_U_MAX, HELI_U_MAX);
        assert_saturated_law(inputs[i][0], unconstrained, expected, &format!("s₀ = {x:e}"));
        assert_eq!(statuses[i], "optimal", "s₀ = {x:e}");
    }

    let (case, _) = heli_case(0);
    let huge = [vec![1e17, 0.0, 0.0, 0.0, 0.0, 0.0], vec![0.0, 0.0, -1e17, 0.0, 0.0, 0.0]];
    case.write("S.csv", &csv_of(6, &huge));
    let out = case.eval(&[]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    let (_, inputs, statuses) = read_u(&case.path("U.csv"));
    assert_saturated_law(inputs[0][0], -1.25e16, -HELI_U_MAX, "s₀ = 1e17");
    assert_saturated_law(inputs[1][0], 5e16, HELI_U_MAX, "s₂ = -1e17");
    assert_eq!(statuses, ["optimal", "optimal"]);
}

/// θ entries beyond the bound the policy can factorize (θ_uu = 10³⁰⁸, θ_su = 10¹⁸) are refused
/// when the file is read, naming the entry and the bound.
#[test]
fn theta_entries_beyond_the_bound_are_refused_by_name() {
    let (case, _) = heli_case(3);
    case.write("T.json", r#"{"theta_su": [[0.5], [0.1], [2.0], [0.3], [-1.0], [0.25]], "theta_uu": [[1e308]]}"#);
    assert_fails_naming(&case.eval(&[]), &["T.json", "theta_uu[0][0] = 1e308 is out of range", "1e12"]);
    case.write("T.json", r#"{"theta_su": [[0.5], [0.1], [1e18], [0.3], [-1.0], [0.25]], "theta_uu": [[1.0]]}"#);
    assert_fails_naming(&case.eval(&[]), &["theta_su[2][0] = 1e18 is out of range"]);
}

/// The files in the case's directory, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    names
}

fn mkfifo(path: &Path) {
    assert!(Command::new("mkfifo").arg(path).status().expect("run mkfifo").success(), "mkfifo {}", path.display());
}

#[test]
fn an_output_that_is_a_fifo_gets_the_rows_and_stays_a_fifo() {
    use std::os::unix::fs::FileTypeExt;
    let (case, states) = heli_case(50);
    let fifo = case.path("U.csv");
    mkfifo(&fifo);
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
    };
    let out = case.eval(&[]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    // Checked before the reader is joined: a replaced FIFO would leave it waiting forever.
    assert!(std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo(), "U.csv is still a FIFO");
    let text = reader.join().unwrap();
    assert!(text.starts_with("u0,status\n"), "{text}");
    assert_eq!(text.lines().count(), states.len() + 1);
    assert_eq!(names(case.dir.path()), ["C.toml", "S.csv", "T.json", "U.csv"], "no temporary file");
}

#[test]
fn an_output_that_is_a_null_device_stays_a_device_also_through_a_symbolic_link() {
    use std::os::unix::fs::{FileTypeExt, MetadataExt};
    let (case, _) = heli_case(50);
    // A null device of our own, so that a regression cannot replace the system's /dev/null.
    let null = case.path("null");
    let made = Command::new("mknod").args(["-m", "666"]).arg(&null).args(["c", "1", "3"]).status();
    if !made.is_ok_and(|s| s.success()) {
        eprintln!("skipped: mknod of a null device needs root (the FIFO test covers the in-place write)");
        return;
    }
    let rdev = std::fs::metadata(&null).unwrap().rdev();
    let link = case.path("U.csv");
    std::os::unix::fs::symlink(&null, &link).unwrap();
    for target in [&null, &link] {
        let out = case.eval_to(target, &[]);
        assert!(out.status.success(), "stderr: {}", stderr(&out));
        assert!(stderr(&out).contains("50 rows written"), "stderr: {}", stderr(&out));
        let meta = std::fs::metadata(&null).unwrap();
        assert!(meta.file_type().is_char_device() && meta.rdev() == rdev, "still the null device");
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "U.csv is still a link");
    }
    assert_eq!(names(case.dir.path()), ["C.toml", "S.csv", "T.json", "U.csv", "null"], "no temporary file");
}

#[test]
fn an_output_through_a_symbolic_link_replaces_the_target_and_keeps_the_link() {
    let (case, states) = heli_case(20);
    std::fs::create_dir(case.path("runs")).unwrap();
    let target = case.write("runs/U1.csv", "an old result\n");
    std::os::unix::fs::symlink("runs/U1.csv", case.path("U.csv")).unwrap();
    let out = case.eval(&[]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    assert!(std::fs::symlink_metadata(case.path("U.csv")).unwrap().file_type().is_symlink());
    let (_, inputs, _) = read_u(&target);
    assert_eq!(inputs.len(), states.len());
    assert_eq!(names(&case.path("runs")), ["U1.csv"], "no temporary file");
}

#[test]
fn an_output_of_dash_writes_the_rows_to_standard_output() {
    let (case, states) = heli_case(20);
    let out = case.eval_to(Path::new("-"), &[]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    let text = String::from_utf8(out.stdout.clone()).unwrap();
    assert!(text.starts_with("u0,status\n"), "{text}");
    assert_eq!(text.lines().count(), states.len() + 1);
    assert!(stderr(&out).starts_with("standard output: 20 rows written"), "stderr: {}", stderr(&out));
    assert!(!case.path("-").exists() && !case.path("U.csv").exists());
    // The benchmark's JSON line is on standard output too: the two are not mixed.
    let out = case.eval_to(Path::new("-"), &["--bench", "1"]);
    assert_fails_naming(&out, &["--out -", "--bench", "standard output"]);
    assert!(out.stdout.is_empty());
}

#[test]
fn an_output_that_is_a_directory_is_refused_and_left_alone() {
    let (case, _) = heli_case(5);
    std::fs::create_dir(case.path("U.csv")).unwrap();
    let out = case.eval(&[]);
    assert_fails_naming(&out, &["U.csv", "is a directory"]);
    assert!(case.path("U.csv").is_dir());
    assert!(names(&case.path("U.csv")).is_empty());
}

#[test]
fn a_theta_file_above_the_size_limit_is_refused_before_it_is_parsed() {
    let (case, _) = heli_case(5);
    // A million one-entry rows of theta_su: valid JSON, four megabytes.
    let mut text = String::from("{\"theta_uu\": [[4.0]], \"theta_su\": [");
    text.push_str(&"[0],".repeat(1_000_000));
    text.push_str("[0]]}");
    case.write("T.json", &text);
    let out = case.eval(&[]);
    assert_fails_naming(&out, &["T.json", &format!("{} bytes", text.len()), "MAX_THETA_FILE_BYTES", "1048576"]);
    assert!(!case.path("U.csv").exists());
}

#[test]
fn a_bad_state_after_blank_lines_is_named_by_its_own_line() {
    let (case, _) = heli_case(1);
    case.write("S.csv", "s0,s1,s2,s3,s4,s5\n1,2,3,4,5,6\n\n\n1,2,x,4,5,6\n");
    assert_fails_naming(&case.eval(&[]), &["S.csv: line 5, column s2: `x` is not a number"]);
}

#[test]
fn a_state_file_with_a_byte_order_mark_is_read() {
    let (case, _) = heli_case(1);
    case.write("S.csv", "\u{feff}s0,s1,s2,s3,s4,s5\n1,2,3,4,5,6\n");
    let out = case.eval(&[]);
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    assert_eq!(read_u(&case.path("U.csv")).1.len(), 1);
}

#[test]
fn a_huge_cell_is_echoed_short_and_a_nul_byte_is_named() {
    let (case, _) = heli_case(1);
    let huge = "7".repeat(50_000_000);
    case.write("S.csv", &format!("s0,s1,s2,s3,s4,s5\n1,2,3,4,5,{huge}z\n"));
    let out = case.eval(&[]);
    assert_fails_naming(&out, &["S.csv: line 2, column s5: `7777", "… (50000001 bytes) is not a number"]);
    assert!(stderr(&out).len() < 300, "{} bytes of stderr", stderr(&out).len());
    case.write("S.csv", "s0,s1,s2,s3,s4,s5\n1,2,3,4,5,\0\n");
    assert_fails_naming(&case.eval(&[]), &["S.csv: line 2, column s5: `\\0` (with a NUL byte) is not a number"]);
}

//! `mimic offline`: learn the expert MPC's cost from labelled states and check the learned
//! controller on held-out states, with the real binaries:
//!
//! 1. draw `train` + `test` states (pitch, pitch rate, reference ±amplitude) from a seeded
//!    generator, spread over the region the paper's square-wave scenario visits;
//! 2. `trainer expert` labels both sets with the MPC's actions (and writes the learner's C.toml);
//! 3. `trainer fit` learns θ by the LMI (17) on the training set;
//! 4. `controller eval --bench` evaluates the learned policy on the held-out states;
//! 5. the report compares the learner's inputs with the expert's and the compute times: the
//!    learner's against the expert's with its default active-set solver, and against clarabel's,
//!    which labels the held-out states once more for that (and for how far its inputs are).
//!
//! Everything it writes stays in `--out DIR`, so each step can be rerun by hand.

use crate::binaries::Binaries;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::Command;
use support::{csvread::CsvLines, csvread::StringRecord};

/// Options of `mimic offline`.
#[derive(Debug, Clone)]
pub struct OfflineOptions {
    /// Output directory (created).
    pub out: PathBuf,
    /// Training states.
    pub train: usize,
    /// Held-out states.
    pub test: usize,
    /// Seed of the state generator.
    pub seed: u64,
    /// Config file for the expert (the embedded default otherwise).
    pub config: Option<PathBuf>,
}

/// What `mimic offline` found.
#[derive(Debug, Clone, Serialize)]
pub struct OfflineReport {
    /// Training states.
    pub train: usize,
    /// Held-out states.
    pub test: usize,
    /// Largest |u_learner − u_expert| over the held-out states, volts.
    pub max_input_error: f64,
    /// Median |u_learner − u_expert|, volts.
    pub median_input_error: f64,
    /// Held-out states where the expert's input is at a bound.
    pub saturated_share: f64,
    /// The LMI fit's wall time, seconds.
    pub fit_seconds: f64,
    /// The learner's per-evaluation time, p50, nanoseconds.
    pub learner_p50_ns: f64,
    /// The expert MPC's per-solve time with its active-set solver, p50, nanoseconds.
    pub expert_p50_ns: f64,
    /// The same with clarabel, on the held-out states, p50, nanoseconds.
    pub expert_clarabel_p50_ns: f64,
    /// Largest |u_clarabel − u_active_set| over the held-out states, volts.
    pub clarabel_max_input_difference: f64,
}

/// A small deterministic generator (SplitMix64), so the state sets are reproducible without a
/// dependency.
struct SplitMix(u64);

impl SplitMix {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }
}

fn write_states(path: &Path, count: usize, rng: &mut SplitMix) -> Result<(), String> {
    let mut text = String::from("x0,x1,r\n");
    for _ in 0..count {
        // The square wave's reference is ±0.2 rad; pitch and rate cover its transients.
        let r = if rng.next_f64() < 0.5 { -0.2 } else { 0.2 };
        text.push_str(&format!("{:?},{:?},{:?}\n", rng.uniform(-0.3, 0.3), rng.uniform(-0.6, 0.6), r));
    }
    write_file(path, &text)
}

/// Writes one file of the pipeline through `support::fsutil::write_output`: atomically, so that
/// a failed run (a full disk) never leaves a truncated file behind or damages an earlier one.
fn write_file(path: &Path, text: &str) -> Result<(), String> {
    support::fsutil::write_output(path, |w| w.write_all(text.as_bytes()))
        .map_err(|e| format!("{}: {e}", path.display()))
}

fn run(cmd: &mut Command, what: &str) -> Result<String, String> {
    let out = cmd.output().map_err(|e| format!("{what}: cannot start: {e}"))?;
    if !out.status.success() {
        return Err(format!("{what} failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr).trim()));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

fn json_line(text: &str, what: &str) -> Result<serde_json::Value, String> {
    let line = text.lines().rev().find(|l| l.trim_start().starts_with('{')).ok_or(format!("{what}: no JSON report"))?;
    serde_json::from_str(line).map_err(|e| format!("{what}: bad JSON report: {e}"))
}

fn number(v: &serde_json::Value, key: &str, what: &str) -> Result<f64, String> {
    v.get(key).and_then(serde_json::Value::as_f64).ok_or(format!("{what}: report has no number `{key}`"))
}

/// Reads a CSV of numbers with a header, returning the header and the rows.
fn read_table(path: &Path) -> Result<(Vec<String>, Vec<Vec<String>>), String> {
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut reader = CsvLines::new(file);
    let mut record = StringRecord::new();
    let mut records = Vec::new();
    while reader.next_record(&mut record).map_err(|e| format!("{}: {e}", path.display()))?.is_some() {
        records.push(record.iter().map(str::to_string).collect());
    }
    if records.is_empty() {
        return Err(format!("{}: empty", path.display()));
    }
    let header = records.remove(0);
    Ok((header, records))
}

fn column(header: &[String], name: &str, path: &Path) -> Result<usize, String> {
    header.iter().position(|h| h == name).ok_or(format!("{}: no column `{name}`", path.display()))
}

/// Runs the pipeline.
///
/// # Errors
/// A message naming the step that failed and what it printed.
pub fn run_offline(bins: &Binaries, opts: &OfflineOptions) -> Result<OfflineReport, String> {
    std::fs::create_dir_all(&opts.out).map_err(|e| format!("{}: {e}", opts.out.display()))?;
    let path = |name: &str| opts.out.join(name);
    let mut rng = SplitMix(opts.seed);
    write_states(&path("train_states.csv"), opts.train, &mut rng)?;
    write_states(&path("test_states.csv"), opts.test, &mut rng)?;

    let expert = |states: &str, out: &str, constraints: bool| -> Result<serde_json::Value, String> {
        let mut cmd = Command::new(&bins.trainer);
        cmd.arg("expert").arg("--states").arg(path(states)).arg("--out").arg(path(out));
        if out.contains("clarabel") {
            cmd.arg("--solver").arg("clarabel");
        }
        if let Some(c) = &opts.config {
            cmd.arg("--config").arg(c);
        }
        if constraints {
            cmd.arg("--constraints-out").arg(path("constraints.toml"));
        }
        json_line(&run(&mut cmd, "trainer expert")?, "trainer expert")
    };
    expert("train_states.csv", "train_data.csv", true)?;
    let test_summary = expert("test_states.csv", "test_data.csv", false)?;
    let clarabel_summary = expert("test_states.csv", "test_data_clarabel.csv", false)?;

    let fit = run(
        Command::new(&bins.trainer)
            .arg("fit")
            .arg("--data")
            .arg(path("train_data.csv"))
            .arg("--constraints")
            .arg(path("constraints.toml"))
            .arg("--out")
            .arg(path("theta.json")),
        "trainer fit",
    )?;
    let fit = json_line(&fit, "trainer fit")?;

    // The held-out features and the expert's inputs, and clarabel's for the same states.
    let test_path = path("test_data.csv");
    let (header, rows) = read_table(&test_path)?;
    let clarabel_path = path("test_data_clarabel.csv");
    let (clarabel_header, clarabel_rows) = read_table(&clarabel_path)?;
    let clarabel_u0 = column(&clarabel_header, "u0", &clarabel_path)?;
    let n_s = header.iter().filter(|h| h.starts_with('s')).count();
    let u0 = column(&header, "u0", &test_path)?;
    let mut states = (0..n_s).map(|i| format!("s{i}")).collect::<Vec<_>>().join(",");
    states.push('\n');
    let mut expert_u = Vec::with_capacity(rows.len());
    let mut clarabel_difference: f64 = 0.0;
    for (row, clarabel_row) in rows.iter().zip(&clarabel_rows) {
        let parse =
            |text: &str| text.parse::<f64>().map_err(|e| format!("{}: u0 `{text}`: {e}", clarabel_path.display()));
        clarabel_difference = clarabel_difference.max((parse(&row[u0])? - parse(&clarabel_row[clarabel_u0])?).abs());
    }
    for row in &rows {
        states.push_str(&row[..n_s].join(","));
        states.push('\n');
        expert_u.push(row[u0].parse::<f64>().map_err(|e| format!("{}: u0 `{}`: {e}", test_path.display(), row[u0]))?);
    }
    write_file(&path("test_features.csv"), &states)?;

    let eval = run(
        Command::new(&bins.controller)
            .arg("eval")
            .arg("--theta")
            .arg(path("theta.json"))
            .arg("--constraints")
            .arg(path("constraints.toml"))
            .arg("--states")
            .arg(path("test_features.csv"))
            .arg("--out")
            .arg(path("learner_inputs.csv"))
            .arg("--bench")
            .arg("200"),
        "controller eval",
    )?;
    let eval = json_line(&eval, "controller eval")?;

    let learner_path = path("learner_inputs.csv");
    let (lheader, lrows) = read_table(&learner_path)?;
    let lu0 = column(&lheader, "u0", &learner_path)?;
    let mut errors: Vec<f64> = Vec::with_capacity(lrows.len());
    for (row, ue) in lrows.iter().zip(&expert_u) {
        let ul: f64 = row[lu0].parse().map_err(|e| format!("{}: `{}`: {e}", learner_path.display(), row[lu0]))?;
        errors.push((ul - ue).abs());
    }
    errors.sort_by(f64::total_cmp);
    let u_max = 24.0;
    let saturated = expert_u.iter().filter(|u| u.abs() >= u_max - 1e-9).count();
    Ok(OfflineReport {
        train: opts.train,
        test: opts.test,
        max_input_error: errors.last().copied().unwrap_or(f64::NAN),
        median_input_error: errors.get(errors.len() / 2).copied().unwrap_or(f64::NAN),
        saturated_share: saturated as f64 / expert_u.len().max(1) as f64,
        fit_seconds: number(&fit, "solve_time", "trainer fit")?,
        learner_p50_ns: number(&eval, "p50_ns", "controller eval")?,
        expert_p50_ns: 1e9 * number(&test_summary, "solve_time_p50", "trainer expert")?,
        expert_clarabel_p50_ns: 1e9 * number(&clarabel_summary, "solve_time_p50", "trainer expert --solver clarabel")?,
        clarabel_max_input_difference: clarabel_difference,
    })
}

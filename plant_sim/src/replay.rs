//! `plant_sim replay`: open-loop simulation of a recorded input sequence.
//!
//! Input: CSV with the header `u0,u1,…,u{m−1}` and one row per sample, u_k for k = 0…N−1.
//! Output: CSV with the header `t,x0,…,x{n−1},y0,…,y{p−1}` and N + 1 rows: row k is the state
//! x_k at t = k·Ts (row 0 is x0, before any input; x_{k+1} results from holding u_k over
//! [kTs, (k+1)Ts)). The x columns are the true state; the y columns are C times the measured
//! state (x plus sensor noise when `[plant.noise]` configures it). Numbers are written in
//! Rust's shortest round-trip form, so they read back bit-exactly.
//!
//! The output is written only when the whole run succeeded, through `support::fsutil::write_output`:
//! a regular file atomically (a failed run leaves an existing file as it was), `-` to standard
//! output, a device or FIFO in place.

use crate::sim::{Simulator, StepError};
use model::{config::ConfigError, Scenario};
use std::path::{Path, PathBuf};
use support::{csvread::quote, csvread::CsvLines, csvread::CsvReadError, csvread::StringRecord};

/// Why a replay failed. Every variant names the file, and the line and field where one applies.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The configuration could not be used.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The inputs file could not be read.
    #[error("{path}: cannot read: {source}")]
    Read {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// The inputs file is malformed.
    #[error("{path}: line {line}: {message}")]
    Input {
        /// The file.
        path: String,
        /// 1-based line number (the header is line 1).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The simulation failed at an input row.
    #[error("{path}: line {line}: {source}")]
    Step {
        /// The inputs file.
        path: String,
        /// The line of the input that was being applied.
        line: usize,
        /// The failure.
        source: StepError,
    },
    /// The output could not be written.
    #[error("{path}: cannot write: {source}")]
    Write {
        /// The output file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
}

/// What `replay` needs.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// The recorded inputs (`u0,…` CSV).
    pub inputs: PathBuf,
    /// Where to write the trajectory.
    pub out: PathBuf,
    /// A config file merged over the default (`None`: the embedded default).
    pub config: Option<PathBuf>,
    /// Overrides `plant.sample_period`.
    pub ts: Option<f64>,
}

/// Recorded inputs: `rows.len()` samples of m inputs, with each row's line number.
#[derive(Debug, Clone, PartialEq)]
pub struct Inputs {
    /// Inputs m.
    pub m: usize,
    /// u_k, flattened: sample k is `values[k*m..(k+1)*m]`.
    pub values: Vec<f64>,
    /// The 1-based line of sample k.
    pub lines: Vec<usize>,
}

impl Inputs {
    /// Samples N.
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    /// u_k.
    pub fn row(&self, k: usize) -> &[f64] {
        &self.values[k * self.m..(k + 1) * self.m]
    }
}

/// Parses `u0,…` CSV for a plant with `m` inputs; `file` names it in errors. The reading rules
/// are those of every CSV reader (`support::csvread`): a byte order mark and blank lines are
/// skipped (line numbers still count them), fields may have surrounding spaces, `\r\n` is fine.
///
/// # Errors
/// [`ReplayError::Input`] naming the file and line: an empty file, a header other than
/// `u0,…,u{m−1}`, a row with the wrong number of fields, a field that is not a number or not finite.
pub fn parse_inputs(text: &str, file: &str, m: usize) -> Result<Inputs, ReplayError> {
    let err = |line: u64, message: String| ReplayError::Input { path: file.to_string(), line: line as usize, message };
    let expected: Vec<String> = (0..m).map(|i| format!("u{i}")).collect();
    let mut reader = CsvLines::new(text.as_bytes());
    let mut record = StringRecord::new();
    let read_err = |e: CsvReadError| err(e.line, e.message);
    let hline = reader
        .next_record(&mut record)
        .map_err(read_err)?
        .ok_or_else(|| err(1, format!("empty file: expected the header {}", expected.join(","))))?;
    let names: Vec<&str> = record.iter().collect();
    if names.len() != m {
        return Err(err(
            hline,
            format!(
                "header {} has {} columns but the plant has {m} input{} ({})",
                quote(&names.join(",")),
                names.len(),
                if m == 1 { "" } else { "s" },
                expected.join(",")
            ),
        ));
    }
    if let Some((i, name)) = names.iter().enumerate().find(|(i, n)| **n != expected[*i]) {
        return Err(err(hline, format!("header column {} is {}, expected `{}`", i + 1, quote(name), expected[i])));
    }
    let mut values = Vec::new();
    let mut line_numbers = Vec::new();
    while let Some(no) = reader.next_record(&mut record).map_err(read_err)? {
        if record.len() != m {
            return Err(err(no, format!("{} fields, expected {m} ({})", record.len(), expected.join(","))));
        }
        for (i, f) in record.iter().enumerate() {
            let v: f64 = f.parse().map_err(|_| err(no, format!("field u{i}: {} is not a number", quote(f))))?;
            if !v.is_finite() {
                return Err(err(no, format!("field u{i}: {v} is not finite")));
            }
            values.push(v);
        }
        line_numbers.push(no as usize);
    }
    Ok(Inputs { m, values, lines: line_numbers })
}

/// Reads and parses an inputs file.
///
/// # Errors
/// [`ReplayError::Read`] when the file cannot be read (missing, not UTF-8), else as [`parse_inputs`].
pub fn read_inputs(path: &Path, m: usize) -> Result<Inputs, ReplayError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ReplayError::Read { path: name.clone(), source })?;
    parse_inputs(&text, &name, m)
}

/// The simulated trajectory: N + 1 rows of (t, x, y).
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// States n.
    pub n: usize,
    /// Outputs p.
    pub p: usize,
    /// Rows of `1 + n + p` numbers: t, x, y.
    pub rows: Vec<f64>,
}

impl Trajectory {
    /// Row k: [t_k, x_k…, y_k…].
    pub fn row(&self, k: usize) -> &[f64] {
        let w = 1 + self.n + self.p;
        &self.rows[k * w..(k + 1) * w]
    }

    /// Rows N + 1.
    pub fn len(&self) -> usize {
        self.rows.len() / (1 + self.n + self.p)
    }

    /// Never true: row 0 (x0) is always there.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

/// Runs `sim` from its current state over `inputs` (`file` names the inputs in errors).
///
/// # Errors
/// [`ReplayError::Step`] with the input's line when the plant refuses an input or diverges.
pub fn simulate(sim: &mut Simulator, inputs: &Inputs, file: &str) -> Result<Trajectory, ReplayError> {
    let (n, p) = (sim.n(), sim.p());
    if inputs.m != sim.m() {
        return Err(ReplayError::Input {
            path: file.to_string(),
            line: 1,
            message: format!("{} inputs but the plant has {}", inputs.m, sim.m()),
        });
    }
    let mut rows = Vec::with_capacity((inputs.len() + 1) * (1 + n + p));
    let mut measured = vec![0.0; n];
    let mut y = vec![0.0; p];
    let mut push = |sim: &mut Simulator, rows: &mut Vec<f64>| {
        rows.push(sim.sample() as f64 * sim.ts());
        rows.extend_from_slice(sim.state());
        sim.measure(&mut measured);
        sim.output_of(&measured, &mut y);
        rows.extend_from_slice(&y);
    };
    push(sim, &mut rows);
    for k in 0..inputs.len() {
        sim.step(inputs.row(k)).map_err(|source| ReplayError::Step {
            path: file.to_string(),
            line: inputs.lines[k],
            source,
        })?;
        push(sim, &mut rows);
    }
    Ok(Trajectory { n, p, rows })
}

/// Writes `traj` as CSV to `out` through `support::fsutil::write_output` (a regular file
/// atomically, `-` to standard output, a device or FIFO in place).
///
/// # Errors
/// [`ReplayError::Write`] naming `out`; `out` is then unchanged.
pub fn write_trajectory(out: &Path, traj: &Trajectory) -> Result<(), ReplayError> {
    let name = out.display().to_string();
    let werr = |source: std::io::Error| ReplayError::Write { path: name.clone(), source };
    support::fsutil::write_output(out, |w| {
        let mut header = String::from("t");
        (0..traj.n).for_each(|i| header.push_str(&format!(",x{i}")));
        (0..traj.p).for_each(|i| header.push_str(&format!(",y{i}")));
        writeln!(w, "{header}")?;
        let mut line = String::new();
        for k in 0..traj.len() {
            line.clear();
            for (j, v) in traj.row(k).iter().enumerate() {
                if j > 0 {
                    line.push(',');
                }
                line.push_str(&v.to_string());
            }
            writeln!(w, "{line}")?;
        }
        Ok(())
    })
    .map_err(werr)
}

/// The whole `replay` command: load the config with `--ts` over `plant.sample_period`, read the
/// inputs, simulate, write.
/// Returns the trajectory written.
///
/// # Errors
/// [`ReplayError`] naming the file, line or field; no output is written unless everything succeeded.
pub fn run(opts: &ReplayOptions) -> Result<Trajectory, ReplayError> {
    // --ts overrides plant.sample_period and is held to that key's bounds, in its words.
    let scenario = Scenario::load_with(opts.config.as_deref(), |o| {
        o.set("--ts", "plant.sample_period", opts.ts, |c, v| c.plant.sample_period = v);
    })?;
    let mut sim = Simulator::with_model(&scenario.config.plant, scenario.model, &scenario.origin)?;
    let inputs = read_inputs(&opts.inputs, sim.m())?;
    let traj = simulate(&mut sim, &inputs, &opts.inputs.display().to_string())?;
    write_trajectory(&opts.out, &traj)?;
    Ok(traj)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_parse_with_blank_lines_spaces_and_crlf() {
        let i = parse_inputs("u0, u1\r\n1,2\r\n\r\n 3 , -4e-1\r\n", "u.csv", 2).unwrap();
        assert_eq!(i.values, vec![1.0, 2.0, 3.0, -0.4]);
        assert_eq!(i.lines, vec![2, 4]);
        assert_eq!(i.row(1), &[3.0, -0.4]);
    }

    #[test]
    fn inputs_read_like_every_csv_file_byte_order_mark_blank_lines_and_long_cells() {
        assert_eq!(parse_inputs("\u{feff}u0\n1\n", "u.csv", 1).unwrap().values, [1.0]);
        let e = parse_inputs(&format!("u0\n1\n\n\n{}\n", "y".repeat(50_000_000)), "u.csv", 1).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("u.csv: line 5: field u0: `{}`… (50000000 bytes) is not a number", "y".repeat(40))
        );
        let e = parse_inputs("u0\n\0\n", "u.csv", 1).unwrap_err().to_string();
        assert_eq!(e, "u.csv: line 2: field u0: `\\0` (with a NUL byte) is not a number");
    }

    #[test]
    fn bad_inputs_name_file_line_and_field() {
        let cases: &[(&str, usize, &str)] = &[
            ("", 1, "u.csv: line 1: empty file: expected the header u0"),
            ("u0,u1\n1,2\n", 1, "u.csv: line 1: header `u0,u1` has 2 columns but the plant has 1 input (u0)"),
            ("v0\n1\n", 1, "u.csv: line 1: header column 1 is `v0`, expected `u0`"),
            ("u0\n1\n2,3\n", 1, "u.csv: line 3: 2 fields, expected 1 (u0)"),
            ("u0\n1\n\nabc\n", 1, "u.csv: line 4: field u0: `abc` is not a number"),
            ("u0\n1\nNaN\n", 1, "u.csv: line 3: field u0: NaN is not finite"),
            ("u0\n1\n-inf\n", 1, "u.csv: line 3: field u0: -inf is not finite"),
            ("u0\n1\n\n", 1, ""),
            ("u0,u1\n1,\n", 2, "u.csv: line 2: field u1: `` is not a number"),
        ];
        for (text, m, want) in cases {
            match parse_inputs(text, "u.csv", *m) {
                Ok(_) => assert!(want.is_empty(), "{text:?} parsed, want {want:?}"),
                Err(e) => assert_eq!(&e.to_string(), want, "for {text:?}"),
            }
        }
    }
}

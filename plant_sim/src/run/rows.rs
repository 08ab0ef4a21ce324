//! The per-sample log of a live run, buffered in memory during the run and written as CSV after
//! it (so no file I/O ever sits between receiving an action and stepping the plant).
//!
//! Columns: `k,t,x0..,r0..,y0..,u_applied0..,u_learner0..,u_expert0..,source`, one row per
//! sample k = 0 … ticks − 1:
//! - `x`: the true state x_k at t = k·Ts (the controller was sent the measured state, which
//!   differs only when `[plant.noise]` configures sensor noise);
//! - `r`: the output reference r_k sent with the state; `y`: the measured output sent;
//! - `u_applied`: the input held over [t_k, t_k + Ts) after saturation (and the input
//!   disturbance, if configured);
//! - `u_learner`: the controller's action for k, if it arrived in time (lockstep: always),
//!   else `NaN`; `u_expert`: the trainer's u^et_k, if an expert message carrying an action
//!   arrived for k in time, else `NaN`;
//! - `source`: which input was applied: `learner`, `expert`, `hold` (no action in time: the last
//!   applied input held) or `safe` (a controller outage: the configured safe action).
//!
//! Numbers are written in Rust's shortest round-trip form (bit-exact when read back).
//!
//! # Memory allocation
//! [`SampleLog::with_capacity`] allocates every row at once; [`SampleLog::push`] never allocates
//! while the capacity lasts and drops rows beyond it (counted), so the realtime tick is
//! allocation-free.

use std::path::Path;

/// Which input was applied at a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Source {
    /// The controller's action for this sample.
    Learner,
    /// The expert's action for this sample (driver = expert).
    Expert,
    /// No action in time: the last applied input was held (a miss).
    Hold,
    /// A controller outage: the configured safe action.
    Safe,
}

impl Source {
    /// The name written in the log.
    pub fn as_str(self) -> &'static str {
        match self {
            Source::Learner => "learner",
            Source::Expert => "expert",
            Source::Hold => "hold",
            Source::Safe => "safe",
        }
    }
}

/// The rows of one run, preallocated.
#[derive(Debug, Clone)]
pub struct SampleLog {
    n: usize,
    p: usize,
    m: usize,
    ts: f64,
    capacity: usize,
    values: Vec<f64>,
    sources: Vec<Source>,
    dropped: u64,
}

impl SampleLog {
    /// Room for `rows` rows of a plant with n states, p outputs and m inputs. The only
    /// allocation. `rows = 0` gives a log that keeps nothing (no `--log`).
    pub fn with_capacity(rows: usize, n: usize, p: usize, m: usize, ts: f64) -> SampleLog {
        let width = n + 2 * p + 3 * m;
        SampleLog {
            n,
            p,
            m,
            ts,
            capacity: rows,
            values: Vec::with_capacity(rows * width),
            sources: Vec::with_capacity(rows),
            dropped: 0,
        }
    }

    /// Rows kept.
    pub fn len(&self) -> usize {
        self.sources.len()
    }

    /// Whether no row is kept.
    pub fn is_empty(&self) -> bool {
        self.sources.is_empty()
    }

    /// Rows that did not fit the capacity.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Appends the row of the next sample. Allocation-free; beyond the capacity the row is
    /// dropped and counted. Slices must have n, p, p, m, m, m entries (longer ones are cut).
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        x: &[f64],
        r: &[f64],
        y: &[f64],
        applied: &[f64],
        learner: &[f64],
        expert: &[f64],
        source: Source,
    ) {
        if self.sources.len() >= self.capacity {
            self.dropped += 1;
            return;
        }
        self.values.extend_from_slice(&x[..self.n]);
        self.values.extend_from_slice(&r[..self.p]);
        self.values.extend_from_slice(&y[..self.p]);
        self.values.extend_from_slice(&applied[..self.m]);
        self.values.extend_from_slice(&learner[..self.m]);
        self.values.extend_from_slice(&expert[..self.m]);
        self.sources.push(source);
    }

    /// The CSV header.
    pub fn header(&self) -> String {
        let mut h = String::from("k,t");
        let mut cols = |name: &str, count: usize| {
            for i in 0..count {
                h.push_str(&format!(",{name}{i}"));
            }
        };
        cols("x", self.n);
        cols("r", self.p);
        cols("y", self.p);
        cols("u_applied", self.m);
        cols("u_learner", self.m);
        cols("u_expert", self.m);
        h.push_str(",source");
        h
    }

    /// Writes the CSV to `path` through a temporary file in the same directory, renamed into
    /// place (a failed write leaves an existing file as it was).
    ///
    /// # Errors
    /// The I/O error; the caller names the file.
    pub fn write_csv(&self, path: &Path) -> std::io::Result<()> {
        support::fsutil::write_output(path, |w| {
            writeln!(w, "{}", self.header())?;
            let width = self.n + 2 * self.p + 3 * self.m;
            for (k, source) in self.sources.iter().enumerate() {
                write!(w, "{k},{}", k as f64 * self.ts)?;
                for v in &self.values[k * width..(k + 1) * width] {
                    write!(w, ",{v}")?;
                }
                writeln!(w, ",{}", source.as_str())?;
            }
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_written_with_the_documented_columns() {
        let mut log = SampleLog::with_capacity(2, 2, 1, 1, 0.02);
        log.push(&[0.1, 0.2], &[0.3], &[0.1], &[1.5], &[1.5], &[f64::NAN], Source::Learner);
        log.push(&[0.4, 0.5], &[0.3], &[0.4], &[1.5], &[f64::NAN], &[2.0], Source::Hold);
        log.push(&[0.0; 2], &[0.0], &[0.0], &[0.0], &[0.0], &[0.0], Source::Safe);
        assert_eq!((log.len(), log.dropped()), (2, 1));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.csv");
        log.write_csv(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "k,t,x0,x1,r0,y0,u_applied0,u_learner0,u_expert0,source");
        assert_eq!(lines[1], "0,0,0.1,0.2,0.3,0.1,1.5,1.5,NaN,learner");
        assert_eq!(lines[2], "1,0.02,0.4,0.5,0.3,0.4,1.5,NaN,2,hold");
        assert_eq!(lines.len(), 3);
    }
}

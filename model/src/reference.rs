//! Reference signals r(t) for the plant output (Section V: a square wave of amplitude 0.2 rad),
//! and the state reference (x_r, u_r) derived from them through the model's steady state
//! (the x_r of the features s = [x; x − x_r; x_r] and of the expert MPC (20)).
//!
//! Every signal is `offset` plus:
//! - `square`: +amplitude for the first half of each period, −amplitude for the second
//!   (starting positive at t = 0);
//! - `step`: 0 before `step_time` (default 0 s), amplitude from `step_time` on;
//! - `sine`: amplitude·sin(2πt/period);
//! - `csv`: piecewise constant from a file with a `t,r` header and strictly increasing, finite
//!   t: r(t) = r_i for t_i ≤ t < t_{i+1}, the first value before t_0 and the last after the last t;
//! - `steps`: piecewise constant likewise from the rows `[t, r₁, …]` of `reference.steps`.
//!
//! `reference.outputs` names the outputs that track a setpoint (default: the first). Several
//! tracked outputs take `steps`, or `csv` with a header `t` and one column per output; the other
//! kinds give one signal, for one output.
//!
//! The CSV path is taken as given (relative paths are relative to the working directory).

use crate::config::{ConfigError, ReferenceConfig, ReferenceKind};
use crate::plant::{DiscreteModel, SteadyStateError};
use crate::schedule::Schedule;
use nalgebra::DVector;

/// A reference signal.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    signal: Signal,
    offset: f64,
}

#[derive(Debug, Clone, PartialEq)]
enum Signal {
    Square {
        amplitude: f64,
        period: f64,
    },
    Step {
        amplitude: f64,
        step_time: f64,
    },
    Sine {
        amplitude: f64,
        period: f64,
    },
    /// Piecewise constant: one setpoint per tracked output (`csv`, `steps`).
    Piecewise(Schedule),
}

impl Reference {
    /// Builds the signal (reads the CSV file for `kind = "csv"`).
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the field (`reference.period`, …) for the values
    /// it refuses (a period or amplitude out of range, piecewise times not increasing, …), or
    /// `reference.path` when the file cannot be read;
    /// [`ConfigError::Parse`] naming the CSV file and line for a malformed file.
    pub fn from_config(config: &ReferenceConfig) -> Result<Reference, ConfigError> {
        Reference::from_config_with_origin(config, "<reference config>")
    }

    /// [`Reference::from_config`] with the configuration's file name for the error messages.
    ///
    /// # Errors
    /// As [`Reference::from_config`].
    pub fn from_config_with_origin(config: &ReferenceConfig, origin: &str) -> Result<Reference, ConfigError> {
        check_fields(config, origin)?;
        let (amplitude, period) = (config.amplitude, config.period);
        let signal = match config.kind {
            ReferenceKind::Square => Signal::Square { amplitude, period },
            ReferenceKind::Sine => Signal::Sine { amplitude, period },
            ReferenceKind::Step => Signal::Step { amplitude, step_time: config.step_time.unwrap_or(0.0) },
            ReferenceKind::Csv => {
                let path = config.path.as_deref().unwrap_or_default();
                let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Invalid {
                    path: origin.to_string(),
                    field: "reference.path".to_string(),
                    message: format!("cannot read {path}: {e}"),
                })?;
                let names = column_names("r", config.outputs.len());
                let names: Vec<&str> = names.iter().map(String::as_str).collect();
                Signal::Piecewise(Schedule::from_csv_str(&text, &names, path)?)
            }
            ReferenceKind::Steps => {
                Signal::Piecewise(Schedule::from_rows(&config.steps, config.outputs.len(), "reference.steps", origin)?)
            }
        };
        Ok(Reference { signal, offset: config.offset })
    }

    /// A piecewise-constant reference from CSV text (`t,r` header), `file` naming it in errors.
    /// `offset` is 0.
    ///
    /// # Errors
    /// [`ConfigError::Parse`] naming `file`, the line and what is wrong.
    pub fn from_csv_str(text: &str, file: &str) -> Result<Reference, ConfigError> {
        Ok(Reference { signal: Signal::Piecewise(Schedule::from_csv_str(text, &["r"], file)?), offset: 0.0 })
    }

    /// r(t). Allocation-free (a binary search for `csv`).
    pub fn value(&self, t: f64) -> f64 {
        let s = match &self.signal {
            Signal::Square { amplitude, period } => {
                if (t / period).rem_euclid(1.0) < 0.5 {
                    *amplitude
                } else {
                    -*amplitude
                }
            }
            Signal::Step { amplitude, step_time } => {
                if t >= *step_time {
                    *amplitude
                } else {
                    0.0
                }
            }
            Signal::Sine { amplitude, period } => amplitude * (2.0 * std::f64::consts::PI * t / period).sin(),
            Signal::Piecewise(schedule) => {
                let mut first = [0.0];
                schedule.values_into(t, &mut first);
                first[0]
            }
        };
        s + self.offset
    }

    /// The number of tracked outputs the signal has a setpoint for.
    pub fn outputs(&self) -> usize {
        match &self.signal {
            Signal::Piecewise(schedule) => schedule.width(),
            _ => 1,
        }
    }

    /// The setpoints of the tracked outputs at time t, into the first [`outputs`](Self::outputs)
    /// entries of `out`. Allocation-free.
    pub fn values_into(&self, t: f64, out: &mut [f64]) {
        match &self.signal {
            Signal::Piecewise(schedule) => {
                schedule.values_into(t, out);
                let w = schedule.width().min(out.len());
                out[..w].iter_mut().for_each(|v| *v += self.offset);
            }
            _ => {
                if let Some(first) = out.first_mut() {
                    *first = self.value(t);
                }
            }
        }
    }

    /// The largest |r(t)| over all t: exact for `square`, `step` and `csv`, an upper bound for
    /// `sine` (|offset| + |amplitude|).
    pub fn magnitude_bound(&self) -> f64 {
        let offset = self.offset.abs();
        match &self.signal {
            Signal::Square { amplitude, .. } | Signal::Sine { amplitude, .. } => offset + amplitude.abs(),
            Signal::Step { amplitude, .. } => offset.max((self.offset + amplitude).abs()),
            Signal::Piecewise(schedule) => {
                schedule.values().iter().map(|v| (v + self.offset).abs()).fold(offset, f64::max)
            }
        }
    }

    /// The state and input reference (x_r, u_r) at time t: the steady state of `model` whose
    /// first output is r(t) ([`DiscreteModel::steady_state`]; for the helicopter x_r = [r, 0]).
    ///
    /// # Errors
    /// [`SteadyStateError`] when the model cannot hold its first output at r(t).
    pub fn state_reference(
        &self,
        t: f64,
        model: &DiscreteModel,
    ) -> Result<(DVector<f64>, DVector<f64>), SteadyStateError> {
        model.steady_state(self.value(t))
    }
}

fn check_fields(config: &ReferenceConfig, origin: &str) -> Result<(), ConfigError> {
    let bad = |field: &str, message: String| ConfigError::Invalid {
        path: origin.to_string(),
        field: field.to_string(),
        message,
    };
    for (field, v) in [("reference.amplitude", config.amplitude), ("reference.offset", config.offset)] {
        if !v.is_finite() {
            return Err(bad(field, format!("{v} is not finite")));
        }
    }
    match config.kind {
        ReferenceKind::Square | ReferenceKind::Sine => {
            if !(config.period.is_finite() && config.period > 0.0) {
                return Err(bad("reference.period", format!("{} is not a positive number of seconds", config.period)));
            }
        }
        ReferenceKind::Step => {
            if let Some(t) = config.step_time {
                if !t.is_finite() {
                    return Err(bad("reference.step_time", format!("{t} is not finite")));
                }
            }
        }
        ReferenceKind::Csv => match config.path.as_deref() {
            None => return Err(bad("reference.path", "missing: kind = \"csv\" needs the file's path".to_string())),
            Some(p) if p.trim().is_empty() => return Err(bad("reference.path", "is empty".to_string())),
            Some(_) => {}
        },
        ReferenceKind::Steps => {}
    }
    if config.outputs.is_empty() {
        return Err(bad("reference.outputs", "is empty: name at least one output to track".to_string()));
    }
    if let Some(i) = (1..config.outputs.len()).find(|&i| config.outputs[..i].contains(&config.outputs[i])) {
        return Err(bad(&format!("reference.outputs[{i}]"), format!("output {} is named twice", config.outputs[i])));
    }
    let several = matches!(config.kind, ReferenceKind::Csv | ReferenceKind::Steps);
    if config.outputs.len() > 1 && !several {
        return Err(bad(
            "reference.outputs",
            format!(
                "{} tracked outputs, but kind = \"{}\" is one signal: use kind = \"steps\" or \"csv\" with a \
                 setpoint per output",
                config.outputs.len(),
                serde_plain_kind(config.kind)
            ),
        ));
    }
    if config.kind != ReferenceKind::Steps && !config.steps.is_empty() {
        return Err(bad("reference.steps", "is read only with kind = \"steps\"".to_string()));
    }
    Ok(())
}

fn serde_plain_kind(kind: ReferenceKind) -> &'static str {
    match kind {
        ReferenceKind::Square => "square",
        ReferenceKind::Step => "step",
        ReferenceKind::Sine => "sine",
        ReferenceKind::Csv => "csv",
        ReferenceKind::Steps => "steps",
    }
}

/// The CSV columns of `count` channels named `prefix`: the prefix alone for one, numbered from
/// 0 for several (`r`; `r0,r1`; `d0,d1`).
pub fn column_names(prefix: &str, count: usize) -> Vec<String> {
    if count == 1 {
        vec![prefix.to_string()]
    } else {
        (0..count).map(|i| format!("{prefix}{i}")).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::plant::nominal_model;

    fn cfg(kind: ReferenceKind) -> ReferenceConfig {
        ReferenceConfig {
            kind,
            amplitude: 0.2,
            period: 20.0,
            offset: 0.0,
            step_time: None,
            path: None,
            outputs: vec![0],
            steps: Vec::new(),
        }
    }

    #[test]
    fn the_default_is_the_papers_square_wave() {
        let c = Config::default_config();
        let r = Reference::from_config(&c.reference).unwrap();
        assert_eq!(r.value(0.0), 0.2);
        assert_eq!(r.value(9.98), 0.2);
        assert_eq!(r.value(10.0), -0.2);
        assert_eq!(r.value(19.98), -0.2);
        assert_eq!(r.value(20.0), 0.2);
        assert_eq!(r.value(-5.0), -0.2);
        let model = nominal_model(&c.plant).unwrap();
        let (x, u) = r.state_reference(12.0, &model).unwrap();
        assert!((x[0] + 0.2).abs() < 1e-12 && x[1].abs() < 1e-12);
        assert!((u[0] + 0.2 / (c.plant.helicopter.kpp / c.plant.helicopter.ksp)).abs() < 1e-9);
    }

    #[test]
    fn step_and_sine_and_offset() {
        let mut c = cfg(ReferenceKind::Step);
        c.step_time = Some(1.0);
        c.offset = 0.05;
        let r = Reference::from_config(&c).unwrap();
        assert_eq!(r.value(0.99), 0.05);
        assert_eq!(r.value(1.0), 0.25);
        let r = Reference::from_config(&cfg(ReferenceKind::Sine)).unwrap();
        assert!((r.value(5.0) - 0.2).abs() < 1e-15 && r.value(0.0).abs() < 1e-15);
    }

    #[test]
    fn a_csv_reference_is_piecewise_constant() {
        let r = Reference::from_csv_str("t,r\n0,0.1\n\n2.5, -0.3\n4,0\n", "ref.csv").unwrap();
        assert_eq!(r.value(-1.0), 0.1);
        assert_eq!(r.value(0.0), 0.1);
        assert_eq!(r.value(2.49), 0.1);
        assert_eq!(r.value(2.5), -0.3);
        assert_eq!(r.value(100.0), 0.0);
        let dir = std::env::temp_dir().join(format!("mimic-ref-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("r.csv");
        std::fs::write(&file, "t,r\n0,1\n1,2\n").unwrap();
        let mut c = cfg(ReferenceKind::Csv);
        c.path = Some(file.display().to_string());
        c.offset = 1.0;
        let r = Reference::from_config(&c).unwrap();
        assert_eq!(r.value(1.5), 3.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn csv_errors_name_the_file_line_and_field() {
        let cases: &[(&str, &str)] = &[
            ("", "ref.csv: empty file: expected a `t,r` header"),
            ("time,r\n0,1\n", "ref.csv: line 1: header is `time,r`, expected `t,r`"),
            ("t,r\n", "ref.csv: no data rows"),
            ("t,r\n0,1\n1,2,3\n", "ref.csv: line 3: 3 fields, expected 2"),
            ("t,r\n0,1\nx,2\n", "ref.csv: line 3: field t: `x` is not a number"),
            ("t,r\n0,1\n1,NaN\n", "ref.csv: line 3: field r: NaN is not finite"),
            ("t,r\n0,1\n\n0,2\n", "ref.csv: line 4: field t: 0 does not increase"),
        ];
        for (text, want) in cases {
            let e = Reference::from_csv_str(text, "ref.csv").unwrap_err().to_string();
            assert!(e.starts_with(want), "for {text:?}: got {e:?}, want {want:?}");
        }
    }

    #[test]
    fn a_csv_reference_reads_like_every_csv_file_byte_order_mark_blank_lines_and_long_cells() {
        let r = Reference::from_csv_str("\u{feff}t,r\r\n0,0.5\r\n", "ref.csv").unwrap();
        assert_eq!(r.value(1.0), 0.5);
        let e = Reference::from_csv_str("t,r\n0,1\n\n\n1,x\n", "ref.csv").unwrap_err().to_string();
        assert_eq!(e, "ref.csv: line 5: field r: `x` is not a number");
        let e = Reference::from_csv_str(&format!("t,r\n0,{}\n", "x".repeat(50_000_000)), "ref.csv").unwrap_err();
        assert!(e.to_string().ends_with("… (50000000 bytes) is not a number"), "{}", &e.to_string()[..200]);
        let e = Reference::from_csv_str("t,r\n0,\0\n", "ref.csv").unwrap_err().to_string();
        assert_eq!(e, "ref.csv: line 2: field r: `\\0` (with a NUL byte) is not a number");
    }

    #[test]
    fn bad_reference_fields_are_named() {
        let cases: &[(&str, &str)] = &[
            ("[reference]\nperiod = 0.0\n", "mine.toml: reference.period: 0 is not a positive number of seconds"),
            ("[reference]\namplitude = nan\n", "mine.toml: reference.amplitude: NaN is not finite"),
            ("[reference]\nkind = \"csv\"\n", "mine.toml: reference.path: missing"),
            (
                "[reference]\nkind = \"csv\"\npath = \"/nonexistent/r.csv\"\n",
                "mine.toml: reference.path: cannot read /nonexistent/r.csv",
            ),
            ("[reference]\nkind = \"step\"\nstep_time = inf\n", "mine.toml: reference.step_time: inf is not finite"),
        ];
        for (text, want) in cases {
            let e = Config::from_toml_str(text, "mine.toml").unwrap_err().to_string();
            assert!(e.starts_with(want), "for {text:?}: got {e:?}, want {want:?}");
        }
    }
}

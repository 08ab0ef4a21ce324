//! What `trainer run` records: the JSON report written at exit (`--report`, [`TrainerReport`])
//! and the CSV log of every sample (`--log`).
//!
//! The report is a typed struct that readers deserialize: a field missing or renamed is an
//! error naming it (an `Option` field must be there, `null` when unknown).

use ipc::{messages::Refusal, messages::RefusalCounts};
use learner::limits::MAX_INPUTS;
use model::{config::LearnMethod, config::RunMode};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use support::stats::LatencyRecorder;

/// Refused messages per topic, counted by [`Refusal`] (the vocabulary every process counts by).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InvalidCounts {
    /// All refused messages.
    pub total: u64,
    /// The topic (`state`, `action`, `theta`) → its refusals by reason.
    pub by_topic: BTreeMap<String, RefusalCounts>,
}

impl InvalidCounts {
    /// Counts one refused message of `topic` and logs its reason (the first 10 per topic and
    /// reason in full, then every 1000th).
    pub fn record(&mut self, topic: &'static str, failure: &ipc::ReceiveFailure) {
        let reason = Refusal::from(failure);
        let count = self.by_topic.entry(topic.to_string()).or_default().add(reason);
        self.total += 1;
        let remainder = count % 1000;
        if count <= 10 || remainder == 0 {
            log::warn!("invalid {topic} message refused ({count} of this kind, {reason}): {failure}");
        }
    }
}

/// One row of the CSV log.
#[derive(Debug, Clone, Copy)]
pub struct LogRow {
    /// Sample index k.
    pub k: u64,
    /// Simulated time t_k.
    pub t: f64,
    /// u^et_k, the MPC's input (NaN when the expert did not solve).
    pub u_expert: [f64; MAX_INPUTS],
    /// The advice sent and learnt from: u^et_k, or with `expert.action_noise_std` the noisy one.
    pub u_advice: [f64; MAX_INPUTS],
    /// The learner's u_k from ActionMsg k (NaN when it did not arrive).
    pub u_learner: [f64; MAX_INPUTS],
    /// ‖u_learner − u^et‖₂ (NaN when either is missing).
    pub input_error: f64,
    /// ActionMsg k's θ version (None without the action).
    pub theta_used: Option<u64>,
    /// The newest θ version the trainer had published when it acknowledged k (0: none).
    pub theta_published: u64,
    /// Expert solve time, ns.
    pub expert_solve_ns: u64,
}

fn number(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        String::new()
    }
}

/// The trainer's CSV log, streamed row by row so that memory does not grow with the run (header
/// `k,t,u_expert0..,u_learner0..,input_error,theta_version_used_by_learner,
/// theta_version_published,expert_solve_ns,u_advice0..`; missing values are empty fields;
/// `input_error` is against u_expert, the noiseless MPC). Through
/// [`support::fsutil::StreamingOutput`]: a regular file appears under its name at
/// [`finish`](Self::finish).
pub struct LogWriter {
    out: support::fsutil::StreamingOutput,
    path: std::path::PathBuf,
    m: usize,
    line: String,
    /// The first write error; the rows after it are not written and `finish` reports it.
    failed: Option<String>,
}

impl LogWriter {
    /// Opens the log at `path` for m inputs and writes its header.
    ///
    /// # Errors
    /// A message naming the file.
    pub fn create(path: &Path, m: usize) -> Result<LogWriter, crate::cli::CliError> {
        use std::io::Write;
        let named = |e: std::io::Error| crate::cli::CliError(format!("{}: {e}", path.display()));
        let mut out = support::fsutil::StreamingOutput::create(path).map_err(named)?;
        let mut header = String::from("k,t");
        for (name, count) in [("u_expert", m), ("u_learner", m)] {
            for i in 0..count {
                header.push_str(&format!(",{name}{i}"));
            }
        }
        header.push_str(",input_error,theta_version_used_by_learner,theta_version_published,expert_solve_ns");
        for i in 0..m {
            header.push_str(&format!(",u_advice{i}"));
        }
        writeln!(out, "{header}").map_err(named)?;
        Ok(LogWriter { out, path: path.to_path_buf(), m, line: String::with_capacity(256), failed: None })
    }

    /// Appends one row (after a write error, nothing: [`finish`](Self::finish) names it).
    pub fn push(&mut self, r: &LogRow) {
        use std::fmt::Write as _;
        use std::io::Write as _;
        if self.failed.is_some() {
            return;
        }
        let (line, m) = (&mut self.line, self.m);
        line.clear();
        let _ = write!(line, "{},{}", r.k, r.t);
        for v in r.u_expert[..m].iter().chain(&r.u_learner[..m]).chain([&r.input_error]) {
            line.push(',');
            line.push_str(&number(*v));
        }
        line.push(',');
        if let Some(v) = r.theta_used {
            let _ = write!(line, "{v}");
        }
        let _ = write!(line, ",{},{}", r.theta_published, r.expert_solve_ns);
        for v in &r.u_advice[..m] {
            line.push(',');
            line.push_str(&number(*v));
        }
        line.push('\n');
        if let Err(e) = self.out.write_all(line.as_bytes()) {
            self.failed = Some(e.to_string());
        }
    }

    /// Puts the log in place.
    ///
    /// # Errors
    /// The first write error of the run, or the final one, naming the file.
    pub fn finish(self) -> Result<(), crate::cli::CliError> {
        let named = |e: String| crate::cli::CliError(format!("{}: {e}", self.path.display()));
        if let Some(e) = self.failed.clone() {
            return Err(named(e));
        }
        let path = self.path.clone();
        self.out.finish().map_err(|e| crate::cli::CliError(format!("{}: {e}", path.display())))
    }
}

/// Running statistics of the input error ‖u_learner − u^et‖₂.
#[derive(Debug, Clone, Copy, Default)]
pub struct ErrorStats {
    count: u64,
    sum: f64,
    sum_sq: f64,
    max: f64,
    last: f64,
}

impl ErrorStats {
    /// Adds one error.
    pub fn add(&mut self, e: f64) {
        self.count += 1;
        self.sum += e;
        self.sum_sq += e * e;
        self.max = self.max.max(e);
        self.last = e;
    }

    /// count, mean, rms, max, last (None when empty).
    pub fn summary(&self) -> ErrorSummary {
        if self.count == 0 {
            return ErrorSummary { count: 0, mean: None, rms: None, max: None, last: None };
        }
        let n = self.count as f64;
        ErrorSummary {
            count: self.count,
            mean: Some(self.sum / n),
            rms: Some((self.sum_sq / n).sqrt()),
            max: Some(self.max),
            last: Some(self.last),
        }
    }
}

/// The input error ‖u_learner − u^et‖₂ over part of a run (None: no error measured).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorSummary {
    /// Errors measured.
    pub count: u64,
    /// Mean.
    #[serde(deserialize_with = "support::report::required")]
    pub mean: Option<f64>,
    /// Root mean square.
    #[serde(deserialize_with = "support::report::required")]
    pub rms: Option<f64>,
    /// Largest.
    #[serde(deserialize_with = "support::report::required")]
    pub max: Option<f64>,
    /// The last one.
    #[serde(deserialize_with = "support::report::required")]
    pub last: Option<f64>,
}

/// p50/p99/max/mean of a latency recorder, nanoseconds (None when it is empty).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatencySummary {
    /// Samples.
    pub count: u64,
    /// Median.
    #[serde(deserialize_with = "support::report::required")]
    pub p50_ns: Option<u64>,
    /// 99th percentile.
    #[serde(deserialize_with = "support::report::required")]
    pub p99_ns: Option<u64>,
    /// Largest.
    #[serde(deserialize_with = "support::report::required")]
    pub max_ns: Option<u64>,
    /// Mean.
    #[serde(deserialize_with = "support::report::required")]
    pub mean_ns: Option<f64>,
}

impl LatencySummary {
    /// From a recorder.
    pub fn of(rec: &LatencyRecorder) -> LatencySummary {
        if rec.count() == 0 {
            return LatencySummary { count: 0, p50_ns: None, p99_ns: None, max_ns: None, mean_ns: None };
        }
        let s = rec.summary();
        LatencySummary {
            count: s.count,
            p50_ns: Some(s.p50_ns),
            p99_ns: Some(s.p99_ns),
            max_ns: Some(s.max_ns),
            mean_ns: Some(s.mean_ns),
        }
    }
}

/// The batch or online fits of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitsReport {
    /// Fits run (an online θ published counts as one).
    pub count: u64,
    /// Fits that gave no θ.
    pub failed: u64,
    /// Fits that finished after t_cut, whose θ was not published.
    pub discarded_after_t_cut: u64,
    /// Of `count`, the fits another rig of the pool asked for (0 alone): their θ was published
    /// to this rig too.
    pub from_pool: u64,
    /// The last fit's solver outcome (`optimal`, …).
    #[serde(deserialize_with = "support::report::required")]
    pub last_status: Option<String>,
    /// The last fit's objective, when finite.
    #[serde(deserialize_with = "support::report::required")]
    pub last_objective: Option<f64>,
    /// The last fit's wall time, s.
    #[serde(deserialize_with = "support::report::required")]
    pub last_solve_time: Option<f64>,
    /// The samples the last fit ran on.
    #[serde(deserialize_with = "support::report::required")]
    pub last_samples: Option<usize>,
    /// The last failed fit: its sample, status and reason.
    #[serde(deserialize_with = "support::report::required")]
    pub last_error: Option<String>,
}

/// The dataset's window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetReport {
    /// States whose samples the dataset keeps, the newest.
    pub max_samples: usize,
    /// Rows the window had forgotten when the last fit ran.
    pub forgotten_at_last_fit: u64,
}

/// The θ versions of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThetaVersions {
    /// The version found at start (history, or the controller's actions), continued above.
    #[serde(deserialize_with = "support::report::required")]
    pub continued_from: Option<u64>,
    /// The first version this run published.
    #[serde(deserialize_with = "support::report::required")]
    pub first: Option<u64>,
    /// The last version this run published.
    #[serde(deserialize_with = "support::report::required")]
    pub last: Option<u64>,
    /// θs published.
    pub published: u64,
    /// θs that could not be published.
    pub publish_failures: u64,
}

/// The JSON report of `trainer run` (`--report FILE`), also what `run_trainer` returns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainerReport {
    /// The IPC namespace.
    pub namespace: String,
    /// A pooled trainer's other rigs (their namespaces), whose samples went into this rig's
    /// dataset and whose fits it published too; empty for a trainer of one rig.
    pub pooled_with: Vec<String>,
    /// The clock.
    pub mode: RunMode,
    /// The learning method.
    pub method: LearnMethod,
    /// `expert.action_noise_std` (0: the advice is the MPC's): the log's `u_advice` differs
    /// from `u_expert` by this noise.
    pub action_noise_std: f64,
    /// `expert.action_noise_seed`.
    pub action_noise_seed: u64,
    /// What ended the run (`SIGINT`, `SIGTERM`, a listener failure).
    pub stop: String,
    /// States read.
    pub states_received: u64,
    /// Samples learnt from (expert solved, before t_cut).
    pub samples: u64,
    /// The learner horizon H.
    pub horizon: usize,
    /// Of `samples`, those whose expert plan has an active constraint after the first H inputs:
    /// no H-step quadratic reproduces them, and the KKT fit leaves them out (0 at H = 1).
    pub samples_beyond_horizon: u64,
    /// Regression: rows of the controller's applied action added.
    pub applied_action_rows: u64,
    /// Expert MPC solves.
    pub expert_solves: u64,
    /// Expert solves that did not solve.
    pub expert_failures: u64,
    /// States skipped (realtime: not kept up with; gaps).
    pub skipped_states: u64,
    /// New plant sessions seen.
    pub plant_restarts: u64,
    /// States whose controller action arrived.
    pub actions_matched: u64,
    /// States without the controller's action.
    pub actions_missing: u64,
    /// The fits.
    pub fits: FitsReport,
    /// The dataset's window.
    pub dataset: DatasetReport,
    /// The θ versions published.
    pub theta_versions: ThetaVersions,
    /// t_cut, s (None: never).
    #[serde(deserialize_with = "support::report::required")]
    pub t_cut: Option<f64>,
    /// The sample where t_cut was reached.
    #[serde(deserialize_with = "support::report::required")]
    pub t_cut_k: Option<u64>,
    /// Refused messages.
    pub invalid_messages: InvalidCounts,
    /// Expert solve time.
    pub expert_solve_ns: LatencySummary,
    /// The input error before t_cut.
    pub input_error: ErrorSummary,
    /// The input error after t_cut.
    pub input_error_after_t_cut: ErrorSummary,
    /// Real-time set-up (`--cpu`), step by step.
    pub realtime_setup: Vec<support::rt::RtStep>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A report as a short lockstep run writes it.
    fn a_report() -> TrainerReport {
        let mut invalid = InvalidCounts::default();
        let failure = ipc::ReceiveFailure::Invalid {
            sequence: 3,
            error: ipc::messages::MessageError::OutOfRange { what: "state.x", index: 0, value: 1e13, limit: 1e12 },
        };
        invalid.record("state", &failure);
        let mut errors = ErrorStats::default();
        errors.add(0.25);
        TrainerReport {
            namespace: "mimic_test".into(),
            pooled_with: vec!["mimic_test_2".into()],
            mode: RunMode::Lockstep,
            method: LearnMethod::Inverse,
            action_noise_std: 0.5,
            action_noise_seed: 3,
            stop: "SIGTERM".into(),
            states_received: 10,
            samples: 10,
            horizon: 1,
            samples_beyond_horizon: 0,
            applied_action_rows: 0,
            expert_solves: 10,
            expert_failures: 0,
            skipped_states: 0,
            plant_restarts: 0,
            actions_matched: 9,
            actions_missing: 1,
            fits: FitsReport {
                count: 1,
                failed: 0,
                discarded_after_t_cut: 0,
                from_pool: 0,
                last_status: Some("optimal".into()),
                last_objective: Some(1e-9),
                last_solve_time: Some(0.01),
                last_samples: Some(10),
                last_error: None,
            },
            dataset: DatasetReport { max_samples: 100, forgotten_at_last_fit: 0 },
            theta_versions: ThetaVersions {
                continued_from: None,
                first: Some(1),
                last: Some(2),
                published: 2,
                publish_failures: 0,
            },
            t_cut: None,
            t_cut_k: None,
            invalid_messages: invalid,
            expert_solve_ns: LatencySummary::of(&LatencyRecorder::new()),
            input_error: errors.summary(),
            input_error_after_t_cut: ErrorStats::default().summary(),
            realtime_setup: Vec::new(),
        }
    }

    #[test]
    fn the_report_reads_back_equal_and_counts_refusals_by_the_common_vocabulary() {
        let report = a_report();
        let json = serde_json::to_value(&report).unwrap();
        assert_eq!(json["invalid_messages"]["by_topic"]["state"]["out_of_range"], 1, "{json}");
        assert_eq!(json["mode"], "lockstep");
        assert!(json["expert_solve_ns"]["p50_ns"].is_null(), "unknown, not 0");
        assert_eq!(serde_json::from_value::<TrainerReport>(json).unwrap(), report);
    }

    #[test]
    fn a_report_with_a_field_missing_or_renamed_is_refused_naming_the_field() {
        let json = serde_json::to_value(a_report()).unwrap();
        for (path, field) in [(&[][..], "samples"), (&["theta_versions"][..], "last"), (&["fits"][..], "last_status")] {
            let mut broken = json.clone();
            let mut object = &mut broken;
            for key in path {
                object = &mut object[*key];
            }
            object.as_object_mut().unwrap().remove(field);
            let e = serde_json::from_value::<TrainerReport>(broken).unwrap_err().to_string();
            assert!(e.contains(&format!("missing field `{field}`")), "{e}");
        }
        let mut renamed = json;
        let value = renamed.as_object_mut().unwrap().remove("samples").unwrap();
        renamed["sample_count"] = value;
        let e = serde_json::from_value::<TrainerReport>(renamed).unwrap_err().to_string();
        assert!(e.contains("sample_count"), "{e}");
    }
}

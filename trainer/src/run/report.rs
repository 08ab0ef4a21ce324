//! What `trainer run` records: the JSON report written at exit (`--report`) and the CSV log of
//! every sample (`--log`).

use shared::limits::MAX_INPUTS;
use shared::stats::LatencyRecorder;
use std::collections::BTreeMap;
use std::path::Path;

/// Counts of invalid messages per topic and reason (the [`shared::messages::MessageError`]
/// variant, or `receive` for an iceoryx2 receive failure).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct InvalidCounts(pub BTreeMap<&'static str, BTreeMap<String, u64>>);

impl InvalidCounts {
    /// Counts one refused message of `topic` and logs its reason (the first 10 per topic and
    /// reason in full, then every 1000th).
    pub fn record(&mut self, topic: &'static str, failure: &shared::ipc::ReceiveFailure) {
        let reason = match failure {
            shared::ipc::ReceiveFailure::Receive(_) => "receive".to_string(),
            shared::ipc::ReceiveFailure::Invalid { error, .. } => {
                let text = format!("{error:?}");
                text.split([' ', '(', '{']).next().unwrap_or("invalid").to_string()
            }
        };
        let count = self.0.entry(topic).or_default().entry(reason).or_insert(0);
        *count += 1;
        let remainder = *count % 1000;
        if *count <= 10 || remainder == 0 {
            log::warn!("invalid {topic} message refused ({count} of this kind): {failure}");
        }
    }

    /// All refused messages.
    pub fn total(&self) -> u64 {
        self.0.values().flat_map(|m| m.values()).sum()
    }
}

/// One row of the CSV log.
#[derive(Debug, Clone, Copy)]
pub struct LogRow {
    /// Sample index k.
    pub k: u64,
    /// Simulated time t_k.
    pub t: f64,
    /// u^et_k (NaN when the expert did not solve).
    pub u_expert: [f64; MAX_INPUTS],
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

/// Writes the log (header `k,t,u_expert0..,u_learner0..,input_error,theta_version_used_by_learner,
/// theta_version_published,expert_solve_ns`; missing values are empty fields) through `shared::fsutil::write_output`.
///
/// # Errors
/// A message naming the file.
pub fn write_log(path: &Path, m: usize, rows: &[LogRow]) -> Result<(), crate::cli::CliError> {
    let mut text = String::with_capacity(64 + rows.len() * 96);
    text.push_str("k,t");
    for i in 0..m {
        text.push_str(&format!(",u_expert{i}"));
    }
    for i in 0..m {
        text.push_str(&format!(",u_learner{i}"));
    }
    text.push_str(",input_error,theta_version_used_by_learner,theta_version_published,expert_solve_ns\n");
    for r in rows {
        text.push_str(&format!("{},{}", r.k, r.t));
        for i in 0..m {
            text.push(',');
            text.push_str(&number(r.u_expert[i]));
        }
        for i in 0..m {
            text.push(',');
            text.push_str(&number(r.u_learner[i]));
        }
        text.push(',');
        text.push_str(&number(r.input_error));
        text.push(',');
        if let Some(v) = r.theta_used {
            text.push_str(&v.to_string());
        }
        text.push_str(&format!(",{},{}\n", r.theta_published, r.expert_solve_ns));
    }
    crate::cli::write_text(path, &text)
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

    /// As JSON: count, mean, rms, max, last (null when empty).
    pub fn to_json(&self) -> serde_json::Value {
        if self.count == 0 {
            return serde_json::json!({ "count": 0, "mean": null, "rms": null, "max": null, "last": null });
        }
        let n = self.count as f64;
        serde_json::json!({
            "count": self.count,
            "mean": self.sum / n,
            "rms": (self.sum_sq / n).sqrt(),
            "max": self.max,
            "last": self.last,
        })
    }
}

/// p50/p99/max of a latency recorder as JSON (nanoseconds; nulls when empty).
pub fn latency_json(rec: &LatencyRecorder) -> serde_json::Value {
    if rec.count() == 0 {
        return serde_json::json!({ "count": 0, "p50_ns": null, "p99_ns": null, "max_ns": null });
    }
    let s = rec.summary();
    serde_json::json!({ "count": s.count, "p50_ns": s.p50_ns, "p99_ns": s.p99_ns, "max_ns": s.max_ns, "mean_ns": s.mean_ns })
}

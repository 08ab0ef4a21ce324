//! What a live run counts during its ticks (allocation-free counters) and the JSON report
//! written at exit (`--report FILE`).

use ipc::ReceiveFailure;
use ipc::{messages::Refusal, messages::RefusalCounts};
use model::{config::Driver, config::RunMode};
use serde::{Deserialize, Serialize};
use support::stats::LatencyRecorder;

/// Refused messages by reason ([`Refusal`], the vocabulary every process counts by), with the
/// first failure of each kept for the log after the run. `Copy`-only data: counting never
/// allocates.
#[derive(Debug, Clone, Default)]
pub struct InvalidCounts {
    counts: RefusalCounts,
    first: [Option<(&'static str, ReceiveFailure)>; Refusal::COUNT],
    first_ahead: Option<(&'static str, u64, u64)>,
}

impl InvalidCounts {
    /// Counts a refused message on `topic` (`"action"`, `"expert"`).
    pub fn count(&mut self, topic: &'static str, failure: ReceiveFailure) {
        let reason = Refusal::from(&failure);
        self.counts.add(reason);
        let first = &mut self.first[reason as usize];
        if first.is_none() {
            *first = Some((topic, failure));
        }
    }

    /// Counts an answer to sample `found` while the plant waits for `expected`.
    pub fn count_ahead(&mut self, topic: &'static str, found: u64, expected: u64) {
        self.counts.add(Refusal::SequenceAhead);
        if self.first_ahead.is_none() {
            self.first_ahead = Some((topic, found, expected));
        }
    }

    /// All refused messages.
    pub fn total(&self) -> u64 {
        self.counts.total()
    }

    /// The count for one reason.
    pub fn get(&self, reason: Refusal) -> u64 {
        self.counts.get(reason)
    }

    /// One line per reason seen, with its first occurrence (for the log, after the run).
    pub fn describe(&self) -> Vec<String> {
        let mut lines = Vec::new();
        for (reason, c) in self.counts.seen() {
            let first = match (reason, self.first[reason as usize], self.first_ahead) {
                (Refusal::SequenceAhead, _, Some((topic, found, expected))) => {
                    format!("{topic}: answer to sample {found} while waiting for {expected}")
                }
                (_, Some((topic, failure)), _) => format!("{topic}: {failure}"),
                _ => String::new(),
            };
            lines.push(format!("{c} refused message(s) ({reason}); first: {first}"));
        }
        lines
    }

    /// The report's `invalid_messages`: `total` and one count per reason.
    pub fn counts(&self) -> RefusalCounts {
        self.counts
    }
}

/// p50/p99/p99.9/max (and count, mean) of a latency recorder, nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Quantiles {
    /// Samples.
    pub count: u64,
    /// Median.
    pub p50: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// Maximum (exact).
    pub max: u64,
    /// Mean.
    pub mean: f64,
}

impl Quantiles {
    /// From a recorder (zeros when it is empty).
    pub fn of(rec: &LatencyRecorder) -> Quantiles {
        let s = rec.summary();
        Quantiles { count: s.count, p50: s.p50_ns, p99: s.p99_ns, p999: s.p999_ns, max: s.max_ns, mean: s.mean_ns }
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Every sample of the duration ran.
    Completed,
    /// SIGINT.
    Sigint,
    /// SIGTERM (or a termination requested in-process).
    Sigterm,
    /// A lockstep wait ran out of time.
    LockstepTimeout,
    /// The IPC wait failed.
    WaitFailed,
    /// The plant state diverged.
    Diverged,
    /// The state left the range every receiver accepts.
    StateOutOfRange,
}

/// The JSON report of a run (`--report FILE`). See the README for the meaning of each key.
/// Readers deserialize it: a report without one of these fields is refused, naming the field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunReport {
    /// `realtime` or `lockstep`.
    pub mode: RunMode,
    /// How the run ended.
    pub stopped_by: StopReason,
    /// The IPC namespace.
    pub namespace: String,
    /// `learner` or `expert`.
    pub driver: Driver,
    /// Lockstep waited for the trainer's acknowledgement too.
    pub wait_trainer: bool,
    /// Samples the duration asks for (duration / Ts).
    pub samples_planned: u64,
    /// Samples stepped: each applied one input for Ts (= rows in the log).
    pub ticks: u64,
    /// Ticks whose action for the previous sample was not there in time (realtime; 0 in lockstep).
    pub misses: u64,
    /// Ticks that applied an action that arrived in time (learner or expert).
    pub on_time: u64,
    /// Actions (and expert actions) that arrived after their deadline.
    pub late_actions: u64,
    /// Missed ticks that belonged to a controller outage (more than `run.outage_ticks` missed
    /// ticks in a row), including the first `run.outage_ticks` of each.
    pub outage_ticks: u64,
    /// Outages (an episode starts when the safe action is first applied).
    pub outage_episodes: u64,
    /// Ticks that applied the safe action.
    pub safe_action_ticks: u64,
    /// Ticks that held the last input (a miss, not yet an outage).
    pub hold_ticks: u64,
    /// Ticks driven by the controller's action.
    pub learner_ticks: u64,
    /// Ticks driven by the expert's action.
    pub expert_ticks: u64,
    /// Refused messages, `total` and by reason.
    pub invalid_messages: RefusalCounts,
    /// States published (one per sample, k = 0 … ticks − 1).
    pub states_published: u64,
    /// State publishes that failed.
    pub publish_errors: u64,
    /// Wake-up lateness of the ticks (realtime; null in lockstep), nanoseconds.
    #[serde(deserialize_with = "support::report::required")]
    pub lateness_ns: Option<Quantiles>,
    /// The last tick's wake-up time minus its ideal time epoch + k·period (realtime; null in
    /// lockstep), nanoseconds.
    #[serde(deserialize_with = "support::report::required")]
    pub drift_ns: Option<i64>,
    /// Plant work per tick, wake-up (or the action's arrival) to the next state published and
    /// its listeners woken: receive, step, send, notify, nanoseconds (the critical path).
    pub work_ns: Quantiles,
    /// Realtime: the whole tick, wake-up to the end of its bookkeeping (`work_ns` plus the log
    /// row), nanoseconds (null in lockstep).
    #[serde(deserialize_with = "support::report::required")]
    pub tick_ns: Option<Quantiles>,
    /// Realtime: the part of `work_ns` before the publish (drain both subscribers, choose the
    /// input, step the plant), nanoseconds (null in lockstep).
    #[serde(deserialize_with = "support::report::required")]
    pub receive_step_ns: Option<Quantiles>,
    /// The part of `work_ns` spent waking the state topic's listeners after each state was sent
    /// (one `FUTEX_WAKE` per sleeping listener: the controller's and the trainer's Waiters),
    /// nanoseconds; near 0 when every reader spins.
    pub notify_ns: Quantiles,
    /// Listeners woken by the state publishes, summed over the run (divide by
    /// `states_published` for listeners per state).
    pub listeners_notified: u64,
    /// Samples whose setpoints were out of reach at steady state within the input and output
    /// bounds, so their target was the nearest reachable one (always 0 for the helicopter).
    pub relaxed_targets: u64,
    /// Lockstep: time spent waiting for the answers to each sample, nanoseconds (null in realtime).
    #[serde(deserialize_with = "support::report::required")]
    pub wait_ns: Option<Quantiles>,
    /// Simulated seconds run (ticks · Ts).
    pub duration_s: f64,
    /// Wall-clock seconds of the loop.
    pub wall_s: f64,
    /// Ts, seconds.
    pub sample_period_s: f64,
    /// Realtime tick rate, Hz (null in lockstep).
    #[serde(deserialize_with = "support::report::required")]
    pub rate_hz: Option<f64>,
    /// t_cut, seconds (null: never).
    #[serde(deserialize_with = "support::report::required")]
    pub t_cut_s: Option<f64>,
    /// Log rows that did not fit the buffer (0 unless something is wrong).
    pub log_rows_dropped: u64,
    /// Real-time set-up (`--rt-priority`, `--cpu`, `--lock-memory`), step by step.
    pub realtime_setup: Vec<support::rt::RtStep>,
}

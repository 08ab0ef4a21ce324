//! The JSON report of `controller run`, typed: every field has a type, none is missing when
//! read back (a renamed or missing field fails to deserialize, naming it).

use super::misses::Misses;
use super::procfs::{cpu_seconds, peak_rss_kib};
use super::wake::WakeMode;
use super::Loop;
use crate::slow_ticks::SlowTicks;
use ipc::refusal::RefusalCounts;
use learner::qp::SolveStatus;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use support::rt::RtStep;
use support::stats::LatencySummary;

/// The JSON report of `controller run`.
// Default: a report of nothing, for a reader's tests to change the fields they read.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunReport {
    /// Ticks (actions published).
    pub ticks: u64,
    /// Forming s and solving, per tick.
    pub compute_ns: LatencySummary,
    /// State publish (plant) → action sent (controller): from the plant's stamp just before its
    /// send to the return of the controller's send, when u is in the plant's queue. Waking the
    /// action's listeners comes after, in `action_notify_ns`.
    pub latency_ns: LatencySummary,
    /// State publish → the controller has it (wake-up lateness plus transport, then the
    /// connection refresh before the tick and the receive).
    pub wakeup_ns: LatencySummary,
    /// State publish → the wait returned (or the poll saw the state), before any work of the
    /// tick: the part of `wakeup_ns` that is the plant's send and notify, the kernel's and the
    /// hypervisor's wake-up; 0 when the state came after the wait had ended.
    pub woken_ns: LatencySummary,
    /// Per tick, after the action is sent: waking its event's listeners (a `FUTEX_WAKE` when the
    /// trainer's Waiter sleeps, nothing otherwise).
    pub action_notify_ns: LatencySummary,
    /// θ publish (trainer) → the first tick that uses it.
    pub theta_to_use_ns: LatencySummary,
    /// The ticks whose compute time exceeded [`COMPUTE_TARGET_NS`], with their stamps.
    pub slow_ticks: SlowTicks,
    /// θ swaps made.
    pub theta_swaps: u64,
    /// θ messages refused (validation or versions).
    pub theta_rejected: u64,
    /// Why, by reason: the message's (`non_finite`, `dimension`, `sequence_backwards`,
    /// `sequence_repeated`, `session_restart_backwards`, …), θ's (`theta_not_above_identity`,
    /// `theta_not_symmetric`, …) or the controller's (`version_not_increasing`).
    pub theta_rejected_reasons: RefusalCounts,
    /// Version of the θ in use at exit.
    pub theta_version: u64,
    /// Deadline misses (realtime only; lockstep states carry no deadline).
    pub deadline_misses: Misses,
    /// Tick outcomes by solver status.
    pub status_counts: BTreeMap<String, u64>,
    /// State messages refused (skipped, never answered), by reason (`non_finite`,
    /// `out_of_range`, `dimension`, `sequence_backwards`, …).
    pub invalid_states: RefusalCounts,
    /// States that arrived while a newer one was already there (skipped, never answered).
    pub skipped_states: u64,
    /// States never answered, from gaps in the sequence numbers (skipped ones, and those
    /// overwritten in the receive buffer while the controller was not running).
    pub missed_states: u64,
    /// Plant restarts seen (a new session of the state publisher after the first): each is
    /// answered from its k = 0 on in a new action session.
    pub plant_restarts: u64,
    /// Actions that could not be published.
    pub publish_failures: u64,
    /// Allocations inside ticks that reached the system allocator (target 0).
    pub tick_heap_allocations: u64,
    /// The same, by step of the tick: receive, compute, publish.
    pub tick_heap_allocations_by_step: [u64; 3],
    /// iceoryx2's per-publish blocks served from the preallocated pool.
    pub tick_pool_allocations: u64,
    /// Allocations of the loop's thread once it ran (ticks included) that reached the system
    /// allocator (target 0: the loop's thread never calls malloc after start-up).
    pub loop_heap_allocations: u64,
    /// Pool blocks the loop's thread took outside ticks (iceoryx2's connections to new peers,
    /// telemetry loans, log lines).
    pub loop_pool_allocations: u64,
    /// Whether the allocation counters are live in this binary.
    pub allocation_counting: bool,
    /// Real-time set-up, step by step.
    pub realtime_setup: Vec<RtStep>,
    /// Dead nodes of earlier runs cleaned at start.
    pub dead_nodes_cleaned: u64,
    /// Why the loop ended.
    pub stop_reason: String,
    /// Peak resident memory (VmHWM), KiB.
    pub peak_rss_kib: Option<u64>,
    /// How the loop waited for states: `event`, `time-triggered` or `busy-poll`.
    pub wake_mode: WakeMode,
    /// Time-triggered mode: states that arrived inside the poll window (the rest came through
    /// the event fallback).
    pub time_triggered_polled: u64,
    /// Whether the loop rehearses the tick's solve before each announced state
    /// (time-triggered, or event wake-up with `--rehearse`).
    pub rehearse: bool,
    /// Rehearsals run (a tick whose state was already there when the loop woke for its
    /// rehearsal has none).
    pub rehearsals: u64,
    /// Time-triggered and rehearsed modes: states whose announced deadline the loop did not
    /// sleep towards, waiting for the next state on the event instead: the first two of each
    /// plant session (its period is learnt from them), the first after a deadline that broke the
    /// spacing, and any deadline more than [`RESYNC_PERIODS`] periods ahead.
    pub resyncs: u64,
    /// Time-triggered and rehearsed modes: states that were there before the loop woke for them
    /// (they ended its sleep, or were waiting when it began): a plant restarted at another
    /// rate, or a plant and a loop both late on a loaded machine.
    pub woken_early: u64,
    /// Telemetry messages published.
    pub telemetry_published: u64,
    /// CPU time the process used (user + system, getrusage), seconds: what a wake-up mode
    /// costs (busy-poll ≈ the wall time, event ≈ the work).
    pub cpu_s: Option<f64>,
}

/// The allocation counters and start-up facts the loop itself does not hold.
pub(crate) struct Counters {
    pub tick_heap_allocations: u64,
    pub tick_pool_allocations: u64,
    pub loop_heap_allocations: u64,
    pub loop_pool_allocations: u64,
    pub allocation_counting: bool,
    pub dead_nodes_cleaned: u64,
}

impl RunReport {
    /// The report of a finished loop (its telemetry window already merged).
    pub(crate) fn of(
        lp: &Loop,
        counters: Counters,
        realtime_setup: Vec<RtStep>,
        stop_reason: String,
        wake_mode: WakeMode,
    ) -> RunReport {
        let rec = &lp.record;
        let wake = lp.wakeup.counts;
        let status_counts =
            SolveStatus::ALL.iter().zip(rec.status_counts).map(|(s, v)| (s.as_str().to_string(), v)).collect();
        RunReport {
            ticks: rec.ticks,
            compute_ns: rec.compute.summary(),
            latency_ns: rec.latency.summary(),
            wakeup_ns: rec.wakeup.summary(),
            woken_ns: rec.woken.summary(),
            action_notify_ns: rec.action_notify.summary(),
            theta_to_use_ns: rec.theta_to_use.summary(),
            slow_ticks: rec.slow_ticks.clone(),
            theta_swaps: rec.theta_swaps,
            theta_rejected: rec.theta_rejected.total(),
            theta_rejected_reasons: rec.theta_rejected,
            theta_version: lp.tick.version(),
            deadline_misses: rec.misses,
            status_counts,
            invalid_states: rec.invalid_states,
            skipped_states: rec.skipped_states,
            missed_states: rec.missed_states,
            plant_restarts: rec.plant_restarts,
            publish_failures: rec.publish_failures,
            tick_heap_allocations: counters.tick_heap_allocations,
            tick_heap_allocations_by_step: rec.alloc_where,
            tick_pool_allocations: counters.tick_pool_allocations,
            loop_heap_allocations: counters.loop_heap_allocations,
            loop_pool_allocations: counters.loop_pool_allocations,
            allocation_counting: counters.allocation_counting,
            realtime_setup,
            dead_nodes_cleaned: counters.dead_nodes_cleaned,
            stop_reason,
            peak_rss_kib: peak_rss_kib(),
            wake_mode,
            time_triggered_polled: wake.time_triggered_polled,
            rehearse: lp.wakeup.rehearses(),
            rehearsals: wake.rehearsals,
            resyncs: wake.resyncs,
            woken_early: wake.woken_early,
            telemetry_published: lp.telemetry.published,
            cpu_s: cpu_seconds(),
        }
    }
}

/// Writes the report as pretty JSON through [`support::fsutil::write_output`], so that a failed
/// write (a full disk) leaves the previous report whole instead of truncated.
pub(crate) fn write_report(path: &std::path::Path, report: &impl Serialize) -> Result<(), String> {
    let json = serde_json::to_string_pretty(report).map_err(|e| format!("{}: {e}", path.display()))?;
    support::fsutil::write_output(path, |w| writeln!(w, "{json}")).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc::refusal::Refusal;

    fn report() -> RunReport {
        let zero = LatencySummary { count: 0, min_ns: 0, p50_ns: 0, p99_ns: 0, p999_ns: 0, max_ns: 0, mean_ns: 0.0 };
        RunReport {
            ticks: 3,
            compute_ns: zero,
            latency_ns: zero,
            wakeup_ns: zero,
            woken_ns: zero,
            action_notify_ns: zero,
            theta_to_use_ns: zero,
            slow_ticks: SlowTicks::new(2_000, 4),
            theta_swaps: 1,
            theta_rejected: 2,
            theta_rejected_reasons: {
                let mut counts = RefusalCounts::default();
                counts.add(Refusal::VersionNotIncreasing);
                counts.add(Refusal::VersionNotIncreasing);
                counts
            },
            theta_version: 7,
            deadline_misses: Misses::default(),
            status_counts: BTreeMap::from([("optimal".to_string(), 3)]),
            invalid_states: RefusalCounts::default(),
            skipped_states: 0,
            missed_states: 0,
            plant_restarts: 0,
            publish_failures: 0,
            tick_heap_allocations: 0,
            tick_heap_allocations_by_step: [0; 3],
            tick_pool_allocations: 3,
            loop_heap_allocations: 0,
            loop_pool_allocations: 5,
            allocation_counting: true,
            realtime_setup: vec![RtStep {
                step: "mlockall".to_string(),
                granted: false,
                reason: Some("EPERM".to_string()),
            }],
            dead_nodes_cleaned: 0,
            stop_reason: "max_ticks reached".to_string(),
            peak_rss_kib: Some(4_096),
            wake_mode: WakeMode::TimeTriggered,
            time_triggered_polled: 3,
            rehearse: true,
            rehearsals: 3,
            resyncs: 2,
            woken_early: 0,
            telemetry_published: 1,
            cpu_s: Some(0.25),
        }
    }

    #[test]
    fn the_report_reads_back_as_it_was_written() {
        let json = serde_json::to_string_pretty(&report()).unwrap();
        assert!(json.contains("\"wake_mode\": \"time-triggered\""), "{json}");
        assert_eq!(serde_json::from_str::<RunReport>(&json).unwrap(), report());
    }

    #[test]
    fn a_missing_field_fails_to_read_naming_it() {
        let mut value = serde_json::to_value(report()).unwrap();
        value.as_object_mut().unwrap().remove("theta_swaps");
        let err = serde_json::from_value::<RunReport>(value).unwrap_err().to_string();
        assert!(err.contains("missing field `theta_swaps`"), "{err}");
    }

    #[test]
    fn a_renamed_field_fails_to_read_naming_it() {
        let mut value = serde_json::to_value(report()).unwrap();
        let map = value.as_object_mut().unwrap();
        let ticks = map.remove("ticks").unwrap();
        map.insert("tick_count".to_string(), ticks);
        let err = serde_json::from_value::<RunReport>(value).unwrap_err().to_string();
        assert!(err.contains("unknown field `tick_count`"), "{err}");
    }

    #[test]
    fn a_field_of_the_wrong_type_fails_to_read_naming_what_was_expected() {
        let mut value = serde_json::to_value(report()).unwrap();
        value["deadline_misses"]["total"] = serde_json::Value::from("four");
        let err = serde_json::from_value::<RunReport>(value).unwrap_err().to_string();
        assert!(err.contains("invalid type: string \"four\", expected u64"), "{err}");
    }
}

//! The telemetry window: the tick's compute and reaction times of the last window (1 s by
//! default), published as a [`TelemetryMsg`] and logged in one line at its end, then merged into
//! the run's totals. Off the tick; publishing loans from iceoryx2's pool like the actions do.

use super::procfs::proc_status_kib;
use super::Record;
use ipc::messages::TelemetryMsg;
use ipc::Publisher;
use support::{stats::LatencyRecorder, stats::LatencySummary};

/// The current window and the telemetry publisher.
pub(crate) struct TelemetryWindow {
    publisher: Publisher<TelemetryMsg>,
    period_ns: u64,
    start_ns: u64,
    /// Ticks in this window.
    pub ticks: u64,
    /// Compute time per tick in this window.
    pub compute: LatencyRecorder,
    /// State publish → action sent, per tick in this window.
    pub latency: LatencyRecorder,
    /// Telemetry messages published.
    pub published: u64,
}

/// p50, p99, p99.9 and max of a window, for [`TelemetryMsg`].
fn telemetry_quantiles(s: &LatencySummary) -> [u64; 4] {
    [s.p50_ns, s.p99_ns, s.p999_ns, s.max_ns]
}

impl TelemetryWindow {
    /// A first window from `start_ns`, `period_ns` long (at least 1 ns); allocates its recorders.
    pub fn new(publisher: Publisher<TelemetryMsg>, period_ns: u64, start_ns: u64) -> TelemetryWindow {
        TelemetryWindow {
            publisher,
            period_ns: period_ns.max(1),
            start_ns,
            ticks: 0,
            compute: LatencyRecorder::new(),
            latency: LatencyRecorder::new(),
            published: 0,
        }
    }

    /// At the end of a window (`now_ns` at least a period after its start): publishes its
    /// message, logs its summary line, merges it into the run's totals in `record` and starts the
    /// next. Does nothing before.
    pub fn end_if_due(&mut self, now_ns: u64, record: &mut Record, theta_version: u64) {
        if now_ns.saturating_sub(self.start_ns) < self.period_ns {
            return;
        }
        let (compute_s, latency_s) = (self.compute.summary(), self.latency.summary());
        let window_ticks = self.ticks;
        let sent = self.publisher.publish(self.published + 1, |msg| {
            msg.window_ns = now_ns - self.start_ns;
            msg.window_ticks = window_ticks;
            msg.ticks = record.ticks;
            msg.invalid_states = record.invalid_states.total();
            msg.missed_states = record.missed_states;
            msg.theta_swaps = record.theta_swaps;
            msg.theta_rejected = record.theta_rejected.total();
            msg.theta_version = theta_version;
            msg.deadline_misses = record.misses.total;
            msg.rss_kib = proc_status_kib("VmRSS").unwrap_or(0);
            msg.compute_ns = telemetry_quantiles(&compute_s);
            msg.reaction_ns = telemetry_quantiles(&latency_s);
            Ok(())
        });
        match sent {
            Ok(_) => self.published += 1,
            Err(e) => log::warn!("telemetry not published: {e}"),
        }
        log::info!(
            "ticks {}, θ v{theta_version}, last {:.1} s: compute p50 {} ns p99.9 {} ns, latency p50 {} ns, misses {}",
            record.ticks,
            (now_ns - self.start_ns) as f64 / 1e9,
            compute_s.p50_ns,
            compute_s.p999_ns,
            latency_s.p50_ns,
            record.misses.total
        );
        self.merge_into(record);
        self.start_ns = now_ns;
        self.ticks = 0;
        // Telemetry subscribers that came since: connect them off the tick.
        let _ = self.publisher.refresh_connections();
    }

    /// Merges the window into the run's totals and empties it (also at the end of the run).
    pub fn merge_into(&mut self, record: &mut Record) {
        record.compute.merge(&self.compute);
        record.latency.merge(&self.latency);
        self.compute.reset();
        self.latency.reset();
    }
}

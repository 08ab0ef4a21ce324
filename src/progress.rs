//! The live status line of a running system (`mimic run`, `mimic reproduce`): the simulated
//! time, read from the plant's state topic, and — when the controller publishes telemetry — the
//! figures of its last window. Cosmetic: when stderr is not a terminal there is no line, and
//! when the topics cannot be opened the line shows only the wall time.

use ipc::{create_node, IpcNode, Namespace, Subscriber};
use ipc::{messages::SequenceTracker, messages::StateDims, messages::StateMsg, messages::TelemetryMsg};
use model::config::Config;
use std::time::Instant;

/// What the status line reads.
struct Watcher {
    _node: IpcNode,
    states: Subscriber<StateMsg>,
    telemetry: Subscriber<TelemetryMsg>,
    last_window: Option<TelemetryMsg>,
}

/// A progress bar over the run's simulated duration.
pub struct LiveStatus {
    bar: Option<indicatif::ProgressBar>,
    watcher: Option<Watcher>,
    duration: f64,
    started: Instant,
}

impl LiveStatus {
    /// A status line labelled `label` for the system in `namespace` running `duration`
    /// simulated seconds of `config`'s plant; hidden unless `show`.
    pub fn new(label: &str, namespace: &str, config: &Config, duration: f64, show: bool) -> LiveStatus {
        let bar = show.then(|| {
            let bar = indicatif::ProgressBar::new((duration * 10.0).round() as u64);
            let style = indicatif::ProgressStyle::with_template("{prefix:>16} [{bar:30}] {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> ");
            bar.set_style(style);
            bar.set_prefix(label.to_string());
            bar
        });
        let watcher = show
            .then(|| {
                let ns = Namespace::new(namespace).ok()?;
                let model = model::plant::nominal_model(&config.plant).ok()?;
                let (node, _) = create_node(&ns, "status").ok()?;
                let dims = StateDims { n: model.n(), ny: model.p() };
                let states =
                    Subscriber::create(&node, &ns, 1, dims, SequenceTracker::allowing_restarts("state")).ok()?;
                // A restarted controller starts its telemetry count afresh: allow restarts.
                let telemetry =
                    Subscriber::create(&node, &ns, 2, (), SequenceTracker::allowing_restarts("telemetry")).ok()?;
                Some(Watcher { _node: node, states, telemetry, last_window: None })
            })
            .flatten();
        LiveStatus { bar, watcher, duration, started: Instant::now() }
    }

    /// Reads the newest state and telemetry and redraws the line.
    pub fn update(&mut self) {
        let Some(bar) = &self.bar else { return };
        let Some(w) = self.watcher.as_mut() else {
            bar.tick();
            return;
        };
        while let Ok(Some(msg)) = w.telemetry.latest() {
            w.last_window = Some(*msg);
        }
        let t = match w.states.latest() {
            Ok(Some(state)) => state.sim_time,
            _ => {
                bar.tick();
                return;
            }
        };
        bar.set_position((t * 10.0).round() as u64);
        let mut msg =
            format!("t = {t:.1} / {:.0} s, {:.0} s wall", self.duration, self.started.elapsed().as_secs_f64());
        if let Some(m) = &w.last_window {
            msg.push_str(&format!(
                " · compute p99.9 {:.1} µs · state→action p99 {:.0} µs · θ v{} · misses {}",
                m.compute_ns[2] as f64 / 1e3,
                m.reaction_ns[1] as f64 / 1e3,
                m.theta_version,
                m.deadline_misses
            ));
        }
        bar.set_message(msg);
    }

    /// Removes the line.
    pub fn finish(self) {
        if let Some(bar) = self.bar {
            bar.finish_and_clear();
        }
    }
}

//! The learning thread of `trainer run`: it owns the dataset and the batch fits (LMI (17), the
//! KKT fit of the H-step QP for a learner horizon H > 1, or regression (14)), receives new
//! samples and fit requests over a channel, and sends back each fitted θ. The IPC thread never
//! waits on it in realtime; in lockstep it waits for the answer to the fit it requested at
//! sample k before acknowledging k.
//!
//! A pooled trainer (`trainer run --pool`) has one IPC thread per rig and one learning thread:
//! every rig's samples go into the one dataset, each rig's fit requests are numbered by its own
//! samples, and every finished fit goes back to every rig, each told which of its own requests
//! it answers (none, when only other rigs asked for it).
//!
//! The dataset is a window of at most `max_rows` rows (`run.max_samples`): it grows by doubling
//! up to that, then each new sample replaces the oldest. Without the bound a realtime run keeps
//! every sample — 330 000 after ten minutes at 1 kHz, with an LMI over all of them at each refit
//! (1.2 GiB, BENCHMARKS.md "Soak") — and a run of hours runs out of memory.

use crate::dataset::{Dataset, SampleKind};
use crate::fit::{fit_inverse_at_horizon, FitReport, InverseOptions};
use crate::regression::{fit_regression, RegressionSettings};
use learner::{LearnerConstraints, Theta};
use std::sync::mpsc::{Receiver, Sender};

/// The batch method the learning thread runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchMethod {
    /// The LMI (17) on the expert samples (the KKT fit at a learner horizon above 1).
    Inverse,
    /// Least squares on J(s, u) (14), expert and applied-action samples.
    Regression,
}

/// A message from the IPC thread to the learning thread.
#[derive(Debug, Clone)]
pub enum ToLearner {
    /// A new sample: features ŝ, an input, its cost J(ŝ, u) (NaN when unknown), and what the
    /// input is.
    Sample {
        /// ŝ (n_s entries).
        s: Vec<f64>,
        /// The input: u^et (m entries), the first H inputs of the expert's plan (m·H), or an
        /// applied action (m, the regression's).
        u: Vec<f64>,
        /// J(ŝ, u), or NaN.
        value: f64,
        /// The expert's (and whether its plan is active beyond the horizon), or applied.
        kind: SampleKind,
    },
    /// Fit on the samples kept (the newest `max_rows`); they are rig `rig`'s data up to its
    /// sample `through_k` (and whatever the other rigs of a pool sent by then).
    Fit {
        /// The asking rig's index (0 without a pool).
        rig: usize,
        /// The rig's last sample index whose data went in.
        through_k: u64,
    },
}

/// A finished fit, as one rig receives it.
#[derive(Debug, Clone)]
pub struct FitDone {
    /// This rig's last sample index whose data went into the fit, when this rig asked for it
    /// (None: a fit another rig of the pool asked for).
    pub through_k: Option<u64>,
    /// The fit's report (status, objective, solve time, samples).
    pub report: FitReport,
    /// θ when solved.
    pub theta: Option<Theta>,
    /// Why the fit could not be attempted (no data, …), when it could not.
    pub error: Option<String>,
    /// Rows the window had forgotten by then (all of the run's, oldest first).
    pub forgotten: u64,
}

/// Runs the learning thread until every sender is dropped. Fit requests that queue up while a
/// fit runs are coalesced into one fit on the data kept (each rig's newest `through_k`), and
/// its result goes to every rig's `outboxes` entry (by rig index); a rig whose receiver is gone
/// (its IPC thread ended) is left out. The dataset
/// starts with room for `initial_capacity` rows and keeps at most `max_rows` (at least 1), the
/// newest. `inverse` holds the inverse fit's options; its `max_iter` also overrides the
/// regression's interior-point iteration bound.
///
/// A fit that fails (clarabel's iteration limit, a numerical failure, no usable data) is sent
/// back as a [`FitDone`] without θ and with the status and reason: the IPC thread keeps the θ
/// in use, counts it and goes on; the next fit runs on all the data, failed fits' included.
#[allow(clippy::too_many_arguments)]
pub fn learning_loop(
    method: BatchMethod,
    constraints: LearnerConstraints,
    n_s: usize,
    q: usize,
    initial_capacity: usize,
    max_rows: usize,
    inverse: InverseOptions,
    inbox: Receiver<ToLearner>,
    outboxes: Vec<Sender<FitDone>>,
) {
    let max_rows = max_rows.max(1);
    let mut data = Dataset::with_capacity(n_s, q, initial_capacity.max(64).min(max_rows));
    let mut forgotten = 0u64;
    let mut regression = RegressionSettings::default();
    if let Some(limit) = inverse.max_iter {
        regression.max_iter = limit;
    }
    while let Ok(first) = inbox.recv() {
        // Take everything that is queued: samples in order, and the newest fit request.
        let mut fit_through: Vec<Option<u64>> = vec![None; outboxes.len()];
        let mut next = Some(first);
        while let Some(msg) = next.take() {
            match msg {
                ToLearner::Sample { s, u, value, kind } => {
                    if data.len() == data.capacity() && data.capacity() < max_rows {
                        data = grown(&data, max_rows);
                    }
                    match data.push_replacing_oldest(&s, &u, value, kind) {
                        Ok(replaced) => forgotten += u64::from(replaced),
                        Err(e) => log::warn!("learning thread: sample refused: {e}"),
                    }
                }
                ToLearner::Fit { rig, through_k } => match fit_through.get_mut(rig) {
                    Some(newest) => *newest = Some(newest.map_or(through_k, |k| k.max(through_k))),
                    None => log::error!("learning thread: a fit request from rig {rig}, which is not in the pool"),
                },
            }
            next = inbox.try_recv().ok();
        }
        if fit_through.iter().all(Option::is_none) {
            continue;
        }
        let result = match method {
            BatchMethod::Inverse => fit_inverse_at_horizon(&data, &constraints, &inverse),
            BatchMethod::Regression => fit_regression(&data, &regression),
        };
        let done = match result {
            Ok(r) => FitDone { through_k: None, report: r.report, theta: r.theta, error: None, forgotten },
            Err(e) => FitDone {
                through_k: None,
                report: FitReport {
                    method: match method {
                        BatchMethod::Inverse => "inverse",
                        BatchMethod::Regression => "regression",
                    },
                    status: crate::SolveOutcome::InvalidInput,
                    objective: f64::NAN,
                    solve_time: 0.0,
                    iterations: 0,
                    samples: data.len(),
                    scale: 1.0,
                },
                theta: None,
                error: Some(e.to_string()),
                forgotten,
            },
        };
        let mut delivered = false;
        for (outbox, through_k) in outboxes.iter().zip(fit_through) {
            delivered |= outbox.send(FitDone { through_k, ..done.clone() }).is_ok();
        }
        if !delivered {
            return;
        }
    }
}

/// A copy of `data` with twice the capacity, at most `max_rows` (the dataset never reallocates
/// by itself).
fn grown(data: &Dataset, max_rows: usize) -> Dataset {
    let capacity = data.capacity().saturating_mul(2).max(64).min(max_rows).max(data.len());
    let mut bigger = Dataset::with_capacity(data.n_s(), data.m(), capacity);
    for t in 0..data.len() {
        bigger.push_kind(data.s(t), data.u(t), data.value(t), data.kind(t)).expect("same dimensions, finite");
    }
    bigger
}

#[cfg(test)]
mod tests {
    use super::*;
    use learner::{Policy, SolverSettings};
    use model::ConstraintSpec;
    use std::sync::mpsc;

    const N_S: usize = 6;

    fn constraints() -> LearnerConstraints {
        ConstraintSpec::input_box(&[-100.0], &[100.0]).compile(Some(1), N_S).unwrap()
    }

    /// An in-class expert: the learner's policy for θ_su = gains (θ_uu = 1), u = −gains·s inside the box.
    fn expert(gains: [f64; N_S]) -> Box<Policy> {
        let su: Vec<Vec<f64>> = gains.iter().map(|&g| vec![g]).collect();
        let mut p = Box::new(Policy::new(constraints(), SolverSettings::default()));
        p.set_theta(&Theta::new(&su, &[vec![1.0]]).unwrap()).unwrap();
        p
    }

    /// Features that visit every direction: a deterministic, irregular sequence.
    fn features(k: usize) -> [f64; N_S] {
        core::array::from_fn(|i| ((k * (i + 3)) as f64 * 0.37 + i as f64).sin())
    }

    /// Sends `count` samples of `policy` from sample `first` on.
    fn send(inbox: &mpsc::Sender<ToLearner>, policy: &mut Policy, first: usize, count: usize) {
        let mut u = [0.0];
        for k in first..first + count {
            let s = features(k);
            assert!(policy.evaluate(&s, &mut u).status.is_optimal());
            inbox
                .send(ToLearner::Sample { s: s.to_vec(), u: u.to_vec(), value: f64::NAN, kind: SampleKind::EXPERT })
                .unwrap();
        }
    }

    /// The learning thread of the inverse fit on `inbox`, keeping at most `max_rows`.
    fn spawn_learning(
        inbox: mpsc::Receiver<ToLearner>,
        outboxes: Vec<mpsc::Sender<FitDone>>,
        max_rows: usize,
    ) -> std::thread::JoinHandle<()> {
        let options = InverseOptions::default();
        std::thread::spawn(move || {
            learning_loop(BatchMethod::Inverse, constraints(), N_S, 1, 16, max_rows, options, inbox, outboxes)
        })
    }

    /// Runs the learning thread over `phases` (expert, samples), then one fit.
    fn fit_after(phases: &mut [(&mut Policy, usize)], max_rows: usize) -> FitDone {
        let (to_learner, inbox) = mpsc::channel();
        let (outbox, fits) = mpsc::channel();
        let thread = spawn_learning(inbox, vec![outbox], max_rows);
        let mut k = 0;
        for (policy, count) in phases.iter_mut() {
            send(&to_learner, policy, k, *count);
            k += *count;
        }
        to_learner.send(ToLearner::Fit { rig: 0, through_k: k as u64 - 1 }).unwrap();
        let done = fits.recv_timeout(std::time::Duration::from_secs(60)).expect("a fit");
        drop(to_learner);
        thread.join().unwrap();
        done
    }

    /// The largest |u_θ(s) − u_expert(s)| over fresh features.
    fn policy_error(theta: &Theta, expert: &mut Policy) -> f64 {
        let mut learned = Box::new(Policy::new(constraints(), SolverSettings::default()));
        learned.set_theta(theta).unwrap();
        let (mut a, mut b) = ([0.0], [0.0]);
        (10_000..10_200)
            .map(|k| {
                let s = features(k);
                learned.evaluate(&s, &mut a);
                expert.evaluate(&s, &mut b);
                (a[0] - b[0]).abs()
            })
            .fold(0.0, f64::max)
    }

    const OLD: [f64; N_S] = [0.5, -1.0, 2.0, 0.3, 0.0, -0.7];
    const NEW: [f64; N_S] = [1.5, 0.4, -1.0, 0.9, 0.6, 0.2];

    #[test]
    fn in_a_pool_one_fit_on_every_rigs_samples_reaches_every_rig_each_told_which_of_its_requests_it_answers() {
        let (to_learner, inbox) = mpsc::channel();
        let (outboxes, fits): (Vec<_>, Vec<_>) = (0..3).map(|_| mpsc::channel()).unzip();
        let mut old = expert(OLD);
        // Rig 0 sends samples 0..40 and asks through its k = 39, rig 1 samples 40..80 and asks
        // through its own k = 7; rig 2 sends nothing and asks nothing. All queued before the
        // thread starts, so they are taken together.
        send(&to_learner, &mut old, 0, 40);
        send(&to_learner, &mut old, 40, 40);
        to_learner.send(ToLearner::Fit { rig: 0, through_k: 39 }).unwrap();
        to_learner.send(ToLearner::Fit { rig: 1, through_k: 7 }).unwrap();
        let thread = spawn_learning(inbox, outboxes, 1000);
        let wait = std::time::Duration::from_secs(60);
        let done: Vec<FitDone> = fits.iter().map(|rx| rx.recv_timeout(wait).expect("a fit")).collect();
        drop(to_learner);
        thread.join().unwrap();
        assert_eq!(done.iter().map(|d| d.through_k).collect::<Vec<_>>(), vec![Some(39), Some(7), None]);
        for d in &done {
            assert_eq!(d.report.samples, 80, "one dataset of both rigs' samples");
            assert!(policy_error(d.theta.as_ref().unwrap(), &mut old) < 1e-5);
        }
        assert!(fits.iter().all(|rx| rx.try_recv().is_err()), "one fit, not one per request");
    }

    #[test]
    fn the_dataset_keeps_at_most_max_rows_and_counts_what_it_forgot() {
        let mut old = expert(OLD);
        let done = fit_after(&mut [(&mut old, 250)], 100);
        assert_eq!(done.report.samples, 100, "the fit ran on the window");
        assert_eq!(done.forgotten, 150);
        assert!(policy_error(done.theta.as_ref().unwrap(), &mut old) < 1e-5);
    }

    #[test]
    fn a_window_follows_an_expert_that_changed_where_the_whole_history_cannot() {
        let (mut old, mut new) = (expert(OLD), expert(NEW));
        let window = fit_after(&mut [(&mut old, 300), (&mut new, 150)], 100);
        assert_eq!(window.forgotten, 350);
        let recent = policy_error(window.theta.as_ref().unwrap(), &mut new);
        assert!(recent < 1e-5, "the window holds only the new expert's samples: error {recent:e}");

        let (mut old, mut new) = (expert(OLD), expert(NEW));
        let all = fit_after(&mut [(&mut old, 300), (&mut new, 150)], 10_000);
        assert_eq!((all.report.samples, all.forgotten), (450, 0));
        let mixed = policy_error(all.theta.as_ref().unwrap(), &mut new);
        assert!(mixed > 0.1, "the whole history mixes two experts: error {mixed:e}");
    }
}

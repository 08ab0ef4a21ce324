//! The learning thread of `trainer run`: it owns the dataset and the batch fits (LMI (17) or
//! regression (14)), receives new samples and fit requests over a channel, and sends back each
//! fitted θ. The IPC thread never waits on it in realtime; in lockstep it waits for the answer
//! to the fit it requested at sample k before acknowledging k.

use crate::dataset::Dataset;
use crate::fit::FitReport;
use crate::lmi::{fit_inverse, LmiSettings};
use crate::regression::{fit_regression, RegressionSettings};
use shared::{LearnerConstraints, Theta};
use std::sync::mpsc::{Receiver, Sender};

/// The batch method the learning thread runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchMethod {
    /// The LMI (17) on the expert samples.
    Inverse,
    /// Least squares on J(s, u) (14), expert and applied-action samples.
    Regression,
}

/// A message from the IPC thread to the learning thread.
#[derive(Debug, Clone)]
pub enum ToLearner {
    /// A new sample: features ŝ, an input, its cost J(ŝ, u) (NaN when unknown), and whether the
    /// input is the expert's.
    Sample {
        /// ŝ (n_s entries).
        s: Vec<f64>,
        /// The input (m entries).
        u: Vec<f64>,
        /// J(ŝ, u), or NaN.
        value: f64,
        /// Whether u is u^et.
        expert: bool,
    },
    /// Fit on every sample received so far; they are the data up to sample `through_k`.
    Fit {
        /// The last sample index whose data went in.
        through_k: u64,
    },
}

/// A finished fit.
#[derive(Debug, Clone)]
pub struct FitDone {
    /// The last sample index whose data went into the fit.
    pub through_k: u64,
    /// The fit's report (status, objective, solve time, samples).
    pub report: FitReport,
    /// θ when solved.
    pub theta: Option<Theta>,
    /// Why the fit could not be attempted (no data, …), when it could not.
    pub error: Option<String>,
}

/// Runs the learning thread until the sender is dropped. Fit requests that queue up while a
/// fit runs are coalesced into one fit on all the data received (the newest `through_k`).
/// `max_iter` overrides the solvers' interior-point iteration bound.
///
/// A fit that fails (clarabel's iteration limit, a numerical failure, no usable data) is sent
/// back as a [`FitDone`] without θ and with the status and reason: the IPC thread keeps the θ
/// in use, counts it and goes on; the next fit runs on all the data, failed fits' included.
#[allow(clippy::too_many_arguments)]
pub fn learning_loop(
    method: BatchMethod,
    constraints: LearnerConstraints,
    n_s: usize,
    m: usize,
    initial_capacity: usize,
    max_iter: Option<u32>,
    inbox: Receiver<ToLearner>,
    outbox: Sender<FitDone>,
) {
    let mut data = Dataset::with_capacity(n_s, m, initial_capacity.max(64));
    let mut lmi = LmiSettings::default();
    let mut regression = RegressionSettings::default();
    if let Some(limit) = max_iter {
        lmi.max_iter = limit;
        regression.max_iter = limit;
    }
    while let Ok(first) = inbox.recv() {
        // Take everything that is queued: samples in order, and the newest fit request.
        let mut fit_through: Option<u64> = None;
        let mut next = Some(first);
        while let Some(msg) = next.take() {
            match msg {
                ToLearner::Sample { s, u, value, expert } => {
                    if data.len() == data.capacity() {
                        data = grown(&data);
                    }
                    if let Err(e) = data.push_sample(&s, &u, value, expert) {
                        log::warn!("learning thread: sample refused: {e}");
                    }
                }
                ToLearner::Fit { through_k } => fit_through = Some(fit_through.map_or(through_k, |k| k.max(through_k))),
            }
            next = inbox.try_recv().ok();
        }
        let Some(through_k) = fit_through else { continue };
        let result = match method {
            BatchMethod::Inverse => fit_inverse(&data, &constraints, &lmi),
            BatchMethod::Regression => fit_regression(&data, &regression),
        };
        let done = match result {
            Ok(r) => FitDone { through_k, report: r.report, theta: r.theta, error: None },
            Err(e) => FitDone {
                through_k,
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
            },
        };
        if outbox.send(done).is_err() {
            return;
        }
    }
}

/// A copy of `data` with twice the capacity (the dataset never reallocates by itself).
fn grown(data: &Dataset) -> Dataset {
    let mut bigger = Dataset::with_capacity(data.n_s(), data.m(), (data.capacity() * 2).max(64));
    for t in 0..data.len() {
        bigger.push_sample(data.s(t), data.u(t), data.value(t), data.is_expert(t)).expect("same dimensions, finite");
    }
    bigger
}

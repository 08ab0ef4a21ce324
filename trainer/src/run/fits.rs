//! The fits of `trainer run`, seen from the IPC thread: the online learner it steps itself, or
//! the learning thread it sends samples and fit requests to and takes fitted θs from; and what
//! becomes of each fit (published, discarded after t_cut, failed), for the report.
//!
//! In a pool (`trainer run --pool`) every rig's IPC thread holds a [`Learner`] that shares the
//! one learner: the online learner behind a mutex (a step is microseconds; the rigs take turns),
//! or the one learning thread, whose every fit each rig publishes to its own rig.

use super::learning::{FitDone, ToLearner};
use super::report::FitsReport;
use super::signal_name;
use super::theta_out::ThetaOut;
use crate::online::OnlineLearner;
use ipc::termination_signal;
use model::config::RunMode;
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What became of one finished fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum FitOutcome {
    /// Its θ was published (or its publication failed, counted by the publisher).
    Published,
    /// It finished after t_cut: θ is frozen, its θ was dropped.
    DiscardedAfterTCut,
    /// It gave no θ: the θ in use stays, the next scheduled fit tries again on more data.
    Failed,
}

/// What a refit point did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum RefitOutcome {
    /// No fit is due at this sample.
    NotDue,
    /// The online learner's θ was published.
    Online,
    /// Lockstep: the fit through this sample finished (the last of those taken while waiting).
    Finished(FitOutcome),
    /// Realtime: the fit was requested; its θ is published when it comes back.
    Requested,
    /// Realtime: a fit is running; this request is merged into the next one.
    Merged,
    /// The learning thread is gone: no more fits.
    NoLearner,
    /// A termination signal came while lockstep waited for the fit.
    Stopped(String),
}

/// Fit bookkeeping for the report.
#[derive(Debug, Default)]
pub(super) struct FitStats {
    count: u64,
    failed: u64,
    discarded_after_t_cut: u64,
    from_pool: u64,
    last: Option<crate::FitReport>,
    /// The last failed fit: its sample, status and reason (kept after later successes).
    last_error: Option<String>,
    /// Dataset rows forgotten (the window's oldest) when the last fit ran.
    pub(super) forgotten: u64,
}

impl FitStats {
    /// Counts an online θ published as a fit.
    pub(super) fn count_online(&mut self) {
        self.count += 1;
    }

    /// Counts a finished fit and publishes its θ, unless `frozen` (past t_cut).
    pub(super) fn finished(&mut self, done: FitDone, theta_out: &mut ThetaOut, frozen: bool) -> FitOutcome {
        self.count += 1;
        self.from_pool += u64::from(done.through_k.is_none());
        self.last = Some(done.report);
        self.forgotten = done.forgotten;
        match (done.theta, frozen) {
            (Some(_), true) => {
                self.discarded_after_t_cut += 1;
                log::info!("fit {} finished after t_cut: discarded (theta frozen)", Through(done.through_k));
                FitOutcome::DiscardedAfterTCut
            }
            (Some(theta), false) => {
                theta_out.publish(&theta, done.through_k);
                FitOutcome::Published
            }
            (None, _) => {
                self.failed += 1;
                let reason = format!(
                    "fit {} gave no theta: status {}{}",
                    Through(done.through_k),
                    done.report.status,
                    done.error.as_deref().map(|e| format!(" ({e})")).unwrap_or_default()
                );
                log::warn!("{reason}; keeping theta version {}", theta_out.current());
                self.last_error = Some(reason);
                FitOutcome::Failed
            }
        }
    }

    /// The report's `fits`.
    pub(super) fn report(&self) -> FitsReport {
        FitsReport {
            count: self.count,
            failed: self.failed,
            discarded_after_t_cut: self.discarded_after_t_cut,
            from_pool: self.from_pool,
            last_status: self.last.map(|r| r.status.as_str().to_string()),
            last_objective: self.last.map(|r| r.objective).filter(|v| v.is_finite()),
            last_solve_time: self.last.map(|r| r.solve_time),
            last_samples: self.last.map(|r| r.samples),
            last_error: self.last_error.clone(),
        }
    }
}

/// Which of a rig's samples a fit went through, for the log: another rig's fit in a pool.
struct Through(Option<u64>);

impl std::fmt::Display for Through {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 {
            Some(k) => write!(f, "through k = {k}"),
            None => write!(f, "of another rig of the pool"),
        }
    }
}

/// One rig's ends of the learning thread, and the fit it asked for that is running.
pub(super) struct Batch {
    /// This rig's index in the pool (0 alone): its fit requests carry it.
    rig: usize,
    pub(super) to_learner: Sender<ToLearner>,
    fits_rx: Receiver<FitDone>,
    in_flight: bool,
    /// Realtime: a fit requested while one ran, through this sample.
    pending: Option<u64>,
    died: bool,
}

/// The online learner, shared by the rigs of a pool (alone: one rig, a lock nobody contends).
#[derive(Clone)]
pub(super) struct SharedOnline(Arc<Mutex<OnlineLearner>>);

impl SharedOnline {
    pub(super) fn new(learner: OnlineLearner) -> SharedOnline {
        SharedOnline(Arc::new(Mutex::new(learner)))
    }

    /// The learner, for one step or one θ. A rig's thread that panics ends the run (the other
    /// rigs are asked to stop); until they see that, they go on with the learner as the panic
    /// left it rather than panic too.
    pub(super) fn lock(&self) -> MutexGuard<'_, OnlineLearner> {
        self.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

/// Who learns.
pub(super) enum Learner {
    /// The online update, on the IPC thread (a few microseconds a step).
    Online(SharedOnline),
    /// The batch fits (LMI or regression) on the learning thread.
    Batch(Batch),
}

/// The learning thread itself, held by whoever starts and ends the run (not by a rig: in a
/// pool it outlives the first rig to stop). It ends when every rig's [`Batch`] is dropped.
pub(super) struct LearningThread(JoinHandle<()>);

impl LearningThread {
    pub(super) fn new(thread: JoinHandle<()>) -> LearningThread {
        LearningThread(thread)
    }

    /// Waits for the thread, once every rig's ends are dropped: a fit in progress cannot be
    /// interrupted, so it gets a moment, then is left to the exit.
    pub(super) fn shut_down(self) {
        let deadline = Instant::now() + Duration::from_secs(2);
        while !self.0.is_finished() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        if self.0.is_finished() {
            let _ = self.0.join();
        }
    }
}

impl Batch {
    /// Rig `rig`'s ends of a started learning thread.
    pub(super) fn new(rig: usize, to_learner: Sender<ToLearner>, fits_rx: Receiver<FitDone>) -> Batch {
        Batch { rig, to_learner, fits_rx, in_flight: false, pending: None, died: false }
    }

    fn request(&self, through_k: u64) -> bool {
        self.to_learner.send(ToLearner::Fit { rig: self.rig, through_k }).is_ok()
    }

    /// Takes the fits that finished in the background (realtime; in lockstep the refit waits
    /// for them) and requests the one merged meanwhile, unless past t_cut (`frozen`).
    pub(super) fn collect(&mut self, fits: &mut FitStats, theta_out: &mut ThetaOut, frozen: bool) {
        loop {
            match self.fits_rx.try_recv() {
                Ok(done) => {
                    // Another rig's fit does not answer this rig's request.
                    let answers_ours = done.through_k.is_some();
                    fits.finished(done, theta_out, frozen);
                    if answers_ours {
                        self.in_flight = false;
                        if let Some(k) = self.pending.take() {
                            if !frozen && self.request(k) {
                                self.in_flight = true;
                            }
                        }
                    }
                }
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => {
                    if !self.died {
                        self.died = true;
                        log::error!("the learning thread ended unexpectedly; no more fits");
                    }
                    break;
                }
            }
        }
    }

    /// t_cut: a fit merged for later is not requested.
    pub(super) fn forget_pending(&mut self) {
        self.pending = None;
    }

    /// A fit through sample k: lockstep waits for it (so θ_k is published before the ack for
    /// k, the paper's semantics); realtime requests it, or merges it into the next request.
    pub(super) fn refit(
        &mut self,
        k: u64,
        mode: RunMode,
        fits: &mut FitStats,
        theta_out: &mut ThetaOut,
    ) -> RefitOutcome {
        if self.died {
            return RefitOutcome::NoLearner;
        }
        match mode {
            RunMode::Lockstep => {
                if !self.request(k) {
                    self.died = true;
                    return RefitOutcome::NoLearner;
                }
                self.wait_for_fit(k, fits, theta_out)
            }
            RunMode::Realtime if self.in_flight => {
                self.pending = Some(k);
                RefitOutcome::Merged
            }
            RunMode::Realtime => {
                if self.request(k) {
                    self.in_flight = true;
                }
                RefitOutcome::Requested
            }
        }
    }

    /// Lockstep: takes finished fits until the one through k, keeping the θ publisher's
    /// late subscribers served meanwhile; a termination signal ends the wait. Fits the other
    /// rigs of a pool asked for are published as they come.
    fn wait_for_fit(&mut self, k: u64, fits: &mut FitStats, theta_out: &mut ThetaOut) -> RefitOutcome {
        loop {
            match self.fits_rx.recv_timeout(Duration::from_millis(100)) {
                Ok(done) => {
                    let through = done.through_k;
                    let outcome = fits.finished(done, theta_out, false);
                    if through.is_some_and(|t| t >= k) {
                        return RefitOutcome::Finished(outcome);
                    }
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if let Some(signal) = termination_signal() {
                        return RefitOutcome::Stopped(signal_name(signal));
                    }
                    if let Err(e) = theta_out.publisher.update_connections() {
                        log::warn!("theta update_connections: {e}");
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    self.died = true;
                    log::error!("the learning thread ended unexpectedly; no more fits");
                    return RefitOutcome::NoLearner;
                }
            }
        }
    }
}

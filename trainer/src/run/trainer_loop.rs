//! The IPC thread's loop of `trainer run`, as named steps: between states (θ topic, late
//! subscribers, finished fits, actions), receive a state, process it (the expert's advice, the
//! controller's action, t_cut, the sample, the refit), send the acknowledgement, record the row.
//! Each step returns what it did as a value.

use super::actions::{Actions, SeenAction};
use super::advice_noise::AdviceNoise;
use super::fits::{FitStats, Learner, RefitOutcome};
use super::learning::ToLearner;
use super::report::{DatasetReport, ErrorStats, InvalidCounts, LatencySummary, LogRow, LogWriter, TrainerReport};
use super::states::{Received, States};
use super::theta_out::ThetaOut;
use super::{refit_due, signal_name, UPDATE_CONNECTIONS_EVERY};
use crate::dataset::SampleKind;
use crate::ExpertMpc;
use ipc::{messages::expert_flags, messages::Continuity, messages::ExpertMsg, messages::StateMsg};
use ipc::{termination_signal, Publisher};
use learner::limits::MAX_INPUTS;
use model::target::Target;
use model::{config::LearnMethod, config::RunMode};
use std::time::Instant;
use support::stats::LatencyRecorder;

/// The run's settings, fixed at start.
pub(super) struct Settings {
    pub(super) namespace: String,
    /// The other rigs' namespaces whose samples share this rig's dataset (empty alone).
    pub(super) pooled_with: Vec<String>,
    pub(super) mode: RunMode,
    pub(super) method: LearnMethod,
    pub(super) t_cut: Option<f64>,
    pub(super) refit_every: usize,
    pub(super) refit_growth: f64,
    pub(super) max_samples: usize,
    /// Ts, s.
    pub(super) ts: f64,
    /// Inputs.
    pub(super) m: usize,
    /// The learner horizon H: a sample's decision is the first H inputs of the expert's plan.
    pub(super) horizon: usize,
    pub(super) realtime_setup: Vec<support::rt::RtStep>,
    /// `expert.action_noise_std` and its seed.
    pub(super) action_noise_std: f64,
    pub(super) action_noise_seed: u64,
}

/// The counters of the report.
#[derive(Debug, Default)]
struct Counts {
    states_received: u64,
    samples: u64,
    samples_beyond_horizon: u64,
    applied_action_rows: u64,
    expert_solves: u64,
    expert_failures: u64,
    skipped_states: u64,
    plant_restarts: u64,
}

/// The expert's advice u^et_k for one state (in [`TrainerLoop::u_et`] when solved).
#[derive(Debug, Clone, Copy)]
enum Advice {
    /// Solved, with its cost J(ŝ_k, u^et_k).
    Solved { value: f64 },
    /// Not solved (no steady state for r, or the MPC did not solve): no advice, no sample.
    Failed,
}

/// What the sample step did with a state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SampleOutcome {
    /// Learnt from (online step, or sent to the learning thread).
    Learnt,
    /// The expert gave no advice.
    NoAdvice,
    /// At or after t_cut: θ is frozen.
    AfterTCut,
}

/// One processed state, for the acknowledgement and the row.
struct Processed {
    k: u64,
    t: f64,
    advice: Advice,
    solve_ns: u64,
    action: Option<SeenAction>,
}

/// The IPC thread's state.
pub(super) struct TrainerLoop {
    settings: Settings,
    mpc: ExpertMpc,
    states: States,
    actions: Actions,
    expert_pub: Publisher<ExpertMsg>,
    theta_out: ThetaOut,
    learner: Learner,
    invalid: InvalidCounts,
    /// ŝ_k and u^et_k (the MPC's, noiseless).
    s: Vec<f64>,
    u_et: Vec<f64>,
    /// The expert's plan of state k (N·m), whose first H inputs a sample holds at H > 1.
    plan: Vec<f64>,
    /// The advice: u^et_k, or with `expert.action_noise_std` the noisy one; sent to the plant
    /// and learnt from. At H > 1 the (noisy) first H inputs of the plan.
    advice: Vec<f64>,
    noise: Option<AdviceNoise>,
    /// u_r of the current state, by the target calculation plant_sim's x_r came from.
    u_r: Vec<f64>,
    target: Target,
    /// Scratch: the tracked outputs' setpoints of the state, and the x_r the target recomputes.
    setpoints: Vec<f64>,
    x_r: Vec<f64>,
    /// Last: the ports above belong to it (kept, never read).
    _node: ipc::IpcNode,
    fits: FitStats,
    counts: Counts,
    since_fit: usize,
    t_cut_k: Option<u64>,
    last_connections: Instant,
    expert_ns: LatencyRecorder,
    err_before: ErrorStats,
    err_after: ErrorStats,
    /// The CSV log, when asked for.
    log: Option<LogWriter>,
}

impl TrainerLoop {
    /// The loop over the opened ports, before its first state.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        settings: Settings,
        target: Target,
        mpc: ExpertMpc,
        states: States,
        actions: Actions,
        expert_pub: Publisher<ExpertMsg>,
        theta_out: ThetaOut,
        learner: Learner,
        invalid: InvalidCounts,
        node: ipc::IpcNode,
        n_s: usize,
        log: Option<LogWriter>,
    ) -> TrainerLoop {
        let m = settings.m;
        let plan = vec![0.0; mpc.problem().horizon * m];
        let n = mpc.problem().n();
        let (std, seed) = (settings.action_noise_std, settings.action_noise_seed);
        let noise = AdviceNoise::new(std, seed, &mpc.problem().u_min, &mpc.problem().u_max);
        let advice = vec![0.0; settings.horizon * m];
        TrainerLoop {
            settings,
            mpc,
            states,
            actions,
            expert_pub,
            theta_out,
            learner,
            invalid,
            s: vec![0.0; n_s],
            u_et: vec![0.0; m],
            plan,
            advice,
            noise,
            u_r: vec![0.0; m],
            setpoints: vec![0.0; target.tracked().len()],
            x_r: vec![0.0; n],
            target,
            _node: node,
            fits: FitStats::default(),
            counts: Counts::default(),
            since_fit: 0,
            t_cut_k: None,
            last_connections: Instant::now(),
            expert_ns: LatencyRecorder::new(),
            err_before: ErrorStats::default(),
            err_after: ErrorStats::default(),
            log,
        }
    }

    /// Runs until a termination signal or the state listener stops; returns what stopped it.
    pub(super) fn run(&mut self) -> String {
        loop {
            if let Some(stop) = self.between_states() {
                return stop;
            }
            let state = match self.receive() {
                Received::State(state, _) => state,
                Received::Again => continue,
                Received::Stop(stop) => return stop,
            };
            let processed = match self.process(&state) {
                Ok(processed) => processed,
                Err(stop) => return stop,
            };
            let theta_now = self.send(&processed);
            self.record(&processed, theta_now);
        }
    }

    /// Between states: θs pushed by others, the θ and expert publishers' late subscribers, finished
    /// background fits, the controller's actions. A termination signal ends the run.
    fn between_states(&mut self) -> Option<String> {
        self.theta_out.observe();
        if let Some(signal) = termination_signal() {
            return Some(signal_name(signal));
        }
        if self.last_connections.elapsed() >= UPDATE_CONNECTIONS_EVERY {
            if let Err(e) = self.theta_out.publisher.update_connections() {
                log::warn!("theta update_connections: {e}");
            }
            // The last answer too: a reader that connected after it was sent (a restarted
            // bridge to the rig) gets it, and a plant waiting on it in lockstep goes on.
            if let Err(e) = self.expert_pub.update_connections() {
                log::warn!("expert update_connections: {e}");
            }
            self.last_connections = Instant::now();
        }
        if let Learner::Batch(batch) = &mut self.learner {
            batch.collect(&mut self.fits, &mut self.theta_out, self.t_cut_k.is_some());
        }
        self.actions.drain(&mut self.invalid, &mut self.theta_out.in_use);
        None
    }

    /// The next state, counted; a new plant session restarts the acknowledgements' session.
    fn receive(&mut self) -> Received {
        let received = self.states.receive(&mut self.invalid);
        if let Received::State(state, continuity) = &received {
            match continuity {
                Continuity::Gap { missed } => {
                    self.counts.skipped_states = self.counts.skipped_states.saturating_add(*missed)
                }
                Continuity::NewSession => {
                    self.counts.plant_restarts += 1;
                    // Our acks echo the plant's k, which starts at 0 again.
                    self.expert_pub.restart_session();
                    log::info!("the plant restarted (new session) at k = {}", state.k());
                }
                Continuity::First | Continuity::Next => {}
            }
            self.counts.states_received += 1;
        }
        received
    }

    /// The state's steps: the expert's advice, the controller's action, t_cut, the sample and
    /// the refit. Err: a termination signal came while lockstep waited for a fit.
    fn process(&mut self, state: &StateMsg) -> Result<Processed, String> {
        let (k, t) = (state.k(), state.sim_time);
        learner::features::write_features(state.x(), state.x_r(), &mut self.s);
        let (advice, solve_ns) = self.advise(state);
        let wait = self.settings.mode == RunMode::Lockstep;
        let action = self.actions.of_state(k, wait, &mut self.invalid, &mut self.theta_out.in_use);
        self.check_t_cut(k, t);
        if self.sample(state, advice, action) == SampleOutcome::Learnt {
            if let RefitOutcome::Stopped(stop) = self.refit(k, t) {
                return Err(stop);
            }
        }
        Ok(Processed { k, t, advice, solve_ns, action })
    }

    /// u_r of the state: the target calculation of plant_sim's x_r, from the same state and
    /// setpoints (the tracked outputs' entries of r).
    fn input_target(&mut self, state: &StateMsg) {
        let r = state.r();
        for (out, &o) in self.setpoints.iter_mut().zip(self.target.tracked()) {
            *out = r.get(o).copied().unwrap_or(0.0);
        }
        self.target.compute(state.x(), &self.setpoints, &mut self.x_r, &mut self.u_r);
    }

    /// The expert MPC (20) for u^et_k, its solve timed.
    fn advise(&mut self, state: &StateMsg) -> (Advice, u64) {
        let (k, x, x_r) = (state.k(), state.x(), state.x_r());
        self.input_target(state);
        let started = Instant::now();
        let rep = self.mpc.solve(x, x_r, &self.u_r, &mut self.u_et);
        let solve_ns = u64::try_from(started.elapsed().as_nanos()).unwrap_or(u64::MAX);
        let advice = if rep.outcome.is_solved() {
            self.form_advice();
            Advice::Solved { value: rep.value }
        } else {
            log::warn!("k = {k}: the expert MPC did not solve: {}", rep.outcome);
            Advice::Failed
        };
        self.counts.expert_solves += 1;
        self.expert_ns.record(solve_ns);
        if matches!(advice, Advice::Failed) {
            self.counts.expert_failures += 1;
        }
        (advice, solve_ns)
    }

    /// The advice from the solved MPC: its first input (its plan's first H inputs at H > 1),
    /// with the expert's noise when it has some. Drawn for every solved state, learnt from or
    /// not, so the noise sequence depends on the seed alone.
    fn form_advice(&mut self) {
        let (m, h) = (self.settings.m, self.settings.horizon);
        let exact = if h > 1 {
            self.mpc.plan_into(&mut self.plan);
            &self.plan[..h * m]
        } else {
            &self.u_et[..]
        };
        match &mut self.noise {
            Some(noise) => noise.apply(exact, &mut self.advice),
            None => self.advice.copy_from_slice(exact),
        }
    }

    /// From the first sample with t ≥ t_cut on, θ is frozen.
    fn check_t_cut(&mut self, k: u64, t: f64) {
        let Some(cut) = self.settings.t_cut else { return };
        if t >= cut && self.t_cut_k.is_none() {
            self.t_cut_k = Some(k);
            if let Learner::Batch(batch) = &mut self.learner {
                batch.forget_pending();
            }
            log::info!(
                "t_cut = {cut} s reached at k = {k}: no more samples, theta frozen at version {:?}",
                self.theta_out.last
            );
        }
    }

    /// The sample (ŝ_k, u^et_k, J): an online step, or rows for the learning thread (the
    /// regression also gets the controller's applied action with its cost). At a learner
    /// horizon H > 1 the sample's decision is the first H inputs of the expert's plan, marked
    /// when the plan has an active constraint after them.
    fn sample(&mut self, state: &StateMsg, advice: Advice, action: Option<SeenAction>) -> SampleOutcome {
        let Advice::Solved { value } = advice else { return SampleOutcome::NoAdvice };
        if self.t_cut_k.is_some() {
            return SampleOutcome::AfterTCut;
        }
        // The regression's value is the cost of the input advised: with noise, not the MPC's.
        let value = if self.noise.is_some() && self.settings.method == LearnMethod::Regression {
            let j = self.mpc.cost_with_first_input(state.x(), &self.advice, state.x_r(), &self.u_r);
            if !j.outcome.is_solved() {
                return SampleOutcome::NoAdvice;
            }
            j.value
        } else {
            value
        };
        self.counts.samples += 1;
        self.since_fit += 1;
        let (m, h) = (self.settings.m, self.settings.horizon);
        // Outside the class at this H: no H-step quadratic reproduces that plan.
        let beyond_horizon = h > 1 && self.mpc.active_beyond(h);
        self.counts.samples_beyond_horizon += u64::from(beyond_horizon);
        match &mut self.learner {
            Learner::Online(learner) => {
                if !beyond_horizon {
                    learner.lock().step(&self.s, &self.advice);
                }
            }
            Learner::Batch(batch) => {
                let (s, u, kind) = (self.s.clone(), self.advice.clone(), SampleKind::Expert { beyond_horizon });
                let _ = batch.to_learner.send(ToLearner::Sample { s, u, value, kind });
                if self.settings.method == LearnMethod::Regression {
                    // u_r is the state's, from advise.
                    if let Some(a) = action {
                        let j = self.mpc.cost_with_first_input(state.x(), &a.u[..m], state.x_r(), &self.u_r);
                        if j.outcome.is_solved() {
                            self.counts.applied_action_rows += 1;
                            let applied = ToLearner::Sample {
                                s: self.s.clone(),
                                u: a.u[..m].to_vec(),
                                value: j.value,
                                kind: SampleKind::Applied,
                            };
                            let _ = batch.to_learner.send(applied);
                        }
                    }
                }
            }
        }
        SampleOutcome::Learnt
    }

    /// A refit on the schedule, and at the last sample before t_cut; None when none is due.
    fn refit(&mut self, k: u64, t: f64) -> RefitOutcome {
        let (ts, every, growth) = (self.settings.ts, self.settings.refit_every, self.settings.refit_growth);
        let last_before_cut = self.settings.t_cut.is_some_and(|cut| t + ts >= cut - 1e-9 * cut.abs().max(1.0));
        if !(refit_due(self.since_fit, self.counts.samples, every, growth) || last_before_cut) {
            return RefitOutcome::NotDue;
        }
        self.since_fit = 0;
        match &mut self.learner {
            Learner::Online(learner) => {
                let theta = *learner.lock().theta();
                self.fits.count_online();
                self.theta_out.publish(&theta, Some(k));
                RefitOutcome::Online
            }
            Learner::Batch(batch) => batch.refit(k, self.settings.mode, &mut self.fits, &mut self.theta_out),
        }
    }

    /// The acknowledgement of k: u^et_k when solved, the θ version published, and whether θ_k
    /// was published before it. Returns that θ version.
    fn send(&mut self, p: &Processed) -> u64 {
        let theta_now = self.theta_out.current();
        let theta_k_published = self.t_cut_k.is_none() && self.theta_out.trained_through == Some(p.k);
        let solved = matches!(p.advice, Advice::Solved { .. });
        let advice = &self.advice[..self.settings.m];
        let sent = self.expert_pub.publish(p.k, |msg| {
            msg.theta_version = theta_now;
            msg.compute_ns = p.solve_ns;
            if solved {
                msg.set_u(advice)?;
            }
            if theta_k_published {
                msg.flags |= expert_flags::THETA_PUBLISHED;
            }
            Ok(())
        });
        if let Err(e) = sent {
            log::warn!("expert message {} not sent: {e}", p.k);
        }
        theta_now
    }

    /// The input error ‖u_learner − u^et‖₂ of k (against the noiseless MPC), and its log row.
    fn record(&mut self, p: &Processed, theta_now: u64) {
        let m = self.settings.m;
        let solved = matches!(p.advice, Advice::Solved { .. });
        let mut row = LogRow {
            k: p.k,
            t: p.t,
            u_expert: [f64::NAN; MAX_INPUTS],
            u_advice: [f64::NAN; MAX_INPUTS],
            u_learner: [f64::NAN; MAX_INPUTS],
            input_error: f64::NAN,
            theta_used: p.action.map(|a| a.theta_version),
            theta_published: theta_now,
            expert_solve_ns: p.solve_ns,
        };
        if solved {
            row.u_expert[..m].copy_from_slice(&self.u_et);
            row.u_advice[..m].copy_from_slice(&self.advice[..m]);
        }
        if let Some(a) = p.action {
            row.u_learner[..m].copy_from_slice(&a.u[..m]);
            if solved {
                let e = (0..m).map(|i| (a.u[i] - self.u_et[i]).powi(2)).sum::<f64>().sqrt();
                row.input_error = e;
                if self.t_cut_k.is_some() {
                    self.err_after.add(e);
                } else {
                    self.err_before.add(e);
                }
            }
        }
        if let Some(log) = &mut self.log {
            log.push(&row);
        }
    }

    /// The last θ published, with its version.
    pub(super) fn latest_theta(&self) -> Option<(u64, learner::Theta)> {
        self.theta_out.latest.as_ref().map(|(v, theta)| (*v, **theta))
    }

    /// The report and the log, to be put in place; drops this rig's ends of the learner.
    pub(super) fn finish(self, stop: String) -> (TrainerReport, Option<LogWriter>) {
        let (c, s) = (&self.counts, &self.settings);
        let report = TrainerReport {
            namespace: s.namespace.clone(),
            pooled_with: s.pooled_with.clone(),
            mode: s.mode,
            method: s.method,
            action_noise_std: s.action_noise_std,
            action_noise_seed: s.action_noise_seed,
            stop,
            states_received: c.states_received,
            samples: c.samples,
            horizon: s.horizon,
            samples_beyond_horizon: c.samples_beyond_horizon,
            applied_action_rows: c.applied_action_rows,
            expert_solves: c.expert_solves,
            expert_failures: c.expert_failures,
            skipped_states: c.skipped_states,
            plant_restarts: c.plant_restarts,
            actions_matched: self.actions.matched,
            actions_missing: self.actions.missing,
            fits: self.fits.report(),
            dataset: DatasetReport { max_samples: s.max_samples, forgotten_at_last_fit: self.fits.forgotten },
            theta_versions: self.theta_out.versions(),
            t_cut: s.t_cut,
            t_cut_k: self.t_cut_k,
            invalid_messages: self.invalid.clone(),
            expert_solve_ns: LatencySummary::of(&self.expert_ns),
            input_error: self.err_before.summary(),
            input_error_after_t_cut: self.err_after.summary(),
            realtime_setup: s.realtime_setup.clone(),
        };
        (report, self.log)
    }
}

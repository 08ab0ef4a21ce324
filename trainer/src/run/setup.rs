//! The start of `trainer run`: the configuration's model, expert, constraints and initial θ
//! (the [`Plan`], once); per rig the ports and the θ to continue from; the learner they share;
//! per rig the loop. Everything that can be refused is refused here, before the first state,
//! with a message naming the file, field or service.

use super::actions::Actions;
use super::fits::{Batch, Learner, LearningThread, SharedOnline};
use super::learning::{self, BatchMethod, FitDone, ToLearner};
use super::report::{InvalidCounts, LogWriter};
use super::states::States;
use super::theta_out::{read_theta_history, ThetaOut};
use super::trainer_loop::{Settings, TrainerLoop};
use super::{CheckedOptions, RunOptions};
use crate::cli::{check_theta_dims, CliError};
use crate::fit::InverseOptions;
use crate::online::{OnlineLearner, OnlineMethod, OnlineSettings, RecursiveKktSettings};
use crate::{ExpertMpc, ExpertProblem, ExpertSettings};
use ipc::Namespace;
use ipc::{create_node, Publisher, Subscriber, Topic, Waiter};
use ipc::{
    messages::ActionMsg, messages::ExpertMsg, messages::InputDims, messages::SequenceTracker, messages::StateDims,
    messages::StateMsg, messages::ThetaDims, messages::ThetaMsg,
};
use learner::{LearnerConstraints, Theta};
use model::plant::DiscreteModel;
use model::target::Target;
use model::Scenario;
use model::{config::Config, config::LearnLoss, config::LearnMethod, config::RunMode};
use std::path::Path;
use std::sync::{mpsc, Mutex};
use support::ThetaJson;

fn text(e: impl std::fmt::Display) -> CliError {
    CliError(e.to_string())
}

/// What the configuration and the flags give, before any port is opened: one for the run, read
/// by every rig of a pool.
pub(super) struct Plan {
    config: Config,
    model: DiscreteModel,
    origin: String,
    pub(super) checked: CheckedOptions,
    constraints: LearnerConstraints,
    problem: ExpertProblem,
    expert_settings: ExpertSettings,
    initial_theta: Option<Theta>,
    n_s: usize,
    /// The target and expert built to refuse a bad configuration before any port opens, kept
    /// for the first rig to take (the others build their own).
    spare_expert: Mutex<Option<(Target, ExpertMpc)>>,
}

/// The run's plan: everything the configuration and the flags can be refused for, checked
/// once (the first rig's target and expert are built here, so that they are refused here).
pub(super) fn plan(opts: &RunOptions, scenario: Scenario) -> Result<Plan, CliError> {
    let Scenario { config, model, n_s, constraints, origin, .. } = scenario;
    let checked = CheckedOptions::of(&config);
    let problem = ExpertProblem::from_config(&model, &config).map_err(|e| CliError(e.to_string()))?;
    let expert_settings = ExpertSettings {
        solver: config.expert.solver,
        time_limit_s: config.expert.time_budget_ms.map(|ms| ms / 1e3),
        ..ExpertSettings::default()
    };
    let initial_theta = match &opts.theta {
        None => None,
        Some(path) => {
            let theta = Theta::read_json_file(path).map_err(text)?;
            check_theta_dims(&theta, path, n_s, constraints.decision_dim())?;
            Some(theta)
        }
    };
    let mut plan = Plan {
        config,
        model,
        origin,
        checked,
        constraints,
        problem,
        expert_settings,
        initial_theta,
        n_s,
        spare_expert: Mutex::new(None),
    };
    plan.spare_expert = Mutex::new(Some(plan.build_expert()?));
    Ok(plan)
}

impl Plan {
    /// A rig's target calculation and expert MPC (each rig warm-starts its own): the one built
    /// by [`plan`] for the first rig to ask, then new ones.
    fn expert(&self) -> Result<(Target, ExpertMpc), CliError> {
        let spare = self.spare_expert.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take();
        spare.map_or_else(|| self.build_expert(), Ok)
    }

    fn build_expert(&self) -> Result<(Target, ExpertMpc), CliError> {
        let target = Target::new(&self.config, &self.model, &self.origin).map_err(|e| CliError(e.to_string()))?;
        let mpc =
            ExpertMpc::new(self.problem.clone(), self.expert_settings).map_err(|e| CliError(format!("expert: {e}")))?;
        Ok((target, mpc))
    }
}

/// One rig's ports, opened on the thread that will wait on them (a waiter wakes its own thread
/// on a signal), before the learner exists.
pub(super) struct RigPorts {
    node: ipc::IpcNode,
    actions: Actions,
    theta_out: ThetaOut,
    expert_pub: Publisher<ExpertMsg>,
    states: States,
    invalid: InvalidCounts,
    log: Option<LogWriter>,
    /// θ of the topic's history, when it had one (the online learner starts from it).
    pub(super) history_theta: Option<Theta>,
}

/// Opens a rig's ports in namespace `ns` and publishes the initial θ when no θ exists yet there;
/// its log at `log`.
pub(super) fn open_ports(plan: &Plan, ns: &Namespace, log: Option<&Path>) -> Result<RigPorts, CliError> {
    let (n, m, ny, n_s) = (plan.model.n(), plan.model.m(), plan.model.p(), plan.n_s);
    // Opened first: a log that cannot be written is refused before anything starts.
    let log = log.map(|path| LogWriter::create(path, m)).transpose()?;
    let theta_dims = ThetaDims { n_s, q: plan.constraints.decision_dim() };
    let (node, _) = create_node(ns, "trainer").map_err(text)?;
    let mut invalid = InvalidCounts::default();
    // The ports the controller publishes to first (its actions and their event), and for the
    // whole run: made and dropped later, each would connect to the controller inside a tick.
    let action_sub = Subscriber::<ActionMsg>::create(
        &node,
        ns,
        Topic::Action.qos().subscriber_max_buffer_size,
        InputDims { m },
        SequenceTracker::allowing_restarts("action"),
    )
    .map_err(text)?;
    let action_waiter = Waiter::create(&node, ns, Topic::Action).map_err(text)?;
    let mut actions = Actions::new(action_sub, action_waiter, m);
    let history = read_theta_history(&node, ns, theta_dims, &mut invalid, actions.subscriber())?;
    let publisher = Publisher::<ThetaMsg>::create(&node, ns).map_err(text)?;
    let watch = Subscriber::<ThetaMsg>::create(&node, ns, 8, theta_dims, SequenceTracker::allowing_restarts("theta"))
        .map_err(text)?;
    let mut theta_out = ThetaOut::new(publisher, watch, history.as_ref().map(|(v, _)| *v));
    let expert_pub = Publisher::<ExpertMsg>::create(&node, ns).map_err(text)?;
    let state_sub = Subscriber::<StateMsg>::create(
        &node,
        ns,
        Topic::State.qos().subscriber_max_buffer_size,
        StateDims { n, ny },
        SequenceTracker::allowing_restarts("state"),
    )
    .map_err(text)?;
    let state_waiter = Waiter::create(&node, ns, Topic::State).map_err(text)?;
    let states = States::new(state_sub, state_waiter, plan.checked.mode);

    match (&history, &plan.initial_theta) {
        (None, Some(theta)) => {
            theta_out.publish(theta, None);
        }
        (Some((v, _)), Some(_)) => {
            log::info!("{ns}: theta version {v} exists already: the --theta file is not published, versions continue")
        }
        _ => {}
    }
    let history_theta = history.as_ref().and_then(|(_, t)| *t);
    Ok(RigPorts { node, actions, theta_out, expert_pub, states, invalid, log, history_theta })
}

/// A rig's loop over its opened ports and its ends of the learner, before its first state.
pub(super) fn rig_loop(
    plan: &Plan,
    ns: &Namespace,
    pooled_with: Vec<String>,
    ports: RigPorts,
    learner: Learner,
    realtime_setup: Vec<support::rt::RtStep>,
) -> Result<TrainerLoop, CliError> {
    let (target, mpc) = plan.expert()?;
    let c = &plan.checked;
    let RigPorts { node, actions, theta_out, expert_pub, states, invalid, log, .. } = ports;
    log::info!(
        "trainer run: namespace {ns}{}, {:?}, method {:?}, refit every {} samples (or {:.1} % growth) on the newest {}, t_cut {:?}, theta versions from {}",
        if pooled_with.is_empty() { String::new() } else { format!(" (pooled with {})", pooled_with.join(", ")) },
        c.mode,
        c.method,
        c.refit_every,
        100.0 * c.refit_growth,
        c.max_samples,
        c.t_cut,
        theta_out.next_version
    );
    let settings = Settings {
        namespace: ns.as_str().to_string(),
        pooled_with,
        mode: c.mode,
        method: c.method,
        t_cut: c.t_cut,
        refit_every: c.refit_every,
        refit_growth: c.refit_growth,
        max_samples: c.max_samples,
        ts: plan.config.plant.sample_period,
        m: plan.model.m(),
        horizon: plan.config.learner.horizon,
        realtime_setup,
        action_noise_std: plan.config.expert.action_noise_std,
        action_noise_seed: plan.config.expert.action_noise_seed,
    };
    Ok(TrainerLoop::new(
        settings, target, mpc, states, actions, expert_pub, theta_out, learner, invalid, node, plan.n_s, log,
    ))
}

/// The learner every rig of the run shares, as each rig's ends of it, and the learning thread
/// when the method has one.
pub(super) struct SharedLearner {
    pub(super) rigs: Vec<Learner>,
    pub(super) thread: Option<LearningThread>,
}

/// The online learner (from the `--theta` file, a rig's θ history or a neutral θ) shared by
/// `rigs` rigs, or the learning thread with `rigs` ends; the thread's own step of the real-time
/// set-up is appended to `realtime_setup` (it inherits the CPU pinning of the caller's thread).
pub(super) fn start_learner(
    opts: &RunOptions,
    plan: &Plan,
    history_theta: Option<Theta>,
    rigs: usize,
    realtime_setup: &mut Vec<support::rt::RtStep>,
) -> Result<SharedLearner, CliError> {
    let (n_s, q) = (plan.n_s, plan.constraints.decision_dim());
    let online_error = |e: &dyn std::fmt::Display| CliError(format!("online learner: {e}"));
    if let Some(method) = OnlineMethod::of(plan.checked.method) {
        let theta0 = match (&plan.initial_theta, history_theta) {
            (Some(t), _) => *t,
            (None, Some(t)) => t,
            (None, None) => OnlineLearner::neutral_theta(n_s, q).map_err(|e| online_error(&e))?,
        };
        let defaults = OnlineSettings::default();
        let margin = plan.config.learner.saturation_margin;
        let recursive = RecursiveKktSettings { saturation_margin: margin, ..defaults.recursive };
        let settings = OnlineSettings { method, recursive, ..defaults };
        let learner = OnlineLearner::new(plan.constraints.clone(), theta0, &settings).map_err(|e| online_error(&e))?;
        let shared = SharedOnline::new(learner);
        return Ok(SharedLearner { rigs: (0..rigs).map(|_| Learner::Online(shared.clone())).collect(), thread: None });
    }
    let batch =
        if plan.checked.method == LearnMethod::Inverse { BatchMethod::Inverse } else { BatchMethod::Regression };
    let (to_learner, learner_inbox) = mpsc::channel::<ToLearner>();
    let (outboxes, fits_rxs): (Vec<_>, Vec<_>) = (0..rigs).map(|_| mpsc::channel::<FitDone>()).unzip();
    let c = plan.constraints.clone();
    let learner_config = &plan.config.learner;
    let inverse = InverseOptions {
        max_iter: opts.lmi_max_iter,
        distance_weight: (learner_config.loss == LearnLoss::Augmented).then_some(learner_config.distance_weight),
        saturation_margin: learner_config.saturation_margin,
    };
    let horizon_samples = plan.checked.t_cut.unwrap_or(plan.config.run.duration) / plan.config.plant.sample_period;
    // The regression stores the applied action's row too.
    let rows_per_state = if batch == BatchMethod::Regression { 2 } else { 1 };
    let capacity = (horizon_samples.clamp(64.0, 20_000.0) as usize) * rows_per_state * rigs;
    let max_rows = plan.checked.max_samples.saturating_mul(rows_per_state);
    // Realtime: the refits run in the background class, so the IPC thread's expert answers every
    // state however long an LMI takes on a machine with few cores; the thread says how that
    // went. Lockstep: the IPC thread waits for each fit before it acknowledges, so the fit is the
    // loop's own work and keeps its class (in the background class any other load on the CPUs
    // starved it, and with it the whole lockstep run).
    let background = plan.checked.mode == RunMode::Realtime;
    let (background_tx, background_rx) = mpsc::sync_channel(1);
    // A roomy stack: the fits hold the learner's policy and θ by value (learner::limits), which
    // an unoptimized build moves through several frames.
    let thread = std::thread::Builder::new()
        .name("trainer-learning".into())
        .stack_size(16 << 20)
        .spawn(move || {
            let _ = background_tx.send(background.then(support::rt::lower_to_background));
            learning::learning_loop(batch, c, n_s, q, capacity, max_rows, inverse, learner_inbox, outboxes)
        })
        .map_err(|e| CliError(format!("cannot start the learning thread: {e}")))?;
    match background_rx.recv() {
        Ok(Some(step)) => {
            realtime_setup.push(support::rt::RtStep { step: format!("learning thread: {}", step.step), ..step })
        }
        Ok(None) => {}
        Err(_) => return Err(CliError("the learning thread ended before it started".into())),
    }
    let ends =
        fits_rxs.into_iter().enumerate().map(|(rig, rx)| Learner::Batch(Batch::new(rig, to_learner.clone(), rx)));
    Ok(SharedLearner { rigs: ends.collect(), thread: Some(LearningThread::new(thread)) })
}

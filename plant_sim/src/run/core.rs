//! What both clocks share: the plant, the sample sent to the controller, the choice of the input
//! to apply (learner, expert, hold, safe) with its counters, and the reception of answers.
//!
//! Everything here is tick-safe: no allocation, no lock, no formatting, no system call but the
//! IPC's own and `clock_gettime` (vDSO).

use super::report::InvalidCounts;
use super::rows::{SampleLog, Source};
use crate::sim::{Simulator, StepError};
use ipc::messages::monotonic_ns;
use ipc::{messages::ActionMsg, messages::ExpertMsg, messages::StateMsg, messages::MAX_OUTPUTS};
use ipc::{PublishError, Publisher, Subscriber, TopicMessage};
use learner::{limits::MAX_INPUTS, limits::MAX_STATES};
use model::reference::Reference;
use model::target::{Target, TargetStatus};
use support::stats::LatencyRecorder;

/// A received answer that carries (or may carry) an input.
pub trait Answer: TopicMessage {
    /// The input it carries, if any (an expert acknowledgement may carry none).
    fn input(&self) -> Option<&[f64]>;
}

impl Answer for ActionMsg {
    fn input(&self) -> Option<&[f64]> {
        Some(self.u())
    }
}

impl Answer for ExpertMsg {
    fn input(&self) -> Option<&[f64]> {
        let u = self.u();
        (!u.is_empty()).then_some(u)
    }
}

/// The newest answer to one sample, copied out of shared memory.
#[derive(Debug, Clone, Copy)]
pub struct Slot {
    /// An answer for the sample arrived in time.
    pub received: bool,
    /// It carries an input (`u`).
    pub has_input: bool,
    /// The input (first m entries).
    pub u: [f64; MAX_INPUTS],
}

impl Slot {
    /// Empty.
    pub const EMPTY: Slot = Slot { received: false, has_input: false, u: [0.0; MAX_INPUTS] };
}

/// Drains `sub` and keeps in `slot` the newest answer to sample `want` published no later than
/// `deadline_ns` (0: no deadline). Answers to earlier samples, or to `want` published after the
/// deadline, are counted in `late`; answers to samples not yet published, and refused messages,
/// in `invalid`. Tick-safe.
pub fn drain<T: Answer>(
    sub: &mut Subscriber<T>,
    want: u64,
    deadline_ns: u64,
    slot: &mut Slot,
    late: &mut u64,
    invalid: &mut InvalidCounts,
) {
    loop {
        match sub.oldest() {
            Ok(None) => break,
            Ok(Some(msg)) => {
                let h = *msg.header();
                if h.sequence == want && (deadline_ns == 0 || h.publish_ns <= deadline_ns) {
                    slot.received = true;
                    match msg.input() {
                        Some(u) => {
                            let len = u.len().min(MAX_INPUTS);
                            slot.u[..len].copy_from_slice(&u[..len]);
                            slot.has_input = true;
                        }
                        None => slot.has_input = false,
                    }
                } else if h.sequence > want {
                    invalid.count_ahead(T::WHAT, h.sequence, want);
                } else {
                    *late += 1;
                }
            }
            Err(failure) => invalid.count(T::WHAT, failure),
        }
    }
}

/// One sample's values, as sent to the controller and written to the log.
#[derive(Debug, Clone, Copy)]
struct SampleBuf {
    /// True state x_k.
    x: [f64; MAX_STATES],
    /// Measured state (x_k plus sensor noise), sent as `x`.
    x_meas: [f64; MAX_STATES],
    /// State reference.
    x_r: [f64; MAX_STATES],
    /// Output reference.
    r: [f64; MAX_OUTPUTS],
    /// Measured output C·x_meas.
    y: [f64; MAX_OUTPUTS],
}

const ZERO_SAMPLE: SampleBuf = SampleBuf {
    x: [0.0; MAX_STATES],
    x_meas: [0.0; MAX_STATES],
    x_r: [0.0; MAX_STATES],
    r: [0.0; MAX_OUTPUTS],
    y: [0.0; MAX_OUTPUTS],
};

/// What the safe action is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Safe {
    /// Hold the last applied input.
    Hold,
    /// A fixed input.
    Fixed([f64; MAX_INPUTS]),
}

/// Tick counters (see [`super::report::RunReport`] for their meaning).
#[derive(Debug, Clone, Copy, Default)]
pub struct Counters {
    /// Samples stepped.
    pub ticks: u64,
    /// Ticks without an action in time.
    pub misses: u64,
    /// Ticks with an action in time.
    pub on_time: u64,
    /// Controller actions that arrived too late (or for a sample already passed).
    pub late_actions: u64,
    /// Expert messages that arrived too late.
    pub late_expert: u64,
    /// Missed ticks within outages.
    pub outage_ticks: u64,
    /// Outages.
    pub outage_episodes: u64,
    /// Ticks that applied the safe action.
    pub safe_action_ticks: u64,
    /// Ticks that held the last input.
    pub hold_ticks: u64,
    /// Ticks driven by the learner.
    pub learner_ticks: u64,
    /// Ticks driven by the expert.
    pub expert_ticks: u64,
    /// States published.
    pub states_published: u64,
    /// Failed state publishes (or wake-ups).
    pub publish_errors: u64,
    /// Listeners woken by the state publishes, summed (per publish: the controller's and the
    /// trainer's Waiters; 0 for spinning readers).
    pub listeners_notified: u64,
    /// Samples whose setpoints no steady input met within the bounds (`model::target`).
    pub relaxed_targets: u64,
}

/// The plant of a live run and its bookkeeping.
pub struct Core {
    sim: Simulator,
    reference: Reference,
    /// (x_r, u_r) of each sample from its measured state and setpoints.
    target: Target,
    /// Scratch: the tracked outputs' setpoints and the target's u_r.
    setpoints: [f64; MAX_OUTPUTS],
    u_r: [f64; MAX_INPUTS],
    n: usize,
    m: usize,
    p: usize,
    ts: f64,
    bufs: [SampleBuf; 2],
    last_u: [f64; MAX_INPUTS],
    safe: Safe,
    outage_after: u64,
    silent: u64,
    in_outage: bool,
    /// The expert drives while t < this (None: the learner drives).
    expert_until: Option<f64>,
    /// Pending row: the sample stepped last, its learner and expert slots, the source.
    pending: Option<(usize, Slot, Slot, Source)>,
    /// Counters.
    pub counters: Counters,
    /// Refused messages.
    pub invalid: InvalidCounts,
    /// The log rows.
    pub log: SampleLog,
    /// Duration of each state publish's wake-up of the listeners (part of the tick's work).
    pub notify_ns: LatencyRecorder,
}

impl Core {
    /// A core around `sim`. `target` gives each sample's x_r, `expert_until` the time until which the expert drives (`None`: the learner drives; use
    /// `f64::INFINITY` for "always").
    pub fn new(
        sim: Simulator,
        reference: Reference,
        target: Target,
        safe: Safe,
        outage_after: u32,
        expert_until: Option<f64>,
        log: SampleLog,
    ) -> Core {
        let (n, m, p, ts) = (sim.n(), sim.m(), sim.p(), sim.ts());
        let last_u = match safe {
            Safe::Fixed(u) => u,
            Safe::Hold => [0.0; MAX_INPUTS],
        };
        Core {
            sim,
            reference,
            target,
            setpoints: [0.0; MAX_OUTPUTS],
            u_r: [0.0; MAX_INPUTS],
            n,
            m,
            p,
            ts,
            bufs: [ZERO_SAMPLE; 2],
            last_u,
            safe,
            outage_after: u64::from(outage_after),
            silent: 0,
            in_outage: false,
            expert_until,
            pending: None,
            counters: Counters::default(),
            invalid: InvalidCounts::default(),
            log,
            notify_ns: LatencyRecorder::new(),
        }
    }

    /// Ts.
    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// t_k = k·Ts.
    pub fn time_of(&self, k: u64) -> f64 {
        k as f64 * self.ts
    }

    /// Whether the expert drives sample k (so lockstep must wait for its message).
    pub fn expert_drives(&self, k: u64) -> bool {
        self.expert_until.is_some_and(|until| self.time_of(k) < until)
    }

    /// Takes sample k of the current state: reference, measurement. Must be called with
    /// k = the simulator's sample count.
    pub fn take_sample(&mut self, k: u64) {
        let t = self.time_of(k);
        let (n, p) = (self.n, self.p);
        let tracked = self.reference.outputs().min(MAX_OUTPUTS);
        self.reference.values_into(t, &mut self.setpoints[..tracked]);
        let b = &mut self.bufs[(k % 2) as usize];
        b.x[..n].copy_from_slice(self.sim.state());
        self.sim.measure(&mut b.x_meas[..n]);
        // The target of the state the controller and the trainer see, as the trainer computes it.
        let status = self.target.compute(&b.x_meas[..n], &self.setpoints[..tracked], &mut b.x_r[..n], &mut self.u_r);
        self.counters.relaxed_targets += u64::from(status == TargetStatus::Relaxed);
        self.sim.output_of(&b.x_r[..n], &mut b.r[..p]);
        for (&o, &r) in self.target.tracked().iter().zip(&self.setpoints[..tracked]) {
            if o < p {
                b.r[o] = r;
            }
        }
        self.sim.output_of(&b.x_meas[..n], &mut b.y[..p]);
    }

    /// Publishes sample k (taken by [`Core::take_sample`]) with the action deadline
    /// `deadline_ns` (0 in lockstep), then wakes the topic's listeners, timing that wake-up alone
    /// into [`Core::notify_ns`] (on a VM it is most of the publish: see `BENCH_NOTES.md`). A
    /// failure is counted and returned; a failed wake-up still counts the state as published.
    /// A state the receivers would refuse (an entry beyond their range) is not sent:
    /// [`PublishError::Fill`] names the entry.
    pub fn publish(&mut self, publisher: &Publisher<StateMsg>, k: u64, deadline_ns: u64) -> Result<(), PublishError> {
        let (n, p) = (self.n, self.p);
        let b = &self.bufs[(k % 2) as usize];
        let t = self.time_of(k);
        let sent = publisher.send(k, |msg| {
            msg.fill(t, &b.x_meas[..n], &b.x_r[..n], &b.r[..p], &b.y[..p])?;
            // The receivers' own range check: a state they would all refuse is not sent.
            msg.check_values()?;
            msg.deadline_ns = deadline_ns;
            Ok(())
        });
        if let Err(e) = sent {
            self.counters.publish_errors += 1;
            return Err(e);
        }
        self.counters.states_published += 1;
        let before = monotonic_ns();
        let woken = publisher.notify();
        self.notify_ns.record(monotonic_ns().saturating_sub(before));
        match woken {
            Ok(listeners) => {
                self.counters.listeners_notified += listeners as u64;
                Ok(())
            }
            Err(e) => {
                self.counters.publish_errors += 1;
                Err(e)
            }
        }
    }

    /// Chooses the input for sample k from what arrived in time, steps the plant by Ts with it
    /// and keeps the row pending (commit it with [`Core::commit_row`] once the next state is
    /// out). Counts misses and outages.
    ///
    /// # Errors
    /// [`StepError::Diverged`] when the plant state is no longer finite.
    pub fn apply(&mut self, k: u64, learner: &Slot, expert: &Slot) -> Result<(), StepError> {
        let m = self.m;
        let expert_ok = expert.received && expert.has_input;
        let learner_ok = learner.received && learner.has_input;
        let (u, source) = if expert_ok && self.expert_drives(k) {
            (expert.u, Source::Expert)
        } else if learner_ok {
            (learner.u, Source::Learner)
        } else {
            self.counters.misses += 1;
            self.silent += 1;
            if self.silent > self.outage_after {
                if !self.in_outage {
                    self.in_outage = true;
                    self.counters.outage_episodes += 1;
                    self.counters.outage_ticks += self.outage_after;
                }
                self.counters.outage_ticks += 1;
                self.counters.safe_action_ticks += 1;
                let u = match self.safe {
                    Safe::Hold => self.last_u,
                    Safe::Fixed(u) => u,
                };
                (u, Source::Safe)
            } else {
                self.counters.hold_ticks += 1;
                (self.last_u, Source::Hold)
            }
        };
        match source {
            Source::Learner | Source::Expert => {
                self.counters.on_time += 1;
                self.silent = 0;
                self.in_outage = false;
                if source == Source::Learner {
                    self.counters.learner_ticks += 1;
                } else {
                    self.counters.expert_ticks += 1;
                }
            }
            Source::Hold | Source::Safe => {}
        }
        self.last_u[..m].copy_from_slice(&u[..m]);
        self.counters.ticks += 1;
        self.pending = Some(((k % 2) as usize, *learner, *expert, source));
        self.sim.step(&u[..m]).map(|_| ())
    }

    /// Appends the row of the sample stepped last to the log (allocation-free).
    pub fn commit_row(&mut self) {
        let Some((i, learner, expert, source)) = self.pending.take() else { return };
        let (n, p, m) = (self.n, self.p, self.m);
        let nan = [f64::NAN; MAX_INPUTS];
        let lu = if learner.received && learner.has_input { &learner.u } else { &nan };
        let eu = if expert.received && expert.has_input { &expert.u } else { &nan };
        let b = &self.bufs[i];
        self.log.push(&b.x[..n], &b.r[..p], &b.y[..p], self.sim.applied_input(), &lu[..m], &eu[..m], source);
    }
}

//! How the loop waits for the next state: the wake-up modes (see the `run` module
//! documentation) and what the loop knows of the plant's clock.

use ipc::{messages::monotonic_ns, messages::StateMsg};
use ipc::{Subscriber, Waiter, Wake};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// How `controller run` waits for states (see the module documentation).
/// In the report by the names [`WakeMode::describe`] gives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum WakeMode {
    /// Sleep on the state event.
    #[default]
    #[serde(rename = "event")]
    Event,
    /// Sleep until just before the announced next state, then poll; the event as fallback.
    #[serde(rename = "time-triggered")]
    TimeTriggered,
    /// Busy-poll.
    #[serde(rename = "busy-poll")]
    Spin,
}

impl WakeMode {
    /// `event`, `time-triggered` or `busy-poll`.
    pub fn describe(self) -> &'static str {
        match self {
            WakeMode::Event => "event",
            WakeMode::TimeTriggered => "time-triggered",
            WakeMode::Spin => "busy-poll",
        }
    }
}

/// Time-triggered wake-up: how long before the announced deadline the loop wakes. Its own
/// sleep ends late by about what the plant's does, and it must be polling before the plant
/// publishes.
pub const WAKE_LEAD_NS: u64 = 50_000;

/// Time-triggered wake-up: how long after the announced deadline the loop polls before it falls
/// back to sleeping on the event (a late plant tick, a lost state, the end of the run).
pub const POLL_BUDGET_NS: u64 = 200_000;

/// How a sleep towards an announced state ended ([`poll_around`], [`rehearse_before`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ahead {
    /// The state came before the loop was due to wake for it (a plant restarted at another
    /// rate, an announced time that was wrong), or was there already: tick it now.
    Early,
    /// Time-triggered: the state came inside the poll window, after the rehearsal.
    Polled,
    /// Event wake-up: rehearsed; now wait on the event.
    Rehearsed,
    /// Time-triggered: the poll window passed empty; wait on the event.
    Wait,
}

/// Sleeps until [`WAKE_LEAD_NS`] before `deadline_ns`, listening: stale notifications (of
/// states already answered) are collected first, so only a state that comes from now on ends
/// the sleep early. `Some(true)`: a state is waiting (it was there or came early); `Some(false)`:
/// the wake-up time came (the caller looks for the state); `None`: termination (as
/// [`Waiter::wait`]).
fn sleep_towards(waiter: &mut Waiter, states: &Subscriber<StateMsg>, deadline_ns: u64) -> Option<bool> {
    waiter.drain()?;
    // A receive error is the tick's to report: let it see it at once.
    if states.has_samples().unwrap_or(true) {
        return Some(true);
    }
    match waiter.sleep_until(deadline_ns.saturating_sub(WAKE_LEAD_NS))? {
        Wake::Timeout => Some(false),
        Wake::Notified { .. } | Wake::Poll => Some(true),
    }
}

/// Time-triggered wake-up: sleeps until [`WAKE_LEAD_NS`] before `deadline_ns` (ended early by a
/// state that comes sooner), runs `warm`, then polls until a state is there or
/// [`POLL_BUDGET_NS`] after the deadline. `None`: termination (as [`Waiter::wait`]).
fn poll_around(
    waiter: &mut Waiter,
    states: &Subscriber<StateMsg>,
    deadline_ns: u64,
    warm: impl FnOnce(),
) -> Option<Ahead> {
    if sleep_towards(waiter, states, deadline_ns)? {
        return Some(Ahead::Early);
    }
    warm();
    let give_up = deadline_ns.saturating_add(POLL_BUDGET_NS);
    loop {
        // A receive error is the tick's to report: stop polling and let it see it.
        if states.has_samples().unwrap_or(true) {
            return Some(Ahead::Polled);
        }
        if monotonic_ns() >= give_up {
            return Some(Ahead::Wait);
        }
        std::hint::spin_loop();
    }
}

/// Event wake-up with rehearsal: sleeps until [`WAKE_LEAD_NS`] before `deadline_ns` (ended
/// early by a state that comes sooner) and runs `warm` unless the state is already waiting;
/// the caller then waits on the event as usual. `None`: termination (as [`Waiter::wait`]).
fn rehearse_before(
    waiter: &mut Waiter,
    states: &Subscriber<StateMsg>,
    deadline_ns: u64,
    warm: impl FnOnce(),
) -> Option<Ahead> {
    // A receive error is the tick's to report: let it see it at once.
    if sleep_towards(waiter, states, deadline_ns)? || states.has_samples().unwrap_or(true) {
        return Some(Ahead::Early);
    }
    warm();
    Some(Ahead::Rehearsed)
}

/// How far ahead an announced deadline may be, in periods of the plant as the loop has seen it
/// (the spacing of the last two deadlines), for the loop to sleep towards it. A plant announces
/// its next tick, about one period ahead; one much further is not to be trusted (a corrupt or
/// forged state, a plant whose rate changed), so the loop waits for the next state on the event
/// instead and re-learns the period from the states that follow.
pub const RESYNC_PERIODS: u64 = 4;

/// What the loop knows of the plant's clock from the deadlines its states announce.
#[derive(Debug, Clone, Copy, Default)]
struct PlantClock {
    /// The last state's announced deadline (0: none).
    last_deadline_ns: u64,
    /// The spacing of the last two announced deadlines, per sample (`None`: not known yet, or
    /// the last two did not follow each other).
    period_ns: Option<u64>,
}

impl PlantClock {
    /// Takes a state's announced deadline (`steps` samples after the previous state's: `None` for
    /// the first state of a plant session) and returns it if the loop may sleep towards it: the
    /// period is known from the two deadlines before and this one is at most [`RESYNC_PERIODS`]
    /// of it after `now_ns`. Whatever the verdict, the period is then learnt again from this
    /// deadline and the one before, for the next state.
    fn announce(&mut self, deadline_ns: u64, steps: Option<u64>, now_ns: u64) -> Option<u64> {
        let trusted = deadline_ns != 0
            && steps.is_some()
            && self
                .period_ns
                .is_some_and(|period| deadline_ns.saturating_sub(now_ns) <= period.saturating_mul(RESYNC_PERIODS));
        self.period_ns = match steps {
            Some(steps) if steps > 0 && self.last_deadline_ns != 0 && deadline_ns > self.last_deadline_ns => {
                Some((deadline_ns - self.last_deadline_ns) / steps)
            }
            _ => None,
        };
        self.last_deadline_ns = deadline_ns;
        trusted.then_some(deadline_ns)
    }
}

/// How long one wait on the event lasts before the loop looks around (idle connections, the
/// stop conditions).
const WAIT_SLICE: Duration = Duration::from_millis(50);

/// What the wake-up modes count, for the report.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct WakeCounts {
    /// Time-triggered: states that arrived inside the poll window.
    pub time_triggered_polled: u64,
    /// States there before the loop woke for them.
    pub woken_early: u64,
    /// Rehearsals run.
    pub rehearsals: u64,
    /// Announced deadlines not slept towards (the loop re-synchronised on the event).
    pub resyncs: u64,
}

/// A wake-up: how it came, and whether the tick's code and data were just rehearsed.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Woken {
    /// How the wait ended ([`Wake::Timeout`]: a wait slice passed without a state).
    pub wake: Wake,
    /// The tick's solve was rehearsed just before (its caches are warm).
    pub warmed: bool,
    /// CLOCK_MONOTONIC ns when the wait returned.
    pub at_ns: u64,
}

/// The loop's wait for the next state, in one of the four modes: event, event with rehearsal,
/// time-triggered (all three on the state event's listener) and busy-poll (a spinning
/// [`Waiter`]).
pub(crate) struct Wakeup {
    mode: WakeMode,
    rehearse: bool,
    waiter: Waiter,
    next_state_due: Option<u64>,
    plant_clock: PlantClock,
    /// What the modes counted.
    pub counts: WakeCounts,
}

impl Wakeup {
    /// A wake-up in `mode` through `waiter` (a listener on the state event, or a spinning one);
    /// `rehearse` asks the event mode to rehearse too (time-triggered always does).
    pub fn new(mode: WakeMode, rehearse: bool, waiter: Waiter) -> Wakeup {
        let rehearse = mode == WakeMode::TimeTriggered || (mode == WakeMode::Event && rehearse);
        Wakeup {
            mode,
            rehearse,
            waiter,
            next_state_due: None,
            plant_clock: PlantClock::default(),
            counts: WakeCounts::default(),
        }
    }

    /// Whether the loop rehearses before announced states.
    pub fn rehearses(&self) -> bool {
        self.rehearse
    }

    /// Waits for the next state: sleeps towards an announced one (time-triggered: then polls;
    /// rehearsed event: then waits on the event), running `warm` just before it, or waits on
    /// the event (or spins) for one wait slice. `None`: termination was requested.
    pub fn wait(&mut self, states: &Subscriber<StateMsg>, warm: impl FnOnce()) -> Option<Woken> {
        let ahead = match self.next_state_due.take() {
            Some(due) if self.mode == WakeMode::TimeTriggered => self.time_triggered(states, due, warm),
            Some(due) => self.rehearsed_event(states, due, warm),
            None => Some(Ahead::Wait),
        };
        let warmed = matches!(ahead, Some(Ahead::Polled | Ahead::Rehearsed));
        let wake = match ahead? {
            Ahead::Polled => {
                self.counts.time_triggered_polled += 1;
                Wake::Poll
            }
            Ahead::Early => {
                self.counts.woken_early += 1;
                Wake::Poll
            }
            Ahead::Rehearsed | Ahead::Wait => self.waiter.wait(WAIT_SLICE)?,
        };
        Some(Woken { wake, warmed, at_ns: monotonic_ns() })
    }

    /// Time-triggered: sleep to just before the announced state, warm up, poll for it.
    fn time_triggered(&mut self, states: &Subscriber<StateMsg>, due: u64, warm: impl FnOnce()) -> Option<Ahead> {
        let rehearsals = &mut self.counts.rehearsals;
        poll_around(&mut self.waiter, states, due, || {
            warm();
            *rehearsals += 1;
        })
    }

    /// Event with rehearsal: sleep to just before the announced state and warm up; the event
    /// wakes the tick.
    fn rehearsed_event(&mut self, states: &Subscriber<StateMsg>, due: u64, warm: impl FnOnce()) -> Option<Ahead> {
        let rehearsals = &mut self.counts.rehearsals;
        rehearse_before(&mut self.waiter, states, due, || {
            warm();
            *rehearsals += 1;
        })
    }

    /// After a state was answered at `now_ns`: its announced deadline (0: none) and how many
    /// samples it came after the previous one (`None`: a new plant session). The loop sleeps
    /// towards the next state only if its announced time fits the plant's clock as seen so far;
    /// otherwise it waits for it on the event (re-synchronises).
    pub fn answered(&mut self, deadline_ns: u64, steps: Option<u64>, now_ns: u64) {
        let due = self.plant_clock.announce(deadline_ns, steps, now_ns);
        if self.rehearse && deadline_ns != 0 {
            if due.is_some() {
                self.next_state_due = due;
            } else {
                self.counts.resyncs += 1;
            }
        }
    }

    /// Why the waits ended (the signal), for the report.
    pub fn stop_reason(&self) -> String {
        match self.waiter.stop_reason() {
            Some(r) => format!("{r:?}"),
            None => "stopped".to_string(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    #[test]
    fn a_steady_plants_deadlines_are_slept_towards_from_its_third_state_on() {
        let mut clock = PlantClock::default();
        let t = 1_000 * MS;
        // The first state of a session: no period known yet; the second gives it.
        assert_eq!(clock.announce(t + 2 * MS, None, t), None);
        assert_eq!(clock.announce(t + 4 * MS, Some(1), t + 2 * MS), None);
        assert_eq!(clock.period_ns, Some(2 * MS));
        assert_eq!(clock.announce(t + 6 * MS, Some(1), t + 4 * MS), Some(t + 6 * MS));
        assert_eq!(clock.announce(t + 8 * MS, Some(1), t + 6 * MS), Some(t + 8 * MS));
        // Two states lost in between: the spacing per sample is still the period.
        assert_eq!(clock.announce(t + 14 * MS, Some(3), t + 12 * MS), Some(t + 14 * MS));
        assert_eq!(clock.period_ns, Some(2 * MS));
        // A deadline already past (a late plant tick) is not far ahead: no sleep is needed.
        assert_eq!(clock.announce(t + 16 * MS, Some(1), t + 17 * MS), Some(t + 16 * MS));
    }

    #[test]
    fn a_deadline_far_beyond_the_period_is_not_slept_towards_and_the_period_is_learnt_again() {
        let mut clock = PlantClock::default();
        let t = 1_000 * MS;
        clock.announce(t + 2 * MS, None, t);
        clock.announce(t + 4 * MS, Some(1), t + 2 * MS);
        assert_eq!(clock.announce(t + 6 * MS, Some(1), t + 4 * MS), Some(t + 6 * MS));
        let hour = 3_600_000 * MS;
        assert_eq!(clock.announce(t + hour, Some(1), t + 6 * MS), None, "an hour ahead");
        // The plant's next state is back on its grid, near enough to sleep towards; it breaks
        // the spacing, so the one after goes by the event, and from then on the period is known.
        assert_eq!(clock.announce(t + 10 * MS, Some(1), t + 8 * MS), Some(t + 10 * MS));
        assert_eq!(clock.announce(t + 12 * MS, Some(1), t + 10 * MS), None);
        assert_eq!(clock.announce(t + 14 * MS, Some(1), t + 12 * MS), Some(t + 14 * MS));
        // Exactly at the bound is trusted, a nanosecond beyond is not.
        let (bound, now) = (RESYNC_PERIODS * 2 * MS, t + 14 * MS);
        let mut beyond = clock;
        assert_eq!(beyond.announce(now + bound + 1, Some(1), now), None);
        assert_eq!(clock.announce(now + bound, Some(1), now), Some(now + bound));
    }

    #[test]
    fn a_plant_restarted_at_another_rate_is_resynchronised_on_its_first_state() {
        let mut clock = PlantClock::default();
        let t = 1_000 * MS;
        // 0.2 Hz: five seconds between deadlines, trusted.
        clock.announce(t + 5_000 * MS, None, t);
        clock.announce(t + 10_000 * MS, Some(1), t + 5_000 * MS);
        assert_eq!(clock.announce(t + 15_000 * MS, Some(1), t + 10_000 * MS), Some(t + 15_000 * MS));
        // A new session at 1 kHz: its first deadline is not taken on the old period's word; its
        // own period is learnt from its first two.
        assert_eq!(clock.announce(t + 11_001 * MS, None, t + 11_000 * MS), None);
        assert_eq!(clock.announce(t + 11_002 * MS, Some(1), t + 11_001 * MS), None);
        assert_eq!(clock.period_ns, Some(MS));
        assert_eq!(clock.announce(t + 11_003 * MS, Some(1), t + 11_002 * MS), Some(t + 11_003 * MS));
        assert_eq!(clock.announce(t + 11_009 * MS, Some(1), t + 11_003 * MS), None, "6 periods ahead");
    }
}

//! Deadline misses by cause: whose fault a late action is, from the tick's stamps and, off the
//! tick, the thread's CPU time.

use serde::{Deserialize, Serialize};

/// A miss is the controller's only if its own time (receive → publish) was above this as well
/// as above what the deadline left after the state's publication: a state published a few µs
/// before its deadline leaves no time to anyone, and the controller's own time is 1–5 µs
/// (BENCHMARKS.md). 50 µs is the bound on state → action for the event wake-up.
pub const OWN_TIME_BUDGET_NS: u64 = 50_000;

/// Why an action missed its deadline, as far as the tick can tell ([`classify_miss`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissCause {
    /// The state was published at or after its action's deadline.
    PlantLate,
    /// The state left less time than the controller's normal own time
    /// ([`OWN_TIME_BUDGET_NS`]), and its own time fitted that budget.
    PlantLeftTooLittle,
    /// The own time would have fitted, but the wake-up came too late.
    SchedulerLate,
    /// The own time overran both what was left and the budget: the controller's, unless the
    /// thread did not run for that long ([`overrun_is_ours`], checked off the tick).
    OwnTimeOverran,
}

/// Whether an [`MissCause::OwnTimeOverran`] miss is the controller's, from the CPU time its
/// thread used from before the wait to after the publish (CLOCK_THREAD_CPUTIME_ID, which
/// leaves out time another thread ran and, with the kernel's steal-time accounting, time the
/// hypervisor ran someone else on this vCPU): only if the thread really ran beyond the
/// budget. The span covers the tick and some more (the wait's return, a rehearsal), so a
/// real overrun of ours is never excused; interrupt handling on the CPU counts as ours (the
/// kernel charges it to the thread), which errs the same way.
pub fn overrun_is_ours(thread_cpu_spent_ns: u64) -> bool {
    thread_cpu_spent_ns > OWN_TIME_BUDGET_NS
}

/// Classifies a missed deadline from the tick's stamps (CLOCK_MONOTONIC ns): the state's
/// publication, its receipt, the action's publication, and the deadline (`action_ns` is past it).
pub fn classify_miss(state_publish_ns: u64, receive_ns: u64, action_ns: u64, deadline_ns: u64) -> MissCause {
    let own_ns = action_ns.saturating_sub(receive_ns);
    if state_publish_ns >= deadline_ns {
        MissCause::PlantLate
    } else if state_publish_ns.saturating_add(own_ns) <= deadline_ns {
        // Even a wake-up at the state's publication would have been on time.
        MissCause::SchedulerLate
    } else if own_ns <= OWN_TIME_BUDGET_NS {
        MissCause::PlantLeftTooLittle
    } else {
        MissCause::OwnTimeOverran
    }
}

/// Deadline misses, split by cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Misses {
    /// All actions published after their deadline.
    pub total: u64,
    /// Our own time (receive → publish) exceeded the time the deadline left after the state's
    /// publication and [`OWN_TIME_BUDGET_NS`], and the thread ran (used CPU) longer than that
    /// budget meanwhile ([`overrun_is_ours`]): the controller's fault.
    pub controller_late: u64,
    /// Our own time fitted, but the wake-up came too late, or the thread was preempted between
    /// its wake-up and the publish (`preempted`): the scheduler's fault.
    pub scheduler_late: u64,
    /// Of `scheduler_late`: receive → publish was too long, but the thread used no more than
    /// [`OWN_TIME_BUDGET_NS`] of CPU meanwhile: it was preempted by another thread, or its vCPU
    /// by the hypervisor (the thread's CPU time, read off the tick).
    pub preempted: u64,
    /// The state was published after its action's deadline (the plant's tick was late), or
    /// so shortly before it that not even the controller's normal own time fitted
    /// (`plant_left_too_little`).
    pub plant_late: u64,
    /// Of `plant_late`: published before the deadline, but with less time left than the own
    /// time, which was within [`OWN_TIME_BUDGET_NS`].
    pub plant_left_too_little: u64,
}

impl Misses {
    /// Counts a miss by its cause; true when the cause is an overrun whose owner is decided off
    /// the tick ([`Misses::count_overrun`]).
    pub fn count(&mut self, cause: MissCause) -> bool {
        self.total += 1;
        match cause {
            MissCause::PlantLate => self.plant_late += 1,
            MissCause::PlantLeftTooLittle => {
                self.plant_late += 1;
                self.plant_left_too_little += 1;
            }
            MissCause::SchedulerLate => self.scheduler_late += 1,
            MissCause::OwnTimeOverran => return true,
        }
        false
    }

    /// Files an own-time overrun: the controller's if the thread really ran that long
    /// ([`overrun_is_ours`]), the scheduler's (preempted) otherwise.
    pub fn count_overrun(&mut self, ours: bool) {
        if ours {
            self.controller_late += 1;
        } else {
            self.scheduler_late += 1;
            self.preempted += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_miss_is_counted_once_in_the_total_and_once_by_its_cause() {
        let mut m = Misses::default();
        assert!(!m.count(MissCause::PlantLate));
        assert!(!m.count(MissCause::PlantLeftTooLittle));
        assert!(!m.count(MissCause::SchedulerLate));
        assert!(m.count(MissCause::OwnTimeOverran), "an overrun's owner is decided off the tick");
        m.count_overrun(true);
        m.count_overrun(false);
        let expected = Misses {
            total: 4,
            controller_late: 1,
            scheduler_late: 2,
            preempted: 1,
            plant_late: 2,
            plant_left_too_little: 1,
        };
        assert_eq!(m, expected);
    }

    const DEADLINE: u64 = 10_000_000;
    #[test]
    fn a_state_published_after_its_deadline_is_the_plants_miss() {
        assert_eq!(classify_miss(DEADLINE, DEADLINE + 20_000, DEADLINE + 22_000, DEADLINE), MissCause::PlantLate);
        assert_eq!(classify_miss(DEADLINE + 5, DEADLINE + 10, DEADLINE + 900_000, DEADLINE), MissCause::PlantLate);
    }

    #[test]
    fn a_late_wake_up_is_the_schedulers_miss_when_the_own_time_would_have_fitted() {
        // Published 500 µs before the deadline, woken 520 µs later, 3 µs of own time.
        let publish = DEADLINE - 500_000;
        assert_eq!(classify_miss(publish, publish + 520_000, publish + 523_000, DEADLINE), MissCause::SchedulerLate);
    }

    #[test]
    fn a_state_that_leaves_less_than_the_normal_own_time_is_the_plants_miss() {
        // Published 2 µs before the deadline, woken at once, 4 µs of own time.
        let publish = DEADLINE - 2_000;
        assert_eq!(classify_miss(publish, publish + 100, publish + 4_100, DEADLINE), MissCause::PlantLeftTooLittle);
        // The whole budget is still the plant's; one ns more is not.
        let receive = publish;
        assert_eq!(
            classify_miss(publish, receive, receive + OWN_TIME_BUDGET_NS, DEADLINE),
            MissCause::PlantLeftTooLittle
        );
        assert_eq!(
            classify_miss(publish, receive, receive + OWN_TIME_BUDGET_NS + 1, DEADLINE),
            MissCause::OwnTimeOverran
        );
    }

    #[test]
    fn an_overrun_is_ours_only_if_the_thread_ran_longer_than_the_budget() {
        assert!(overrun_is_ours(OWN_TIME_BUDGET_NS + 1));
        assert!(overrun_is_ours(u64::MAX), "an unknown CPU time counts as ours");
        // 150 µs from receive to publish but 8 µs of CPU: the thread was made to wait.
        assert!(!overrun_is_ours(8_000));
        assert!(!overrun_is_ours(OWN_TIME_BUDGET_NS));
    }

    #[test]
    fn an_own_time_above_the_budget_and_above_what_was_left_is_the_controllers_to_answer_for() {
        // Published 100 µs before the deadline, woken at once, 150 µs of own time.
        let publish = DEADLINE - 100_000;
        assert_eq!(classify_miss(publish, publish + 1_000, publish + 151_000, DEADLINE), MissCause::OwnTimeOverran);
    }
}

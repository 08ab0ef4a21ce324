//! The realtime clock: a fixed-rate ticker on absolute deadlines.
//!
//! Tick k (k = 0, 1, …) has the deadline epoch + (k + 1)·period, computed from k by integer
//! nanosecond arithmetic, never by adding periods to the previous wake-up: lateness of one tick
//! does not shift the next, so there is no drift however many ticks run (the grid is exact to the
//! nanosecond over 10⁶ ticks and beyond). On Linux the wait is `clock_nanosleep(CLOCK_MONOTONIC,
//! TIMER_ABSTIME)`; elsewhere a relative `std::thread::sleep` to the same absolute deadline (still
//! drift-free, less exact). A wait longer than [`SLEEP_SLICE_NS`] sleeps in slices and asks the
//! caller's stop predicate between them (and after any signal), so a slow clock (`--rate 0.01`)
//! still ends promptly on SIGTERM; the last slice ends on the deadline itself, so the slices cost
//! a fast clock nothing.
//!
//! A tick whose deadline has already passed returns at once (catch-up): after a pause the caller
//! sees a burst of late ticks, each with its lateness, unless it calls [`Ticker::skip_missed`].
//! Every wake-up's lateness (now − deadline after waking) is recorded in a preallocated
//! [`LatencyRecorder`]; [`Ticker::wait_next`] never allocates.

use std::time::Duration;
use support::stats::LatencyRecorder;

/// One tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickInfo {
    /// k, from 0.
    pub index: u64,
    /// The tick's deadline on CLOCK_MONOTONIC, nanoseconds.
    pub deadline_ns: u64,
    /// How long after the deadline the thread woke up.
    pub lateness: Duration,
}

/// Why a ticker could not be made.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ClockError {
    /// The period is zero or longer than ~584 years.
    #[error("the tick period {0:?} is not in 1 ns ..= u64::MAX ns")]
    BadPeriod(Duration),
}

/// CLOCK_MONOTONIC now, nanoseconds.
#[cfg(target_os = "linux")]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: ts is a valid, writable timespec; CLOCK_MONOTONIC is always available on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A monotonic clock in nanoseconds from the first call (non-Linux fallback).
#[cfg(not(target_os = "linux"))]
pub fn monotonic_ns() -> u64 {
    use std::sync::OnceLock;
    static START: OnceLock<std::time::Instant> = OnceLock::new();
    START.get_or_init(std::time::Instant::now).elapsed().as_nanos() as u64
}

/// The longest single sleep of [`sleep_until_ns`]: how long a stop request can go unseen when no
/// signal interrupts the sleep (one asked from another thread, or a signal that hit another
/// thread). Short against the launcher's grace period, long against any tick worth sleeping for.
pub const SLEEP_SLICE_NS: u64 = 50_000_000;

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (returns at once if it has), in slices of
/// at most [`SLEEP_SLICE_NS`], calling `stop` before each slice and after each signal: `true`
/// once the deadline is reached, `false` as soon as `stop` says so (the deadline not reached).
/// No allocation.
pub fn sleep_until_ns(deadline_ns: u64, stop: impl Fn() -> bool) -> bool {
    loop {
        let now = monotonic_ns();
        if now >= deadline_ns {
            return true;
        }
        if stop() {
            return false;
        }
        sleep_slice_until_ns(deadline_ns.min(now.saturating_add(SLEEP_SLICE_NS)));
    }
}

/// One sleep to `until_ns`, ended early by any signal (the caller's loop looks again).
#[cfg(target_os = "linux")]
fn sleep_slice_until_ns(until_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (until_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (until_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: ts is a valid timespec; a null remainder is allowed with TIMER_ABSTIME. The result
    // (0, or EINTR for a signal) needs no handling: the caller reads the clock again.
    unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
}

/// One sleep to `until_ns` (non-Linux fallback).
#[cfg(not(target_os = "linux"))]
fn sleep_slice_until_ns(until_ns: u64) {
    let now = monotonic_ns();
    if until_ns > now {
        std::thread::sleep(Duration::from_nanos(until_ns - now));
    }
}

/// A fixed-rate ticker on absolute deadlines.
#[derive(Debug, Clone)]
pub struct Ticker {
    epoch_ns: u64,
    period_ns: u64,
    next: u64,
    lateness: LatencyRecorder,
    overruns: u64,
    skipped: u64,
}

impl Ticker {
    /// A ticker whose first deadline is one period from now.
    ///
    /// # Errors
    /// [`ClockError::BadPeriod`] for a zero period or one beyond u64 nanoseconds.
    pub fn new(period: Duration) -> Result<Ticker, ClockError> {
        Ticker::with_epoch(monotonic_ns(), period)
    }

    /// A ticker with tick k at `epoch_ns + (k + 1)·period` on CLOCK_MONOTONIC (to align several
    /// tickers, or to test the arithmetic).
    ///
    /// # Errors
    /// [`ClockError::BadPeriod`] for a zero period or one beyond u64 nanoseconds.
    pub fn with_epoch(epoch_ns: u64, period: Duration) -> Result<Ticker, ClockError> {
        let period_ns = u64::try_from(period.as_nanos()).map_err(|_| ClockError::BadPeriod(period))?;
        if period_ns == 0 {
            return Err(ClockError::BadPeriod(period));
        }
        Ok(Ticker { epoch_ns, period_ns, next: 0, lateness: LatencyRecorder::new(), overruns: 0, skipped: 0 })
    }

    /// The period.
    pub fn period(&self) -> Duration {
        Duration::from_nanos(self.period_ns)
    }

    /// The epoch on CLOCK_MONOTONIC, nanoseconds.
    pub fn epoch_ns(&self) -> u64 {
        self.epoch_ns
    }

    /// The deadline of tick k: epoch + (k + 1)·period, saturating at u64::MAX (after ~584 years).
    #[inline]
    pub fn deadline_ns(&self, k: u64) -> u64 {
        let offset = u128::from(k + 1) * u128::from(self.period_ns) + u128::from(self.epoch_ns);
        u64::try_from(offset).unwrap_or(u64::MAX)
    }

    /// The index the next [`Ticker::wait_next`] returns.
    pub fn next_index(&self) -> u64 {
        self.next
    }

    /// Sleeps until the next tick's deadline, records the wake-up lateness and returns the tick.
    /// Returns at once when that deadline has passed. `None` when `stop` said so before the
    /// deadline (see [`sleep_until_ns`]); the tick is then not taken. No allocation.
    pub fn wait_next(&mut self, stop: impl Fn() -> bool) -> Option<TickInfo> {
        let index = self.next;
        let deadline_ns = self.deadline_ns(index);
        if !sleep_until_ns(deadline_ns, stop) {
            return None;
        }
        let late = monotonic_ns().saturating_sub(deadline_ns);
        self.lateness.record(late);
        if late >= self.period_ns {
            self.overruns += 1;
        }
        self.next += 1;
        Some(TickInfo { index, deadline_ns, lateness: Duration::from_nanos(late) })
    }

    /// Skips every tick whose deadline is already in the past (so the next wait sleeps), and
    /// returns how many were skipped. The grid is unchanged: the skipped indices are just not
    /// returned.
    pub fn skip_missed(&mut self) -> u64 {
        let now = monotonic_ns();
        if now < self.deadline_ns(self.next) {
            return 0;
        }
        // The first k with epoch + (k + 1)·period > now.
        let k = (now - self.epoch_ns) / self.period_ns;
        let skipped = k - self.next;
        self.next = k;
        self.skipped += skipped;
        skipped
    }

    /// The wake-up lateness of every tick so far, nanoseconds.
    pub fn lateness(&self) -> &LatencyRecorder {
        &self.lateness
    }

    /// Ticks that woke a whole period or more after their deadline.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Ticks skipped by [`Ticker::skip_missed`].
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_deadline_grid_is_exact_after_a_million_ticks() {
        let period = Duration::from_nanos(1_000_000); // 1 kHz
        let epoch = 123_456_789_012_345;
        let t = Ticker::with_epoch(epoch, period).unwrap();
        assert_eq!(t.deadline_ns(0), epoch + 1_000_000);
        assert_eq!(t.deadline_ns(999_999), epoch + 1_000_000_000_000);
        // A period that is not a round number of a float: still exact integers.
        let t = Ticker::with_epoch(epoch, Duration::from_nanos(333_333)).unwrap();
        assert_eq!(t.deadline_ns(999_999), epoch + 333_333 * 1_000_000);
        assert_eq!(t.deadline_ns(u64::MAX - 1), u64::MAX);
        assert!(Ticker::new(Duration::ZERO).is_err());
    }

    #[test]
    fn ticks_follow_the_grid_whatever_their_lateness() {
        let mut t = Ticker::new(Duration::from_micros(200)).unwrap();
        let epoch = t.epoch_ns();
        for k in 0..200 {
            if k == 50 {
                std::thread::sleep(Duration::from_millis(3)); // make ticks late on purpose
            }
            let info = t.wait_next(|| false).unwrap();
            assert_eq!(info.index, k);
            assert_eq!(info.deadline_ns, epoch + (k + 1) * 200_000);
            assert!(monotonic_ns() >= info.deadline_ns);
        }
        assert_eq!(t.lateness().count(), 200);
        assert!(t.overruns() >= 1, "the 3 ms pause makes at least one tick a period late");
    }

    #[test]
    fn a_long_sleep_ends_at_the_next_slice_once_the_stop_predicate_says_so() {
        let deadline = monotonic_ns() + 3_600_000_000_000;
        let asked = std::cell::Cell::new(0u32);
        // Not yet before the first slice, then stop: one slice is slept, not the hour.
        let reached = sleep_until_ns(deadline, || {
            asked.set(asked.get() + 1);
            asked.get() > 1
        });
        assert!(!reached);
        assert_eq!(asked.get(), 2);
        assert!(monotonic_ns() < deadline);
        // A ticker whose next tick is an hour away does not take it when told to stop.
        let mut t = Ticker::new(Duration::from_secs(3600)).unwrap();
        assert_eq!(t.wait_next(|| true), None);
        assert_eq!(t.next_index(), 0);
    }

    #[test]
    fn skip_missed_jumps_to_the_first_future_deadline() {
        let mut t = Ticker::new(Duration::from_micros(100)).unwrap();
        std::thread::sleep(Duration::from_millis(2));
        let skipped = t.skip_missed();
        assert!(skipped >= 19, "{skipped}");
        let next = t.next_index();
        assert!(t.deadline_ns(next) > monotonic_ns() - 1_000_000);
        assert_eq!(t.wait_next(|| false).unwrap().index, next);
    }
}

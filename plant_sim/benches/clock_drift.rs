//! Prints the realtime ticker's drift and wake-up lateness at 1 kHz, and the cost of one plant
//! step (the default helicopter: 20 RK4 sub-steps under ZOH). A program that prints figures,
//! not a test: `cargo bench -p plant_sim --bench clock_drift -- [TICKS]` (default 10 000 ticks
//! = 10 s; 1 000 000 ticks = 16.7 min).

use model::config::Config;
use plant_sim::clock::{monotonic_ns, Ticker};
use plant_sim::{LatencyRecorder, Simulator};
use std::time::{Duration, Instant};

fn main() {
    let ticks: u64 = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(10_000);

    // ── plant step cost ──
    let config = Config::default_config();
    let mut sim = match Simulator::from_config(&config.plant, "<embedded default config>") {
        Ok(s) => s,
        Err(e) => {
            eprintln!("clock_drift: {e}");
            std::process::exit(1);
        }
    };
    let substeps = config.plant.helicopter.rk4_substeps;
    let mut per_step = LatencyRecorder::new();
    let batch = 100u32;
    let mut k = 0u64;
    let t_all = Instant::now();
    for _ in 0..2_000 {
        let t0 = Instant::now();
        for _ in 0..batch {
            // a square-wave-like input that visits the nonlinear range and the saturation
            let u = if k % 1000 < 500 { 30.0 } else { -10.0 };
            if let Err(e) = sim.step(std::hint::black_box(&[u])) {
                eprintln!("clock_drift: plant step failed: {e}");
                std::process::exit(1);
            }
            k += 1;
        }
        per_step.record(t0.elapsed().as_nanos() as u64 / u64::from(batch));
    }
    let total = t_all.elapsed();
    println!(
        "plant step (helicopter, {substeps} RK4 sub-steps, batches of {batch}): {} (overall mean {:.3} us/step over {k} steps)",
        per_step.summary_us(),
        total.as_secs_f64() * 1e6 / k as f64
    );
    std::hint::black_box(sim.state());

    // ── ticker drift and lateness at 1 kHz ──
    let period = Duration::from_millis(1);
    let mut ticker = match Ticker::new(period) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("clock_drift: {e}");
            std::process::exit(1);
        }
    };
    let epoch = ticker.epoch_ns();
    let wall0 = Instant::now();
    let mut last = None;
    for _ in 0..ticks {
        last = ticker.wait_next(|| false);
    }
    let wall = wall0.elapsed();
    let end_ns = monotonic_ns();
    let Some(last) = last else {
        println!("no ticks");
        return;
    };
    let ideal_end = epoch + ticks * period.as_nanos() as u64;
    println!("ticker: {ticks} ticks at 1 kHz, {} overruns (lateness ≥ 1 period)", ticker.overruns());
    println!(
        "drift: last deadline − (epoch + N·period) = {} ns (grid); last wake-up − ideal end = {:.1} us; \
         wall clock {:.6} s for an ideal {:.6} s",
        last.deadline_ns as i128 - ideal_end as i128,
        (end_ns as i128 - ideal_end as i128) as f64 / 1e3,
        wall.as_secs_f64(),
        ticks as f64 * period.as_secs_f64()
    );
    println!("wake-up lateness: {}", ticker.lateness().summary_us());
}

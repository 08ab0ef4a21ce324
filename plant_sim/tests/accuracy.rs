//! Integration accuracy of the default helicopter and the small-angle linear limit.

use model::config::Config;
use model::{plant::nominal_model, plant::Helicopter};
use nalgebra::DVector;
use plant_sim::replay::{parse_inputs, simulate};
use plant_sim::Simulator;
use rand::{Rng, SeedableRng};

/// 200 s of a recorded input at the default Ts = 0.02 s: the paper's square-wave steps
/// (≈ ±6.8 V for ±0.2 rad), large excursions that reach the saturation and the nonlinear range,
/// and seeded noise. Written as CSV and parsed, as `replay` would.
fn recorded_input_csv() -> String {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    let mut text = String::from("u0\n");
    for k in 0..10_000 {
        let t = k as f64 * 0.02;
        let square = if (t / 20.0).rem_euclid(1.0) < 0.5 { 6.8 } else { -6.8 };
        let burst = if (t / 50.0).rem_euclid(1.0) < 0.1 { 30.0 } else { 0.0 };
        let u = square + burst + 4.0 * (0.7 * t).sin() + rng.gen_range(-3.0..3.0);
        text.push_str(&format!("{u}\n"));
    }
    text
}

#[test]
fn default_helicopter_integrates_200_s_within_1e_minus_6_rad() {
    let config = Config::default_config();
    let inputs = parse_inputs(&recorded_input_csv(), "recorded.csv", 1).unwrap();
    let mut sim = Simulator::from_config(&config.plant, "default").unwrap();
    let traj = simulate(&mut sim, &inputs, "recorded.csv").unwrap();
    // Reference: the same RK4 with 100× more sub-steps (2000 per sample, h = 10 µs), whose own
    // error is ~10⁸ times smaller (fourth order).
    let heli = Helicopter::from_config(&config.plant.helicopter);
    let substeps = config.plant.helicopter.rk4_substeps;
    let (u_min, u_max) = (config.plant.u_min[0], config.plant.u_max[0]);
    let mut x = [config.plant.x0[0], config.plant.x0[1]];
    let (mut worst_theta, mut worst_rate, mut max_theta): (f64, f64, f64) = (0.0, 0.0, 0.0);
    for k in 0..inputs.len() {
        x = heli.integrate_zoh(x, inputs.row(k)[0].clamp(u_min, u_max), 0.02, 100 * substeps);
        let row = traj.row(k + 1);
        assert_eq!(row[0], (k + 1) as f64 * 0.02);
        worst_theta = worst_theta.max((row[1] - x[0]).abs());
        worst_rate = worst_rate.max((row[2] - x[1]).abs());
        max_theta = max_theta.max(x[0].abs());
    }
    println!(
        "200 s, {substeps} RK4 sub-steps vs {}: max |Δθ| = {worst_theta:e} rad, max |Δθ̇| = {worst_rate:e} rad/s \
         (max |θ| = {max_theta:.3} rad)",
        100 * substeps
    );
    assert!(max_theta > 0.5, "the input should reach the nonlinear range ({max_theta})");
    assert!(worst_theta <= 1e-6, "{worst_theta}");
}

#[test]
fn small_angles_follow_the_exact_discrete_linearization() {
    // At θ ≈ 1e-4 rad, sin θ − θ ≈ 1.7e-13: the nonlinear RK4 must agree with the matrix-exponential
    // (ZOH) solution of the linearization to well below 1e-7 relative.
    let mut config = Config::default_config();
    config.plant.x0 = vec![1e-4, 0.0];
    let model = nominal_model(&config.plant).unwrap();
    let mut sim = Simulator::from_config(&config.plant, "default").unwrap();
    let mut x = DVector::from_column_slice(&config.plant.x0);
    let mut worst: f64 = 0.0;
    for k in 0..5_000 {
        let u = DVector::from_element(1, 3e-3 * (0.9 * k as f64 * 0.02).sin());
        sim.step(u.as_slice()).unwrap();
        x = model.step(&x, &u);
        worst = worst.max((DVector::from_column_slice(sim.state()) - &x).amax());
    }
    println!("small-angle limit over 100 s: max |x_nonlinear − x_ZOH| = {worst:e} (state scale 1e-4)");
    assert!(worst < 1e-11, "{worst}");
}

//! The tick as a unit, against what a real run recorded: plant_sim (lockstep, so every state is
//! answered in order) and the controller binary run together; the plant's per-sample log holds
//! every state it sent and the controller's action for it. Fed the same states in the same
//! order, a [`Tick`] built from the same configuration and θ gives every action bit for bit,
//! and allocates nothing doing so. Needs the workspace's binaries
//! (`cargo build --workspace --bins`).

use controller::alloc::{self, TickAllocator, TickGuard};
use controller::learned::LearnedController;
use controller::run::RunReport;
use controller::tick::{Outcome, Tick};
use ipc::Namespace;
use learner::{SolverSettings, Theta};
use model::config::Config;
use model::constraints::ConstraintSpec;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use support::ThetaJson;

#[global_allocator]
static ALLOCATOR: TickAllocator = TickAllocator;

fn theta() -> Theta {
    // u = −80·(θ − r) − 0.1·θ̇ on the helicopter's features [x; x − x_r; x_r]: saturates at the
    // reference's steps, so the recording has active constraints too.
    Theta::new(&[vec![0.0], vec![0.1], vec![80.0], vec![0.0], vec![0.0], vec![0.0]], &[vec![1.0]]).unwrap()
}

fn plant_sim() -> PathBuf {
    // Cargo puts the workspace's binaries side by side.
    Path::new(env!("CARGO_BIN_EXE_controller")).with_file_name("plant_sim")
}

/// The recording: per sample, the state sent (x) with its reference r, and the action the
/// controller answered with.
struct Recorded {
    x: Vec<[f64; 2]>,
    r: Vec<f64>,
    u: Vec<f64>,
}

/// Runs plant_sim in lockstep for `duration` simulated seconds against the controller binary
/// started from `theta_file`; returns the plant's log and the controller's report.
fn record(dir: &Path, theta_file: &Path, duration: &str) -> (Recorded, RunReport) {
    let ns = Namespace::unique("tick-rec").unwrap();
    let ready = dir.join("ready");
    let mut controller = Command::new(env!("CARGO_BIN_EXE_controller"))
        .args(["run", "--namespace", ns.as_str(), "--theta-wait-ms", "0", "--idle-exit", "3", "--theta"])
        .arg(theta_file)
        .arg("--ready-file")
        .arg(&ready)
        .arg("--report")
        .arg(dir.join("controller.json"))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("controller.log")).unwrap())
        .spawn()
        .expect("the controller binary starts");
    let until = Instant::now() + Duration::from_secs(30);
    while !ready.exists() {
        assert!(Instant::now() < until, "the controller did not get ready");
        std::thread::sleep(Duration::from_millis(20));
    }
    let plant = Command::new(plant_sim())
        .args(["run", "--namespace", ns.as_str(), "--mode", "lockstep", "--duration", duration, "--log"])
        .arg(dir.join("log.csv"))
        .stdout(Stdio::null())
        .status()
        .expect("plant_sim starts (cargo build --workspace --bins)");
    assert!(plant.success(), "plant_sim failed");
    assert!(controller.wait().unwrap().success(), "the controller failed");
    let report = std::fs::read_to_string(dir.join("controller.json")).unwrap();
    let report: RunReport = serde_json::from_str(&report).expect("the controller's report reads as a RunReport");

    let mut log = csv::Reader::from_path(dir.join("log.csv")).unwrap();
    let header = log.headers().unwrap().clone();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name}"));
    let (x0, x1, r0, u0, source) = (col("x0"), col("x1"), col("r0"), col("u_learner0"), col("source"));
    let mut recorded = Recorded { x: vec![], r: vec![], u: vec![] };
    for row in log.records() {
        let row = row.unwrap();
        let num = |i: usize| -> f64 { row[i].parse().unwrap() };
        assert_eq!(&row[source], "learner", "lockstep applies the controller's action at every sample");
        recorded.x.push([num(x0), num(x1)]);
        recorded.r.push(num(r0));
        recorded.u.push(num(u0));
    }
    (recorded, report)
}

/// A tick as `controller run` builds it from the embedded configuration, with `theta` in use.
fn tick_like_the_controller(theta: &Theta) -> (Tick, Vec<f64>) {
    let config = Config::load(None).unwrap();
    let model = model::plant::nominal_model(&config.plant).unwrap();
    let (n, m) = (model.n(), model.m());
    let spec = ConstraintSpec::for_config(&config, &model).unwrap();
    let constraints = spec.compile(Some(m), learner::features::feature_dim(n)).unwrap();
    let mut controller = LearnedController::new(constraints, n, SolverSettings::default()).unwrap();
    controller.stage_theta(theta, 0).unwrap();
    controller.swap_if_staged();
    // The plant sends x_r = r·x̄ (x̄: the steady state for r = 1).
    let x_bar = model.steady_state_gain().unwrap().0.as_slice().to_vec();
    (Tick::new(controller), x_bar)
}

#[test]
fn the_tick_fed_a_real_runs_states_gives_its_actions_bit_for_bit_without_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let theta_file = dir.path().join("theta.json");
    std::fs::write(&theta_file, serde_json::to_string(&theta().to_file(None)).unwrap()).unwrap();
    let (recorded, report) = record(dir.path(), &theta_file, "40");
    assert_eq!(recorded.u.len(), 2_000);
    assert_eq!(report.ticks, 2_000, "every state answered once");

    let (mut tick, x_bar) = tick_like_the_controller(&theta());
    alloc::init_pool();
    let (mut solved, mut saturated) = (0, 0);
    for (k, (x, r)) in recorded.x.iter().zip(&recorded.r).enumerate() {
        let x_r = [r * x_bar[0], r * x_bar[1]];
        let (system, pool) = (alloc::tick_system_allocations(), alloc::tick_pool_allocations());
        let done = {
            let _tick = TickGuard::enter();
            tick.process(x, &x_r)
        };
        assert_eq!(
            (alloc::tick_system_allocations(), alloc::tick_pool_allocations()),
            (system, pool),
            "sample {k}: the tick allocated"
        );
        assert_eq!(done.outcome, Outcome::Solved, "sample {k}");
        assert_eq!(tick.u()[0].to_bits(), recorded.u[k].to_bits(), "sample {k}: {} vs {}", tick.u()[0], recorded.u[k]);
        solved += 1;
        if tick.u()[0].abs() == 24.0 {
            saturated += 1;
        }
    }
    assert_eq!(report.status_counts["optimal"], solved);
    assert!(saturated > 0, "the recording exercises the input box");
    assert_eq!(report.tick_heap_allocations, 0);
    let log = std::fs::read_to_string(dir.path().join("controller.log")).unwrap();
    assert_eq!(report.loop_heap_allocations, 0, "{log}");
}

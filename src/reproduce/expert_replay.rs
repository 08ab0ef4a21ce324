//! The expert's time per sample on the states a run visited, for both of its solvers in one
//! process.
//!
//! The trainer times its expert in the loop (the active-set solver by default). This replays
//! the same states — the plant log's x_k with its reference r_k — through the active-set expert
//! and through clarabel's sparse formulation, one solver after the other in this process, so the
//! two are timed on identical work and the learner's time can be set against each. It also
//! reports how far clarabel's first input is from the exact one.

use super::ReproduceError;
use crate::system::read_columns;
use model::config::Config;
use std::path::Path;
use std::time::Instant;
use trainer::{ExpertMpc, ExpertProblem, ExpertSettings};

/// p50 and p99 of a solver's time per sample, ns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
}

/// Both solvers on one run's states.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertReplay {
    /// States replayed.
    pub samples: usize,
    /// The active-set expert's whole `ExpertMpc::solve` call.
    pub active_set: Percentiles,
    /// clarabel's.
    pub clarabel: Percentiles,
    /// The largest |u_clarabel − u_active_set| of a first input over the states.
    pub max_input_difference: f64,
    /// Its 99th percentile.
    pub p99_input_difference: f64,
}

/// Replays the states of the run in `dir` (its `config.toml` and `plant_log.csv`).
///
/// # Errors
/// A missing or unreadable file, named; a state either expert cannot solve.
pub fn replay(dir: &Path) -> Result<ExpertReplay, ReproduceError> {
    let config_path = dir.join("config.toml");
    let config = Config::load(Some(&config_path)).map_err(|e| ReproduceError(e.to_string()))?;
    let model = model::plant::nominal_model(&config.plant).map_err(|e| ReproduceError(e.to_string()))?;
    let plant_log = dir.join("plant_log.csv");
    let names: Vec<String> = (0..model.n()).map(|i| format!("x{i}")).chain(["r0".to_string()]).collect();
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let columns = read_columns(&plant_log, &refs)
        .ok_or_else(|| ReproduceError(format!("{}: missing or without the columns {names:?}", plant_log.display())))?;
    let problem = ExpertProblem::from_config(&model, &config).expect("a validated configuration");
    let build = |settings: ExpertSettings| {
        ExpertMpc::new(problem.clone(), settings).map_err(|e| ReproduceError(format!("expert replay: {e}")))
    };
    let (mut exact, mut interior) = (build(ExpertSettings::default())?, build(ExpertSettings::clarabel())?);
    let m = model.m();
    let (mut u_exact, mut u_interior) = (vec![0.0; m], vec![0.0; m]);
    let (mut t_exact, mut t_interior, mut difference) = (vec![], vec![], vec![]);
    let mut x = vec![0.0; model.n()];
    let (state_columns, reference) = columns.split_at(model.n());
    for (k, &r) in reference[0].iter().enumerate() {
        for (xi, column) in x.iter_mut().zip(state_columns) {
            *xi = column[k];
        }
        if x.iter().any(|v| !v.is_finite()) || !r.is_finite() {
            continue;
        }
        let (x_r, u_r) = model.steady_state(r).map_err(|e| ReproduceError(format!("expert replay: {e}")))?;
        let start = Instant::now();
        let exact_report = exact.solve(&x, x_r.as_slice(), u_r.as_slice(), &mut u_exact);
        t_exact.push(start.elapsed().as_nanos() as f64);
        let start = Instant::now();
        let interior_report = interior.solve(&x, x_r.as_slice(), u_r.as_slice(), &mut u_interior);
        t_interior.push(start.elapsed().as_nanos() as f64);
        if !exact_report.outcome.is_solved() || !interior_report.outcome.is_solved() {
            return Err(ReproduceError(format!(
                "expert replay: sample {k} of {}: active set {}, clarabel {}",
                plant_log.display(),
                exact_report.outcome,
                interior_report.outcome
            )));
        }
        difference.push(u_exact.iter().zip(&u_interior).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max));
    }
    let percentiles = |v: &[f64]| -> Result<Percentiles, ReproduceError> {
        let q = |p| super::analysis::quantile(v, p).ok_or_else(|| ReproduceError("expert replay: no states".into()));
        Ok(Percentiles { p50: q(0.5)?, p99: q(0.99)? })
    };
    Ok(ExpertReplay {
        samples: t_exact.len(),
        active_set: percentiles(&t_exact)?,
        clarabel: percentiles(&t_interior)?,
        max_input_difference: difference.iter().copied().fold(0.0, f64::max),
        p99_input_difference: super::analysis::quantile(&difference, 0.99).unwrap_or(f64::NAN),
    })
}

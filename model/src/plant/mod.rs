//! Plant models shared by plant_sim (which simulates them) and the trainer (whose expert MPC
//! uses the nominal discrete model), so both sides agree on one model.
//!
//! - [`DiscreteModel`]: x⁺ = A x + B u, y = C x at the sample period, the model of the expert
//!   MPC (20) and of the learner's state-constraint pull-back (Section IV);
//! - [`nominal_model`]: the exact ZOH discretization ([`expm::zoh`], a matrix exponential, not
//!   Euler) of the helicopter's linearization at θ = 0, or of `[plant.lti]` (taken as given
//!   when `discrete = true`);
//! - [`DiscreteModel::steady_state`]: (x_r, u_r) for an output reference r;
//! - [`validate_plant_config`], called by [`continuous_model`] and so by [`nominal_model`];
//! - [`Helicopter`]: the nonlinear pitch axis (right-hand side, RK4 under ZOH, linearization);
//! - [`fopdt::TransferTable`]: a table of first-order-plus-dead-time channels realized exactly
//!   in discrete time with delay states (the Shell heavy-oil fractionator,
//!   [`fopdt::SHELL_FRACTIONATOR`]), and [`process::ProcessModel`]: such a table with
//!   unmeasured disturbance columns as its controller sees it (the model state and the output
//!   disturbance estimate).

pub mod expm;
pub mod fopdt;
pub mod helicopter;
pub mod lti;
pub mod process;

pub use expm::{expm, zoh, ExpmError};
pub use helicopter::Helicopter;

use crate::config::{ConfigError, PlantConfig, PlantKind};
use nalgebra::{DMatrix, DVector};

/// Largest accepted `plant.helicopter.rk4_substeps`.
pub const MAX_RK4_SUBSTEPS: u32 = 100_000;

/// x⁺ = A x + B u, y = C x, at sample period `ts`.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteModel {
    /// A, n×n.
    pub a: DMatrix<f64>,
    /// B, n×m.
    pub b: DMatrix<f64>,
    /// C, p×n.
    pub c: DMatrix<f64>,
    /// Sample period, seconds.
    pub ts: f64,
}

/// The steady state for r = 1 ([`DiscreteModel::steady_state_gain`], or why there is none),
/// kept: (x_r, u_r) = r·(x̄, ū) for any r, as [`DiscreteModel::steady_state`] gives it, without
/// solving again — for a loop that needs it every sample.
#[derive(Debug, Clone, PartialEq)]
pub struct SteadyStateGain {
    n: usize,
    m: usize,
    gain: Result<StateAndInput, SteadyStateError>,
}

/// (x, u).
type StateAndInput = (DVector<f64>, DVector<f64>);

impl SteadyStateGain {
    /// Solves for (x̄, ū) once (an SVD).
    pub fn of(model: &DiscreteModel) -> SteadyStateGain {
        SteadyStateGain { n: model.n(), m: model.m(), gain: model.steady_state_gain() }
    }

    /// (x̄, ū) to scale by r, `None` for r = 0 (the origin, which every model holds), or the
    /// error of [`DiscreteModel::steady_state`].
    fn for_reference(&self, r: f64) -> Result<Option<&StateAndInput>, SteadyStateError> {
        if !r.is_finite() {
            return Err(SteadyStateError::NotFinite(r));
        }
        match &self.gain {
            _ if r == 0.0 => Ok(None),
            Ok(gain) => Ok(Some(gain)),
            Err(SteadyStateError::Unreachable { residual, .. }) => {
                Err(SteadyStateError::Unreachable { r, residual: residual * r.abs() })
            }
            Err(e) => Err(e.clone()),
        }
    }

    /// (x_r, u_r) for r.
    ///
    /// # Errors
    /// As [`DiscreteModel::steady_state`].
    pub fn at(&self, r: f64) -> Result<(DVector<f64>, DVector<f64>), SteadyStateError> {
        Ok(match self.for_reference(r)? {
            Some((x, u)) => (x * r, u * r),
            None => (DVector::zeros(self.n), DVector::zeros(self.m)),
        })
    }

    /// u_r for r, into the first m entries of `u_r`, without allocating.
    ///
    /// # Errors
    /// As [`DiscreteModel::steady_state`].
    pub fn input_into(&self, r: f64, u_r: &mut [f64]) -> Result<(), SteadyStateError> {
        let m = self.m.min(u_r.len());
        let u_r = &mut u_r[..m];
        match self.for_reference(r)? {
            Some((_, u)) => u.iter().zip(u_r.iter_mut()).for_each(|(g, out)| *out = g * r),
            None => u_r.fill(0.0),
        }
        Ok(())
    }
}

/// Why a steady state could not be found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SteadyStateError {
    /// The reference is NaN or infinite.
    #[error("steady state: the reference r = {0} is not finite")]
    NotFinite(f64),
    /// [[A − I, B], [C₀, 0]] [x; u] = [0; r] has no solution: the first output cannot be held
    /// at a non-zero constant (e.g. a pure differentiator, or an input that does not reach it).
    #[error(
        "steady state: no (x, u) with x = A x + B u and y0 = {r}; the least-squares residual is {residual:e} \
         (the first output cannot be held constant at a non-zero value)"
    )]
    Unreachable {
        /// The reference asked for.
        r: f64,
        /// ‖[[A − I, B], [C₀, 0]] z − [0; r]‖ at the least-squares z.
        residual: f64,
    },
}

impl DiscreteModel {
    /// States n.
    pub fn n(&self) -> usize {
        self.a.nrows()
    }

    /// Inputs m.
    pub fn m(&self) -> usize {
        self.b.ncols()
    }

    /// Outputs p.
    pub fn p(&self) -> usize {
        self.c.nrows()
    }

    /// x⁺ = A x + B u (allocates the result; for set-up and tests, not for a hard loop).
    pub fn step(&self, x: &DVector<f64>, u: &DVector<f64>) -> DVector<f64> {
        &self.a * x + &self.b * u
    }

    /// The steady state (x_r, u_r) with x_r = A x_r + B u_r and C₀ x_r = r for the first output:
    /// the solution of [[A − I, B], [C₀, 0]] [x; u] = [0; r], the one of least norm ‖[x; u]‖
    /// when it is not unique (several inputs, or integrators). Only the first output y₀ is
    /// tracked; further outputs take whatever value the least-norm solution gives them.
    ///
    /// For the helicopter this is x_r = [r, 0], u_r = Ksp r / Kpp (the linearization's
    /// steady state, which is what the expert MPC (20) uses).
    ///
    /// (x_r, u_r) is linear in r: [`SteadyStateGain`] keeps the values for r = 1, so a loop can
    /// scale them without solving again.
    ///
    /// # Errors
    /// [`SteadyStateError::NotFinite`] for a NaN or infinite r, [`SteadyStateError::Unreachable`]
    /// when no steady state has C₀ x = r (r ≠ 0).
    pub fn steady_state(&self, r: f64) -> Result<(DVector<f64>, DVector<f64>), SteadyStateError> {
        SteadyStateGain::of(self).at(r)
    }

    /// (x̄, ū), the steady state for r = 1, so that (x_r, u_r) = r·(x̄, ū) for every r.
    ///
    /// # Errors
    /// [`SteadyStateError::Unreachable`] as for [`DiscreteModel::steady_state`].
    pub fn steady_state_gain(&self) -> Result<(DVector<f64>, DVector<f64>), SteadyStateError> {
        let (n, m) = (self.n(), self.m());
        let mut k = DMatrix::<f64>::zeros(n + 1, n + m);
        k.view_mut((0, 0), (n, n)).copy_from(&(&self.a - DMatrix::<f64>::identity(n, n)));
        k.view_mut((0, n), (n, m)).copy_from(&self.b);
        if self.p() > 0 {
            k.view_mut((n, 0), (1, n)).copy_from(&self.c.row(0));
        }
        let mut rhs = DVector::<f64>::zeros(n + 1);
        rhs[n] = 1.0;
        // Least-norm least-squares solution by SVD; singular values below a relative 1e-12 are
        // treated as zero, then the residual decides whether the equations are solvable.
        let svd = k.clone().svd(true, true);
        let smax = svd.singular_values.max();
        let eps = smax * 1e-12 * (n + m) as f64;
        let z = svd.solve(&rhs, eps).unwrap_or_else(|_| DVector::zeros(n + m));
        let residual = (&k * &z - &rhs).norm();
        if !(residual <= 1e-9 * (1.0 + k.norm() * z.norm())) || z.iter().any(|v| !v.is_finite()) {
            return Err(SteadyStateError::Unreachable { r: 1.0, residual });
        }
        Ok((z.rows(0, n).into_owned(), z.rows(n, m).into_owned()))
    }
}

/// The linear continuous-time model of the configured plant: the helicopter's linearization at
/// θ = 0, or `[plant.lti]` when it is continuous. `None` for a discrete `[plant.lti]` and for
/// `[plant.fopdt]`, whose delays have no finite continuous state (it is realized in discrete
/// time directly, [`fopdt`]).
///
/// # Errors
/// [`ConfigError::Invalid`] naming the field, as [`validate_plant_config`].
pub fn continuous_model(config: &PlantConfig, origin: &str) -> Result<Option<lti::LtiMatrices>, ConfigError> {
    validate_plant_config(config, origin)?;
    match config.kind {
        PlantKind::Helicopter => Ok(Some(Helicopter::from_config(&config.helicopter).linearization())),
        PlantKind::Lti => {
            let lti = lti_section(config, origin)?;
            let abc = lti::lti_matrices(lti, config.u_min.len(), origin)?;
            Ok(if lti.discrete { None } else { Some(abc) })
        }
        PlantKind::Fopdt => Ok(None),
    }
}

/// The `[plant.fopdt]` table realized at the sample period as its controller sees it
/// ([`process::ProcessModel`]), checked: its columns against `plant.u_min` and
/// `plant.fopdt.disturbances`, its states against the learner's capacity. `None` for the other
/// kinds of plant.
///
/// # Errors
/// [`ConfigError::Invalid`] naming the field.
pub fn process_model(config: &PlantConfig, origin: &str) -> Result<Option<process::ProcessModel>, ConfigError> {
    if config.kind != PlantKind::Fopdt {
        return Ok(None);
    }
    let bad = |field: String, message: String| ConfigError::Invalid { path: origin.to_string(), field, message };
    let section = config.fopdt.as_ref().ok_or_else(|| {
        bad(
            "plant.fopdt".to_string(),
            "missing: kind = \"fopdt\" needs a [plant.fopdt] section with gains, time_constants and delays".to_string(),
        )
    })?;
    let table = fopdt::TransferTable::new(&section.gains, &section.time_constants, &section.delays).map_err(|e| {
        let field = match e {
            fopdt::TableError::Entry { field, output, input, .. } => format!("plant.fopdt.{field}[{output}][{input}]"),
            fopdt::TableError::Shape { field, .. } => format!("plant.fopdt.{field}"),
            fopdt::TableError::Empty(field) => format!("plant.fopdt.{field}"),
            fopdt::TableError::SamplePeriod(_) => "plant.sample_period".to_string(),
        };
        bad(field, e.to_string())
    })?;
    let (m, disturbances) = (config.u_min.len(), section.disturbances);
    if table.inputs() != m + disturbances {
        let (field, what) = if disturbances == 0 {
            ("plant.fopdt.gains", String::new())
        } else {
            ("plant.fopdt.disturbances", format!(" and plant.fopdt.disturbances = {disturbances}"))
        };
        return Err(bad(
            field.to_string(),
            format!(
                "the table has {} input columns but plant.u_min has {m} inputs{what} (columns: the manipulated \
                 inputs, then the disturbances)",
                table.inputs()
            ),
        ));
    }
    if m == 0 {
        return Err(bad("plant.u_min".to_string(), "no inputs: the controller needs at least one".to_string()));
    }
    let ts = config.sample_period;
    let plant = process::ProcessModel::from_table(&table, m, disturbances, ts)
        .map_err(|e| bad("plant.sample_period".to_string(), e.to_string()))?;
    let max = learner::limits::MAX_STATES;
    let n = plant.control.n();
    if n > max {
        let estimate = if plant.estimates_disturbance() { ", and the disturbance estimate of each output" } else { "" };
        return Err(bad(
            "plant.fopdt".to_string(),
            format!(
                "the table's exact realization at Ts = {ts} s has {n} states (a channel state each and the inputs' \
                 delay lines{estimate}), above the {max} the learner holds"
            ),
        ));
    }
    Ok(Some(plant))
}

/// The unmeasured disturbances of `[plant.fopdt]` over time (`disturbance_steps` or
/// `disturbance_csv`, read here); `None` when the plant has none or they stay 0.
///
/// # Errors
/// [`ConfigError`] naming the field, or the CSV file and line.
pub fn disturbance_schedule(
    config: &PlantConfig,
    origin: &str,
) -> Result<Option<crate::schedule::Schedule>, ConfigError> {
    let Some(section) = config.fopdt.as_ref().filter(|_| config.kind == PlantKind::Fopdt) else {
        return Ok(None);
    };
    let bad = |field: &str, message: String| ConfigError::Invalid {
        path: origin.to_string(),
        field: field.to_string(),
        message,
    };
    let width = section.disturbances;
    match (&section.disturbance_steps[..], &section.disturbance_csv) {
        ([], None) => Ok(None),
        ([_, ..], Some(_)) => Err(bad(
            "plant.fopdt.disturbance_csv",
            "and plant.fopdt.disturbance_steps both given: one or the other".to_string(),
        )),
        (_, _) if width == 0 => Err(bad(
            "plant.fopdt.disturbances",
            "0, but the disturbances are given over time: say how many columns of the table are disturbances"
                .to_string(),
        )),
        (rows, None) => {
            crate::schedule::Schedule::from_rows(rows, width, "plant.fopdt.disturbance_steps", origin).map(Some)
        }
        ([], Some(path)) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| bad("plant.fopdt.disturbance_csv", format!("cannot read {path}: {e}")))?;
            let names: Vec<String> = (0..width).map(|i| format!("d{i}")).collect();
            let names: Vec<&str> = names.iter().map(String::as_str).collect();
            crate::schedule::Schedule::from_csv_str(&text, &names, path).map(Some)
        }
    }
}

fn fopdt_model(config: &PlantConfig, origin: &str) -> Result<DiscreteModel, ConfigError> {
    Ok(process_model(config, origin)?.expect("kind = fopdt").control)
}

/// The nominal discrete model of the configured plant: the exact ZOH discretization at
/// `plant.sample_period` of the helicopter's linearization, or of a continuous `[plant.lti]`;
/// a discrete `[plant.lti]` as given.
///
/// # Errors
/// [`ConfigError`] naming the field: everything [`validate_plant_config`] refuses (the file is
/// named `<plant config>`; `Config::load` has already validated with the real file name).
pub fn nominal_model(config: &PlantConfig) -> Result<DiscreteModel, ConfigError> {
    nominal_model_with_origin(config, "<plant config>")
}

/// [`nominal_model`] with the configuration's file name for the error messages.
///
/// # Errors
/// As [`nominal_model`].
pub fn nominal_model_with_origin(config: &PlantConfig, origin: &str) -> Result<DiscreteModel, ConfigError> {
    let ts = config.sample_period;
    let bad = |field: &str, message: String| ConfigError::Invalid {
        path: origin.to_string(),
        field: field.to_string(),
        message,
    };
    match continuous_model(config, origin)? {
        Some((a, b, c)) => {
            let (ad, bd) = zoh(&a, &b, ts).map_err(|e| {
                let field = if config.kind == PlantKind::Lti { "plant.lti.A" } else { "plant.helicopter" };
                bad(field, format!("the ZOH discretization at Ts = {ts} s failed: {e}"))
            })?;
            Ok(DiscreteModel { a: ad, b: bd, c, ts })
        }
        None if config.kind == PlantKind::Fopdt => fopdt_model(config, origin),
        None => {
            let (a, b, c) = lti::lti_matrices(lti_section(config, origin)?, config.u_min.len(), origin)?;
            Ok(DiscreteModel { a, b, c, ts })
        }
    }
}

fn lti_section<'a>(config: &'a PlantConfig, origin: &str) -> Result<&'a crate::config::LtiConfig, ConfigError> {
    config.lti.as_ref().ok_or_else(|| ConfigError::Invalid {
        path: origin.to_string(),
        field: "plant.lti".to_string(),
        message: "missing: kind = \"lti\" needs a [plant.lti] section with A and B".to_string(),
    })
}

/// Checks the plant section beyond what `Config::validate` checks generically: the sample
/// period, the helicopter's parameters (finite, Jp > 0, Kpp ≠ 0, 1 ≤ rk4_substeps ≤
/// [`MAX_RK4_SUBSTEPS`]) or the LTI matrices (see [`lti::lti_matrices`]), the input count and
/// the x0 length against the model. That the ZOH discretization is finite is checked where it
/// is computed, once, by [`nominal_model`].
///
/// # Errors
/// [`ConfigError::Invalid`] naming `origin`, the field and the value.
pub fn validate_plant_config(config: &PlantConfig, origin: &str) -> Result<(), ConfigError> {
    let bad = |field: &str, message: String| ConfigError::Invalid {
        path: origin.to_string(),
        field: field.to_string(),
        message,
    };
    let ts = config.sample_period;
    if !(ts.is_finite() && ts > 0.0) {
        return Err(bad("plant.sample_period", format!("{ts} is not a positive number of seconds")));
    }
    let m = config.u_min.len();
    if config.u_max.len() != m {
        return Err(bad("plant.u_max", format!("{} numbers but plant.u_min has {m}", config.u_max.len())));
    }
    let n = match config.kind {
        PlantKind::Helicopter => {
            let h = &config.helicopter;
            for (field, v) in [
                ("plant.helicopter.jp", h.jp),
                ("plant.helicopter.dp", h.dp),
                ("plant.helicopter.ksp", h.ksp),
                ("plant.helicopter.kpp", h.kpp),
            ] {
                if !v.is_finite() {
                    return Err(bad(field, format!("{v} is not finite")));
                }
            }
            if !(h.jp > 0.0) {
                return Err(bad("plant.helicopter.jp", format!("{} kg m² is not positive", h.jp)));
            }
            if h.kpp == 0.0 {
                return Err(bad("plant.helicopter.kpp", "0: the input would have no effect".to_string()));
            }
            if h.rk4_substeps == 0 || h.rk4_substeps > MAX_RK4_SUBSTEPS {
                return Err(bad(
                    "plant.helicopter.rk4_substeps",
                    format!("{} is not in 1..={MAX_RK4_SUBSTEPS}", h.rk4_substeps),
                ));
            }
            if m != 1 {
                return Err(bad("plant.u_min", format!("{m} inputs but the helicopter has 1 (the voltage V)")));
            }
            2
        }
        PlantKind::Lti => {
            let lti = lti_section(config, origin)?;
            let (a, _, _) = lti::lti_matrices(lti, m, origin)?;
            a.nrows()
        }
        PlantKind::Fopdt => fopdt_model(config, origin)?.n(),
    };
    if config.x0.len() != n {
        let what = if config.kind == PlantKind::Fopdt {
            " (the exact realization of [plant.fopdt]: a state per channel, the inputs' delay lines and, with \
             disturbances, each output's disturbance estimate; at rest, all zero)"
        } else {
            ""
        };
        return Err(bad("plant.x0", format!("{} numbers but the plant has {n} states{what}", config.x0.len())));
    }
    if let Some(process) = process_model(config, origin)?.filter(|p| p.estimates_disturbance()) {
        // The disturbances' own states start at rest, so their effect on the outputs does too.
        let nx = process.model_states();
        if let Some((i, v)) = config.x0.iter().enumerate().skip(nx).find(|(_, v)| **v != 0.0) {
            return Err(bad(
                &format!("plant.x0[{i}]"),
                format!("{v}: the disturbance estimate d̂ starts at 0 (the disturbances start at rest)"),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    /// The Wood–Berry distillation column (Wood and Berry, 1973): reflux and steam to the top
    /// and bottom compositions, minutes in the literature, seconds here; at Ts = 60 s its
    /// realization has 4 channel states and delay lines of 7 and 3 inputs.
    const WOOD_BERRY: &str =
        "[plant]\nkind = \"fopdt\"\nsample_period = 60.0\nu_min = [-1.0, -1.0]\nu_max = [1.0, 1.0]\n\
        x0 = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n\
        [plant.fopdt]\ngains = [[12.8, -18.9], [6.6, -19.4]]\n\
        time_constants = [[1002.0, 1260.0], [654.0, 864.0]]\ndelays = [[60.0, 180.0], [420.0, 180.0]]\n\
        [expert]\nq = [1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\nr = [1.0, 1.0]\n";

    #[test]
    fn an_fopdt_table_is_the_plant_realized_exactly_with_its_gains() {
        let c = Config::from_toml_str(WOOD_BERRY, "wb.toml").unwrap();
        let model = nominal_model(&c.plant).unwrap();
        assert_eq!((model.n(), model.m(), model.p()), (14, 2, 2));
        let n = model.n();
        let steady = (DMatrix::<f64>::identity(n, n) - &model.a).lu().solve(&model.b).unwrap();
        let gains = &model.c * steady;
        let expected = DMatrix::from_row_slice(2, 2, &[12.8, -18.9, 6.6, -19.4]);
        assert!((gains - expected).abs().max() < 1e-9);
        assert!(continuous_model(&c.plant, "wb.toml").unwrap().is_none(), "realized in discrete time only");
    }

    #[test]
    fn a_bad_fopdt_table_is_refused_naming_its_field() {
        let with = |from: &str, to: &str| {
            Config::from_toml_str(&WOOD_BERRY.replace(from, to), "wb.toml").unwrap_err().to_string()
        };
        let e = with("[654.0, 864.0]", "[654.0, -864.0]");
        assert!(e.contains("plant.fopdt.time_constants[1][1]") && e.contains("a positive number"), "{e}");
        let e = with("delays = [[60.0, 180.0], [420.0, 180.0]]", "delays = [[60.0, 180.0]]");
        assert!(e.contains("plant.fopdt.delays") && e.contains("1×2 but the gains are 2×2"), "{e}");
        let e = with("u_min = [-1.0, -1.0]\nu_max = [1.0, 1.0]", "u_min = [-1.0]\nu_max = [1.0]");
        assert!(e.contains("plant.fopdt.gains") && e.contains("2 input columns but plant.u_min has 1"), "{e}");
        // The second column as an unmeasured disturbance: one input, and the estimate of both outputs.
        let c = Config::from_toml_str(
            &WOOD_BERRY
                .replace("u_min = [-1.0, -1.0]\nu_max = [1.0, 1.0]", "u_min = [-1.0]\nu_max = [1.0]")
                .replace(
                    "delays = [[60.0, 180.0], [420.0, 180.0]]\n",
                    "delays = [[60.0, 180.0], [420.0, 180.0]]\ndisturbances = 1\n",
                )
                .replace(
                    "x0 = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
                    "x0 = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
                )
                .replace("r = [1.0, 1.0]", "r = [1.0]")
                .replace(
                    "q = [1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
                    "q = []\nq_y = [1.0, 1.0]",
                ),
            "wb.toml",
        );
        let model = nominal_model(&c.unwrap().plant).unwrap();
        assert_eq!((model.n(), model.m(), model.p()), (2 + 7 + 2, 1, 2), "channels, a line of 7, d̂ of 2 outputs");
        let e = with(
            "delays = [[60.0, 180.0], [420.0, 180.0]]\n",
            "delays = [[60.0, 180.0], [420.0, 180.0]]\ndisturbances = 1\n",
        );
        assert!(e.contains("plant.fopdt.disturbances") && e.contains("2 input columns"), "{e}");
        let e = with("x0 = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]", "x0 = [0.0, 0.0]");
        assert!(e.contains("plant.x0") && e.contains("14 states") && e.contains("delay lines"), "{e}");
        let e = with("[60.0, 180.0], [420.0, 180.0]", "[60.0, 180.0], [4200.0, 180.0]");
        assert!(e.contains("plant.fopdt") && e.contains("77 states") && e.contains("above the 40"), "{e}");
        let e = with("[plant.fopdt]", "[plant.fopdt_table]");
        assert!(e.contains("fopdt"), "{e}");
    }

    #[test]
    fn the_shipped_fractionator_is_the_standard_problems_table_in_seconds() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/fractionator.toml");
        let text = std::fs::read_to_string(path).unwrap();
        let c = Config::from_toml_str(&text, path).unwrap();
        let section = c.plant.fopdt.as_ref().unwrap();
        let table = fopdt::SHELL_FRACTIONATOR.table().select_outputs(&[0, 1, 6]);
        for i in 0..3 {
            for j in 0..5 {
                let ch = table.channel(i, j);
                let given = (section.gains[i][j], section.time_constants[i][j], section.delays[i][j]);
                assert_eq!(given, (ch.gain, 60.0 * ch.time_constant, 60.0 * ch.delay), "y row {i}, column {j}");
            }
        }
        assert_eq!((section.disturbances, c.plant.sample_period), (2, 240.0));
        let model = nominal_model(&c.plant).unwrap();
        assert_eq!((model.n(), model.m(), model.p()), (33, 3, 3));
    }

    fn lti_config(extra: &str) -> Result<Config, ConfigError> {
        Config::from_toml_str(&format!("[plant]\nkind = \"lti\"\nx0 = [0.0, 0.0]\n{extra}"), "mine.toml")
    }

    #[test]
    fn the_default_nominal_model_is_the_zoh_of_the_linearized_helicopter() {
        let c = Config::default_config();
        let model = nominal_model(&c.plant).unwrap();
        assert_eq!((model.n(), model.m(), model.p(), model.ts), (2, 1, 1, 0.02));
        let h = Helicopter::from_config(&c.plant.helicopter);
        let (a, b, _) = h.linearization();
        // Independent: nalgebra's exp of A·Ts, and B_d = A⁻¹ (A_d − I) B (A is invertible here).
        let ad = (&a * 0.02).exp();
        let bd = a.clone().try_inverse().unwrap() * (&ad - DMatrix::<f64>::identity(2, 2)) * &b;
        assert!((&model.a - &ad).amax() < 1e-15, "{}", (&model.a - &ad).amax());
        assert!((&model.b - &bd).amax() < 1e-15, "{}", (&model.b - &bd).amax());
        // Not the Euler discretization: I + A Ts differs at O(Ts²).
        assert!((&model.a - (DMatrix::<f64>::identity(2, 2) + &a * 0.02)).amax() > 1e-5);
    }

    #[test]
    fn the_helicopter_steady_state_is_r_and_zero_rate() {
        let c = Config::default_config();
        let model = nominal_model(&c.plant).unwrap();
        let (x, u) = model.steady_state(0.2).unwrap();
        let h = &c.plant.helicopter;
        assert!((x[0] - 0.2).abs() < 1e-12 && x[1].abs() < 1e-12, "{x}");
        assert!((u[0] - h.ksp * 0.2 / h.kpp).abs() < 1e-9, "{u}");
        assert!((&model.a * &x + &model.b * &u - &x).amax() < 1e-12);
        assert!(matches!(model.steady_state(f64::NAN), Err(SteadyStateError::NotFinite(_))));
    }

    /// Two inputs acting identically on a stable scalar state: the steady state's input is not
    /// unique.
    fn two_inputs_on_a_scalar_state() -> DiscreteModel {
        DiscreteModel {
            a: DMatrix::from_element(1, 1, 0.5),
            b: DMatrix::from_row_slice(1, 2, &[1.0, 1.0]),
            c: DMatrix::from_element(1, 1, 1.0),
            ts: 0.1,
        }
    }

    #[test]
    fn an_lti_steady_state_is_least_norm_when_not_unique() {
        // Two inputs acting identically on a stable scalar state: u_r splits evenly.
        let model = two_inputs_on_a_scalar_state();
        let (x, u) = model.steady_state(2.0).unwrap();
        assert!((x[0] - 2.0).abs() < 1e-12 && (u[0] - 0.5).abs() < 1e-12 && (u[1] - 0.5).abs() < 1e-12, "{x} {u}");
        // Output = derivative-like state that must be zero at rest: unreachable for r ≠ 0.
        let model = DiscreteModel {
            a: DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0]),
            b: DMatrix::from_row_slice(2, 1, &[0.005, 0.1]),
            c: DMatrix::from_row_slice(1, 2, &[0.0, 1.0]),
            ts: 0.1,
        };
        let e = model.steady_state(1.0).unwrap_err();
        assert!(matches!(e, SteadyStateError::Unreachable { .. }), "{e}");
        assert!(model.steady_state(0.0).is_ok());
    }

    #[test]
    fn the_kept_gain_gives_every_reference_what_the_model_solves_for() {
        let model = two_inputs_on_a_scalar_state();
        let gain = SteadyStateGain::of(&model);
        let mut u_r = [9.0; 2];
        for r in [2.0, -0.3, 0.0] {
            let (x, u) = model.steady_state(r).unwrap();
            assert_eq!(gain.at(r).unwrap(), (x, u.clone()));
            gain.input_into(r, &mut u_r).unwrap();
            assert_eq!(u_r.as_slice(), u.as_slice(), "r = {r}");
        }
        assert!(matches!(gain.input_into(f64::NAN, &mut u_r), Err(SteadyStateError::NotFinite(r)) if r.is_nan()));
        // Unreachable for r ≠ 0 with the residual of that r; the origin still holds.
        let model = DiscreteModel {
            a: DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0]),
            b: DMatrix::from_row_slice(2, 1, &[0.005, 0.1]),
            c: DMatrix::from_row_slice(1, 2, &[0.0, 1.0]),
            ts: 0.1,
        };
        let gain = SteadyStateGain::of(&model);
        assert_eq!(gain.input_into(2.0, &mut u_r).unwrap_err(), model.steady_state(2.0).unwrap_err());
        gain.input_into(0.0, &mut u_r).unwrap();
        assert_eq!(u_r[0], 0.0);
    }

    #[test]
    fn a_continuous_lti_plant_is_discretized_and_a_discrete_one_kept() {
        let c = lti_config("[plant.lti]\nA = [[0.0, 1.0], [0.0, 0.0]]\nB = [[0.0], [1.0]]\n").unwrap();
        let m = nominal_model(&c.plant).unwrap();
        let ts = 0.02;
        assert!((m.a.clone() - DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0])).amax() < 1e-15);
        assert!((m.b.clone() - DMatrix::from_row_slice(2, 1, &[ts * ts / 2.0, ts])).amax() < 1e-15);
        assert_eq!(m.c, DMatrix::from_row_slice(1, 2, &[1.0, 0.0]));
        let (x, u) = m.steady_state(3.0).unwrap();
        assert!((x[0] - 3.0).abs() < 1e-12 && x[1].abs() < 1e-12 && u[0].abs() < 1e-12);
        let c = lti_config(
            "[plant.lti]\ndiscrete = true\nA = [[0.9, 0.1], [0.0, 0.8]]\nB = [[0.0], [1.0]]\nC = [[0.0, 1.0]]\n",
        )
        .unwrap();
        let m = nominal_model(&c.plant).unwrap();
        assert_eq!(m.a, DMatrix::from_row_slice(2, 2, &[0.9, 0.1, 0.0, 0.8]));
        assert_eq!(m.c, DMatrix::from_row_slice(1, 2, &[0.0, 1.0]));
    }

    #[test]
    fn bad_plant_configs_are_refused_naming_the_field() {
        let cases: &[(&str, &str)] = &[
            ("", "mine.toml: plant.lti: missing"),
            ("[plant.lti]\nA = [[0.0, 1.0], [0.0]]\nB = [[0.0], [1.0]]\n", "plant.lti.A[1]: 1 numbers but row 0 has 2"),
            ("[plant.lti]\nA = [[0.0, 1.0, 2.0]]\nB = [[0.0]]\n", "plant.lti.A[0]: 3 numbers but A has 1 rows"),
            (
                "[plant.lti]\nA = [[0.0, 1.0], [0.0, 0.0]]\nB = [[0.0]]\n",
                "plant.lti.B: 1 rows but the plant has 2 states",
            ),
            (
                "[plant.lti]\nA = [[0.0, 1.0], [0.0, 0.0]]\nB = [[0.0, 1.0], [1.0, 1.0]]\n",
                "plant.lti.B[0]: 2 numbers but plant.u_min gives 1 input",
            ),
            ("[plant.lti]\nA = [[0.0, 1.0], [0.0, nan]]\nB = [[0.0], [1.0]]\n", "plant.lti.A[1][1]: NaN is not finite"),
            (
                "[plant.lti]\nA = [[0.0, 1.0], [0.0, 0.0]]\nB = [[0.0], [1.0]]\nC = [[1.0]]\n",
                "plant.lti.C[0]: 1 numbers but A has 2 states",
            ),
            ("[plant.lti]\nA = [[1e300, 0.0], [0.0, 0.0]]\nB = [[0.0], [1.0]]\n", "plant.lti.A: the ZOH"),
            ("[plant.lti]\nA = [[0.0]]\nB = [[1.0]]\n", "plant.x0: 2 numbers but the plant has 1 states"),
        ];
        for (extra, want) in cases {
            let e = lti_config(extra).unwrap_err().to_string();
            assert!(e.contains(want), "for {extra:?}: got {e:?}, want {want:?}");
        }
        let heli: &[(&str, &str)] = &[
            ("[plant.helicopter]\njp = 0.0\n", "mine.toml: plant.helicopter.jp: 0 kg m² is not positive"),
            ("[plant.helicopter]\ndp = inf\n", "plant.helicopter.dp: inf is not finite"),
            ("[plant.helicopter]\nkpp = 0.0\n", "plant.helicopter.kpp: 0"),
            ("[plant.helicopter]\nrk4_substeps = 0\n", "plant.helicopter.rk4_substeps: 0 is not in 1..=100000"),
            ("[plant]\nx0 = [0.1]\n", "plant.x0: 1 numbers but the plant has 2 states"),
            ("[plant]\nu_min = [-1.0, -1.0]\nu_max = [1.0, 1.0]\n", "plant.u_min: 2 inputs but the helicopter has 1"),
        ];
        for (text, want) in heli {
            let e = Config::from_toml_str(text, "mine.toml").unwrap_err().to_string();
            assert!(e.contains(want), "for {text:?}: got {e:?}, want {want:?}");
        }
    }
}

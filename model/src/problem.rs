//! What the configuration asks of the controller beyond the input box and the state box, on
//! the controller's state: the stage weight Q of the MPC (20) and the general rows G x ≤ g on
//! the predicted states x₁ … x_N. The expert MPC and the learner's constraints both take them
//! from here, so they agree.
//!
//! - Q = diag(`expert.q`) + Cᵀ diag(`expert.q_y`) C + Σ_j `expert.q_du`[j] e_jᵀ e_j, where
//!   e_j x_{k+1} = u_k − u_{k−1} ([`ProcessModel::rate_row`]). With a disturbance estimate d̂ in
//!   the state, y = C x + d̂ and d̂ − d̂_r is zero along every prediction (d̂ is predicted
//!   constant and the target carries it), so the output weight is put on the model state only.
//! - Rows: C_i x ≤ `expert.y_max`[i], −C_i x ≤ −`expert.y_min`[i] (finite entries), and
//!   ±e_j x ≤ `expert.du_max`[j], the rate bound on every step including the first (x₀ holds the
//!   input applied last).

use crate::config::{Config, ConfigError};
use crate::plant::process::ProcessModel;
use crate::plant::DiscreteModel;
use nalgebra::DMatrix;

/// Q and G x ≤ g. See the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct StateProblem {
    /// The stage weight Q (n × n, positive semidefinite).
    pub q: DMatrix<f64>,
    /// G's rows (n numbers each).
    pub rows: Vec<Vec<f64>>,
    /// g.
    pub rhs: Vec<f64>,
}

/// Checks the `[expert]` keys of this module against the model and builds Q and G x ≤ g.
///
/// # Errors
/// [`ConfigError::Invalid`] naming the field: a length other than the model's p or m, a weight
/// that is negative or not finite, an empty interval, a rate bound that is not positive, or a
/// rate bound or move weight on a plant whose state does not carry its last inputs.
pub fn state_problem(config: &Config, model: &DiscreteModel, origin: &str) -> Result<StateProblem, ConfigError> {
    let bad = |field: &str, message: String| ConfigError::Invalid {
        path: origin.to_string(),
        field: field.to_string(),
        message,
    };
    let (n, m, p) = (model.n(), model.m(), model.p());
    let e = &config.expert;
    let process: Option<ProcessModel> = crate::plant::process_model(&config.plant, origin)?;
    let length = |field: &str, v: &[f64], want: usize, what: &str| {
        if v.len() == want {
            Ok(())
        } else {
            Err(bad(field, format!("{} numbers but the plant has {want} {what}", v.len())))
        }
    };
    let weights = |field: &str, v: &[f64]| match v.iter().enumerate().find(|(_, v)| !(v.is_finite() && **v >= 0.0)) {
        Some((i, v)) => Err(bad(&format!("{field}[{i}]"), format!("{v} is not a non-negative weight"))),
        None => Ok(()),
    };
    let mut q = DMatrix::<f64>::zeros(n, n);
    // An empty expert.q leaves the state unweighted but through q_y and q_du.
    if !e.q.is_empty() {
        for (i, &w) in e.q.iter().enumerate().take(n) {
            q[(i, i)] = w;
        }
    }
    let nx = process.as_ref().filter(|p| p.estimates_disturbance()).map_or(n, |p| p.model_states());
    if let Some(q_y) = &e.q_y {
        length("expert.q_y", q_y, p, "outputs")?;
        weights("expert.q_y", q_y)?;
        let c = model.c.columns(0, nx);
        let weighted = c.transpose() * DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(q_y)) * c;
        let mut block = q.view_mut((0, 0), (nx, nx));
        block += weighted;
    }
    let carried = |field: &str| -> Result<&ProcessModel, ConfigError> {
        process.as_ref().ok_or_else(|| {
            bad(
                field,
                "needs a plant whose state carries its last inputs (plant.kind = \"fopdt\"; a helicopter's or an \
                 [plant.lti]'s state does not)"
                    .to_string(),
            )
        })
    };
    if let Some(q_du) = &e.q_du {
        let plant = carried("expert.q_du")?;
        length("expert.q_du", q_du, m, "inputs")?;
        weights("expert.q_du", q_du)?;
        for (j, &w) in q_du.iter().enumerate() {
            let row = nalgebra::DVector::from_vec(plant.rate_row(j));
            q += &row * row.transpose() * w;
        }
    }
    let (mut rows, mut rhs) = (Vec::new(), Vec::new());
    let bounds = |field: &str, lo: &Option<Vec<f64>>, hi: &Option<Vec<f64>>, len: usize, what: &str| {
        for (key, v, open) in [("min", lo, f64::NEG_INFINITY), ("max", hi, f64::INFINITY)] {
            let Some(v) = v else { continue };
            length(&format!("{field}_{key}"), v, len, what)?;
            if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite() && **x != open) {
                return Err(bad(&format!("{field}_{key}[{i}]"), format!("{x} bounds nothing (use {open} for none)")));
            }
        }
        if let (Some(lo), Some(hi)) = (lo, hi) {
            if let Some(i) = (0..len).find(|&i| lo[i] > hi[i]) {
                return Err(bad(
                    &format!("{field}_min[{i}]/{field}_max[{i}]"),
                    format!("[{}, {}] is empty", lo[i], hi[i]),
                ));
            }
        }
        Ok::<(), ConfigError>(())
    };
    bounds("expert.y", &e.y_min, &e.y_max, p, "outputs")?;
    for i in 0..p {
        let c: Vec<f64> = model.c.row(i).iter().copied().collect();
        if let Some(hi) = e.y_max.as_ref().map(|v| v[i]).filter(|v| v.is_finite()) {
            rows.push(c.clone());
            rhs.push(hi);
        }
        if let Some(lo) = e.y_min.as_ref().map(|v| v[i]).filter(|v| v.is_finite()) {
            rows.push(c.iter().map(|x| -x).collect());
            rhs.push(-lo);
        }
    }
    if let Some(du_max) = &e.du_max {
        let plant = carried("expert.du_max")?;
        length("expert.du_max", du_max, m, "inputs")?;
        for (j, &bound) in du_max.iter().enumerate() {
            if !(bound > 0.0) {
                return Err(bad(
                    &format!("expert.du_max[{j}]"),
                    format!("{bound} is not a positive change per sample"),
                ));
            }
            if bound.is_finite() {
                let row = plant.rate_row(j);
                rows.push(row.iter().map(|x| -x).collect());
                rhs.push(bound);
                rows.push(row);
                rhs.push(bound);
            }
        }
    }
    if let Some(u_target) = &e.u_target {
        length("expert.u_target", u_target, m, "inputs")?;
        if process.is_none() {
            return Err(bad(
                "expert.u_target",
                "is the preference of a process plant's target calculation (plant.kind = \"fopdt\")".to_string(),
            ));
        }
        if let Some((i, v)) = u_target.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(bad(&format!("expert.u_target[{i}]"), format!("{v} is not finite")));
        }
    }
    Ok(StateProblem { q, rows, rhs })
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::nominal_model;

    fn fractionator() -> Config {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/fractionator.toml");
        Config::from_toml_str(&std::fs::read_to_string(path).unwrap(), path).unwrap()
    }

    #[test]
    fn the_fractionators_weights_and_rows_are_its_outputs_and_its_inputs_moves() {
        let c = fractionator();
        let model = nominal_model(&c.plant).unwrap();
        let process = crate::plant::process_model(&c.plant, "f").unwrap().unwrap();
        let problem = state_problem(&c, &model, "f").unwrap();
        // y7 ≥ −0.5, then ±(u_k − u_{k−1}) ≤ 0.2 for each input.
        assert_eq!(problem.rows.len(), 1 + 6);
        let y7: Vec<f64> = model.c.row(2).iter().map(|v| -v).collect();
        assert_eq!((problem.rows[0].as_slice(), problem.rhs[0]), (y7.as_slice(), 0.5));
        for j in 0..3 {
            let rate = process.rate_row(j);
            assert_eq!(problem.rows[2 + 2 * j], rate);
            assert!(problem.rhs[1 + 2 * j..3 + 2 * j].iter().all(|&g| g == 0.2));
        }
        // xᵀQx = Σ q_y (C x)² + Σ q_du (Δu)², the disturbance estimate unweighted.
        let x = DMatrix::from_fn(33, 1, |i, _| ((i * 7) % 11) as f64 * 0.1 - 0.5);
        let y = model.c.columns(0, 30) * x.rows(0, 30);
        let moves: f64 =
            (0..3).map(|j| process.rate_row(j).iter().zip(x.iter()).map(|(e, v)| e * v).sum::<f64>().powi(2)).sum();
        let want = y[0] * y[0] + y[1] * y[1] + 0.1 * moves;
        assert!(((x.transpose() * &problem.q * &x)[(0, 0)] - want).abs() < 1e-12);
        assert!(problem.q.rows(30, 3).iter().all(|&v| v == 0.0));
    }

    #[test]
    fn bad_keys_are_refused_naming_the_field() {
        let with = |text: &str| Config::from_toml_str(text, "c.toml").unwrap_err().to_string();
        let e = with("[expert]\nq_du = [0.1]\n");
        assert!(e.contains("expert.q_du") && e.contains("last inputs"), "{e}");
        let e = with("[expert]\ndu_max = [0.1]\n");
        assert!(e.contains("expert.du_max") && e.contains("fopdt"), "{e}");
        let e = with("[expert]\ny_min = [0.0, 0.0]\n");
        assert!(e.contains("expert.y_min") && e.contains("2 numbers but the plant has 1 outputs"), "{e}");
        let e = with("[expert]\ny_min = [1.0]\ny_max = [0.0]\n");
        assert!(e.contains("expert.y_min[0]/expert.y_max[0]") && e.contains("empty"), "{e}");
        let e = with("[expert]\nq_y = [-1.0]\n");
        assert!(e.contains("expert.q_y[0]") && e.contains("non-negative"), "{e}");
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/fractionator.toml")).unwrap();
        let e = with(&text.replace("du_max = [0.2, 0.2, 0.2]", "du_max = [0.2, 0.0, 0.2]"));
        assert!(e.contains("expert.du_max[1]") && e.contains("not a positive change"), "{e}");
        let e = with(&text.replace("u_target = [0.0, 0.0, -0.5]", "u_target = [0.0, -0.5]"));
        assert!(e.contains("expert.u_target") && e.contains("2 numbers but the plant has 3 inputs"), "{e}");
        let e = with(&text.replace("outputs = [0, 1]", "outputs = [0, 5]"));
        assert!(e.contains("reference.outputs[1]") && e.contains("5 is not an output"), "{e}");
        let e = with(&text.replace("disturbances = 2", "disturbances = 1"));
        assert!(e.contains("plant.fopdt.disturbances") && e.contains("5 input columns"), "{e}");
    }
}

//! The learner's feasible set U(s) = {u : M u ≤ W(s)} (Theorem 2).
//!
//! Three kinds of rows, in this order:
//! 1. the input box u_min ≤ u ≤ u_max (one row per finite bound);
//! 2. constant rows M u ≤ W;
//! 3. state constraints pulled back through a nominal model x⁺ = A x + B u (DESIGN.md §2):
//!    H (A x + B u) ≤ h, i.e. rows H B u ≤ h − H A x. The state x is the first n features of s.
//!
//! So M is constant and W(s) = w₀ + W_s s is affine in s: everything that depends on M is
//! prepared once per θ, and a solve only evaluates W(s).
//!
//! The description ([`ConstraintSpec`]) is what users write in TOML; [`LearnerConstraints`] is
//! its validated, fixed-capacity form used in the hard loop.

use crate::limits::{MAX_FEATURES, MAX_INPUTS, MAX_ROWS, MAX_STATES};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// State constraints through the nominal model x⁺ = A x + B u (DESIGN.md §2).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateConstraintSpec {
    /// Nominal A (n rows of n numbers).
    #[serde(rename = "A")]
    pub a: Vec<Vec<f64>>,
    /// Nominal B (n rows of m numbers).
    #[serde(rename = "B")]
    pub b: Vec<Vec<f64>>,
    /// Lower bound on the next state (n numbers; use a large magnitude for "none").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x_min: Option<Vec<f64>>,
    /// Upper bound on the next state (n numbers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x_max: Option<Vec<f64>>,
    /// General rows H x⁺ ≤ h (rows of n numbers).
    #[serde(rename = "H", default, skip_serializing_if = "Vec::is_empty")]
    pub h_rows: Vec<Vec<f64>>,
    /// Right-hand side of the general rows.
    #[serde(rename = "h", default, skip_serializing_if = "Vec::is_empty")]
    pub h_rhs: Vec<f64>,
}

/// The user's description of the learner's constraints (the `C.toml` of `controller eval`).
///
/// ```toml
/// u_min = [-24.0]
/// u_max = [24.0]
/// M = [[1.0]]          # optional constant rows M u ≤ W
/// W = [20.0]
/// [state]              # optional: H (A x + B u) ≤ h, x = the first n features
/// A = [[1.0, 0.02], [-0.03, 0.99]]
/// B = [[0.0], [0.0006]]
/// x_min = [-0.5, -2.0]
/// x_max = [0.5, 2.0]
/// ```
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConstraintSpec {
    /// Lower input bounds (m numbers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_min: Option<Vec<f64>>,
    /// Upper input bounds (m numbers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_max: Option<Vec<f64>>,
    /// Constant rows (each m numbers).
    #[serde(rename = "M", default, skip_serializing_if = "Vec::is_empty")]
    pub m_rows: Vec<Vec<f64>>,
    /// Right-hand side of the constant rows.
    #[serde(rename = "W", default, skip_serializing_if = "Vec::is_empty")]
    pub w: Vec<f64>,
    /// State constraints through the nominal model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<StateConstraintSpec>,
}

/// What is wrong with a constraint description. The message names the field and the value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConstraintError {
    /// A field has the wrong length.
    #[error("{field}: {found} {unit} where {expected} were expected")]
    Shape {
        /// The field (`u_max`, `M row 2`, `state.B row 0`, …).
        field: String,
        /// Length found.
        found: usize,
        /// Length expected.
        expected: usize,
        /// "numbers" or "rows".
        unit: &'static str,
    },
    /// A number is NaN or infinite.
    #[error("{field}: {value} is not a finite number")]
    NonFinite {
        /// The field and index.
        field: String,
        /// The value.
        value: f64,
    },
    /// A lower bound is above its upper bound: the feasible set is empty.
    #[error("{field}: lower bound {lower} is above upper bound {upper}, so no input is feasible")]
    EmptyBox {
        /// The field and index.
        field: String,
        /// The lower bound.
        lower: f64,
        /// The upper bound.
        upper: f64,
    },
    /// More rows or dimensions than the fixed capacities allow.
    #[error("{what} = {value} exceeds the capacity {max}")]
    Capacity {
        /// What.
        what: &'static str,
        /// Value.
        value: usize,
        /// Capacity.
        max: usize,
    },
    /// The input dimension cannot be inferred (no bounds, rows or model).
    #[error("the constraints do not say how many inputs there are: give u_min/u_max, M or state.B")]
    UnknownInputDimension,
    /// The dimensions disagree with those of θ or of the features.
    #[error("{what}: {found} (inputs or states), but {against} has {expected}")]
    Mismatch {
        /// Which dimension.
        what: &'static str,
        /// Value in the constraints.
        found: usize,
        /// What it was compared against.
        against: &'static str,
        /// Value there.
        expected: usize,
    },
    /// A file could not be read or parsed.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: String,
        /// What went wrong, with line and column where the parser gives them.
        message: String,
    },
    /// The constant rows admit no input at all.
    #[error("the constant constraints (input box and M u <= W) admit no input: the feasible set is empty")]
    Infeasible,
}

impl ConstraintSpec {
    /// Parses TOML text; `origin` names the file in messages.
    ///
    /// # Errors
    /// [`ConstraintError::File`] with the parser's line and column.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<ConstraintSpec, ConstraintError> {
        toml::from_str(text).map_err(|e| ConstraintError::File {
            path: origin.to_string(),
            message: e.to_string().trim_end().to_string(),
        })
    }

    /// Reads a TOML file.
    ///
    /// # Errors
    /// [`ConstraintError::File`] naming the file.
    pub fn read_toml_file(path: &Path) -> Result<ConstraintSpec, ConstraintError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConstraintError::File { path: name.clone(), message: e.to_string() })?;
        ConstraintSpec::from_toml_str(&text, &name)
    }

    /// The input dimension m this description implies, if it says.
    pub fn input_dim(&self) -> Option<usize> {
        self.input_dim_source().map(|(_, m)| m)
    }

    /// The input dimension and the field it was read from.
    fn input_dim_source(&self) -> Option<(&'static str, usize)> {
        self.u_min
            .as_ref()
            .map(|v| ("u_min", v.len()))
            .or(self.u_max.as_ref().map(|v| ("u_max", v.len())))
            .or(self.m_rows.first().map(|v| ("M row 0", v.len())))
            .or(self.state.as_ref().and_then(|s| s.b.first().map(|v| ("state.B row 0", v.len()))))
    }

    /// The learner's constraints of a configured system: the plant's input box and, when the
    /// expert has a state box (`expert.x_min`/`expert.x_max`), that box on the next state pulled
    /// back through the nominal model (DESIGN.md §2). The trainer's learning and the controller's
    /// policy both use this, so they agree on U(s).
    pub fn for_config(config: &crate::config::Config, model: &crate::plant::DiscreteModel) -> ConstraintSpec {
        let rows = |m: &nalgebra::DMatrix<f64>| -> Vec<Vec<f64>> {
            (0..m.nrows()).map(|i| m.row(i).iter().copied().collect()).collect()
        };
        let mut spec = ConstraintSpec::input_box(&config.plant.u_min, &config.plant.u_max);
        if config.expert.x_min.is_some() || config.expert.x_max.is_some() {
            spec.state = Some(StateConstraintSpec {
                a: rows(&model.a),
                b: rows(&model.b),
                x_min: config.expert.x_min.clone(),
                x_max: config.expert.x_max.clone(),
                ..StateConstraintSpec::default()
            });
        }
        spec
    }

    /// An input box only.
    pub fn input_box(u_min: &[f64], u_max: &[f64]) -> ConstraintSpec {
        ConstraintSpec { u_min: Some(u_min.to_vec()), u_max: Some(u_max.to_vec()), ..ConstraintSpec::default() }
    }
}

/// The validated rows M u ≤ w₀ + W_s s in fixed capacity.
#[derive(Clone, PartialEq)]
pub struct LearnerConstraints {
    m: usize,
    n_s: usize,
    d: usize,
    /// Number of leading features W_s reads (0 without state constraints, n with them).
    n_w: usize,
    rows: [[f64; MAX_INPUTS]; MAX_ROWS],
    w0: [f64; MAX_ROWS],
    w_s: [[f64; MAX_STATES]; MAX_ROWS],
    /// Index of the first row whose right-hand side depends on s.
    first_state_row: usize,
    u_lo: [f64; MAX_INPUTS],
    u_hi: [f64; MAX_INPUTS],
}

impl std::fmt::Debug for LearnerConstraints {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearnerConstraints")
            .field("m", &self.m)
            .field("n_s", &self.n_s)
            .field("d", &self.d)
            .field("state_rows", &(self.d - self.first_state_row))
            .finish()
    }
}

fn check_len(field: &str, v: &[f64], expected: usize) -> Result<(), ConstraintError> {
    if v.len() != expected {
        return Err(ConstraintError::Shape { field: field.to_string(), found: v.len(), expected, unit: "numbers" });
    }
    for (i, &value) in v.iter().enumerate() {
        if !value.is_finite() {
            return Err(ConstraintError::NonFinite { field: format!("{field}[{i}]"), value });
        }
    }
    Ok(())
}

fn check_rows(field: &str, rows: &[Vec<f64>], n_rows: usize, n_cols: usize) -> Result<(), ConstraintError> {
    if rows.len() != n_rows {
        return Err(ConstraintError::Shape {
            field: field.to_string(),
            found: rows.len(),
            expected: n_rows,
            unit: "rows",
        });
    }
    for (i, row) in rows.iter().enumerate() {
        check_len(&format!("{field} row {i}"), row, n_cols)?;
    }
    Ok(())
}

impl LearnerConstraints {
    /// Validates a description against the input dimension m and feature dimension n_s.
    ///
    /// Pass `m = None` to take m from the description. State constraints read the first n
    /// features, so they need n ≤ n_s.
    ///
    /// # Errors
    /// A [`ConstraintError`] naming the field and what is wrong.
    pub fn compile(spec: &ConstraintSpec, m: Option<usize>, n_s: usize) -> Result<LearnerConstraints, ConstraintError> {
        let m = match (m, spec.input_dim_source()) {
            (Some(m), Some((what, found))) if found != m => {
                return Err(ConstraintError::Mismatch { what, found, against: "theta (inputs m)", expected: m })
            }
            (Some(m), _) | (None, Some((_, m))) => m,
            (None, None) => return Err(ConstraintError::UnknownInputDimension),
        };
        if m == 0 || m > MAX_INPUTS {
            return Err(ConstraintError::Capacity { what: "number of inputs m", value: m, max: MAX_INPUTS });
        }
        if n_s > MAX_FEATURES {
            return Err(ConstraintError::Capacity { what: "feature dimension n_s", value: n_s, max: MAX_FEATURES });
        }
        let mut c = LearnerConstraints {
            m,
            n_s,
            d: 0,
            n_w: 0,
            rows: [[0.0; MAX_INPUTS]; MAX_ROWS],
            w0: [0.0; MAX_ROWS],
            w_s: [[0.0; MAX_STATES]; MAX_ROWS],
            first_state_row: 0,
            u_lo: [f64::NEG_INFINITY; MAX_INPUTS],
            u_hi: [f64::INFINITY; MAX_INPUTS],
        };
        if let Some(lo) = &spec.u_min {
            check_len("u_min", lo, m)?;
            c.u_lo[..m].copy_from_slice(lo);
        }
        if let Some(hi) = &spec.u_max {
            check_len("u_max", hi, m)?;
            c.u_hi[..m].copy_from_slice(hi);
        }
        for i in 0..m {
            if c.u_lo[i] > c.u_hi[i] {
                return Err(ConstraintError::EmptyBox {
                    field: format!("u_min[{i}]/u_max[{i}]"),
                    lower: c.u_lo[i],
                    upper: c.u_hi[i],
                });
            }
        }
        for i in 0..m {
            if c.u_hi[i].is_finite() {
                let mut row = [0.0; MAX_INPUTS];
                row[i] = 1.0;
                c.push_row(&row, c.u_hi[i])?;
            }
            if c.u_lo[i].is_finite() {
                let mut row = [0.0; MAX_INPUTS];
                row[i] = -1.0;
                c.push_row(&row, -c.u_lo[i])?;
            }
        }
        check_rows("M", &spec.m_rows, spec.m_rows.len(), m)?;
        check_len("W", &spec.w, spec.m_rows.len())?;
        for (row, &w) in spec.m_rows.iter().zip(&spec.w) {
            let mut r = [0.0; MAX_INPUTS];
            r[..m].copy_from_slice(row);
            c.push_row(&r, w)?;
        }
        c.first_state_row = c.d;
        if let Some(state) = &spec.state {
            c.add_state_rows(state)?;
        }
        Ok(c)
    }

    fn push_row(&mut self, row: &[f64; MAX_INPUTS], w: f64) -> Result<usize, ConstraintError> {
        if self.d >= MAX_ROWS {
            return Err(ConstraintError::Capacity {
                what: "number of constraint rows d",
                value: self.d + 1,
                max: MAX_ROWS,
            });
        }
        self.rows[self.d] = *row;
        self.w0[self.d] = w;
        self.d += 1;
        Ok(self.d - 1)
    }

    fn add_state_rows(&mut self, state: &StateConstraintSpec) -> Result<(), ConstraintError> {
        let m = self.m;
        let n = state.a.len();
        if n == 0 || n > MAX_STATES {
            return Err(ConstraintError::Capacity { what: "state.A rows (states n)", value: n, max: MAX_STATES });
        }
        if n > self.n_s {
            return Err(ConstraintError::Mismatch {
                what: "number of states n",
                found: n,
                against: "the feature vector s",
                expected: self.n_s,
            });
        }
        check_rows("state.A", &state.a, n, n)?;
        check_rows("state.B", &state.b, n, m)?;
        // Collect the rows of H (unit rows for the bounds, then the general rows).
        let mut h_list: Vec<(Vec<f64>, f64)> = Vec::new();
        if let Some(hi) = &state.x_max {
            check_len("state.x_max", hi, n)?;
            for (i, &v) in hi.iter().enumerate() {
                let mut row = vec![0.0; n];
                row[i] = 1.0;
                h_list.push((row, v));
            }
        }
        if let Some(lo) = &state.x_min {
            check_len("state.x_min", lo, n)?;
            for (i, &v) in lo.iter().enumerate() {
                if let Some(hi) = &state.x_max {
                    if v > hi[i] {
                        return Err(ConstraintError::EmptyBox {
                            field: format!("state.x_min[{i}]/state.x_max[{i}]"),
                            lower: v,
                            upper: hi[i],
                        });
                    }
                }
                let mut row = vec![0.0; n];
                row[i] = -1.0;
                h_list.push((row, -v));
            }
        }
        check_rows("state.H", &state.h_rows, state.h_rows.len(), n)?;
        check_len("state.h", &state.h_rhs, state.h_rows.len())?;
        for (row, &v) in state.h_rows.iter().zip(&state.h_rhs) {
            h_list.push((row.clone(), v));
        }
        self.n_w = n;
        for (h_row, h_rhs) in h_list {
            // Row of M: H B; right-hand side: h − H A x.
            let mut row = [0.0; MAX_INPUTS];
            for (j, r) in row.iter_mut().enumerate().take(m) {
                *r = (0..n).map(|k| h_row[k] * state.b[k][j]).sum();
            }
            let idx = self.push_row(&row, h_rhs)?;
            for i in 0..n {
                self.w_s[idx][i] = -(0..n).map(|k| h_row[k] * state.a[k][i]).sum::<f64>();
            }
        }
        Ok(())
    }

    /// Builds constraints directly from rows M u ≤ W (constant), for tests and for the solver's
    /// own users. The input box stays open.
    ///
    /// # Errors
    /// Shape, finiteness or capacity errors.
    pub fn from_rows(m: usize, rows: &[Vec<f64>], w: &[f64]) -> Result<LearnerConstraints, ConstraintError> {
        let spec = ConstraintSpec { m_rows: rows.to_vec(), w: w.to_vec(), ..ConstraintSpec::default() };
        LearnerConstraints::compile(&spec, Some(m), 0)
    }

    /// Number of inputs m.
    pub fn m(&self) -> usize {
        self.m
    }

    /// Feature dimension n_s these constraints were checked against.
    pub fn n_s(&self) -> usize {
        self.n_s
    }

    /// Number of rows d.
    pub fn d(&self) -> usize {
        self.d
    }

    /// Row j of M (capacity-sized; entries beyond m are zero).
    pub fn row(&self, j: usize) -> &[f64; MAX_INPUTS] {
        &self.rows[j]
    }

    /// The input box (−∞/+∞ where open).
    pub fn input_box(&self) -> (&[f64], &[f64]) {
        (&self.u_lo[..self.m], &self.u_hi[..self.m])
    }

    /// Whether any row's right-hand side depends on s.
    pub fn depends_on_state(&self) -> bool {
        self.first_state_row < self.d
    }

    /// Prefetches what [`write_rhs`](Self::write_rhs) and [`clamp_to_box`](Self::clamp_to_box)
    /// read (see [`crate::prefetch`]).
    pub fn prefetch(&self) {
        use crate::prefetch::prefetch;
        let d = self.d.min(MAX_ROWS);
        prefetch(&self.m);
        prefetch(&self.w0[..d]);
        for j in self.first_state_row.min(d)..d {
            prefetch(&self.w_s[j][..self.n_w.min(MAX_STATES)]);
        }
        prefetch(&self.u_lo[..self.m.min(MAX_INPUTS)]);
        prefetch(&self.u_hi[..self.m.min(MAX_INPUTS)]);
    }

    /// W(s) = w₀ + W_s s into `w` (length ≥ d). Allocation-free; O(d) plus O(n·rows) for the
    /// state rows.
    #[inline]
    pub fn write_rhs(&self, s: &[f64], w: &mut [f64]) {
        w[..self.d].copy_from_slice(&self.w0[..self.d]);
        for j in self.first_state_row..self.d {
            let mut v = w[j];
            for (k, &sk) in s.iter().enumerate().take(self.n_w) {
                v += self.w_s[j][k] * sk;
            }
            w[j] = v;
        }
    }

    /// Clamps u into the input box, componentwise.
    #[inline]
    pub fn clamp_to_box(&self, u: &mut [f64]) {
        for (i, ui) in u.iter_mut().enumerate().take(self.m) {
            *ui = ui.max(self.u_lo[i]).min(self.u_hi[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_input_box_becomes_one_row_per_finite_bound() {
        let c = LearnerConstraints::compile(&ConstraintSpec::input_box(&[-24.0], &[24.0]), None, 6).unwrap();
        assert_eq!((c.m(), c.d()), (1, 2));
        let mut w = [0.0; 2];
        c.write_rhs(&[0.0; 6], &mut w);
        assert_eq!(w, [24.0, 24.0]);
        assert_eq!(c.row(0)[0], 1.0);
        assert_eq!(c.row(1)[0], -1.0);
        assert!(!c.depends_on_state());
    }

    #[test]
    fn state_rows_are_pulled_back_through_the_model() {
        let text = r#"
            u_min = [-1.0]
            u_max = [1.0]
            [state]
            A = [[1.0, 0.1], [0.0, 1.0]]
            B = [[0.0], [0.5]]
            x_max = [2.0, 3.0]
        "#;
        let spec = ConstraintSpec::from_toml_str(text, "c.toml").unwrap();
        let c = LearnerConstraints::compile(&spec, Some(1), 6).unwrap();
        assert_eq!(c.d(), 4);
        // Row for x⁺₁ ≤ 3: B row 1 = 0.5; rhs 3 − (0·x0 + 1·x1).
        assert_eq!(c.row(3)[0], 0.5);
        let mut w = [0.0; 4];
        c.write_rhs(&[1.0, 2.0, 0.0, 0.0, 0.0, 0.0], &mut w);
        assert!((w[2] - (2.0 - (1.0 + 0.2))).abs() < 1e-15);
        assert!((w[3] - (3.0 - 2.0)).abs() < 1e-15);
    }

    #[test]
    fn errors_name_the_field() {
        let bad = ConstraintSpec { u_min: Some(vec![1.0]), u_max: Some(vec![0.0]), ..Default::default() };
        let e = LearnerConstraints::compile(&bad, None, 2).unwrap_err();
        assert!(e.to_string().contains("u_min[0]/u_max[0]: lower bound 1 is above upper bound 0"), "{e}");

        let bad = ConstraintSpec { m_rows: vec![vec![1.0, 2.0], vec![1.0]], w: vec![0.0, 0.0], ..Default::default() };
        let e = LearnerConstraints::compile(&bad, None, 2).unwrap_err();
        assert_eq!(e.to_string(), "M row 1: 1 numbers where 2 were expected");

        let bad = ConstraintSpec { m_rows: vec![vec![1.0]], w: vec![], ..Default::default() };
        let e = LearnerConstraints::compile(&bad, None, 2).unwrap_err();
        assert_eq!(e.to_string(), "W: 0 numbers where 1 were expected");

        let bad = ConstraintSpec { u_max: Some(vec![f64::NAN]), ..Default::default() };
        assert!(LearnerConstraints::compile(&bad, None, 2).unwrap_err().to_string().starts_with("u_max[0]: NaN"));

        let e =
            LearnerConstraints::compile(&ConstraintSpec::input_box(&[0.0, 0.0], &[1.0, 1.0]), Some(1), 2).unwrap_err();
        assert!(matches!(e, ConstraintError::Mismatch { found: 2, expected: 1, .. }));

        assert_eq!(
            LearnerConstraints::compile(&ConstraintSpec::default(), None, 2).unwrap_err(),
            ConstraintError::UnknownInputDimension
        );
    }

    #[test]
    fn the_configured_system_gets_its_input_box_and_the_experts_state_box() {
        let mut config = crate::config::Config::default_config();
        let model = crate::plant::nominal_model(&config.plant).unwrap();
        let spec = ConstraintSpec::for_config(&config, &model);
        assert_eq!((spec.u_min.as_deref(), spec.u_max.as_deref()), (Some(&[-24.0][..]), Some(&[24.0][..])));
        assert!(spec.state.is_none());
        config.expert.x_max = Some(vec![0.5, 2.0]);
        let spec = ConstraintSpec::for_config(&config, &model);
        let c = LearnerConstraints::compile(&spec, Some(1), 6).unwrap();
        assert_eq!(c.d(), 4);
        assert!(c.depends_on_state());
    }

    #[test]
    fn unknown_toml_keys_are_refused_with_their_name() {
        let e = ConstraintSpec::from_toml_str("u_maxx = [1.0]\n", "c.toml").unwrap_err();
        let text = e.to_string();
        assert!(text.starts_with("c.toml:") && text.contains("u_maxx"), "{text}");
    }

    #[test]
    fn clamp_respects_open_and_closed_bounds() {
        let spec = ConstraintSpec { u_max: Some(vec![1.0, 2.0]), ..Default::default() };
        let c = LearnerConstraints::compile(&spec, None, 0).unwrap();
        let mut u = [5.0, -7.0];
        c.clamp_to_box(&mut u);
        assert_eq!(u, [1.0, -7.0]);
    }
}

//! The learner's feasible set U(s) = {U : M U ≤ W(s)} (Theorem 2).
//!
//! The decision U = (u₀, …, u_{H−1}) is the first H inputs of a plan, q = m·H numbers; H = 1 (the
//! paper) is the single input u. Three kinds of rows, in the order they are usually added, each
//! repeated for every step of the plan:
//! 1. the input box u_min ≤ u_k ≤ u_max (one row per finite bound), [`LearnerConstraints::add_input_box`];
//! 2. constant rows M u_k ≤ W, [`LearnerConstraints::add_row`];
//! 3. state constraints on the predicted states x₁ … x_H of a nominal model x⁺ = A x + B u:
//!    G x_k ≤ g with x_k = A^k x + Σ_{j<k} A^{k−1−j} B u_j, i.e. rows
//!    Σ_j G A^{k−1−j} B u_j ≤ g − G A^k x, [`LearnerConstraints::add_state_rows`]. The state x
//!    is the first n features of s.
//!
//! So M is constant and W(s) = w₀ + W_s s is affine in s: everything that depends on M is
//! prepared once per θ, and a solve only evaluates W(s).
//!
//! [`LearnerConstraints`] is the validated, fixed-capacity form used in the hard loop; it is
//! built from slices, without allocating. Every error names the field and the index.

use crate::limits::{MAX_DECISION, MAX_FEATURES, MAX_HORIZON, MAX_INPUTS, MAX_ROWS, MAX_STATES};
use crate::math::dot;

/// What is wrong with a constraint description. The message names the field and the value;
/// no variant allocates.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ConstraintError {
    /// A field has the wrong length.
    #[error("{field}{}: {found} {unit} where {expected} were expected", RowSuffix(*.row))]
    Shape {
        /// The field (`u_max`, `M`, `state.B`, …).
        field: &'static str,
        /// The row of the field, when the length of a row is wrong (`M row 2`).
        row: Option<usize>,
        /// Length found.
        found: usize,
        /// Length expected.
        expected: usize,
        /// "numbers" or "rows".
        unit: &'static str,
    },
    /// A number is NaN or infinite.
    #[error("{field}{}[{index}]: {value} is not a finite number", RowSuffix(*.row))]
    NonFinite {
        /// The field.
        field: &'static str,
        /// The row of the field, for a matrix.
        row: Option<usize>,
        /// The index within the row or vector.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A lower bound is above its upper bound: the feasible set is empty.
    #[error("{lower_field}[{index}]/{upper_field}[{index}]: lower bound {lower} is above upper bound {upper}, so no input is feasible")]
    EmptyBox {
        /// The field of the lower bounds (`u_min`, `state.x_min`).
        lower_field: &'static str,
        /// The field of the upper bounds.
        upper_field: &'static str,
        /// The index.
        index: usize,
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
    /// The constant rows admit no input at all.
    #[error("the constant constraints (input box and M u <= W) admit no input: the feasible set is empty")]
    Infeasible,
}

/// " row {r}" after a field's name when the error is within a row of it, nothing otherwise.
struct RowSuffix(Option<usize>);

impl core::fmt::Display for RowSuffix {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.0 {
            Some(row) => write!(f, " row {row}"),
            None => Ok(()),
        }
    }
}

/// The validated rows M U ≤ w₀ + W_s s in fixed capacity.
#[derive(Clone, PartialEq)]
pub struct LearnerConstraints {
    /// Plant inputs m.
    m: usize,
    /// Learner horizon H: the decision is the first H inputs of a plan.
    horizon: usize,
    /// Decision dimension q = m·H.
    q: usize,
    n_s: usize,
    d: usize,
    /// Whether state rows were added: until then every row's right-hand side is constant, and
    /// `first_state_row` follows the end of the rows.
    has_state_rows: bool,
    rows: [[f64; MAX_DECISION]; MAX_ROWS],
    w0: [f64; MAX_ROWS],
    w_s: [[f64; MAX_STATES]; MAX_ROWS],
    /// The nonzero entries of row j of W_s lie in w_first[j]..w_end[j] (empty for a row that
    /// does not depend on s): a process plant's state rows read a few of its delay states, and
    /// the rows of later steps' rate bounds none.
    w_first: [usize; MAX_ROWS],
    w_end: [usize; MAX_ROWS],
    /// Index of the first row whose right-hand side depends on s (d while there is none).
    first_state_row: usize,
    /// The input box repeated for every step of the plan (q entries).
    u_lo: [f64; MAX_DECISION],
    u_hi: [f64; MAX_DECISION],
}

impl core::fmt::Debug for LearnerConstraints {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("LearnerConstraints")
            .field("m", &self.m)
            .field("horizon", &self.horizon)
            .field("n_s", &self.n_s)
            .field("d", &self.d)
            .field("state_rows", &(self.d - self.first_state_row))
            .finish()
    }
}

fn check_len(field: &'static str, row: Option<usize>, v: &[f64], expected: usize) -> Result<(), ConstraintError> {
    if v.len() != expected {
        return Err(ConstraintError::Shape { field, row, found: v.len(), expected, unit: "numbers" });
    }
    for (index, &value) in v.iter().enumerate() {
        if !value.is_finite() {
            return Err(ConstraintError::NonFinite { field, row, index, value });
        }
    }
    Ok(())
}

/// State bounds: n numbers, each finite or `open` (−∞ for a lower bound, +∞ for an upper one).
fn check_bounds(field: &'static str, v: &[f64], expected: usize, open: f64) -> Result<(), ConstraintError> {
    if v.len() != expected {
        return Err(ConstraintError::Shape { field, row: None, found: v.len(), expected, unit: "numbers" });
    }
    match v.iter().position(|x| !x.is_finite() && *x != open) {
        Some(index) => Err(ConstraintError::NonFinite { field, row: None, index, value: v[index] }),
        None => Ok(()),
    }
}

fn check_rows<R: AsRef<[f64]>>(
    field: &'static str,
    rows: &[R],
    n_rows: usize,
    n_cols: usize,
) -> Result<(), ConstraintError> {
    if rows.len() != n_rows {
        return Err(ConstraintError::Shape { field, row: None, found: rows.len(), expected: n_rows, unit: "rows" });
    }
    for (i, row) in rows.iter().enumerate() {
        check_len(field, Some(i), row.as_ref(), n_cols)?;
    }
    Ok(())
}

impl LearnerConstraints {
    /// No rows yet, for m inputs and n_s features, at the paper's horizon H = 1; the input box
    /// is open.
    ///
    /// # Errors
    /// [`ConstraintError::Capacity`] when m is 0 or above [`MAX_INPUTS`], or n_s above
    /// [`MAX_FEATURES`].
    pub fn new(m: usize, n_s: usize) -> Result<LearnerConstraints, ConstraintError> {
        LearnerConstraints::with_horizon(m, n_s, 1)
    }

    /// No rows yet, for m inputs, n_s features and a plan of H inputs; the input box is open.
    ///
    /// # Errors
    /// [`ConstraintError::Capacity`] when m is 0 or above [`MAX_INPUTS`], H is 0 or above
    /// [`MAX_HORIZON`], m·H above [`MAX_DECISION`], or n_s above [`MAX_FEATURES`].
    pub fn with_horizon(m: usize, n_s: usize, horizon: usize) -> Result<LearnerConstraints, ConstraintError> {
        if m == 0 || m > MAX_INPUTS {
            return Err(ConstraintError::Capacity { what: "number of inputs m", value: m, max: MAX_INPUTS });
        }
        if horizon == 0 || horizon > MAX_HORIZON {
            return Err(ConstraintError::Capacity { what: "learner horizon H", value: horizon, max: MAX_HORIZON });
        }
        if m * horizon > MAX_DECISION {
            return Err(ConstraintError::Capacity {
                what: "decision dimension m·H",
                value: m * horizon,
                max: MAX_DECISION,
            });
        }
        if n_s > MAX_FEATURES {
            return Err(ConstraintError::Capacity { what: "feature dimension n_s", value: n_s, max: MAX_FEATURES });
        }
        Ok(LearnerConstraints {
            m,
            horizon,
            q: m * horizon,
            n_s,
            d: 0,
            has_state_rows: false,
            rows: [[0.0; MAX_DECISION]; MAX_ROWS],
            w0: [0.0; MAX_ROWS],
            w_s: [[0.0; MAX_STATES]; MAX_ROWS],
            w_first: [0; MAX_ROWS],
            w_end: [0; MAX_ROWS],
            first_state_row: 0,
            u_lo: [f64::NEG_INFINITY; MAX_DECISION],
            u_hi: [f64::INFINITY; MAX_DECISION],
        })
    }

    /// Sets the input box u_min ≤ u_k ≤ u_max for every step k of the plan (`None`: that side
    /// open) and adds one row per finite bound and step, upper before lower for each input. The
    /// box is also the solver's fallback.
    ///
    /// # Errors
    /// A bound of the wrong length or not finite, a lower bound above its upper bound, or too
    /// many rows. On error nothing is added.
    pub fn add_input_box(&mut self, u_min: Option<&[f64]>, u_max: Option<&[f64]>) -> Result<(), ConstraintError> {
        let m = self.m;
        let (mut lo, mut hi) = ([f64::NEG_INFINITY; MAX_INPUTS], [f64::INFINITY; MAX_INPUTS]);
        if let Some(u_min) = u_min {
            check_len("u_min", None, u_min, m)?;
            lo[..m].copy_from_slice(u_min);
        }
        if let Some(u_max) = u_max {
            check_len("u_max", None, u_max, m)?;
            hi[..m].copy_from_slice(u_max);
        }
        for i in 0..m {
            if lo[i] > hi[i] {
                return Err(ConstraintError::EmptyBox {
                    lower_field: "u_min",
                    upper_field: "u_max",
                    index: i,
                    lower: lo[i],
                    upper: hi[i],
                });
            }
        }
        let finite: usize = (0..m).map(|i| usize::from(hi[i].is_finite()) + usize::from(lo[i].is_finite())).sum();
        self.check_room(finite * self.horizon)?;
        for step in 0..self.horizon {
            for i in 0..m {
                let at = step * m + i;
                self.u_lo[at] = lo[i];
                self.u_hi[at] = hi[i];
                if hi[i].is_finite() {
                    let mut row = [0.0; MAX_DECISION];
                    row[at] = 1.0;
                    self.push_constant_row(&row, hi[i]);
                }
                if lo[i].is_finite() {
                    let mut row = [0.0; MAX_DECISION];
                    row[at] = -1.0;
                    self.push_constant_row(&row, -lo[i]);
                }
            }
        }
        Ok(())
    }

    /// Adds the constant rows M u_k ≤ W for every step k of the plan: `m_rows` rows of m numbers
    /// and `w` one number per row.
    ///
    /// # Errors
    /// Shape, finiteness or capacity errors, naming `M` or `W`. On error nothing is added.
    pub fn add_rows<R: AsRef<[f64]>>(&mut self, m_rows: &[R], w: &[f64]) -> Result<(), ConstraintError> {
        check_rows("M", m_rows, m_rows.len(), self.m)?;
        check_len("W", None, w, m_rows.len())?;
        self.check_room(m_rows.len() * self.horizon)?;
        for step in 0..self.horizon {
            for (row, &w) in m_rows.iter().zip(w) {
                let mut r = [0.0; MAX_DECISION];
                r[step * self.m..(step + 1) * self.m].copy_from_slice(row.as_ref());
                self.push_constant_row(&r, w);
            }
        }
        Ok(())
    }

    /// Adds one constant row `row` · u_k ≤ `w` (m numbers) for every step k.
    ///
    /// # Errors
    /// Shape, finiteness or capacity errors.
    pub fn add_row(&mut self, row: &[f64], w: f64) -> Result<(), ConstraintError> {
        self.add_rows(&[row], &[w])
    }

    /// Adds state constraints on the predicted states x₁ … x_H of the nominal model
    /// x⁺ = A x + B u (A: n rows of n numbers, B: n rows of m): the bounds x_min ≤ x_k ≤ x_max
    /// (`None`: open; an entry −∞ in x_min or +∞ in x_max leaves that state open on that side,
    /// with no row) and the general rows G x_k ≤ g (`h_rows`, `h`), as rows in U whose
    /// right-hand side reads x from the first n features. For each step, upper bounds come first,
    /// then lower bounds, then the rows of G.
    ///
    /// # Errors
    /// A shape, finiteness, capacity or dimension error naming its field (`state.A`, …). On
    /// error nothing is added.
    pub fn add_state_rows<R: AsRef<[f64]>>(
        &mut self,
        a: &[R],
        b: &[R],
        x_min: Option<&[f64]>,
        x_max: Option<&[f64]>,
        h_rows: &[R],
        h: &[f64],
    ) -> Result<(), ConstraintError> {
        let n = a.len();
        self.check_state_model(a, b)?;
        if let Some(hi) = x_max {
            check_bounds("state.x_max", hi, n, f64::INFINITY)?;
        }
        if let Some(lo) = x_min {
            check_bounds("state.x_min", lo, n, f64::NEG_INFINITY)?;
            for (i, &v) in lo.iter().enumerate() {
                if let Some(hi) = x_max {
                    if v > hi[i] {
                        return Err(ConstraintError::EmptyBox {
                            lower_field: "state.x_min",
                            upper_field: "state.x_max",
                            index: i,
                            lower: v,
                            upper: hi[i],
                        });
                    }
                }
            }
        }
        check_rows("state.H", h_rows, h_rows.len(), n)?;
        check_len("state.h", None, h, h_rows.len())?;
        let finite = |v: Option<&[f64]>| v.map_or(0, |v| v.iter().filter(|b| b.is_finite()).count());
        let bounds = finite(x_max) + finite(x_min);
        self.check_room((bounds + h_rows.len()) * self.horizon)?;
        if !self.has_state_rows {
            self.first_state_row = self.d;
        }
        self.has_state_rows = true;
        let unit = |i: usize, sign: f64| move |k: usize| if k == i { sign } else { 0.0 };
        for step in 1..=self.horizon {
            for (i, &v) in x_max.unwrap_or(&[]).iter().enumerate().filter(|(_, v)| v.is_finite()) {
                self.push_state_row(unit(i, 1.0), v, a, b, step);
            }
            for (i, &v) in x_min.unwrap_or(&[]).iter().enumerate().filter(|(_, v)| v.is_finite()) {
                self.push_state_row(unit(i, -1.0), -v, a, b, step);
            }
            for (row, &v) in h_rows.iter().zip(h) {
                let row = row.as_ref();
                self.push_state_row(|k| row[k], v, a, b, step);
            }
        }
        Ok(())
    }

    /// The model's dimensions: n within capacity and the features, A n×n, B n×m.
    fn check_state_model<R: AsRef<[f64]>>(&self, a: &[R], b: &[R]) -> Result<(), ConstraintError> {
        let n = a.len();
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
        check_rows("state.A", a, n, n)?;
        check_rows("state.B", b, n, self.m)
    }

    /// Fails when `more` rows do not fit, naming the first one that does not.
    fn check_room(&self, more: usize) -> Result<(), ConstraintError> {
        if self.d + more > MAX_ROWS {
            return Err(ConstraintError::Capacity {
                what: "number of constraint rows d",
                value: MAX_ROWS.max(self.d) + 1,
                max: MAX_ROWS,
            });
        }
        Ok(())
    }

    /// Appends a row whose right-hand side does not depend on s; room was checked.
    fn push_constant_row(&mut self, row: &[f64; MAX_DECISION], w: f64) {
        self.rows[self.d] = *row;
        self.w0[self.d] = w;
        self.d += 1;
        if !self.has_state_rows {
            self.first_state_row = self.d;
        }
    }

    /// Appends the row g·x_k ≤ rhs for step k ≥ 1 of the plan, with x_k = A^k x +
    /// Σ_{j<k} A^{k−1−j} B u_j: the coefficients of u_j are g A^{k−1−j} B, and the right-hand
    /// side is rhs − g A^k x. Room was checked.
    fn push_state_row<R: AsRef<[f64]>>(&mut self, g: impl Fn(usize) -> f64, rhs: f64, a: &[R], b: &[R], step: usize) {
        let (m, n, idx) = (self.m, a.len(), self.d);
        // g A^t for t = 0, 1, …: the row for input u_{k−1−t}, then after k products the state's.
        let mut g_a = [0.0; MAX_STATES];
        for (i, x) in g_a.iter_mut().enumerate().take(n) {
            *x = g(i);
        }
        let mut row = [0.0; MAX_DECISION];
        for t in 0..step {
            let j = step - 1 - t;
            for c in 0..m {
                row[j * m + c] = (0..n).map(|i| g_a[i] * b[i].as_ref()[c]).sum();
            }
            let mut next = [0.0; MAX_STATES];
            for (c, x) in next.iter_mut().enumerate().take(n) {
                *x = (0..n).map(|i| g_a[i] * a[i].as_ref()[c]).sum();
            }
            g_a = next;
        }
        self.rows[idx] = row;
        self.w0[idx] = rhs;
        self.d += 1;
        for i in 0..n {
            self.w_s[idx][i] = -g_a[i];
        }
        let nonzero = |i: &usize| g_a[*i] != 0.0;
        self.w_first[idx] = (0..n).find(nonzero).unwrap_or(0);
        self.w_end[idx] = (0..n).rev().find(nonzero).map_or(0, |i| i + 1).max(self.w_first[idx]);
    }

    /// Constant rows M u ≤ W only, the input box open: for tests and for the solver's own users.
    ///
    /// # Errors
    /// Shape, finiteness or capacity errors.
    pub fn from_rows<R: AsRef<[f64]>>(m: usize, rows: &[R], w: &[f64]) -> Result<LearnerConstraints, ConstraintError> {
        let mut c = LearnerConstraints::new(m, 0)?;
        c.add_rows(rows, w)?;
        Ok(c)
    }

    /// Number of plant inputs m.
    pub fn m(&self) -> usize {
        self.m
    }

    /// The learner horizon H: the decision is the first H inputs of a plan.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// The decision dimension q = m·H, the QP's number of variables.
    pub fn decision_dim(&self) -> usize {
        self.q
    }

    /// Feature dimension n_s these constraints were checked against.
    pub fn n_s(&self) -> usize {
        self.n_s
    }

    /// Number of rows d.
    pub fn d(&self) -> usize {
        self.d
    }

    /// Row j of M (capacity-sized; entries beyond q are zero).
    pub fn row(&self, j: usize) -> &[f64; MAX_DECISION] {
        &self.rows[j]
    }

    /// The input box of one input (−∞/+∞ where open).
    pub fn input_box(&self) -> (&[f64], &[f64]) {
        (&self.u_lo[..self.m], &self.u_hi[..self.m])
    }

    /// The input box repeated over the plan: the box of the decision U (q entries).
    pub fn decision_box(&self) -> (&[f64], &[f64]) {
        (&self.u_lo[..self.q], &self.u_hi[..self.q])
    }

    /// Whether row j is a bound of the input box: ±1 on one decision entry, the rest 0, and the
    /// box's bound, constant, on the right (what another solver takes as a simple bound).
    pub fn is_box_row(&self, j: usize) -> bool {
        if j >= self.first_state_row.min(self.d) {
            return false;
        }
        let row = &self.rows[j][..self.q];
        let mut nonzero = row.iter().enumerate().filter(|(_, v)| **v != 0.0);
        match (nonzero.next(), nonzero.next()) {
            (Some((i, &1.0)), None) => self.w0[j] == self.u_hi[i],
            (Some((i, &-1.0)), None) => self.w0[j] == -self.u_lo[i],
            _ => false,
        }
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
            prefetch(&self.w_s[j][self.w_first[j]..self.w_end[j]]);
        }
        prefetch(&self.u_lo[..self.q.min(MAX_DECISION)]);
        prefetch(&self.u_hi[..self.q.min(MAX_DECISION)]);
    }

    /// W(s) = w₀ + W_s s into `w` (length ≥ d). Allocation-free; O(d) plus, for the state rows,
    /// a product over the span of each row's nonzeros.
    #[inline]
    pub fn write_rhs(&self, s: &[f64], w: &mut [f64]) {
        w[..self.d].copy_from_slice(&self.w0[..self.d]);
        for j in self.first_state_row..self.d {
            let (first, end) = (self.w_first[j], self.w_end[j].min(s.len()));
            if first < end {
                w[j] += dot(&self.w_s[j][first..end], &s[first..end]);
            }
        }
    }

    /// Clamps u (an input, or a plan of up to H inputs) into the input box, componentwise.
    #[inline]
    pub fn clamp_to_box(&self, u: &mut [f64]) {
        for (i, ui) in u.iter_mut().enumerate().take(self.q) {
            *ui = ui.max(self.u_lo[i]).min(self.u_hi[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input_box(lo: &[f64], hi: &[f64], n_s: usize) -> Result<LearnerConstraints, ConstraintError> {
        let mut c = LearnerConstraints::new(lo.len(), n_s)?;
        c.add_input_box(Some(lo), Some(hi))?;
        Ok(c)
    }

    #[test]
    fn the_input_box_becomes_one_row_per_finite_bound() {
        let c = input_box(&[-24.0], &[24.0], 6).unwrap();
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
        let mut c = input_box(&[-1.0], &[1.0], 6).unwrap();
        let (a, b): (&[&[f64]], &[&[f64]]) = (&[&[1.0, 0.1], &[0.0, 1.0]], &[&[0.0], &[0.5]]);
        c.add_state_rows(a, b, None, Some(&[2.0, 3.0]), &[], &[]).unwrap();
        assert_eq!(c.d(), 4);
        assert!(c.depends_on_state());
        // Row for x⁺₁ ≤ 3: B row 1 = 0.5; rhs 3 − (0·x0 + 1·x1).
        assert_eq!(c.row(3)[0], 0.5);
        let mut w = [0.0; 4];
        c.write_rhs(&[1.0, 2.0, 0.0, 0.0, 0.0, 0.0], &mut w);
        assert!((w[2] - (2.0 - (1.0 + 0.2))).abs() < 1e-15);
        assert!((w[3] - (3.0 - 2.0)).abs() < 1e-15);
    }

    #[test]
    fn an_open_state_bound_adds_no_row_and_one_on_the_wrong_side_is_refused() {
        let (a, b): (&[&[f64]], &[&[f64]]) = (&[&[1.0, 0.1], &[0.0, 1.0]], &[&[0.0], &[0.5]]);
        let mut c = LearnerConstraints::with_horizon(1, 6, 3).unwrap();
        let (lo, hi) = ([f64::NEG_INFINITY, -0.5], [f64::INFINITY, 0.5]);
        c.add_state_rows(a, b, Some(&lo), Some(&hi), &[], &[]).unwrap();
        assert_eq!(c.d(), 6, "the rate's two bounds on each of 3 steps, none for the angle");
        let mut c = LearnerConstraints::with_horizon(1, 6, 3).unwrap();
        let err = c.add_state_rows(a, b, Some(&[f64::INFINITY, -0.5]), None, &[], &[]).unwrap_err();
        assert!(matches!(err, ConstraintError::NonFinite { field: "state.x_min", index: 0, .. }), "{err:?}");
        let err = c.add_state_rows(a, b, None, Some(&[f64::NAN, 0.5]), &[], &[]).unwrap_err();
        assert!(matches!(err, ConstraintError::NonFinite { field: "state.x_max", index: 0, .. }), "{err:?}");
        assert_eq!(c.d(), 0, "nothing was added");
    }

    #[test]
    fn the_box_rows_are_told_from_rows_that_look_like_them() {
        let mut c = LearnerConstraints::with_horizon(1, 6, 2).unwrap();
        c.add_input_box(Some(&[-2.0]), Some(&[3.0])).unwrap();
        // A unit row with another bound, and a state bound on x_1 whose row is B = 1.
        c.add_row(&[1.0], 1.0).unwrap();
        let (a, b): (&[&[f64]], &[&[f64]]) = (&[&[1.0, 0.0], &[0.0, 1.0]], &[&[1.0], &[0.0]]);
        c.add_state_rows(a, b, None, Some(&[3.0, 9.0]), &[], &[]).unwrap();
        let kinds: [bool; MAX_ROWS] = core::array::from_fn(|j| c.is_box_row(j));
        let kinds = &kinds[..c.d()];
        assert_eq!(c.d(), 10, "4 box rows, the row on 2 steps, x_max of 2 states on 2 steps");
        assert_eq!(kinds[..4], [true; 4], "u₀ ≤ 3, −u₀ ≤ 2, u₁ ≤ 3, −u₁ ≤ 2");
        assert!(kinds[4..].iter().all(|k| !k), "the unit rows of M and of the state bounds are not the box: {kinds:?}");
    }

    #[test]
    fn a_horizon_repeats_the_box_on_every_step_of_the_plan() {
        let mut c = LearnerConstraints::with_horizon(2, 6, 3).unwrap();
        c.add_input_box(Some(&[-1.0, -2.0]), Some(&[1.0, 2.0])).unwrap();
        assert_eq!((c.m(), c.horizon(), c.decision_dim(), c.d()), (2, 3, 6, 12));
        // Step k, input i: rows 2(k·m + i) (upper) and 2(k·m + i) + 1 (lower), on entry k·m + i.
        assert_eq!((c.row(8)[4], c.row(9)[4], c.row(8)[0]), (1.0, -1.0, 0.0));
        assert_eq!(c.decision_box(), (&[-1.0, -2.0, -1.0, -2.0, -1.0, -2.0][..], &[1.0, 2.0, 1.0, 2.0, 1.0, 2.0][..]));
        assert_eq!(c.input_box(), (&[-1.0, -2.0][..], &[1.0, 2.0][..]));
        let mut plan = [5.0, -5.0, 0.5, 3.0, -3.0, 0.0];
        c.clamp_to_box(&mut plan);
        assert_eq!(plan, [1.0, -2.0, 0.5, 2.0, -1.0, 0.0]);
    }

    #[test]
    fn state_rows_of_a_horizon_bound_every_predicted_state() {
        // x⁺ = A x + B u with two states and one input: the row for G x_k ≤ g at step k, at any
        // (x, U), reads exactly g − G x_k for the simulated x_k.
        let (a, b): (&[&[f64]], &[&[f64]]) = (&[&[1.0, 0.1], &[-0.2, 0.9]], &[&[0.05], &[0.5]]);
        let h = 4;
        let mut c = LearnerConstraints::with_horizon(1, 6, h).unwrap();
        c.add_state_rows(a, b, Some(&[-1.0, -3.0]), Some(&[2.0, 3.0]), &[&[1.0, -1.0][..]], &[0.5]).unwrap();
        assert_eq!(c.d(), 5 * h, "two upper, two lower and one general row per step");
        let x = [0.3, -0.7];
        let plan = [0.9, -0.4, 0.25, 1.5];
        let s = [x[0], x[1], 0.0, 0.0, 0.0, 0.0];
        let mut w = [0.0; 5 * 4];
        c.write_rhs(&s, &mut w);
        let mut xk = x;
        for k in 1..=h {
            xk = [
                a[0][0] * xk[0] + a[0][1] * xk[1] + b[0][0] * plan[k - 1],
                a[1][0] * xk[0] + a[1][1] * xk[1] + b[1][0] * plan[k - 1],
            ];
            let g_x = [xk[0], xk[1], -xk[0], -xk[1], xk[0] - xk[1]];
            let g = [2.0, 3.0, 1.0, 3.0, 0.5];
            for r in 0..5 {
                let j = (k - 1) * 5 + r;
                let slack: f64 = w[j] - (0..h).map(|i| c.row(j)[i] * plan[i]).sum::<f64>();
                assert!((slack - (g[r] - g_x[r])).abs() < 1e-14, "step {k}, row {r}: {slack} vs {}", g[r] - g_x[r]);
                assert!(c.row(j)[k..].iter().all(|&v| v == 0.0), "x_k does not depend on u_k or later");
            }
        }
    }

    #[test]
    fn a_state_row_reads_only_the_states_its_bound_reaches_and_gives_the_dense_product() {
        // A delay line x⁺ = (u, x0, x1, x2) with one input: a bound on x3 reaches the state
        // x_{3−k} at step k and, from step 4 on, no state at all.
        let a: &[&[f64]] = &[&[0.0; 4], &[1.0, 0.0, 0.0, 0.0], &[0.0, 1.0, 0.0, 0.0], &[0.0, 0.0, 1.0, 0.0]];
        let b: &[&[f64]] = &[&[1.0], &[0.0], &[0.0], &[0.0]];
        let h = 5;
        let mut c = LearnerConstraints::with_horizon(1, 12, h).unwrap();
        c.add_state_rows(a, b, None, Some(&[9.0, 9.0, 9.0, 0.5]), &[], &[]).unwrap();
        let spans: std::vec::Vec<(usize, usize)> = (0..c.d()).map(|j| (c.w_first[j], c.w_end[j])).collect();
        // Per step the four bounds x0…x3 ≤ 9, 9, 9, 0.5: step 1 reads x0, x1, x2 (x0⁺ = u reads none).
        assert_eq!(spans[..4], [(0, 0), (0, 1), (1, 2), (2, 3)]);
        assert_eq!(spans[16..], [(0, 0); 4], "step 5 depends on the inputs alone");
        let s: std::vec::Vec<f64> = (0..12).map(|i| 0.37 * i as f64 - 1.3).collect();
        let mut w = [0.0; 20];
        c.write_rhs(&s, &mut w);
        for j in 0..c.d() {
            let dense: f64 = c.w0[j] + (0..4).map(|i| c.w_s[j][i] * s[i]).sum::<f64>();
            assert_eq!(w[j], dense, "row {j}: one nonzero at most, so no rounding to differ in");
        }
    }

    #[test]
    fn a_horizon_beyond_the_capacities_is_refused_by_name() {
        let e = LearnerConstraints::with_horizon(1, 6, 0).unwrap_err();
        assert_eq!(e, ConstraintError::Capacity { what: "learner horizon H", value: 0, max: MAX_HORIZON });
        let e = LearnerConstraints::with_horizon(2, 6, 25).unwrap_err();
        assert_eq!(e, ConstraintError::Capacity { what: "decision dimension m·H", value: 50, max: MAX_DECISION });
        // 26 steps of a two-sided box and two-sided bounds on three states: 208 rows fit, one
        // more row does not.
        let mut c = LearnerConstraints::with_horizon(1, 9, 26).unwrap();
        c.add_input_box(Some(&[-1.0]), Some(&[1.0])).unwrap();
        let a: &[&[f64]] = &[&[1.0, 0.1, 0.0], &[0.0, 1.0, 0.1], &[0.0, 0.0, 0.9]];
        let b: &[&[f64]] = &[&[0.0], &[0.0], &[0.5]];
        c.add_state_rows(a, b, Some(&[-1.0; 3]), Some(&[1.0; 3]), &[], &[]).unwrap();
        assert_eq!(c.d(), MAX_ROWS);
        assert!(matches!(c.add_row(&[1.0], 1.0), Err(ConstraintError::Capacity { .. })));
    }

    #[test]
    fn errors_name_the_field_and_the_index() {
        let e = input_box(&[1.0], &[0.0], 2).unwrap_err();
        assert_eq!(
            std::string::ToString::to_string(&e),
            "u_min[0]/u_max[0]: lower bound 1 is above upper bound 0, so no input is feasible"
        );
        let mut c = LearnerConstraints::new(2, 2).unwrap();
        let e = c.add_rows(&[&[1.0, 2.0][..], &[1.0]], &[0.0, 0.0]).unwrap_err();
        assert_eq!(std::string::ToString::to_string(&e), "M row 1: 1 numbers where 2 were expected");
        let e = c.add_rows(&[&[1.0, 2.0][..], &[1.0, f64::NAN]], &[0.0, 0.0]).unwrap_err();
        assert_eq!(std::string::ToString::to_string(&e), "M row 1[1]: NaN is not a finite number");
        let e = c.add_rows(&[&[1.0, 2.0]], &[]).unwrap_err();
        assert_eq!(std::string::ToString::to_string(&e), "W: 0 numbers where 1 were expected");
        let e = c.add_input_box(None, Some(&[f64::NAN, 0.0])).unwrap_err();
        assert_eq!(std::string::ToString::to_string(&e), "u_max[0]: NaN is not a finite number");
        assert_eq!(c.d(), 0, "a refused addition adds nothing");
        let (a, b): (&[&[f64]], &[&[f64]]) = (&[&[1.0]], &[&[1.0, 0.0]]);
        let e = c.add_state_rows(a, b, Some(&[1.0]), Some(&[0.0]), &[], &[]).unwrap_err();
        assert_eq!(
            std::string::ToString::to_string(&e),
            "state.x_min[0]/state.x_max[0]: lower bound 1 is above upper bound 0, so no input is feasible"
        );
        let e = c.add_state_rows(a, &[&[1.0][..]], None, None, &[], &[]).unwrap_err();
        assert_eq!(std::string::ToString::to_string(&e), "state.B row 0: 1 numbers where 2 were expected");
        assert!(matches!(
            LearnerConstraints::new(9, 2),
            Err(ConstraintError::Capacity { what: "number of inputs m", value: 9, max: 8 })
        ));
    }

    #[test]
    fn rows_beyond_the_capacity_are_refused_by_count_and_nothing_is_added() {
        let mut c = LearnerConstraints::new(1, 0).unwrap();
        for _ in 0..MAX_ROWS {
            c.add_row(&[1.0], 1.0).unwrap();
        }
        let e = c.add_row(&[1.0], 1.0).unwrap_err();
        assert_eq!(
            e,
            ConstraintError::Capacity { what: "number of constraint rows d", value: MAX_ROWS + 1, max: MAX_ROWS }
        );
        assert_eq!(c.d(), MAX_ROWS);
    }

    #[test]
    fn clamp_respects_open_and_closed_bounds() {
        let mut c = LearnerConstraints::new(2, 0).unwrap();
        c.add_input_box(None, Some(&[1.0, 2.0])).unwrap();
        let mut u = [5.0, -7.0];
        c.clamp_to_box(&mut u);
        assert_eq!(u, [1.0, -7.0]);
    }
}

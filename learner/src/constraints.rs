//! The learner's feasible set U(s) = {u : M u ≤ W(s)} (Theorem 2).
//!
//! Three kinds of rows, in the order they are usually added:
//! 1. the input box u_min ≤ u ≤ u_max (one row per finite bound), [`LearnerConstraints::add_input_box`];
//! 2. constant rows M u ≤ W, [`LearnerConstraints::add_row`];
//! 3. state constraints pulled back through a nominal model x⁺ = A x + B u:
//!    H (A x + B u) ≤ h, i.e. rows H B u ≤ h − H A x, [`LearnerConstraints::add_state_rows`].
//!    The state x is the first n features of s.
//!
//! So M is constant and W(s) = w₀ + W_s s is affine in s: everything that depends on M is
//! prepared once per θ, and a solve only evaluates W(s).
//!
//! [`LearnerConstraints`] is the validated, fixed-capacity form used in the hard loop; it is
//! built from slices, without allocating. Every error names the field and the index.

use crate::limits::{MAX_FEATURES, MAX_INPUTS, MAX_ROWS, MAX_STATES};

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
    /// Index of the first row whose right-hand side depends on s (d while there is none).
    first_state_row: usize,
    u_lo: [f64; MAX_INPUTS],
    u_hi: [f64; MAX_INPUTS],
}

impl core::fmt::Debug for LearnerConstraints {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("LearnerConstraints")
            .field("m", &self.m)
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
    /// No rows yet, for m inputs and n_s features; the input box is open.
    ///
    /// # Errors
    /// [`ConstraintError::Capacity`] when m is 0 or above [`MAX_INPUTS`], or n_s above
    /// [`MAX_FEATURES`].
    pub fn new(m: usize, n_s: usize) -> Result<LearnerConstraints, ConstraintError> {
        if m == 0 || m > MAX_INPUTS {
            return Err(ConstraintError::Capacity { what: "number of inputs m", value: m, max: MAX_INPUTS });
        }
        if n_s > MAX_FEATURES {
            return Err(ConstraintError::Capacity { what: "feature dimension n_s", value: n_s, max: MAX_FEATURES });
        }
        Ok(LearnerConstraints {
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
        })
    }

    /// Sets the input box u_min ≤ u ≤ u_max (`None`: that side open) and adds one row per
    /// finite bound, upper before lower for each input. The box is also the solver's fallback.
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
        let finite = (0..m).map(|i| usize::from(hi[i].is_finite()) + usize::from(lo[i].is_finite())).sum();
        self.check_room(finite)?;
        self.u_lo = lo;
        self.u_hi = hi;
        for i in 0..m {
            if hi[i].is_finite() {
                let mut row = [0.0; MAX_INPUTS];
                row[i] = 1.0;
                self.push_constant_row(&row, hi[i]);
            }
            if lo[i].is_finite() {
                let mut row = [0.0; MAX_INPUTS];
                row[i] = -1.0;
                self.push_constant_row(&row, -lo[i]);
            }
        }
        Ok(())
    }

    /// Adds the constant rows M u ≤ W: `m_rows` rows of m numbers and `w` one number per row.
    ///
    /// # Errors
    /// Shape, finiteness or capacity errors, naming `M` or `W`. On error nothing is added.
    pub fn add_rows<R: AsRef<[f64]>>(&mut self, m_rows: &[R], w: &[f64]) -> Result<(), ConstraintError> {
        check_rows("M", m_rows, m_rows.len(), self.m)?;
        check_len("W", None, w, m_rows.len())?;
        self.check_room(m_rows.len())?;
        for (row, &w) in m_rows.iter().zip(w) {
            let mut r = [0.0; MAX_INPUTS];
            r[..self.m].copy_from_slice(row.as_ref());
            self.push_constant_row(&r, w);
        }
        Ok(())
    }

    /// Adds one constant row `row` · u ≤ `w` (m numbers).
    ///
    /// # Errors
    /// Shape, finiteness or capacity errors.
    pub fn add_row(&mut self, row: &[f64], w: f64) -> Result<(), ConstraintError> {
        self.add_rows(&[row], &[w])
    }

    /// Adds state constraints through the nominal model x⁺ = A x + B u (A: n rows of n
    /// numbers, B: n rows of m): the bounds x_min ≤ x⁺ ≤ x_max (`None`: open) and the general
    /// rows H x⁺ ≤ h, as rows H B u ≤ h − H A x where x is the first n features. Upper bounds
    /// come first, then lower bounds, then the rows of H.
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
            check_len("state.x_max", None, hi, n)?;
        }
        if let Some(lo) = x_min {
            check_len("state.x_min", None, lo, n)?;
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
        let bounds = x_max.map_or(0, <[f64]>::len) + x_min.map_or(0, <[f64]>::len);
        self.check_room(bounds + h_rows.len())?;
        if self.n_w == 0 {
            self.first_state_row = self.d;
        }
        self.n_w = n;
        let unit = |i: usize, sign: f64| move |k: usize| if k == i { sign } else { 0.0 };
        for (i, &v) in x_max.unwrap_or(&[]).iter().enumerate() {
            self.push_state_row(unit(i, 1.0), v, a, b);
        }
        for (i, &v) in x_min.unwrap_or(&[]).iter().enumerate() {
            self.push_state_row(unit(i, -1.0), -v, a, b);
        }
        for (row, &v) in h_rows.iter().zip(h) {
            let row = row.as_ref();
            self.push_state_row(|k| row[k], v, a, b);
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
    fn push_constant_row(&mut self, row: &[f64; MAX_INPUTS], w: f64) {
        self.rows[self.d] = *row;
        self.w0[self.d] = w;
        self.d += 1;
        if self.n_w == 0 {
            self.first_state_row = self.d;
        }
    }

    /// Appends the row h_row · (A x + B u) ≤ rhs as (H B) u ≤ rhs − (H A) x; room was checked.
    fn push_state_row<R: AsRef<[f64]>>(&mut self, h_row: impl Fn(usize) -> f64, rhs: f64, a: &[R], b: &[R]) {
        let (m, n, idx) = (self.m, a.len(), self.d);
        let mut row = [0.0; MAX_INPUTS];
        for (j, r) in row.iter_mut().enumerate().take(m) {
            *r = (0..n).map(|k| h_row(k) * b[k].as_ref()[j]).sum();
        }
        self.rows[idx] = row;
        self.w0[idx] = rhs;
        self.d += 1;
        for i in 0..n {
            self.w_s[idx][i] = -(0..n).map(|k| h_row(k) * a[k].as_ref()[i]).sum::<f64>();
        }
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
        assert_eq!(e, ConstraintError::Capacity { what: "number of constraint rows d", value: 65, max: MAX_ROWS });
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

//! `[plant.lti]`: the matrices of a linear plant, checked field by field.

use crate::config::{ConfigError, LtiConfig};
use learner::limits::MAX_STATES;
use nalgebra::DMatrix;

/// Reads one matrix given as rows, checking that there are `rows` rows (when given) of `cols`
/// numbers each (when given), all finite. Returns the matrix and its column count.
fn read_matrix(
    origin: &str,
    field: &str,
    value: &[Vec<f64>],
    rows: Option<usize>,
    cols: Option<(usize, &str)>,
) -> Result<DMatrix<f64>, ConfigError> {
    let bad = |field: String, message: String| ConfigError::Invalid { path: origin.to_string(), field, message };
    if value.is_empty() {
        return Err(bad(field.to_string(), "no rows: the matrix is empty".to_string()));
    }
    if let Some(r) = rows {
        if value.len() != r {
            return Err(bad(field.to_string(), format!("{} rows but the plant has {r} states", value.len())));
        }
    }
    let ncols = value[0].len();
    if let Some((c, what)) = cols {
        if ncols != c {
            return Err(bad(format!("{field}[0]"), format!("{ncols} numbers but {what}")));
        }
    }
    if ncols == 0 {
        return Err(bad(format!("{field}[0]"), "an empty row".to_string()));
    }
    for (i, row) in value.iter().enumerate() {
        if row.len() != ncols {
            return Err(bad(format!("{field}[{i}]"), format!("{} numbers but row 0 has {ncols}", row.len())));
        }
        for (j, v) in row.iter().enumerate() {
            if !v.is_finite() {
                return Err(bad(format!("{field}[{i}][{j}]"), format!("{v} is not finite")));
            }
        }
    }
    Ok(DMatrix::from_fn(value.len(), ncols, |i, j| value[i][j]))
}

/// (A, B, C) of a linear model.
pub type LtiMatrices = (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>);

/// The (A, B, C) of `[plant.lti]` for a plant with `m` inputs: A n×n (n ≤ [`MAX_STATES`]),
/// B n×m, C p×n (default [1, 0, …, 0], the first state).
///
/// # Errors
/// [`ConfigError::Invalid`] naming the field (`plant.lti.A[1][0]`, `plant.lti.B`, …) and what
/// is wrong: a wrong row or column count, a ragged row, a non-finite entry.
pub fn lti_matrices(lti: &LtiConfig, m: usize, origin: &str) -> Result<LtiMatrices, ConfigError> {
    let n = lti.a.len();
    if n > MAX_STATES {
        return Err(ConfigError::Invalid {
            path: origin.to_string(),
            field: "plant.lti.A".to_string(),
            message: format!("{n} rows: at most {MAX_STATES} states are supported"),
        });
    }
    let a = read_matrix(origin, "plant.lti.A", &lti.a, None, Some((n, &format!("A has {n} rows and must be square"))))?;
    let b_what = format!("plant.u_min gives {m} input{}", if m == 1 { "" } else { "s" });
    let b = read_matrix(origin, "plant.lti.B", &lti.b, Some(n), Some((m, &b_what)))?;
    let c = match &lti.c {
        Some(c) => read_matrix(origin, "plant.lti.C", c, None, Some((n, &format!("A has {n} states"))))?,
        None => DMatrix::from_fn(1, n, |_, j| if j == 0 { 1.0 } else { 0.0 }),
    };
    Ok((a, b, c))
}

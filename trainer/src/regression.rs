//! The regression baseline (14): least squares of F_θ(ŝ_t, û_t) against the MPC's cost values.
//!
//! # The choice made here
//! - **Targets.** The value of a row is J(x, u) = c(x, u) + F*(x, u), the MPC's optimal cost with
//!   its first input fixed at that row's u (paper (21); [`crate::ExpertMpc::cost_with_first_input`]).
//!   Values taken only at the expert's own actions lie on the manifold u = u*(s) and cannot
//!   identify the curvature in u (a prototype gave θ_uu ≤ 0); rows at other actions — in setting
//!   (1b) the learner's applied actions, flagged `expert = 0` in the dataset — provide it.
//!   Because min_u J(x, u) is the MPC's own first step, a quadratic that fits J has the MPC's
//!   policy as its h_θ.
//! - **Class.** Regression fits values, so their scale is fixed by the data and θ_uu ⪰ I (10)
//!   would forbid the true curvature (≈ 0.01 for the helicopter). The fit uses the full
//!   quadratic F_θ(s, u) = sᵀθ_ss s + 2sᵀθ_su u + uᵀθ_uu u with θ_ss free (it does not change h_θ
//!   but J depends on s) and θ_uu ⪰ εI ([`RegressionSettings::epsilon`]).
//! - **Into Θ.** θ_ss is dropped and (θ_su, θ_uu) is scaled by 1/λ_min(θ_uu) when λ_min < 1
//!   ([`crate::fit::into_theta_space`]): h_θ is invariant under positive scaling.
//!
//! The least squares is posed on the normal equations: P = 2ΦᵀΦ and q = −2Φᵀy are accumulated
//! in one pass over the data (O(T·p²), p = n_s(n_s+1)/2 + n_s·m + m(m+1)/2), then clarabel solves
//! the small conic QP with a nonnegative (m = 1) or PSD cone on θ_uu − εI. The reported
//! objective is the sum of squared residuals Σ_t (F_θ(ŝ_t, û_t) − J_t)².

use crate::clarabel_util::ColumnBuilder;
use crate::dataset::Dataset;
use crate::fit::{feature_basis, from_reduced_features, into_theta_space, FitError, FitReport, FitResult};
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SupportedConeT};
use std::time::Instant;

/// Tuning of the regression.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegressionSettings {
    /// Lower bound ε on θ_uu (θ_uu ⪰ εI).
    pub epsilon: f64,
    /// Interior-point iteration bound.
    pub max_iter: u32,
    /// Gap and feasibility tolerances.
    pub tolerance: f64,
}

impl Default for RegressionSettings {
    fn default() -> Self {
        RegressionSettings { epsilon: 1e-6, max_iter: 200, tolerance: 1e-12 }
    }
}

/// Parameter layout: θ_ss upper triangle (row-major over i ≤ j), θ_su (row-major), θ_uu upper
/// triangle in clarabel's PSD order.
struct Layout {
    n_s: usize,
    m: usize,
}

impl Layout {
    fn n_ss(&self) -> usize {
        self.n_s * (self.n_s + 1) / 2
    }
    fn ss(&self, i: usize, j: usize) -> usize {
        let (i, j) = (i.min(j), i.max(j));
        // Row i of the upper triangle starts after Σ_{k<i} (n_s − k) entries.
        i * self.n_s - i * (i + 1) / 2 + j
    }
    fn su(&self, i: usize, j: usize) -> usize {
        self.n_ss() + i * self.m + j
    }
    fn uu(&self, r: usize, c: usize) -> usize {
        let (r, c) = (r.min(c), r.max(c));
        self.n_ss() + self.n_s * self.m + c * (c + 1) / 2 + r
    }
    fn len(&self) -> usize {
        self.n_ss() + self.n_s * self.m + self.m * (self.m + 1) / 2
    }
    /// φ(s, u) with F_θ(s, u) = φᵀθ.
    fn features(&self, s: &[f64], u: &[f64], phi: &mut [f64]) {
        for i in 0..self.n_s {
            for j in i..self.n_s {
                phi[self.ss(i, j)] = if i == j { s[i] * s[i] } else { 2.0 * s[i] * s[j] };
            }
            for j in 0..self.m {
                phi[self.su(i, j)] = 2.0 * s[i] * u[j];
            }
        }
        for c in 0..self.m {
            for r in 0..=c {
                phi[self.uu(r, c)] = if r == c { u[r] * u[r] } else { 2.0 * u[r] * u[c] };
            }
        }
    }
}

/// Fits (14) on every row of `data` (expert and non-expert) that has a value.
///
/// # Errors
/// [`FitError::NoData`] when no row has a value (the message says which rows lack one);
/// [`FitError::Clarabel`] when clarabel refuses the problem; [`FitError::Theta`] when the fitted
/// θ_uu is not positive definite (cannot happen with ε > 0 unless the solve is inaccurate).
pub fn fit_regression(data: &Dataset, settings: &RegressionSettings) -> Result<FitResult, FitError> {
    let start = Instant::now();
    let (n_s, m) = (data.n_s(), data.m());
    // Reduced features s̃ = Uᵀs (see `feature_basis`); θ_su = U θ̃_su at the end.
    let basis = feature_basis(n_s, (0..data.len()).map(|t| data.s(t)));
    let r_dim = basis.ncols();
    let layout = Layout { n_s: r_dim, m };
    let p = layout.len();
    let mut sr = vec![0.0; r_dim];
    if let Some(t) = (0..data.len()).find(|&t| data.value(t).is_nan()) {
        return Err(FitError::NoData(format!(
            "sample {t} (data line {}) has no value; the regression needs J(s, u) on every row",
            t + 2
        )));
    }
    if data.is_empty() {
        return Err(FitError::NoData("the dataset is empty".into()));
    }
    // Normal equations, with y normalized by its RMS to keep clarabel's data O(1).
    let y_rms = ((0..data.len()).map(|t| data.value(t).powi(2)).sum::<f64>() / data.len() as f64).sqrt().max(1e-300);
    let mut gram = vec![0.0; p * p];
    let mut rhs = vec![0.0; p];
    let mut yy = 0.0;
    let mut phi = vec![0.0; p];
    for t in 0..data.len() {
        let st = data.s(t);
        for k in 0..r_dim {
            sr[k] = (0..n_s).map(|i| basis[(i, k)] * st[i]).sum();
        }
        layout.features(&sr, data.u(t), &mut phi);
        let y = data.value(t) / y_rms;
        yy += y * y;
        for a in 0..p {
            if phi[a] == 0.0 {
                continue;
            }
            rhs[a] += phi[a] * y;
            for b in a..p {
                gram[a * p + b] += phi[a] * phi[b];
            }
        }
    }
    let mut pm = ColumnBuilder::new(p, p);
    for a in 0..p {
        for b in a..p {
            if gram[a * p + b] != 0.0 || a == b {
                pm.add(a, b, 2.0 * gram[a * p + b]);
            }
        }
    }
    let q: Vec<f64> = rhs.iter().map(|v| -2.0 * v).collect();
    let eps = settings.epsilon / y_rms;
    let n_uu = m * (m + 1) / 2;
    let mut am = ColumnBuilder::new(n_uu, p);
    let mut b = vec![0.0; n_uu];
    let cones = if m == 1 {
        am.add(0, layout.uu(0, 0), -1.0);
        b[0] = -eps;
        vec![SupportedConeT::NonnegativeConeT(1)]
    } else {
        for c in 0..m {
            for r in 0..=c {
                let k = c * (c + 1) / 2 + r;
                am.add(k, layout.uu(r, c), -if r == c { 1.0 } else { std::f64::consts::SQRT_2 });
                b[k] = if r == c { -eps } else { 0.0 };
            }
        }
        vec![SupportedConeT::PSDTriangleConeT(m)]
    };
    let clarabel_settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(settings.max_iter)
        .tol_gap_abs(settings.tolerance)
        .tol_gap_rel(settings.tolerance)
        .tol_feas(settings.tolerance)
        .build()
        .map_err(|e| FitError::Clarabel(e.to_string()))?;
    let mut solver = DefaultSolver::new(&pm.build(), &q, &am.build(), &b, &cones, clarabel_settings)
        .map_err(|e| FitError::Clarabel(e.to_string()))?;
    solver.solve();
    let sol = &solver.solution;
    let mut report = FitReport::of_clarabel("regression", sol, data.len());
    // SSR = yᵀy + ½θᵀPθ + qᵀθ in normalized units, scaled back.
    report.objective = (yy + sol.obj_val).max(0.0) * y_rms * y_rms;
    let theta = if report.status.is_solved() {
        let su = from_reduced_features(&basis, m, y_rms, |k, j| sol.x[layout.su(k, j)]);
        let uu: Vec<Vec<f64>> = (0..m).map(|r| (0..m).map(|c| sol.x[layout.uu(r, c)] * y_rms).collect()).collect();
        let (theta, scale) = into_theta_space(&su, &uu)?;
        report.scale = scale;
        Some(theta)
    } else {
        None
    };
    report.solve_time = start.elapsed().as_secs_f64();
    Ok(FitResult { report, theta })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_parameter_layout_is_a_bijection() {
        let l = Layout { n_s: 5, m: 3 };
        let mut seen = vec![false; l.len()];
        for i in 0..5 {
            for j in i..5 {
                assert!(!seen[l.ss(i, j)], "ss({i},{j})");
                seen[l.ss(i, j)] = true;
            }
            for j in 0..3 {
                seen[l.su(i, j)] = true;
            }
        }
        for c in 0..3 {
            for r in 0..=c {
                assert!(!seen[l.uu(r, c)]);
                seen[l.uu(r, c)] = true;
            }
        }
        assert!(seen.iter().all(|&s| s));
    }
}

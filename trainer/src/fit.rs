//! What every batch fit shares: its report, its errors, and the map of a fitted θ into Θ.

use crate::clarabel_util::SolveOutcome;
use learner::{linalg::symmetric_eigen, linalg::zero_mat};
use learner::{Theta, ThetaError};

/// What a fit reports (the JSON line printed by `trainer fit`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FitReport {
    /// `inverse`, `regression` or `online`.
    pub method: &'static str,
    /// The outcome of the solve.
    pub status: SolveOutcome,
    /// The optimal objective: Σ_t ℓ_sub (inverse; equals the LMI (17) objective), the sum of
    /// squared residuals (regression), or the mean suboptimality loss of the last pass (online).
    pub objective: f64,
    /// Wall-clock time of the whole fit (problem assembly included), seconds.
    pub solve_time: f64,
    /// Interior-point iterations (inverse, regression) or samples processed (online).
    pub iterations: u32,
    /// Samples used.
    pub samples: usize,
    /// The factor θ was scaled by to put θ_uu ⪰ I (1 when no scaling was needed), see
    /// [`into_theta_space`].
    pub scale: f64,
}

impl FitReport {
    /// The report of a clarabel solve: its status, objective and iterations; the time and the
    /// scale are filled in by the fit.
    pub fn of_clarabel(
        method: &'static str,
        solution: &clarabel::solver::DefaultSolution<f64>,
        samples: usize,
    ) -> FitReport {
        FitReport {
            method,
            status: SolveOutcome::from_clarabel(solution.status),
            objective: solution.obj_val,
            solve_time: 0.0,
            iterations: solution.iterations,
            samples,
            scale: 1.0,
        }
    }
}

/// The inverse fit at the horizon of `constraints`: the LMI (17) for H = 1, the KKT fit of the
/// H-step QP ([`crate::kkt`]) for H > 1, each with its default settings and, when given,
/// another interior-point iteration bound.
///
/// # Errors
/// As [`crate::lmi::fit_inverse`] and [`crate::kkt::fit_kkt`].
pub fn fit_inverse_at_horizon(
    data: &crate::Dataset,
    constraints: &learner::LearnerConstraints,
    max_iter: Option<u32>,
) -> Result<FitResult, FitError> {
    if constraints.horizon() > 1 {
        let defaults = crate::kkt::KktSettings::default();
        let settings = crate::kkt::KktSettings { max_iter: max_iter.unwrap_or(defaults.max_iter), ..defaults };
        crate::kkt::fit_kkt(data, constraints, &settings)
    } else {
        let defaults = crate::lmi::LmiSettings::default();
        let settings = crate::lmi::LmiSettings { max_iter: max_iter.unwrap_or(defaults.max_iter), ..defaults };
        crate::lmi::fit_inverse(data, constraints, &settings)
    }
}

/// A fit's result: the report, and θ when the solve succeeded.
#[derive(Debug, Clone)]
pub struct FitResult {
    /// The report.
    pub report: FitReport,
    /// θ ∈ Θ, when `report.status` is solved.
    pub theta: Option<Theta>,
}

/// Why a fit could not be attempted. Outcomes of the solve (infeasible, iteration limit) are in
/// the [`FitReport`], not here.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// No samples (or no expert samples, or no values for the regression).
    #[error("no data to fit: {0}")]
    NoData(String),
    /// The data and the constraints disagree on a dimension.
    #[error("{what}: the data has {data} but the constraints have {constraints}")]
    Mismatch {
        /// `m` or `n_s`.
        what: &'static str,
        /// The data's value.
        data: usize,
        /// The constraints' value.
        constraints: usize,
    },
    /// A sample's W(ŝ) is not finite.
    #[error("sample {t}: W(s) has a non-finite entry")]
    NonFinite {
        /// The sample.
        t: usize,
    },
    /// clarabel refused the problem.
    #[error("clarabel refused the problem: {0}")]
    Clarabel(String),
    /// The fitted θ could not be mapped into Θ (θ_uu not positive definite).
    #[error("the fitted theta is not usable: {0}")]
    Theta(#[from] ThetaError),
}

/// Maps a fitted (θ_su, θ_uu) into Θ = {θ_uu ⪰ I} (10) without changing the policy h_θ (5):
/// h_θ is invariant under θ → cθ for c > 0, so θ is scaled by c = 1/λ_min(θ_uu) when
/// λ_min(θ_uu) < 1 (θ_uu is symmetrized first). Returns θ and c.
///
/// # Errors
/// [`ThetaError`] when θ_uu is not positive definite (λ_min ≤ 0) or not finite, or dimensions
/// exceed the capacities.
pub fn into_theta_space(theta_su: &[Vec<f64>], theta_uu: &[Vec<f64>]) -> Result<(Theta, f64), ThetaError> {
    let m = theta_uu.len();
    let mut uu = zero_mat();
    for i in 0..m.min(uu.len()) {
        for j in 0..m.min(uu.len()) {
            uu[i][j] = 0.5 * (theta_uu[i][j] + theta_uu[j][i]);
        }
    }
    let lambda_min = if m <= uu.len() { symmetric_eigen(&uu, m).0[0] } else { f64::NAN };
    if !(lambda_min > 0.0) || !lambda_min.is_finite() {
        return Err(ThetaError::NotAboveIdentity { lambda_min });
    }
    let scale = if lambda_min < 1.0 { 1.0 / lambda_min } else { 1.0 };
    let su: Vec<Vec<f64>> = theta_su.iter().map(|r| r.iter().map(|v| v * scale).collect()).collect();
    let uu_rows: Vec<Vec<f64>> = (0..m).map(|i| (0..m).map(|j| uu[i][j] * scale).collect()).collect();
    let theta = match Theta::new(&su, &uu_rows) {
        Ok(t) => t,
        // Rounding can leave λ_min a few ulps below 1 after scaling: nudge by 1e-12 relative.
        Err(ThetaError::NotAboveIdentity { .. }) => {
            let s2 = 1.0 + 1e-12;
            let su2: Vec<Vec<f64>> = su.iter().map(|r| r.iter().map(|v| v * s2).collect()).collect();
            let uu2: Vec<Vec<f64>> = uu_rows.iter().map(|r| r.iter().map(|v| v * s2).collect()).collect();
            return Theta::new(&su2, &uu2).map(|t| (t, scale * s2));
        }
        Err(e) => return Err(e),
    };
    Ok((theta, scale))
}

/// θ_su = U θ̃_su (n_s rows of `cols` numbers) from the entries θ̃_su(k, j) a fit solved for in
/// the reduced features s̃ = Uᵀs ([`feature_basis`]), each scaled by `scale`.
pub fn from_reduced_features(
    basis: &nalgebra::DMatrix<f64>,
    cols: usize,
    scale: f64,
    reduced: impl Fn(usize, usize) -> f64,
) -> Vec<Vec<f64>> {
    (0..basis.nrows())
        .map(|i| {
            (0..cols).map(|j| scale * (0..basis.ncols()).map(|k| basis[(i, k)] * reduced(k, j)).sum::<f64>()).collect()
        })
        .collect()
}

/// An orthonormal basis U (n_s×r) of the span of the samples' features, from the eigenvectors
/// of Σ_t ŝ_t ŝ_tᵀ with eigenvalues above 1e-12 of the largest.
///
/// The features s = [x; x − x_r; x_r] are linearly dependent by construction (and x_r is often
/// confined further, e.g. [r, 0]), so θ_su is determined only on span{ŝ_t}: along the rest the
/// LMI's optimal set is unbounded, which stalls interior-point methods ("reduced accuracy").
/// The fits therefore work in the coordinates s̃ = Uᵀs and return θ_su = U θ̃_su, the
/// minimum-norm choice; the policy on any s in the span is unchanged.
pub fn feature_basis<'a>(n_s: usize, samples: impl Iterator<Item = &'a [f64]>) -> nalgebra::DMatrix<f64> {
    let mut gram = nalgebra::DMatrix::<f64>::zeros(n_s, n_s);
    for s in samples {
        for i in 0..n_s {
            for j in 0..n_s {
                gram[(i, j)] += s[i] * s[j];
            }
        }
    }
    let eig = gram.symmetric_eigen();
    let largest = eig.eigenvalues.iter().copied().fold(0.0f64, f64::max);
    let keep: Vec<usize> = (0..n_s).filter(|&k| eig.eigenvalues[k] > 1e-12 * largest && largest > 0.0).collect();
    if keep.is_empty() {
        // All features zero: keep one direction so the problem stays well formed.
        let mut u = nalgebra::DMatrix::<f64>::zeros(n_s, 1);
        u[(0, 0)] = 1.0;
        return u;
    }
    nalgebra::DMatrix::from_fn(n_s, keep.len(), |i, k| eig.eigenvectors[(i, keep[k])])
}

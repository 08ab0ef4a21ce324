//! Inverse learning: the LMI (17) (Corollary 3 of Theorem 2), solved with clarabel.
//!
//! ```text
//!   min  Σ_t ûᵀθ_uu û + 2 ŝᵀθ_su û + γ_t/4 + W(ŝ_t)ᵀλ_t
//!   s.t. θ_uu − I ⪰ 0,   λ_t ≥ 0,   [[θ_uu, g_t], [g_tᵀ, γ_t]] ⪰ 0,   g_t = M(ŝ_t)ᵀλ_t + 2θ_suᵀŝ_t
//! ```
//!
//! In clarabel's form (min qᵀz s.t. A z + s = b, s ∈ K), the variables are
//! z = [θ_su (n_s·m, row-major), θ_uu (upper triangle, column by column), (λ_t (d), γ_t) per t].
//! The cones:
//! - λ_t ≥ 0 and, for m = 1, θ_uu − 1 ≥ 0: one nonnegative cone;
//! - for m > 1, θ_uu − I in a PSD triangle cone of size m;
//! - per sample, the (m+1)×(m+1) block: for m = 1 the rotated second-order cone θ_uu·γ ≥ g²,
//!   written ‖(2g, θ_uu − γ)‖ ≤ θ_uu + γ (a 3-dimensional SecondOrderConeT, far cheaper than a
//!   PSD cone); for m > 1 (or when asked) a PSDTriangleConeT(m+1). clarabel's triangle takes the
//!   upper triangle column by column, entry (r, c), r ≤ c, at c(c+1)/2 + r, off-diagonal entries
//!   multiplied by √2 (DESIGN.md §2).
//!
//! At the optimum the objective equals Σ_t ℓ_sub(ŝ_t, û_t) of (12) (strong duality, Theorem 2);
//! the tests check exactly that with the learner's own QP.
//!
//! # What can go wrong
//! Set-up mistakes are [`FitError`]s (no data, dimension mismatch, non-finite W). An iteration
//! limit or numerical failure is the report's status, with no θ. Data from an expert that does
//! not minimize any F_θ in the class still give an optimal θ with a positive objective.

use crate::clarabel_util::{ColumnBuilder, SolveOutcome};
use crate::dataset::Dataset;
use crate::fit::{feature_basis, into_theta_space, FitError, FitReport, FitResult};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SupportedConeT};
use shared::limits::MAX_ROWS;
use shared::LearnerConstraints;
use std::time::Instant;

/// How the per-sample block is posed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlockForm {
    /// Second-order cone for m = 1, PSD triangle otherwise (the default).
    Auto,
    /// Always a PSD triangle cone (for checks; slower for m = 1).
    Psd,
}

/// Tuning of the LMI solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmiSettings {
    /// Interior-point iteration bound.
    pub max_iter: u32,
    /// Absolute duality-gap tolerance.
    pub tol_gap_abs: f64,
    /// Relative duality-gap tolerance.
    pub tol_gap_rel: f64,
    /// Feasibility tolerance.
    pub tol_feas: f64,
    /// The per-sample block's cone.
    pub block: BlockForm,
    /// Upper bound τ on trace(θ_uu). The suboptimality loss is positively homogeneous in θ, so
    /// for an expert inside the class (optimal loss 0) the optimal set is a ray and an
    /// interior-point method drifts along it; any bound fixes the scale without changing the
    /// policy. When the optimal loss is positive the optimum has λ_min(θ_uu) = 1 and the bound
    /// is inactive unless θ_uu's condition number exceeds τ/m. `None` leaves Θ as in (10).
    pub trace_bound: Option<f64>,
    /// Print clarabel's iteration log.
    pub verbose: bool,
}

impl Default for LmiSettings {
    fn default() -> Self {
        LmiSettings {
            max_iter: 200,
            tol_gap_abs: 1e-10,
            tol_gap_rel: 1e-10,
            tol_feas: 1e-10,
            block: BlockForm::Auto,
            trace_bound: Some(1e4),
            verbose: false,
        }
    }
}

/// Index of the upper-triangle entry (r, c), r ≤ c, in clarabel's PSD triangle order.
#[inline]
fn tri(r: usize, c: usize) -> usize {
    debug_assert!(r <= c);
    c * (c + 1) / 2 + r
}

/// Solves the LMI (17) on the expert samples of `data` with the learner's constraints
/// (M constant, W(s) = w₀ + W_s s). Non-expert samples (flag 0) are skipped.
///
/// θ is mapped into Θ by [`into_theta_space`] (a positive scaling, which does not change the
/// policy) in case the solver's θ_uu is a rounding error below I.
///
/// # Errors
/// [`FitError`] for no expert samples, dimensions that disagree, a non-finite W(ŝ_t), or a
/// problem clarabel refuses.
pub fn fit_inverse(
    data: &Dataset,
    constraints: &LearnerConstraints,
    settings: &LmiSettings,
) -> Result<FitResult, FitError> {
    let start = Instant::now();
    let (n_s, m, d) = (data.n_s(), data.m(), constraints.d());
    if data.m() != constraints.m() {
        return Err(FitError::Mismatch { what: "m", data: data.m(), constraints: constraints.m() });
    }
    if data.n_s() != constraints.n_s() {
        return Err(FitError::Mismatch { what: "n_s", data: data.n_s(), constraints: constraints.n_s() });
    }
    let samples: Vec<usize> = (0..data.len()).filter(|&t| data.is_expert(t)).collect();
    let big_t = samples.len();
    if big_t == 0 {
        return Err(FitError::NoData("the dataset has no expert samples".into()));
    }
    let use_soc = m == 1 && settings.block == BlockForm::Auto;
    // Reduced features s̃ = Uᵀŝ (see `feature_basis`): r ≤ n_s coordinates.
    let basis = feature_basis(n_s, samples.iter().map(|&t| data.s(t)));
    let r_dim = basis.ncols();
    let mut reduced: Vec<f64> = Vec::with_capacity(big_t * r_dim);
    for &t in &samples {
        let s = data.s(t);
        for k in 0..r_dim {
            reduced.push((0..n_s).map(|i| basis[(i, k)] * s[i]).sum::<f64>());
        }
    }
    let n_su = r_dim * m;
    let n_uu = m * (m + 1) / 2;
    let per_t = d + 1;
    let nvar = n_su + n_uu + big_t * per_t;
    let su_at = |i: usize, j: usize| i * m + j;
    let uu_at = |r: usize, c: usize| n_su + tri(r.min(c), r.max(c));
    let lam_at = |k: usize, j: usize| n_su + n_uu + k * per_t + j;
    let gam_at = |k: usize| n_su + n_uu + k * per_t + d;

    // Objective.
    let mut q = vec![0.0; nvar];
    let mut w = [0.0; MAX_ROWS];
    for (k, &t) in samples.iter().enumerate() {
        let (s, u, sr) = (data.s(t), data.u(t), &reduced[k * r_dim..(k + 1) * r_dim]);
        for i in 0..r_dim {
            for j in 0..m {
                q[su_at(i, j)] += 2.0 * sr[i] * u[j];
            }
        }
        for c in 0..m {
            for r in 0..=c {
                q[uu_at(r, c)] += if r == c { u[r] * u[r] } else { 2.0 * u[r] * u[c] };
            }
        }
        constraints.write_rhs(s, &mut w);
        if w[..d].iter().any(|x| !x.is_finite()) {
            return Err(FitError::NonFinite { t });
        }
        for j in 0..d {
            q[lam_at(k, j)] = w[j];
        }
        q[gam_at(k)] = 0.25;
    }

    // Constraint rows, cone by cone.
    let block_dim = if use_soc { 3 } else { (m + 1) * (m + 2) / 2 };
    let n_nonneg = big_t * d + if m == 1 { 1 } else { 0 } + settings.trace_bound.is_some() as usize;
    let n_theta_psd = if m == 1 { 0 } else { n_uu };
    let n_rows = n_nonneg + n_theta_psd + big_t * block_dim;
    let mut a = ColumnBuilder::new(n_rows, nvar);
    let mut b = vec![0.0; n_rows];
    let mut row = 0;
    // λ_t ≥ 0: s = λ.
    for k in 0..big_t {
        for j in 0..d {
            a.add(row, lam_at(k, j), -1.0);
            row += 1;
        }
    }
    // trace(θ_uu) ≤ τ.
    if let Some(tau) = settings.trace_bound {
        for r in 0..m {
            a.add(row, uu_at(r, r), 1.0);
        }
        b[row] = tau;
        row += 1;
    }
    // θ_uu ⪰ I.
    let sqrt2 = std::f64::consts::SQRT_2;
    if m == 1 {
        a.add(row, uu_at(0, 0), -1.0);
        b[row] = -1.0;
        row += 1;
    } else {
        for c in 0..m {
            for r in 0..=c {
                let scale = if r == c { 1.0 } else { sqrt2 };
                a.add(row + tri(r, c), uu_at(r, c), -scale);
                b[row + tri(r, c)] = if r == c { -1.0 } else { 0.0 };
            }
        }
        row += n_uu;
    }
    // Per-sample blocks.
    for k in 0..big_t {
        let s = &reduced[k * r_dim..(k + 1) * r_dim];
        if use_soc {
            // s = [θ_uu + γ, 2g, θ_uu − γ], g = Σ_j M_j λ_j + 2 Σ_i ŝ_i θ_su[i].
            a.add(row, uu_at(0, 0), -1.0);
            a.add(row, gam_at(k), -1.0);
            for j in 0..d {
                let mj = constraints.row(j)[0];
                if mj != 0.0 {
                    a.add(row + 1, lam_at(k, j), -2.0 * mj);
                }
            }
            for i in 0..r_dim {
                if s[i] != 0.0 {
                    a.add(row + 1, su_at(i, 0), -4.0 * s[i]);
                }
            }
            a.add(row + 2, uu_at(0, 0), -1.0);
            a.add(row + 2, gam_at(k), 1.0);
        } else {
            for c in 0..m {
                for r in 0..=c {
                    let scale = if r == c { 1.0 } else { sqrt2 };
                    a.add(row + tri(r, c), uu_at(r, c), -scale);
                }
            }
            for r in 0..m {
                let idx = row + tri(r, m);
                for j in 0..d {
                    let mj = constraints.row(j)[r];
                    if mj != 0.0 {
                        a.add(idx, lam_at(k, j), -sqrt2 * mj);
                    }
                }
                for i in 0..r_dim {
                    if s[i] != 0.0 {
                        a.add(idx, su_at(i, r), -sqrt2 * 2.0 * s[i]);
                    }
                }
            }
            a.add(row + tri(m, m), gam_at(k), -1.0);
        }
        row += block_dim;
    }
    debug_assert_eq!(row, n_rows);

    let mut cones = Vec::with_capacity(2 + big_t);
    if n_nonneg > 0 {
        cones.push(SupportedConeT::NonnegativeConeT(n_nonneg));
    }
    if m > 1 {
        cones.push(SupportedConeT::PSDTriangleConeT(m));
    }
    for _ in 0..big_t {
        cones.push(if use_soc { SupportedConeT::SecondOrderConeT(3) } else { SupportedConeT::PSDTriangleConeT(m + 1) });
    }
    let p = CscMatrix::<f64>::zeros((nvar, nvar));
    let a_mat = a.build();
    let clarabel_settings = DefaultSettingsBuilder::default()
        .verbose(settings.verbose)
        .max_iter(settings.max_iter)
        .tol_gap_abs(settings.tol_gap_abs)
        .tol_gap_rel(settings.tol_gap_rel)
        .tol_feas(settings.tol_feas)
        .chordal_decomposition_enable(false)
        .build()
        .map_err(|e| FitError::Clarabel(e.to_string()))?;
    let mut solver = DefaultSolver::new(&p, &q, &a_mat, &b, &cones, clarabel_settings)
        .map_err(|e| FitError::Clarabel(e.to_string()))?;
    solver.solve();
    let sol = &solver.solution;
    let status = SolveOutcome::from_clarabel(sol.status);
    let mut report = FitReport {
        method: "inverse",
        status,
        objective: sol.obj_val,
        solve_time: 0.0,
        iterations: sol.iterations,
        samples: big_t,
        scale: 1.0,
    };
    let theta = if status.is_solved() {
        // θ_su = U θ̃_su.
        let su: Vec<Vec<f64>> = (0..n_s)
            .map(|i| (0..m).map(|j| (0..r_dim).map(|k| basis[(i, k)] * sol.x[su_at(k, j)]).sum()).collect())
            .collect();
        let uu: Vec<Vec<f64>> = (0..m).map(|r| (0..m).map(|c| sol.x[uu_at(r, c)]).collect()).collect();
        let (theta, scale) = into_theta_space(&su, &uu)?;
        report.scale = scale;
        Some(theta)
    } else {
        None
    };
    report.solve_time = start.elapsed().as_secs_f64();
    Ok(FitResult { report, theta })
}

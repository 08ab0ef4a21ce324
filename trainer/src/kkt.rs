//! Inverse learning for a learner horizon H > 1: the KKT conditions of the H-step QP at the
//! expert's plan, fitted by least squares with θ_uu ⪰ I.
//!
//! The decision is the plan U = (u₀, …, u_{H−1}) (q = m·H entries) and the learner's QP is
//! min_U Uᵀθ_uu U + 2 sᵀθ_su U subject to M U ≤ W(s) ([`learner::constraints`]). The expert's
//! plan Û_t is its minimizer exactly when, with the rows A_t active at Û_t,
//!
//! ```text
//!   g_t(θ) + ½ M_Aᵀ λ_t = 0,   λ_t ≥ 0,   g_t(θ) = θ_uu Û_t + θ_suᵀ ŝ_t
//! ```
//!
//! (stationarity with complementarity fixed by the plan's active set). g_t is linear in θ, so
//! λ_t follows from g_t: its component in the span of the active rows' normals is absorbed by
//! λ_t = −2 (N_tᵀN_t)⁻¹N_tᵀ g_t (N_t = M_Aᵀ), and the rest, P⊥_t g_t, is the residual. The fit is
//!
//! ```text
//!   min Σ_t ‖P⊥_t g_t(θ)‖²   s.t.   (N_tᵀN_t)⁻¹N_tᵀ g_t(θ) ≤ 0 (λ_t ≥ 0),   θ_uu ⪰ I,   tr θ_uu ≤ τ
//! ```
//!
//! a QP in θ with one PSD cone of size q, solved with clarabel. The residual rows are compressed
//! by QR into at most one row per unknown (their Gram matrix would square their conditioning),
//! so the problem's size is that of θ (q(q+1)/2 + r·q unknowns, r the rank of the features) plus
//! one row per active constraint, whatever the number of samples. For an input box the active
//! rows are coordinates and P⊥_t selects the free entries: the rows split by entry of U, each
//! compressed on its own (q + r columns).
//!
//! At H = 1 this is the LMI (17)'s optimality condition without its suboptimality weighting;
//! the trainer keeps (17) there ([`crate::lmi`]). For an expert inside the class (its plan's
//! constraints all within the first H inputs) the optimum is 0 and its θ gives the expert's
//! plans; a sample whose plan has an active constraint after step H is outside the class at
//! this H — no H-step quadratic reproduces its plan — and is left out
//! ([`Dataset::is_beyond_horizon`]). Only while *every* sample is beyond the horizon are they all
//! fitted, for the best θ they allow: a learner driving from rest towards a far reference
//! (setting (1b)) sees nothing but plans saturated beyond H until it moves, and without a θ it
//! never would. As with (17) the optimal set is a ray for exact data (the
//! policy is invariant to θ → cθ), and the trace bound τ fixes the scale; the interior-point
//! method ends deep inside it (θ_uu ⪰ I far from active), where the scaled problem is well
//! conditioned.

use crate::clarabel_util::{ColumnBuilder, SolveOutcome};
use crate::dataset::Dataset;
use crate::fit::RowContact;
use crate::fit::{feature_basis, from_reduced_features, into_theta_space, row_contact, FitError, FitReport, FitResult};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SupportedConeT};
use learner::limits::MAX_ROWS;
use learner::LearnerConstraints;
use nalgebra::{DMatrix, DVector};
use std::time::Instant;

/// clarabel's static regularization of its KKT factorizations (see `fit_kkt`).
const STATIC_REGULARIZATION: f64 = 1e-12;
/// Rounds of cutting planes before the fit takes every sign row at once.
const MAX_CUT_ROUNDS: usize = 8;
/// A sign row counts as violated above this, relative to its size and the solution's (the
/// interior-point solution is accurate to about 1e-8).
const CUT_TOLERANCE: f64 = 1e-9;

/// Tuning of the KKT fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KktSettings {
    /// A row is active at the expert's plan when its slack W_j − M_j Û is at most this, relative
    /// to 1 + |W_j|. The exact expert's saturated inputs are at their bounds to rounding.
    pub active_tolerance: f64,
    /// Upper bound τ on trace(θ_uu), per decision entry (see the module notes).
    pub trace_bound_per_entry: f64,
    /// Interior-point iteration bound.
    pub max_iter: u32,
    /// Absolute objective-gap tolerance per sample (the optimum is a sum of squares that is 0
    /// for an expert in the class).
    pub tol_gap_abs_per_sample: f64,
    /// Relative gap tolerance.
    pub tol_gap_rel: f64,
    /// Feasibility tolerance.
    pub tol_feas: f64,
    /// Print clarabel's log.
    pub verbose: bool,
}

impl Default for KktSettings {
    fn default() -> Self {
        KktSettings {
            active_tolerance: 1e-9,
            trace_bound_per_entry: 1e4,
            max_iter: 200,
            tol_gap_abs_per_sample: 1e-13,
            tol_gap_rel: 1e-10,
            tol_feas: 1e-10,
            verbose: false,
        }
    }
}

/// Where θ's entries sit in clarabel's z: θ_uu's upper triangle (column by column, as clarabel's
/// PSD triangle), then θ̃_su (r × q, row-major) in the reduced features.
#[derive(Debug, Clone, Copy)]
struct Layout {
    q: usize,
    r: usize,
}

impl Layout {
    fn n_uu(&self) -> usize {
        self.q * (self.q + 1) / 2
    }
    fn len(&self) -> usize {
        self.n_uu() + self.r * self.q
    }
    fn uu(&self, i: usize, j: usize) -> usize {
        let (r, c) = (i.min(j), i.max(j));
        c * (c + 1) / 2 + r
    }
    fn su(&self, k: usize, j: usize) -> usize {
        self.n_uu() + k * self.q + j
    }
    /// The z index of entry (i, c) of Θ = [θ_uu | θ̃_suᵀ] (q × (q + r)), so that g = Θ φ with
    /// φ = [Û; s̃].
    fn full(&self, i: usize, c: usize) -> usize {
        if c < self.q {
            self.uu(i, c)
        } else {
            self.su(c - self.q, i)
        }
    }
}

/// Fits θ for the learner horizon of `constraints` from the expert's plans in `data` (q = m·H
/// entries per sample), leaving out the samples whose plan is active beyond the horizon.
///
/// # Errors
/// [`FitError`] for no usable samples, dimensions that disagree, a non-finite W(ŝ_t), or a
/// problem clarabel refuses. An unsolved problem is the report's status, with no θ.
pub fn fit_kkt(
    data: &Dataset,
    constraints: &LearnerConstraints,
    settings: &KktSettings,
) -> Result<FitResult, FitError> {
    let start = Instant::now();
    let (n_s, q, d) = (data.n_s(), constraints.decision_dim(), constraints.d());
    crate::fit::check_dims(data, constraints)?;
    let mut samples: Vec<usize> =
        (0..data.len()).filter(|&t| data.is_expert(t) && !data.is_beyond_horizon(t)).collect();
    if samples.is_empty() {
        samples = (0..data.len()).filter(|&t| data.is_expert(t)).collect();
    }
    if samples.is_empty() {
        return Err(FitError::NoData("no expert sample".into()));
    }
    let basis = feature_basis(n_s, samples.iter().map(|&t| data.s(t)));
    let layout = Layout { q, r: basis.ncols() };
    let p_dim = q + layout.r;
    let nz = layout.len();

    // The residuals P⊥_t Θ φ_t as rows over z, compressed by QR without forming their Gram
    // matrix (which would square their conditioning): for a box, per entry i of U the rows φ_tᵀ
    // of the samples where i is free; for general active rows, Z_tᵀ Θ φ_t with Z_t an
    // orthonormal basis of the free directions. And the sign rows of λ_t ≥ 0.
    //
    // The plan (volts) and the features (radians) differ in scale by orders of magnitude, which
    // the interior-point method does not equilibrate well: both are divided by their RMS, and θ
    // is mapped back after the solve (F_θ in the scaled coordinates is F_θ' in the original
    // ones with θ'_uu = θ_uu/σ_u², θ'_su = θ_su/(σ_u σ_s); the policy does not change).
    let rms = |values: &mut dyn Iterator<Item = f64>| {
        let (sum, count) = values.fold((0.0, 0usize), |(s, c), v| (s + v * v, c + 1));
        let value = (sum / count.max(1) as f64).sqrt();
        if value > 0.0 && value.is_finite() {
            value
        } else {
            1.0
        }
    };
    let sigma_u = rms(&mut samples.iter().flat_map(|&t| data.u(t).iter().copied()));
    let basis_ref = &basis;
    let sigma_s = rms(&mut samples.iter().flat_map(|&t| {
        let s = data.s(t);
        (0..layout.r).map(move |k| (0..n_s).map(|i| basis_ref[(i, k)] * s[i]).sum::<f64>())
    }));
    let mut entry_rows: Vec<Vec<f64>> = vec![Vec::new(); q];
    let mut general_rows: Vec<f64> = Vec::new();
    // The sign rows of coordinate (box) rows are sparse and always in the problem; those of
    // general rows are dense over z, and thousands of them make each interior-point iteration
    // a dense factorization: they enter only once violated (see below).
    let mut sign_rows: Vec<Vec<(usize, f64)>> = Vec::new();
    let mut general_sign_rows: Vec<Vec<(usize, f64)>> = Vec::new();
    let mut w = [0.0; MAX_ROWS];
    let mut phi = DVector::<f64>::zeros(p_dim);
    let mut active: Vec<usize> = Vec::with_capacity(d);
    for &t in &samples {
        let (s, u) = (data.s(t), data.u(t));
        constraints.write_rhs(s, &mut w);
        if w[..d].iter().any(|x| !x.is_finite()) {
            return Err(FitError::NonFinite { t });
        }
        for i in 0..q {
            phi[i] = u[i] / sigma_u;
        }
        for k in 0..layout.r {
            phi[q + k] = (0..n_s).map(|i| basis[(i, k)] * s[i]).sum::<f64>() / sigma_s;
        }
        active.clear();
        for j in 0..d {
            if row_contact(&constraints.row(j)[..q], w[j], &u[..q], settings.active_tolerance, 0.0) == RowContact::On {
                active.push(j);
            }
        }
        match coordinate_rows(constraints, &active, q) {
            Some(coords) => {
                let mut free = vec![true; q];
                for &(i, coefficient) in &coords {
                    free[i] = false;
                    // λ_j = −2 g_i / coefficient ≥ 0.
                    let sign = coefficient.signum();
                    sign_rows.push((0..p_dim).map(|c| (layout.full(i, c), sign * phi[c])).collect());
                }
                for (i, rows) in entry_rows.iter_mut().enumerate() {
                    if free[i] {
                        rows.extend(phi.iter());
                    }
                }
            }
            None => general_sample(constraints, &active, &phi, layout, &mut general_rows, &mut general_sign_rows),
        }
    }
    let mut residual_rows: Vec<Vec<(usize, f64)>> = Vec::new();
    for (i, rows) in entry_rows.iter().enumerate() {
        for r_row in triangular_factor(rows, p_dim) {
            residual_rows.push(r_row.iter().enumerate().map(|(c, &v)| (layout.full(i, c), v)).collect());
        }
    }
    for r_row in triangular_factor(&general_rows, nz) {
        residual_rows.push(r_row.iter().enumerate().map(|(c, &v)| (c, v)).collect());
    }
    // The objective Σ ‖·‖² = ‖e‖² with e = L z: residual variables with P = I, in the data's
    // own scale (normalizing L down, to a largest row norm of 1, was measured to let clarabel
    // stop early: its gap tolerances are absolute).
    let ne = residual_rows.len();
    let mut residual = ColumnBuilder::new(ne, nz);
    for (row, entries) in residual_rows.iter().enumerate() {
        for &(col, v) in entries {
            if v != 0.0 {
                residual.add(row, col, v);
            }
        }
    }
    let mut p = ColumnBuilder::new(nz + ne, nz + ne);
    for k in 0..ne {
        p.add(nz + k, nz + k, 2.0);
    }
    let p = p.build();
    let big_t = samples.len();
    let clarabel_settings = DefaultSettingsBuilder::default()
        .verbose(settings.verbose)
        .max_iter(settings.max_iter)
        .tol_gap_abs((settings.tol_gap_abs_per_sample * big_t as f64).max(1e-12))
        .tol_gap_rel(settings.tol_gap_rel)
        .tol_feas(settings.tol_feas)
        .chordal_decomposition_enable(false)
        // clarabel's default static regularization (1e-8) of its KKT systems floors the
        // objective of a problem whose optimum is 0 near 1e-8, so θ is off and plans by a
        // percent of their range (a process plant at H = 10); 1e-12 keeps the factorizations
        // stable and the optimum exact to rounding (RESULTS.md, "A process plant").
        .static_regularization_constant(STATIC_REGULARIZATION)
        // The compressed residual makes the KKT system dense: faer's supernodal LDL factors it
        // with dense kernels where qdldl works entry by entry (BENCHMARKS.md, "Issue 21"); on
        // one thread, as rayon's workers only spin against the other core here.
        .direct_solve_method("faer".into())
        .max_threads(1)
        .build()
        .map_err(|e| FitError::Clarabel(e.to_string()))?;
    // The general sign rows as cutting planes: solve with those in use, add every one the
    // solution violates, solve again; at most `MAX_CUT_ROUNDS` rounds, then all of them. The
    // exact expert's multipliers are positive, so few (often none) are ever needed.
    let mut in_use: Vec<bool> = vec![false; general_sign_rows.len()];
    let mut iterations = 0;
    let mut round = 0;
    let sol = loop {
        round += 1;
        let all = round > MAX_CUT_ROUNDS;
        let mut rows = sign_rows.clone();
        rows.extend(general_sign_rows.iter().zip(&in_use).filter(|(_, u)| all || **u).map(|(r, _)| r.clone()));
        let problem = constraints_problem(layout, ne, &residual, &rows, settings.trace_bound_per_entry * q as f64);
        let mut solver =
            DefaultSolver::new(&p, &vec![0.0; nz + ne], &problem.0, &problem.1, &problem.2, clarabel_settings.clone())
                .map_err(|e| FitError::Clarabel(e.to_string()))?;
        solver.solve();
        iterations += solver.solution.iterations;
        let sol = solver.solution;
        if all || !SolveOutcome::from_clarabel(sol.status).is_solved() {
            break sol;
        }
        let scale = sol.x[..nz].iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1.0);
        let mut added = false;
        for (row, used) in general_sign_rows.iter().zip(in_use.iter_mut()) {
            let value: f64 = row.iter().map(|&(c, v)| v * sol.x[c]).sum();
            let size: f64 = row.iter().map(|&(_, v)| v.abs()).sum();
            if !*used && value > CUT_TOLERANCE * size * scale {
                *used = true;
                added = true;
            }
        }
        if !added {
            break sol;
        }
    };
    let mut report = FitReport::of_clarabel("inverse_kkt", &sol, big_t);
    report.iterations = iterations;
    let theta = if report.status.is_solved() {
        // Back from the scaled coordinates; θ_su = U θ̃_su in the features.
        let (to_uu, to_su) = (1.0 / (sigma_u * sigma_u), 1.0 / (sigma_u * sigma_s));
        let su = from_reduced_features(&basis, q, to_su, |k, j| sol.x[layout.su(k, j)]);
        let uu: Vec<Vec<f64>> = (0..q).map(|i| (0..q).map(|j| to_uu * sol.x[layout.uu(i, j)]).collect()).collect();
        let (theta, scale) = into_theta_space(&su, &uu)?;
        report.scale = scale;
        Some(theta)
    } else {
        None
    };
    report.solve_time = start.elapsed().as_secs_f64();
    Ok(FitResult { report, theta })
}

/// For active rows that are each a multiple of one coordinate, on distinct coordinates (the
/// input box): (coordinate, coefficient) per row; `None` otherwise.
fn coordinate_rows(constraints: &LearnerConstraints, active: &[usize], q: usize) -> Option<Vec<(usize, f64)>> {
    let mut seen = vec![false; q];
    let mut out = Vec::with_capacity(active.len());
    for &j in active {
        let row = &constraints.row(j)[..q];
        let mut nonzero = row.iter().enumerate().filter(|(_, &v)| v != 0.0);
        let (i, &v) = nonzero.next()?;
        if nonzero.next().is_some() || seen[i] {
            return None;
        }
        seen[i] = true;
        out.push((i, v));
    }
    Some(out)
}

/// A sample whose active rows are general: its residual rows Z_tᵀ Θ φ_t over z (Z_t an
/// orthonormal basis of the directions no active normal spans), appended to `rows` (dense,
/// nz entries each), and λ = −2 N⁺ g ≥ 0 as sign rows.
fn general_sample(
    constraints: &LearnerConstraints,
    active: &[usize],
    phi: &DVector<f64>,
    layout: Layout,
    rows: &mut Vec<f64>,
    sign_rows: &mut Vec<Vec<(usize, f64)>>,
) {
    let (q, p_dim, nz) = (layout.q, layout.q + layout.r, layout.len());
    let normals = DMatrix::<f64>::from_fn(q, active.len(), |i, a| constraints.row(active[a])[i]);
    // One SVD of the normals padded to q columns: its left singular vectors beyond the rank
    // span the free directions, and its pseudo-inverse's first rows are the normals'.
    let mut padded = DMatrix::<f64>::zeros(q, q.max(active.len()));
    padded.columns_mut(0, active.len()).copy_from(&normals);
    let svd = padded.svd(true, true);
    let Some(left) = svd.u.clone() else { return };
    let largest = svd.singular_values.iter().copied().fold(0.0f64, f64::max);
    let cut = 1e-12 * largest.max(f64::MIN_POSITIVE);
    let rank = svd.singular_values.iter().filter(|&&v| v > cut).count();
    for k in 0..q {
        if k < svd.singular_values.len() && svd.singular_values[k] > cut {
            continue;
        }
        let z = left.column(k);
        let mut row = vec![0.0; nz];
        for i in 0..q {
            if z[i] != 0.0 {
                for c in 0..p_dim {
                    row[layout.full(i, c)] += z[i] * phi[c];
                }
            }
        }
        rows.extend(row);
    }
    if rank == 0 {
        return;
    }
    // λ = −2 N⁺ g: λ ≥ 0 is N⁺ Θ φ ≤ 0, one row per active constraint.
    let Ok(pinv) = svd.pseudo_inverse(cut) else { return };
    for a in 0..active.len() {
        let mut row = Vec::with_capacity(q * p_dim);
        for i in 0..q {
            let l = pinv[(a, i)];
            if l != 0.0 {
                for c in 0..p_dim {
                    row.push((layout.full(i, c), l * phi[c]));
                }
            }
        }
        sign_rows.push(row);
    }
}

/// The rows of R in rows = Q R (`rows` row-major with `width` columns): the same sum of squares
/// ‖rows·z‖² = ‖R z‖² in at most `width` rows, from a QR factorization (the conditioning of
/// the rows, not its square).
fn triangular_factor(rows: &[f64], width: usize) -> Vec<Vec<f64>> {
    let count = rows.len() / width;
    if count <= width {
        return rows.chunks(width).map(<[f64]>::to_vec).collect();
    }
    let r = DMatrix::<f64>::from_row_slice(count, width, rows).qr().r();
    (0..r.nrows())
        .map(|i| r.row(i).iter().copied().collect::<Vec<f64>>())
        .filter(|row| row.iter().any(|&v| v != 0.0))
        .collect()
}

/// A, b and the cones of A [z; e] + s = b: e − L z = 0 (zero cone, `ne` rows of `residual` =
/// L), the sign rows and trace(θ_uu) ≤ τ (nonnegative), then θ_uu − I in clarabel's PSD triangle.
fn constraints_problem(
    layout: Layout,
    ne: usize,
    residual: &ColumnBuilder,
    sign_rows: &[Vec<(usize, f64)>],
    trace_bound: f64,
) -> (CscMatrix<f64>, Vec<f64>, Vec<SupportedConeT<f64>>) {
    let (q, nz) = (layout.q, layout.len());
    // Zero rows: e − L z = 0. Nonnegative rows: the sign rows, then trace(θ_uu) ≤ τ.
    let n_zero = ne;
    let n_nonneg = sign_rows.len() + 1;
    let n_rows = n_zero + n_nonneg + layout.n_uu();
    let mut a = ColumnBuilder::new(n_rows, nz + ne);
    let mut b = vec![0.0; n_rows];
    for (col, entries) in residual.columns().iter().enumerate() {
        for &(row, v) in entries {
            a.add(row, col, -v);
        }
    }
    for k in 0..ne {
        a.add(k, nz + k, 1.0);
    }
    for (row, entries) in sign_rows.iter().enumerate() {
        for &(col, v) in entries {
            if v != 0.0 {
                a.add(n_zero + row, col, v);
            }
        }
    }
    let trace_row = n_zero + sign_rows.len();
    for i in 0..q {
        a.add(trace_row, layout.uu(i, i), 1.0);
    }
    b[trace_row] = trace_bound;
    let sqrt2 = std::f64::consts::SQRT_2;
    for c in 0..q {
        for r in 0..=c {
            let at = n_zero + n_nonneg + layout.uu(r, c);
            a.add(at, layout.uu(r, c), if r == c { -1.0 } else { -sqrt2 });
            b[at] = if r == c { -1.0 } else { 0.0 };
        }
    }
    let mut cones = vec![SupportedConeT::ZeroConeT(n_zero), SupportedConeT::NonnegativeConeT(n_nonneg)];
    cones.push(if q == 1 { SupportedConeT::NonnegativeConeT(1) } else { SupportedConeT::PSDTriangleConeT(q) });
    (a.build(), b, cones)
}

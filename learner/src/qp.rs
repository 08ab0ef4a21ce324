//! The learner QP solver: a Goldfarb–Idnani dual active-set method on fixed-capacity storage.
//!
//! It solves the strictly convex QP of the policy (5)/(22),
//!
//! ```text
//!     minimize   ½ uᵀ H u + fᵀ u      subject to   M u ≤ W,        H ≻ 0 (H = 2 θ_uu),
//! ```
//!
//! in the least-distance form that a Cholesky factor H = RᵀR gives: with u = u₀ + R⁻¹v, where
//! u₀ = −H⁻¹f is the unconstrained minimizer, the problem becomes
//!
//! ```text
//!     minimize   ½ ‖v‖²               subject to   G v ≤ h,   G = M R⁻¹,   h = W − M u₀,
//! ```
//!
//! with every row of G scaled to unit length (so a slack is a distance). Everything that depends
//! only on H and M — R⁻¹, the scaled rows G — is computed once per θ in [`ActiveSetSolver::set_problem`];
//! a solve only forms h (d·m flops) and iterates.
//!
//! # The iteration
//! The dual method starts from the unconstrained optimum v = 0 (or from the previous solve's
//! active set, see *Warm start*), keeps the multipliers λ ≥ 0 of an active set A whose rows hold
//! with equality, and repeatedly adds the most violated row p: it moves along the primal
//! direction z (in the null space of the active rows) and the dual direction r until either p
//! becomes active (full step) or an active multiplier reaches zero (partial step: that row leaves
//! A). When p's row is linearly dependent on A (z = 0 — duplicate or parallel rows, degenerate
//! vertices with more active rows than m) only partial steps are possible; when none is possible
//! either, no input satisfies the rows: the QP is infeasible. The active rows' normals are kept
//! as N_A = J₁R_A, J orthogonal, updated by Givens rotations on every add and drop.
//!
//! # Warm start
//! Between solves with the same θ the rows G do not change, so the factorization of the previous
//! active set stays valid and is reused as it is: the multipliers for the new h follow from two
//! triangular solves. Rows whose multiplier comes out negative are dropped (most negative first)
//! until the rest is dual feasible, which is a valid starting point for the dual method. On a
//! slowly moving trajectory the active set rarely changes and a solve needs no iteration at all.
//!
//! # Outcomes and the safe fallback
//! [`SolveStatus`] is a value, never an error. On [`SolveStatus::Optimal`] the output is the
//! minimizer. On every other status the output is the **safe fallback**: the last primal iterate
//! (for [`SolveStatus::InvalidInput`] and [`SolveStatus::NotReady`]: zero) clamped componentwise
//! into the input box given to [`ActiveSetSolver::set_fallback_box`]. It is finite, respects the
//! actuator limits, and is the best the solver knows; the warm start is reset after a failure.
//! Nothing in a solve panics or allocates; non-finite data is reported, never propagated.
//!
//! # Accuracy far outside the box
//! When u₀ is so far out that its rounding could matter (|M u₀| above about 4.5·10³; see
//! `finish`), an optimal input with active rows is computed from the active rows and W alone,
//! not as u₀ + R⁻¹v, so a u₀ of any size far outside the box still gives the saturated input to
//! rounding. Which rows are active is decided on h = W − M u₀, though, whose rounding grows with
//! |u₀|; so such an input is also checked against M u ≤ W itself, and one that violates a row
//! beyond [`SolverSettings::accuracy_tolerance`] is reported as [`SolveStatus::Inaccurate`] (its
//! output: that input clamped into the box), never as optimal. Ordinary solves pay for neither.

use crate::limits::{MAX_INPUTS, MAX_ROWS};
use crate::linalg::{cholesky, lower_triangular_inverse, SmallMat, ZERO_MAT};

/// Tuning of the active-set solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverSettings {
    /// Hard bound on iterations (one row added or dropped is one iteration) per solve.
    pub max_iterations: u32,
    /// A row counts as violated when its slack (a distance in the scaled space) is below
    /// −(`primal_tolerance` · (1 + |h_j|)).
    pub primal_tolerance: f64,
    /// A new row whose normal has a component of at most this length outside the span of the
    /// active rows' normals counts as linearly dependent on them.
    pub dependence_tolerance: f64,
    /// Largest violation of a row, relative to its magnitude at u, that an optimal u may show
    /// when checked against M u ≤ W; beyond it the solve is [`SolveStatus::Inaccurate`]. Far
    /// above rounding, far below any violation that matters.
    pub accuracy_tolerance: f64,
    /// Start each solve from the previous solve's active set.
    pub warm_start: bool,
}

impl Default for SolverSettings {
    fn default() -> Self {
        SolverSettings {
            max_iterations: 500,
            primal_tolerance: 1e-12,
            dependence_tolerance: 1e-10,
            accuracy_tolerance: 1e-9,
            warm_start: true,
        }
    }
}

/// The outcome of a solve. Only `Optimal` carries the minimizer; every other outcome carries
/// the documented safe fallback (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SolveStatus {
    /// The KKT conditions hold within the tolerances.
    Optimal,
    /// The iteration bound was reached first.
    IterationLimit,
    /// No u satisfies M u ≤ W.
    Infeasible,
    /// The data of this solve (u₀ or W) had a NaN or an infinity.
    InvalidInput,
    /// No problem has been set up ([`ActiveSetSolver::set_problem`] not called or failed).
    NotReady,
    /// The iteration ended, but the input it gives violates a row of M u ≤ W by more than
    /// rounding: the unconstrained minimizer u₀ is so large against W that double precision
    /// could not tell which rows bind. The output is that input clamped into the box.
    Inaccurate,
}

impl SolveStatus {
    /// Every outcome, in the order of their status codes in the controller's actions.
    pub const ALL: [SolveStatus; 6] = [
        SolveStatus::Optimal,
        SolveStatus::IterationLimit,
        SolveStatus::Infeasible,
        SolveStatus::InvalidInput,
        SolveStatus::NotReady,
        SolveStatus::Inaccurate,
    ];

    /// A short lowercase name, as written in CSV files and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            SolveStatus::Optimal => "optimal",
            SolveStatus::IterationLimit => "iteration_limit",
            SolveStatus::Infeasible => "infeasible",
            SolveStatus::InvalidInput => "invalid_input",
            SolveStatus::NotReady => "not_ready",
            SolveStatus::Inaccurate => "inaccurate",
        }
    }

    /// Whether the output is the minimizer.
    pub fn is_optimal(self) -> bool {
        self == SolveStatus::Optimal
    }
}

/// What a solve reports besides the input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SolveReport {
    /// The outcome.
    pub status: SolveStatus,
    /// Rows added plus rows dropped (warm-start drops included).
    pub iterations: u32,
    /// Number of active rows at the end.
    pub active_rows: u32,
}

/// Why a problem could not be set up. These are set-up mistakes, not outcomes.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SetupError {
    /// Dimensions outside the capacities or inconsistent with the solver's.
    #[error("{what} = {value} is outside 1..={max}")]
    Dimension {
        /// Which dimension.
        what: &'static str,
        /// Value given.
        value: usize,
        /// Largest allowed.
        max: usize,
    },
    /// H is not (numerically) positive definite or not finite.
    #[error("the Hessian is not positive definite")]
    NotPositiveDefinite,
    /// A constraint row has a non-finite entry.
    #[error("constraint row {row} has a non-finite entry")]
    NonFiniteRow {
        /// The row.
        row: usize,
    },
}

/// All solver state, sized by the capacities and held by value (see [`ActiveSetSolver::new`]).
struct Workspace {
    // ---- set once per problem (per θ) ----
    /// Inputs m.
    m: usize,
    /// Rows d.
    d: usize,
    /// R, upper triangular (m×m), where H = RᵀR.
    r: SmallMat,
    /// R⁻¹, upper triangular (m×m).
    r_inv: SmallMat,
    /// Rows of M as given (d×m), for h = W − M u₀.
    m_rows: [[f64; MAX_INPUTS]; MAX_ROWS],
    /// Unit rows g_j = M_j R⁻¹ / ‖M_j R⁻¹‖ (d×m).
    g: [[f64; MAX_INPUTS]; MAX_ROWS],
    /// 1/‖M_j R⁻¹‖, or 0 for a row that is zero in u (then it reads 0 ≤ W_j).
    g_scale: [f64; MAX_ROWS],
    /// max_j ‖M_j‖₁: with ‖u₀‖∞ it bounds |M_j u₀|, and so the rounding of h.
    max_row_l1: f64,
    /// Fallback box.
    u_lo: [f64; MAX_INPUTS],
    u_hi: [f64; MAX_INPUTS],
    ready: bool,

    // ---- per solve ----
    /// Scaled right-hand sides h_j (d).
    h: [f64; MAX_ROWS],
    /// Primal iterate in the scaled space (m).
    v: [f64; MAX_INPUTS],
    /// Unconstrained minimizer u₀ of this solve (m).
    u0: [f64; MAX_INPUTS],

    // ---- the active set and its factorization, kept between solves ----
    warm: WarmStart,

    // ---- scratch (m) ----
    dvec: [f64; MAX_INPUTS],
    z: [f64; MAX_INPUTS],
    rdir: [f64; MAX_INPUTS],
}

/// The state a solve leaves for the next one: the active set, its multipliers and the
/// factorization J, R. Kept in the workspace; a copy is what [`ActiveSetSolver::warm_start`]
/// returns.
#[derive(Clone, Copy)]
pub struct WarmStart {
    /// Number of active rows k ≤ m.
    k: usize,
    /// Active rows in the column order of R.
    active: [usize; MAX_INPUTS],
    /// Whether row j is active (d).
    is_active: [bool; MAX_ROWS],
    /// Multipliers of the active rows, in the column order of R.
    lambda: [f64; MAX_INPUTS],
    /// Orthogonal J (m×m): N_A = J[:, ..k] R.
    j: SmallMat,
    /// Upper triangular R (k×k) in the leading block.
    r: SmallMat,
    /// Givens rotations applied to J since it was last rebuilt from the identity.
    rotations: u32,
}

/// Rebuild J and R from scratch after this many rotations, so rounding in the kept
/// factorization cannot accumulate over millions of warm-started solves.
const REFACTOR_AFTER_ROTATIONS: u32 = 4096;

/// The dual active-set solver for the learner QP. See the module documentation.
///
/// # Memory allocation
/// None: the solver holds its workspace of about 10 KiB by value, sized by [`MAX_INPUTS`] and
/// [`MAX_ROWS`] (a std caller that keeps it on the heap boxes it once). Nothing it does
/// allocates.
pub struct ActiveSetSolver {
    ws: Workspace,
    settings: SolverSettings,
}

impl core::fmt::Debug for ActiveSetSolver {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ActiveSetSolver")
            .field("m", &self.ws.m)
            .field("d", &self.ws.d)
            .field("ready", &self.ws.ready)
            .field("settings", &self.settings)
            .finish()
    }
}

impl ActiveSetSolver {
    /// A solver with no problem yet; set it with [`set_problem`](Self::set_problem).
    pub fn new(settings: SolverSettings) -> ActiveSetSolver {
        ActiveSetSolver {
            ws: Workspace {
                m: 0,
                d: 0,
                r: ZERO_MAT,
                r_inv: ZERO_MAT,
                m_rows: [[0.0; MAX_INPUTS]; MAX_ROWS],
                g: [[0.0; MAX_INPUTS]; MAX_ROWS],
                g_scale: [0.0; MAX_ROWS],
                max_row_l1: 0.0,
                u_lo: [f64::NEG_INFINITY; MAX_INPUTS],
                u_hi: [f64::INFINITY; MAX_INPUTS],
                ready: false,
                h: [0.0; MAX_ROWS],
                v: [0.0; MAX_INPUTS],
                u0: [0.0; MAX_INPUTS],
                warm: WarmStart {
                    k: 0,
                    active: [0; MAX_INPUTS],
                    is_active: [false; MAX_ROWS],
                    lambda: [0.0; MAX_INPUTS],
                    j: ZERO_MAT,
                    r: ZERO_MAT,
                    rotations: 0,
                },
                dvec: [0.0; MAX_INPUTS],
                z: [0.0; MAX_INPUTS],
                rdir: [0.0; MAX_INPUTS],
            },
            settings,
        }
    }

    /// The settings.
    pub fn settings(&self) -> &SolverSettings {
        &self.settings
    }

    /// Changes the settings; the problem stays set.
    pub fn set_settings(&mut self, settings: SolverSettings) {
        self.settings = settings;
        self.reset_warm_start();
    }

    /// Sets the per-θ part: the Hessian H (m×m leading block, symmetric positive definite) and
    /// the d constraint rows of M (the first m entries of each). Factorizes H, scales the rows
    /// and forgets the warm start. Allocation-free; O(m³ + d·m²).
    ///
    /// # Errors
    /// [`SetupError`] for dimensions outside the capacities, an H that is not positive definite
    /// or a non-finite row. The solver is then not ready: solves return the fallback with
    /// [`SolveStatus::NotReady`].
    pub fn set_problem(&mut self, hessian: &SmallMat, m: usize, rows: &[[f64; MAX_INPUTS]]) -> Result<(), SetupError> {
        let ws = &mut self.ws;
        ws.ready = false;
        let d = rows.len();
        if m == 0 || m > MAX_INPUTS {
            return Err(SetupError::Dimension { what: "m", value: m, max: MAX_INPUTS });
        }
        if d > MAX_ROWS {
            return Err(SetupError::Dimension { what: "d", value: d, max: MAX_ROWS });
        }
        let l = cholesky(hessian, m).ok_or(SetupError::NotPositiveDefinite)?;
        // R = Lᵀ, so R⁻¹ = (L⁻¹)ᵀ.
        let l_inv = lower_triangular_inverse(&l, m);
        for i in 0..m {
            for jj in 0..m {
                ws.r[i][jj] = l[jj][i];
                ws.r_inv[i][jj] = l_inv[jj][i];
            }
        }
        ws.max_row_l1 = 0.0;
        for (jrow, row) in rows.iter().enumerate() {
            if row[..m].iter().any(|x| !x.is_finite()) {
                return Err(SetupError::NonFiniteRow { row: jrow });
            }
            ws.max_row_l1 = ws.max_row_l1.max(row[..m].iter().map(|x| x.abs()).sum());
            ws.m_rows[jrow] = [0.0; MAX_INPUTS];
            ws.m_rows[jrow][..m].copy_from_slice(&row[..m]);
            // g = M_j R⁻¹ (R⁻¹ upper triangular: column c uses rows ..= c).
            let mut norm2 = 0.0;
            let mut row_norm = 0.0f64;
            for c in 0..m {
                let mut x = 0.0;
                for i in 0..=c {
                    x += row[i] * ws.r_inv[i][c];
                }
                ws.g[jrow][c] = x;
                norm2 += x * x;
                row_norm = row_norm.max(row[c].abs());
            }
            let norm = crate::math::sqrt(norm2);
            // A row that vanishes in u does not constrain u: it only says 0 ≤ W_j.
            if norm <= 1e-300 || row_norm == 0.0 {
                ws.g_scale[jrow] = 0.0;
                ws.g[jrow] = [0.0; MAX_INPUTS];
            } else {
                ws.g_scale[jrow] = 1.0 / norm;
                for c in 0..m {
                    ws.g[jrow][c] /= norm;
                }
            }
        }
        ws.m = m;
        ws.d = d;
        ws.ready = true;
        self.reset_warm_start();
        Ok(())
    }

    /// Sets the box the safe fallback is clamped into (±∞ where open). Only the first m entries
    /// are read. Non-finite or crossed bounds leave that component open.
    pub fn set_fallback_box(&mut self, u_lo: &[f64], u_hi: &[f64]) {
        let ws = &mut self.ws;
        for i in 0..MAX_INPUTS {
            let (lo, hi) =
                (u_lo.get(i).copied().unwrap_or(f64::NEG_INFINITY), u_hi.get(i).copied().unwrap_or(f64::INFINITY));
            if lo.is_nan() || hi.is_nan() || lo > hi {
                ws.u_lo[i] = f64::NEG_INFINITY;
                ws.u_hi[i] = f64::INFINITY;
            } else {
                ws.u_lo[i] = lo;
                ws.u_hi[i] = hi;
            }
        }
    }

    /// What the next solve starts from (the active set and its factorization), to put back
    /// with [`restore_warm_start`](Self::restore_warm_start). About 1.3 KiB, on the stack.
    pub fn warm_start(&self) -> WarmStart {
        self.ws.warm
    }

    /// Puts back a warm start taken from this solver with [`warm_start`](Self::warm_start), for
    /// the same problem: the next solve then runs exactly as if the solves in between had not
    /// happened (the per-solve data — u₀, h, the iterate — is recomputed by every solve).
    pub fn restore_warm_start(&mut self, saved: &WarmStart) {
        self.ws.warm = *saved;
    }

    /// Forgets the active set: the next solve starts cold.
    pub fn reset_warm_start(&mut self) {
        let ws = &mut self.ws;
        ws.warm.k = 0;
        ws.warm.is_active = [false; MAX_ROWS];
        ws.warm.rotations = 0;
        ws.warm.j = ZERO_MAT;
        for i in 0..MAX_INPUTS {
            ws.warm.j[i][i] = 1.0;
        }
    }

    /// Inputs m of the problem set.
    pub fn m(&self) -> usize {
        self.ws.m
    }

    /// Rows d of the problem set.
    pub fn d(&self) -> usize {
        self.ws.d
    }

    /// Solves with the unconstrained minimizer u₀ = −H⁻¹f given (the policy has it as K s) and
    /// the right-hand side W (d entries). Writes m entries of `u`.
    ///
    /// Never panics for slices of at least m (u₀, u) and d (W) entries; shorter slices are a
    /// programming error and report [`SolveStatus::InvalidInput`] with the fallback.
    pub fn solve(&mut self, u0: &[f64], w: &[f64], u: &mut [f64]) -> SolveReport {
        let (m, d) = (self.ws.m, self.ws.d);
        if !self.ws.ready {
            return self.fallback_zero(u, SolveStatus::NotReady);
        }
        if u0.len() < m || w.len() < d || u.len() < m {
            return self.fallback_zero(u, SolveStatus::InvalidInput);
        }
        if u0[..m].iter().chain(&w[..d]).any(|x| !x.is_finite()) {
            return self.fallback_zero(u, SolveStatus::InvalidInput);
        }
        self.ws.u0[..m].copy_from_slice(&u0[..m]);
        self.solve_prepared(w, u)
    }

    /// Prefetches what the next [`solve`](Self::solve) reads (the rows, the factorization and
    /// the active set of the current problem, not the whole workspace), so an event-driven tick
    /// can overlap those cache misses with its receive. No allocation, no effect on results.
    pub fn prefetch(&self) {
        use crate::prefetch::prefetch;
        let ws = &self.ws;
        let (m, d) = (ws.m.min(MAX_INPUTS), ws.d.min(MAX_ROWS));
        prefetch(&self.settings);
        prefetch(&ws.m);
        prefetch(&ws.warm.k);
        for j in 0..d {
            prefetch(&ws.m_rows[j][..m]);
            prefetch(&ws.g[j][..m]);
        }
        for i in 0..m {
            prefetch(&ws.r_inv[i][..m]);
            prefetch(&ws.warm.j[i][..m]);
            prefetch(&ws.warm.r[i][..m]);
        }
        prefetch(&ws.g_scale[..d]);
        prefetch(&ws.h[..d]);
        prefetch(&ws.warm.is_active[..d]);
        for small in [&ws.v, &ws.u0, &ws.warm.lambda, &ws.dvec, &ws.z, &ws.rdir, &ws.u_lo, &ws.u_hi] {
            prefetch(&small[..m]);
        }
        prefetch(&ws.warm.active[..m]);
    }

    /// Solves the QP in its original form, ½uᵀHu + fᵀu subject to M u ≤ W: computes
    /// u₀ = −H⁻¹f (O(m²)) and calls [`solve`](Self::solve).
    pub fn solve_qp(&mut self, f: &[f64], w: &[f64], u: &mut [f64]) -> SolveReport {
        let m = self.ws.m;
        if !self.ws.ready {
            return self.fallback_zero(u, SolveStatus::NotReady);
        }
        if f.len() < m || w.len() < self.ws.d || u.len() < m || f[..m].iter().any(|x| !x.is_finite()) {
            return self.fallback_zero(u, SolveStatus::InvalidInput);
        }
        // u₀ = −R⁻¹ R⁻ᵀ f.
        let ws = &mut self.ws;
        let mut y = [0.0; MAX_INPUTS];
        for c in 0..m {
            let mut x = 0.0;
            for i in 0..=c {
                x += ws.r_inv[i][c] * f[i];
            }
            y[c] = x;
        }
        for i in 0..m {
            let mut x = 0.0;
            for c in i..m {
                x += ws.r_inv[i][c] * y[c];
            }
            ws.u0[i] = -x;
        }
        if ws.u0[..m].iter().chain(&w[..ws.d]).any(|x| !x.is_finite()) {
            return self.fallback_zero(u, SolveStatus::InvalidInput);
        }
        self.solve_prepared(w, u)
    }

    /// The multipliers μ ≥ 0 of the last solve for the rows M u ≤ W as given (d entries; zero
    /// for inactive rows), such that H u + f + Mᵀμ = 0 at an optimal solve.
    pub fn multipliers(&self, mu: &mut [f64]) {
        let ws = &self.ws;
        for x in mu.iter_mut().take(ws.d) {
            *x = 0.0;
        }
        for a in 0..ws.warm.k {
            let row = ws.warm.active[a];
            if row < mu.len() {
                mu[row] = ws.warm.lambda[a] * ws.g_scale[row];
            }
        }
    }

    /// The active rows of the last solve, in factorization order.
    pub fn active_set(&self) -> &[usize] {
        &self.ws.warm.active[..self.ws.warm.k]
    }

    fn fallback_zero(&mut self, u: &mut [f64], status: SolveStatus) -> SolveReport {
        let ws = &self.ws;
        for (i, ui) in u.iter_mut().enumerate().take(MAX_INPUTS) {
            *ui = 0.0f64.max(ws.u_lo[i]).min(ws.u_hi[i]);
        }
        self.reset_warm_start();
        SolveReport { status, iterations: 0, active_rows: 0 }
    }

    /// The dual iteration, with u₀ in the workspace and W validated.
    fn solve_prepared(&mut self, w: &[f64], u: &mut [f64]) -> SolveReport {
        let settings = self.settings;
        let ws = &mut self.ws;
        let (m, d) = (ws.m, ws.d);

        // h_j = (W_j − M_j u₀) / ‖M_j R⁻¹‖; a zero row only checks 0 ≤ W_j.
        let mut infeasible_zero_row = false;
        for jrow in 0..d {
            let mut x = w[jrow];
            for c in 0..m {
                x -= ws.m_rows[jrow][c] * ws.u0[c];
            }
            if ws.g_scale[jrow] == 0.0 {
                if x < -settings.primal_tolerance * (1.0 + w[jrow].abs()) {
                    infeasible_zero_row = true;
                }
                ws.h[jrow] = f64::INFINITY;
            } else {
                ws.h[jrow] = x * ws.g_scale[jrow];
            }
        }
        if infeasible_zero_row {
            ws.v = [0.0; MAX_INPUTS];
            return finish(ws, &settings, w, u, SolveStatus::Infeasible, 0);
        }

        let mut iterations = 0u32;
        if !settings.warm_start {
            ws.clear_active();
        } else if ws.warm.rotations > REFACTOR_AFTER_ROTATIONS {
            ws.refactor();
        }
        iterations += ws.warm_start_multipliers();

        // Main loop of the dual method.
        loop {
            // Step 1: the most violated inactive row.
            let mut p = usize::MAX;
            let mut worst = 0.0;
            for jrow in 0..d {
                if ws.warm.is_active[jrow] || ws.g_scale[jrow] == 0.0 {
                    continue;
                }
                let mut gv = 0.0;
                for c in 0..m {
                    gv += ws.g[jrow][c] * ws.v[c];
                }
                let slack = ws.h[jrow] - gv;
                let tol = settings.primal_tolerance * (1.0 + ws.h[jrow].abs());
                if slack < -tol && slack < worst {
                    worst = slack;
                    p = jrow;
                }
            }
            if p == usize::MAX {
                return finish(ws, &settings, w, u, SolveStatus::Optimal, iterations);
            }
            let mut lambda_p = 0.0;
            let mut slack_p = worst;
            // Step 2: steps towards making p active.
            loop {
                if iterations >= settings.max_iterations {
                    return finish(ws, &settings, w, u, SolveStatus::IterationLimit, iterations);
                }
                // d = Jᵀ n_p with n_p = −g_p.
                for i in 0..m {
                    let mut x = 0.0;
                    for c in 0..m {
                        x -= ws.warm.j[c][i] * ws.g[p][c];
                    }
                    ws.dvec[i] = x;
                }
                let k = ws.warm.k;
                // z = J₂ d₂ (primal direction), ‖z‖² = ‖d₂‖².
                let mut z_norm2 = 0.0;
                for i in k..m {
                    z_norm2 += ws.dvec[i] * ws.dvec[i];
                }
                let dependent = crate::math::sqrt(z_norm2) <= settings.dependence_tolerance;
                if dependent {
                    ws.z = [0.0; MAX_INPUTS];
                } else {
                    for c in 0..m {
                        let mut x = 0.0;
                        for i in k..m {
                            x += ws.warm.j[c][i] * ws.dvec[i];
                        }
                        ws.z[c] = x;
                    }
                }
                // r = R⁻¹ d₁ (dual direction), by back substitution.
                for a in (0..k).rev() {
                    let mut x = ws.dvec[a];
                    for b in (a + 1)..k {
                        x -= ws.warm.r[a][b] * ws.rdir[b];
                    }
                    ws.rdir[a] = x / ws.warm.r[a][a];
                }
                // Partial step t₁: the first active multiplier to reach zero.
                let mut t1 = f64::INFINITY;
                let mut leave = usize::MAX;
                for a in 0..k {
                    if ws.rdir[a] > 1e-14 {
                        let t = ws.warm.lambda[a] / ws.rdir[a];
                        if t < t1 {
                            t1 = t;
                            leave = a;
                        }
                    }
                }
                // Full step t₂: row p becomes active.
                let t2 = if dependent { f64::INFINITY } else { -slack_p / z_norm2 };
                if t1 == f64::INFINITY && t2 == f64::INFINITY {
                    return finish(ws, &settings, w, u, SolveStatus::Infeasible, iterations);
                }
                let t = t1.min(t2);
                for a in 0..k {
                    ws.warm.lambda[a] -= t * ws.rdir[a];
                }
                lambda_p += t;
                iterations += 1;
                if t2 <= t1 {
                    for c in 0..m {
                        ws.v[c] += t * ws.z[c];
                    }
                    ws.add_row(p, lambda_p);
                    break;
                }
                if !dependent {
                    for c in 0..m {
                        ws.v[c] += t * ws.z[c];
                    }
                }
                ws.drop_row(leave);
                let mut gv = 0.0;
                for c in 0..m {
                    gv += ws.g[p][c] * ws.v[c];
                }
                // Still violated (a partial step stops short of p's boundary): step again.
                slack_p = ws.h[p] - gv;
            }
        }
    }
}

/// Maps the iterate back to u, checks an optimal u against the rows, applies the fallback on
/// failure, and reports.
///
/// When u₀ is far out ([`Workspace::u0_is_far_out`]), an optimal u with active rows is computed
/// from the rows and W alone ([`Workspace::input_on_active_set`]) rather than as u₀ + R⁻¹v,
/// which then cancels almost all of u₀ and keeps only its rounding (|u₀| = 10¹⁸ leaves an error
/// of about 100 on an input of 24), and it is checked against the rows.
fn finish(
    ws: &mut Workspace,
    settings: &SolverSettings,
    w: &[f64],
    u: &mut [f64],
    status: SolveStatus,
    iterations: u32,
) -> SolveReport {
    let m = ws.m;
    let far_out = status == SolveStatus::Optimal && ws.u0_is_far_out(settings.accuracy_tolerance);
    if far_out && ws.warm.k > 0 {
        ws.input_on_active_set(w, u);
    } else {
        for i in 0..m {
            let mut x = ws.u0[i];
            for c in i..m {
                x += ws.r_inv[i][c] * ws.v[c];
            }
            u[i] = x;
        }
    }
    let mut status = status;
    if status == SolveStatus::Optimal && u[..m].iter().any(|x| !x.is_finite()) {
        status = SolveStatus::InvalidInput;
    }
    if far_out && !ws.satisfies_rows(w, u, settings.accuracy_tolerance) {
        status = SolveStatus::Inaccurate;
    }
    // On the fallback this is the documented clamp; on an optimal solve it only removes the
    // last-bit rounding that can leave a saturated input 1 ulp outside its box.
    for i in 0..m {
        let x = if u[i].is_finite() { u[i] } else { 0.0 };
        u[i] = x.max(ws.u_lo[i]).min(ws.u_hi[i]);
    }
    if status != SolveStatus::Optimal {
        ws.clear_active();
    }
    SolveReport { status, iterations, active_rows: ws.warm.k as u32 }
}

impl Workspace {
    /// The minimizer on the current active set A, from W alone. In w = R u the active rows read
    /// g_aᵀw = W_a/‖M_a R⁻¹‖ =: b_a, whatever u₀ is, and with G_A = −R_Aᵀ J₁ᵀ (N_A = J₁R_A) they
    /// fix J₁ᵀw = −R_A⁻ᵀ b_A. The rest of w is w₀ = R u₀'s part in the null space of the active
    /// rows, J₂J₂ᵀw₀, as the optimum v ∈ span(N_A) leaves it. Then u = R⁻¹w. At a vertex
    /// (k = m) u₀ does not enter at all.
    fn input_on_active_set(&self, w: &[f64], u: &mut [f64]) {
        let (m, k) = (self.m, self.warm.k);
        let mut y = [0.0; MAX_INPUTS];
        for a in 0..k {
            let row = self.warm.active[a];
            let mut x = -w[row] * self.g_scale[row];
            for b in 0..a {
                x -= self.warm.r[b][a] * y[b];
            }
            y[a] = x / self.warm.r[a][a];
        }
        let mut w_opt = [0.0; MAX_INPUTS];
        for c in 0..m {
            let mut x = 0.0;
            for a in 0..k {
                x += self.warm.j[c][a] * y[a];
            }
            w_opt[c] = x;
        }
        if k < m {
            let mut w0 = [0.0; MAX_INPUTS];
            for i in 0..m {
                let mut x = 0.0;
                for c in i..m {
                    x += self.r[i][c] * self.u0[c];
                }
                w0[i] = x;
            }
            for i in k..m {
                let mut t = 0.0;
                for c in 0..m {
                    t += self.warm.j[c][i] * w0[c];
                }
                for c in 0..m {
                    w_opt[c] += self.warm.j[c][i] * t;
                }
            }
        }
        for i in 0..m {
            let mut x = 0.0;
            for c in i..m {
                x += self.r_inv[i][c] * w_opt[c];
            }
            u[i] = x;
        }
    }

    /// Whether u₀ is so far out that rounding matters: whether the rounding of h = W − M u₀ and
    /// of u₀ + R⁻¹v, about ε·|M_j u₀| ≤ ε·‖M_j‖₁‖u₀‖∞, can reach a thousandth of `tolerance`.
    /// Below that u₀ + R⁻¹v is exact to far inside the tolerance, the iteration's own tolerance
    /// is too, and checking u against the rows ([`Workspace::satisfies_rows`], d·m flops) could
    /// only pass: ordinary solves skip both.
    fn u0_is_far_out(&self, tolerance: f64) -> bool {
        let u0_max = self.u0[..self.m].iter().fold(0.0f64, |acc, x| acc.max(x.abs()));
        f64::EPSILON * self.max_row_l1 * u0_max > 1e-3 * tolerance
    }

    /// Whether u satisfies every row, M_j u ≤ W_j, within `tolerance` relative to the row's
    /// magnitude at u (|W_j| + Σ|M_jc u_c|, at least 1): rounding stays far inside it, an input
    /// placed by a u₀ too large for double precision does not.
    fn satisfies_rows(&self, w: &[f64], u: &[f64], tolerance: f64) -> bool {
        let m = self.m;
        (0..self.d).all(|j| {
            let row = &self.m_rows[j];
            let (mut value, mut scale) = (0.0, w[j].abs().max(1.0));
            for c in 0..m {
                value += row[c] * u[c];
                scale += (row[c] * u[c]).abs();
            }
            value - w[j] <= tolerance * scale
        })
    }

    fn clear_active(&mut self) {
        for a in 0..self.warm.k {
            self.warm.is_active[self.warm.active[a]] = false;
        }
        self.warm.k = 0;
        self.v = [0.0; MAX_INPUTS];
        if self.warm.rotations > 0 {
            self.warm.j = ZERO_MAT;
            for i in 0..MAX_INPUTS {
                self.warm.j[i][i] = 1.0;
            }
            self.warm.rotations = 0;
        }
    }

    /// Rebuilds J and R of the current active set from the identity.
    fn refactor(&mut self) {
        let (k, active) = (self.warm.k, self.warm.active);
        self.clear_active();
        self.warm.j = ZERO_MAT;
        for i in 0..MAX_INPUTS {
            self.warm.j[i][i] = 1.0;
        }
        for &row in active.iter().take(k) {
            let m = self.m;
            for i in 0..m {
                let mut x = 0.0;
                for c in 0..m {
                    x -= self.warm.j[c][i] * self.g[row][c];
                }
                self.dvec[i] = x;
            }
            self.add_row(row, 0.0);
        }
        self.warm.rotations = 0;
    }

    /// Multipliers of the kept active set for the new h; drops rows (most negative multiplier
    /// first) until the set is dual feasible, and sets v to the primal optimum on it. Returns
    /// the number of rows dropped.
    fn warm_start_multipliers(&mut self) -> u32 {
        let mut dropped = 0;
        loop {
            let k = self.warm.k;
            if k == 0 {
                self.v = [0.0; MAX_INPUTS];
                return dropped;
            }
            // Active rows hold with equality: n_aᵀv = −h_a with v = N_A λ, N_A = J₁R:
            // RᵀR λ = −h_A, y = R⁻ᵀ(−h_A), λ = R⁻¹ y, v = J₁ y.
            let mut y = [0.0; MAX_INPUTS];
            for a in 0..k {
                let mut x = -self.h[self.warm.active[a]];
                for b in 0..a {
                    x -= self.warm.r[b][a] * y[b];
                }
                y[a] = x / self.warm.r[a][a];
            }
            let mut most_negative = 0.0;
            let mut leave = usize::MAX;
            for a in (0..k).rev() {
                let mut x = y[a];
                for b in (a + 1)..k {
                    x -= self.warm.r[a][b] * self.warm.lambda[b];
                }
                self.warm.lambda[a] = x / self.warm.r[a][a];
                if self.warm.lambda[a] < most_negative {
                    most_negative = self.warm.lambda[a];
                    leave = a;
                }
            }
            if leave == usize::MAX {
                let m = self.m;
                for c in 0..m {
                    let mut x = 0.0;
                    for a in 0..k {
                        x += self.warm.j[c][a] * y[a];
                    }
                    self.v[c] = x;
                }
                return dropped;
            }
            self.drop_row(leave);
            dropped += 1;
        }
    }

    /// Adds row p with multiplier `lambda_p`; `dvec` holds Jᵀn_p. Rotates d₂ into its first
    /// entry, updating J, and appends the column to R.
    fn add_row(&mut self, p: usize, lambda_p: f64) {
        let (m, k) = (self.m, self.warm.k);
        for i in ((k + 1)..m).rev() {
            let (a, b) = (self.dvec[i - 1], self.dvec[i]);
            if b == 0.0 {
                continue;
            }
            let hyp = crate::math::hypot(a, b);
            let (c, s) = (a / hyp, b / hyp);
            self.dvec[i - 1] = hyp;
            self.dvec[i] = 0.0;
            for row in self.warm.j.iter_mut().take(m) {
                let (x, y) = (row[i - 1], row[i]);
                row[i - 1] = c * x + s * y;
                row[i] = -s * x + c * y;
            }
            self.warm.rotations += 1;
        }
        for a in 0..=k {
            self.warm.r[a][k] = self.dvec[a];
        }
        self.warm.active[k] = p;
        self.warm.lambda[k] = lambda_p;
        self.warm.is_active[p] = true;
        self.warm.k = k + 1;
    }

    /// Drops the active row at position `l`, restoring R's triangular form by Givens rotations.
    fn drop_row(&mut self, l: usize) {
        let (m, k) = (self.m, self.warm.k);
        self.warm.is_active[self.warm.active[l]] = false;
        for a in l..(k - 1) {
            self.warm.active[a] = self.warm.active[a + 1];
            self.warm.lambda[a] = self.warm.lambda[a + 1];
            for row in self.warm.r.iter_mut().take(k) {
                row[a] = row[a + 1];
            }
        }
        for row in self.warm.r.iter_mut().take(k) {
            row[k - 1] = 0.0;
        }
        for a in l..(k - 1) {
            let (x, y) = (self.warm.r[a][a], self.warm.r[a + 1][a]);
            if y == 0.0 {
                continue;
            }
            let hyp = crate::math::hypot(x, y);
            let (c, s) = (x / hyp, y / hyp);
            for col in a..(k - 1) {
                let (p, q) = (self.warm.r[a][col], self.warm.r[a + 1][col]);
                self.warm.r[a][col] = c * p + s * q;
                self.warm.r[a + 1][col] = -s * p + c * q;
            }
            self.warm.r[a + 1][a] = 0.0;
            for row in self.warm.j.iter_mut().take(m) {
                let (p, q) = (row[a], row[a + 1]);
                row[a] = c * p + s * q;
                row[a + 1] = -s * p + c * q;
            }
            self.warm.rotations += 1;
        }
        self.warm.k = k - 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec;
    use std::vec::Vec;

    fn mat(rows: &[&[f64]]) -> SmallMat {
        let mut a = ZERO_MAT;
        for (i, r) in rows.iter().enumerate() {
            a[i][..r.len()].copy_from_slice(r);
        }
        a
    }

    fn rows(rows: &[&[f64]]) -> Vec<[f64; MAX_INPUTS]> {
        rows.iter()
            .map(|r| {
                let mut x = [0.0; MAX_INPUTS];
                x[..r.len()].copy_from_slice(r);
                x
            })
            .collect()
    }

    fn solver(h: &[&[f64]], m_rows: &[&[f64]]) -> ActiveSetSolver {
        let mut s = ActiveSetSolver::new(SolverSettings::default());
        s.set_problem(&mat(h), h.len(), &rows(m_rows)).unwrap();
        s
    }

    #[test]
    fn unconstrained_minimum_when_no_row_binds() {
        // ½·2u² − 2u → u = 1, inside |u| ≤ 5.
        let mut s = solver(&[&[2.0]], &[&[1.0], &[-1.0]]);
        let mut u = [0.0];
        let rep = s.solve_qp(&[-2.0], &[5.0, 5.0], &mut u);
        assert_eq!(rep.status, SolveStatus::Optimal);
        assert!((u[0] - 1.0).abs() < 1e-15);
        assert_eq!(rep.active_rows, 0);
    }

    #[test]
    fn a_scalar_box_clips_exactly_with_the_right_multiplier() {
        // min u² − 6u (H = 2, f = −6): unconstrained u = 3, box u ≤ 1 → u = 1, μ = −(Hu + f) = 4.
        let mut s = solver(&[&[2.0]], &[&[1.0], &[-1.0]]);
        let mut u = [0.0];
        let rep = s.solve_qp(&[-6.0], &[1.0, 1.0], &mut u);
        assert_eq!(rep.status, SolveStatus::Optimal);
        assert_eq!(u[0], 1.0);
        let mut mu = [0.0; 2];
        s.multipliers(&mut mu);
        assert!((mu[0] - 4.0).abs() < 1e-14 && mu[1] == 0.0, "{mu:?}");
    }

    #[test]
    fn an_unconstrained_minimizer_far_outside_the_box_still_saturates_exactly() {
        // u₀ = ±10¹⁸ … ±10³⁰⁰ against |u| ≤ 24: u₀ + R⁻¹v would keep only u₀'s rounding (an
        // ulp of 10¹⁸ is 128), so the output would be 0 or a multiple of 128, clamped.
        let mut s = solver(&[&[2.0]], &[&[1.0], &[-1.0]]);
        for u0 in [1e18, -1e18, 3.7e20, -5e100, 1e300] {
            let mut u = [0.0];
            let rep = s.solve(&[u0], &[24.0, 24.0], &mut u);
            assert_eq!(rep.status, SolveStatus::Optimal, "u₀ = {u0:e}");
            assert_eq!(u[0], 24.0f64.copysign(u0), "u₀ = {u0:e}");
        }
        // Two coupled inputs pushed far out to a vertex of their box: u₀ does not enter the
        // vertex (H = [[2, 1], [1, 2]]; the multipliers are about 10¹⁸, both positive).
        let box2: &[&[f64]] = &[&[1.0, 0.0], &[-1.0, 0.0], &[0.0, 1.0], &[0.0, -1.0]];
        let mut s = solver(&[&[2.0, 1.0], &[1.0, 2.0]], box2);
        let mut u = [0.0; 2];
        let rep = s.solve(&[1e18, -1e18], &[1.0, 1.0, 2.0, 2.0], &mut u);
        assert_eq!(rep.status, SolveStatus::Optimal);
        assert_eq!(u, [1.0, -2.0]);
        // On a face (H = I), the free input is u₀'s own.
        let mut s = solver(&[&[1.0, 0.0], &[0.0, 1.0]], box2);
        let rep = s.solve(&[-4e19, 0.3], &[1.0, 1.0, 2.0, 2.0], &mut u);
        assert_eq!(rep.status, SolveStatus::Optimal);
        assert_eq!(u, [-1.0, 0.3]);
    }

    #[test]
    fn an_input_that_rounding_of_a_huge_u0_placed_wrongly_is_inaccurate_never_optimal() {
        // u₀ = (10¹⁸, ½) under u₁ ≤ 1 and u₁ + u₂ ≤ 1.4: the answer is (1, 0.4), but once u₁ ≤ 1
        // is active the coupled row's slack, −0.07, is far below the rounding of h (≈ 10²).
        let mut s = solver(&[&[1.0, 0.0], &[0.0, 1.0]], &[&[1.0, 0.0], &[1.0, 1.0]]);
        let mut u = [0.0; 2];
        let rep = s.solve(&[1e18, 0.5], &[1.0, 1.4], &mut u);
        assert_eq!(rep.status, SolveStatus::Inaccurate);
        assert!(u.iter().all(|x| x.is_finite()));
        // The same problem with u₀ of ordinary size is solved.
        let rep = s.solve(&[3.0, 0.5], &[1.0, 1.4], &mut u);
        assert_eq!(rep.status, SolveStatus::Optimal);
        assert!((u[0] - 1.0).abs() < 1e-15 && (u[1] - 0.4).abs() < 1e-15, "{u:?}");
    }

    #[test]
    fn hand_checked_two_dimensional_case() {
        // min ½(u₁² + u₂²) − u₁ − u₂ subject to u₁ + u₂ ≤ 1: the projection of (1, 1) onto the
        // half-plane is (½, ½) with μ = ½.
        let mut s = solver(&[&[1.0, 0.0], &[0.0, 1.0]], &[&[1.0, 1.0]]);
        let mut u = [0.0; 2];
        let rep = s.solve_qp(&[-1.0, -1.0], &[1.0], &mut u);
        assert_eq!(rep.status, SolveStatus::Optimal);
        assert!((u[0] - 0.5).abs() < 1e-15 && (u[1] - 0.5).abs() < 1e-15, "{u:?}");
        let mut mu = [0.0];
        s.multipliers(&mut mu);
        assert!((mu[0] - 0.5).abs() < 1e-15);
    }

    #[test]
    fn a_drop_is_needed_when_a_later_row_makes_an_earlier_one_slack() {
        // H = I, u₀ = (2, 2). Rows: u₁ ≤ 0 (most violated first? no: u₂ + 0.1u₁ ≤ −1 is).
        // The answer, by KKT: minimize ½‖u − (2,2)‖² s.t. u₁ ≤ 0, 0.1u₁ + u₂ ≤ −1, −u₁ ≤ 10.
        let mut s = solver(&[&[1.0, 0.0], &[0.0, 1.0]], &[&[1.0, 0.0], &[0.1, 1.0], &[-1.0, 0.0]]);
        let mut u = [0.0; 2];
        let rep = s.solve(&[2.0, 2.0], &[0.0, -1.0, 10.0], &mut u);
        assert_eq!(rep.status, SolveStatus::Optimal);
        // Both rows active at u = (0, −1): μ₂ = 3 from the u₂ equation, μ₁ = 2 − 0.1·3 = 1.7 ≥ 0.
        assert!((u[0]).abs() < 1e-14 && (u[1] + 1.0).abs() < 1e-14, "{u:?}");
        let mut mu = [0.0; 3];
        s.multipliers(&mut mu);
        assert!((mu[0] - 1.7).abs() < 1e-13 && (mu[1] - 3.0).abs() < 1e-13 && mu[2] == 0.0, "{mu:?}");
    }

    #[test]
    fn duplicate_rows_and_degenerate_vertices_are_solved() {
        // Three rows through the vertex (1, 1) of a 2-D problem, one duplicated.
        let m_rows: &[&[f64]] = &[&[1.0, 0.0], &[0.0, 1.0], &[1.0, 1.0], &[1.0, 0.0], &[2.0, 2.0]];
        let mut s = solver(&[&[1.0, 0.0], &[0.0, 1.0]], m_rows);
        let mut u = [0.0; 2];
        let rep = s.solve(&[3.0, 3.0], &[1.0, 1.0, 2.0, 1.0, 4.0], &mut u);
        assert_eq!(rep.status, SolveStatus::Optimal);
        assert!((u[0] - 1.0).abs() < 1e-14 && (u[1] - 1.0).abs() < 1e-14, "{u:?}");
        assert!(rep.active_rows <= 2);
    }

    #[test]
    fn an_empty_feasible_set_is_reported_with_a_clamped_fallback() {
        // u ≤ −1 and u ≥ 1 cannot both hold.
        let mut s = solver(&[&[2.0]], &[&[1.0], &[-1.0]]);
        s.set_fallback_box(&[-0.5], &[0.5]);
        let mut u = [0.0];
        let rep = s.solve(&[3.0], &[-1.0, -1.0], &mut u);
        assert_eq!(rep.status, SolveStatus::Infeasible);
        assert!(u[0].abs() <= 0.5 && u[0].is_finite());
    }

    #[test]
    fn a_zero_row_with_negative_right_hand_side_is_infeasible() {
        let mut s = solver(&[&[1.0]], &[&[0.0]]);
        let mut u = [0.0];
        assert_eq!(s.solve(&[0.0], &[-1.0], &mut u).status, SolveStatus::Infeasible);
        assert_eq!(s.solve(&[0.0], &[1.0], &mut u).status, SolveStatus::Optimal);
    }

    #[test]
    fn nan_data_is_reported_never_propagated() {
        let mut s = solver(&[&[1.0]], &[&[1.0]]);
        s.set_fallback_box(&[-2.0], &[-1.0]);
        let mut u = [f64::NAN];
        let rep = s.solve(&[f64::NAN], &[1.0], &mut u);
        assert_eq!(rep.status, SolveStatus::InvalidInput);
        assert_eq!(u[0], -1.0, "zero clamped into the box");
        let rep = s.solve(&[0.0], &[f64::INFINITY], &mut u);
        assert_eq!(rep.status, SolveStatus::InvalidInput);
    }

    #[test]
    fn an_unset_solver_is_not_ready() {
        let mut s = ActiveSetSolver::new(SolverSettings::default());
        let mut u = [7.0];
        assert_eq!(s.solve(&[1.0], &[], &mut u).status, SolveStatus::NotReady);
        assert_eq!(u[0], 0.0);
    }

    #[test]
    fn set_up_mistakes_are_errors() {
        let mut s = ActiveSetSolver::new(SolverSettings::default());
        assert_eq!(s.set_problem(&mat(&[&[-1.0]]), 1, &[]), Err(SetupError::NotPositiveDefinite));
        assert!(matches!(s.set_problem(&mat(&[&[1.0]]), 9, &[]), Err(SetupError::Dimension { what: "m", .. })));
        assert_eq!(s.set_problem(&mat(&[&[1.0]]), 1, &rows(&[&[f64::NAN]])), Err(SetupError::NonFiniteRow { row: 0 }));
    }

    #[test]
    fn the_iteration_limit_is_an_outcome() {
        let mut s = solver(&[&[1.0, 0.0], &[0.0, 1.0]], &[&[1.0, 0.0], &[0.0, 1.0]]);
        s.set_settings(SolverSettings { max_iterations: 1, ..SolverSettings::default() });
        s.set_fallback_box(&[-1.0, -1.0], &[1.0, 1.0]);
        let mut u = [0.0; 2];
        let rep = s.solve(&[5.0, 5.0], &[0.0, 0.0], &mut u);
        assert_eq!(rep.status, SolveStatus::IterationLimit);
        assert!(u.iter().all(|x| x.abs() <= 1.0));
    }

    #[test]
    fn warm_start_reuses_the_active_set() {
        let mut s = solver(&[&[2.0, 0.3], &[0.3, 1.0]], &[&[1.0, 0.0], &[0.0, 1.0], &[-1.0, 0.0], &[0.0, -1.0]]);
        let mut u = [0.0; 2];
        let first = s.solve(&[3.0, 3.0], &[1.0, 1.0, 1.0, 1.0], &mut u);
        assert_eq!(first.status, SolveStatus::Optimal);
        assert!(first.iterations >= 2);
        let again = s.solve(&[3.1, 2.9], &[1.0, 1.0, 1.0, 1.0], &mut u);
        assert_eq!(again.status, SolveStatus::Optimal);
        assert_eq!(again.iterations, 0, "same active set: no iteration");
        assert!((u[0] - 1.0).abs() < 1e-15 && (u[1] - 1.0).abs() < 1e-15, "{u:?}");
    }

    #[test]
    fn warm_starts_take_fewer_iterations_than_cold_starts_on_a_slow_trajectory() {
        // m = 3 with a box and six general rows; u₀ moves slowly along a curve that crosses
        // several faces, as the state does from tick to tick.
        let h = mat(&[&[3.0, 0.5, 0.2], &[0.5, 2.0, 0.1], &[0.2, 0.1, 1.5]]);
        let mut m_rows = vec![];
        for i in 0..3 {
            let mut r = [0.0; MAX_INPUTS];
            r[i] = 1.0;
            m_rows.push(r);
            r[i] = -1.0;
            m_rows.push(r);
        }
        for k in 0..6 {
            let a = k as f64;
            let mut r = [0.0; MAX_INPUTS];
            r[..3].copy_from_slice(&[a.cos(), a.sin(), 0.5 * (2.0 * a).cos()]);
            m_rows.push(r);
        }
        let w = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2];
        let run = |warm: bool| -> (u32, Vec<[f64; 3]>) {
            let mut s = ActiveSetSolver::new(SolverSettings { warm_start: warm, ..SolverSettings::default() });
            s.set_problem(&h, 3, &m_rows).unwrap();
            let mut total = 0;
            let mut outputs = vec![];
            for t in 0..2000 {
                let p = t as f64 * 0.005;
                let u0 = [3.0 * p.cos(), 3.0 * p.sin(), 2.0 * (0.7 * p).sin()];
                let mut u = [0.0; 3];
                let rep = s.solve(&u0, &w, &mut u);
                assert_eq!(rep.status, SolveStatus::Optimal);
                total += rep.iterations;
                outputs.push(u);
            }
            (total, outputs)
        };
        let (warm, u_warm) = run(true);
        let (cold, u_cold) = run(false);
        assert!(warm * 3 < cold, "warm {warm} vs cold {cold} iterations");
        for (a, b) in u_warm.iter().zip(&u_cold) {
            for i in 0..3 {
                assert!((a[i] - b[i]).abs() < 1e-12, "warm and cold starts reach the same minimizer");
            }
        }
    }
}

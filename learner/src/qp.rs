//! The active-set QP solver of the learner and the expert: a Goldfarb–Idnani dual method on
//! storage sized when the solver is built.
//!
//! It solves strictly convex QPs
//!
//! ```text
//!     minimize   ½ uᵀ H u + fᵀ u      subject to   M u ≤ W,        H ≻ 0,
//! ```
//!
//! with n variables and d rows: the policy (5)/(22) with H = 2 θ_uu (n = m inputs, a few rows),
//! and the expert MPC (20) condensed into its N·m inputs (hundreds of variables and rows).
//!
//! # Least-distance form and the dual Gram matrix
//! With H = LLᵀ and u = u₀ + L⁻ᵀv, where u₀ = −H⁻¹f is the unconstrained minimizer, the problem
//! becomes
//!
//! ```text
//!     minimize   ½ ‖v‖²               subject to   G v ≤ h,   G = M L⁻ᵀ,   h = W − M u₀,
//! ```
//!
//! with every row g_j of G scaled to unit length (so a slack is a distance). Its dual variables
//! λ ≥ 0 give v = −Gᵀλ, and everything the iteration needs is in the Gram matrix D = G Gᵀ
//! (d×d, unit diagonal): on an active set A, D_AA λ_A = −h_A, and the slack of every row is
//! s = h + D_{·A} λ_A. So an iteration costs O(k²) for the factor R_AᵀR_A = D_AA of the k active
//! rows and O(d·k) for the slacks — never O(n²) — which is what makes a condensed MPC with n in
//! the hundreds a few microseconds when few rows are active. Everything that depends only on H
//! and M — L⁻¹, D, the columns b_j = L⁻ᵀg_jᵀ that map multipliers back to u = u₀ − Σ λ_a b_a —
//! is computed once per problem in [`ActiveSetSolver::set_problem`]; a solve forms h (one
//! product per nonzero of M, so box rows cost one flop) and iterates.
//!
//! # The iteration
//! The dual method starts from the unconstrained optimum λ = 0 (or from the previous solve's
//! active set, see *Warm start*), keeps λ ≥ 0 on an active set A whose rows hold with equality,
//! and repeatedly adds the most violated row p: it moves λ along the dual direction
//! r = D_AA⁻¹ D_Ap and λ_p up, which moves v along a primal direction z in the null space of
//! the active rows with ‖z‖² = κ = D_pp − D_pA r, until either p becomes active (full step) or
//! an active multiplier reaches zero (partial step: that row leaves A). When p's row is
//! linearly dependent on A (κ ≈ 0 — duplicate or parallel rows, degenerate vertices with more
//! active rows than n) only partial steps are possible; when none is possible either, no u
//! satisfies the rows: the QP is infeasible. R_A is extended by one column on an add and
//! re-triangularized by Givens rotations on a drop.
//!
//! Working with D rather than with an orthogonal basis of the active rows (as Goldfarb and
//! Idnani did) squares the conditioning of the active set, so κ is known to about 10⁻¹⁶ and
//! a row counts as dependent below [`SolverSettings::dependence_tolerance`]². Before an optimum
//! is reported the multipliers are recomputed from A alone and the slacks checked with them,
//! so the reported solution is the KKT point of its active set to rounding, whatever path the
//! iteration took. (A step of iterative refinement with the same factor was measured to change
//! nothing beyond the last bits, neither on nearly parallel rows nor on the condensed MPC: the
//! rounding that remains is that of forming D and h, which refinement with D cannot remove.)
//!
//! With one variable (the policy of a single-input plant at H = 1) every row reads a_j u ≤ W_j,
//! the feasible set is an interval, and the minimizer is u₀ clamped into it: that case skips the
//! iteration and D, and leaves the active set and multipliers the iteration would have.
//!
//! # Warm start
//! Between solves of the same problem D does not change, so the factor of the previous active
//! set stays valid: the multipliers for the new h follow from two triangular solves. Rows whose
//! multiplier comes out negative are dropped (most negative first) until the rest is dual
//! feasible, which is a valid starting point for the dual method. On a slowly moving trajectory
//! the active set rarely changes and a solve needs no iteration at all.
//!
//! # Storage
//! The solver holds three buffers (floats, indices, flags) of a [`Storage`]: [`FixedStorage`],
//! arrays sized for [`FIXED_DECISION`] variables and [`FIXED_ROWS`] rows held by value (no
//! allocator, no_std: a board's policy), or, with the `alloc` feature, [`HeapStorage`], vectors
//! allocated once by [`ActiveSetSolver::with_capacity`] from the problem's dimensions (the
//! expert, and the controller's policy). A board with less memory implements [`Storage`] with arrays of
//! [`floats_len`]`(n, d)`, [`indices_len`] and [`flags_len`] for its own capacities. Nothing in
//! a solve allocates.
//!
//! # Outcomes and the safe fallback
//! [`SolveStatus`] is a value, never an error. On [`SolveStatus::Optimal`] the output is the
//! minimizer. On every other status the output is the **safe fallback**: the last primal iterate
//! (for [`SolveStatus::InvalidInput`] and [`SolveStatus::NotReady`]: zero) clamped componentwise
//! into the box given to [`ActiveSetSolver::set_fallback_box`]. It is finite, respects the
//! actuator limits, and is the best the solver knows; the warm start is reset after a failure.
//! Nothing in a solve panics or allocates; non-finite data is reported, never propagated.
//!
//! # Accuracy far outside the box
//! When u₀ is so far out that its rounding could matter (|M u₀| above about 4.5·10³; see
//! `finish`), an optimal input with active rows is computed with u₀'s part along the active
//! rows' normals removed before W's is added, and at a vertex (n active rows) from the active
//! rows and W alone, not as u₀ − Σ λ_a b_a, so a u₀ of any size far outside the box still gives
//! the saturated input to rounding. Which rows are active is decided on h = W − M u₀, though,
//! whose rounding grows with |u₀|; so such an input is also checked against M u ≤ W itself, and
//! one that violates a row beyond [`SolverSettings::accuracy_tolerance`] is reported as
//! [`SolveStatus::Inaccurate`] (its output: that input clamped into the box), never as optimal.
//! Ordinary solves pay for neither.

use crate::limits::{FIXED_DECISION, FIXED_ROWS};
use crate::math::dot;

/// Rows with at most this many nonzeros are formed entry by entry, longer ones by [`dot`].
const SHORT_ROW: usize = 4;

/// Tuning of the active-set solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverSettings {
    /// Hard bound on iterations (one row added or dropped is one iteration) per solve.
    pub max_iterations: u32,
    /// A row counts as violated when its slack (a distance in the scaled space) is below
    /// −(`primal_tolerance` · (1 + |h_j|)).
    pub primal_tolerance: f64,
    /// A new row whose unit normal has a component of at most this length outside the span of
    /// the active rows' normals counts as linearly dependent on them. The component's square κ
    /// comes from the Gram matrix, known to about 10⁻¹⁶, so this is far above √10⁻¹⁶.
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
            dependence_tolerance: 1e-6,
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
    /// A dimension outside the solver's capacities.
    #[error("{what} = {value} is outside 1..={max}")]
    Dimension {
        /// Which dimension.
        what: &'static str,
        /// Value given.
        value: usize,
        /// Largest allowed.
        max: usize,
    },
    /// A slice's length does not match the dimensions given.
    #[error("{what} has {len} numbers where {expected} were expected")]
    Shape {
        /// Which argument.
        what: &'static str,
        /// Its length.
        len: usize,
        /// The length the dimensions call for.
        expected: usize,
    },
    /// The rows' length is not a multiple of n.
    #[error("the rows hold {len} numbers, not a multiple of n = {n}")]
    RowsLength {
        /// Their length.
        len: usize,
        /// Variables n.
        n: usize,
    },
    /// The storage cannot hold buffers for these capacities.
    #[error("the solver's storage cannot hold {n} variables and {d} rows")]
    Capacity {
        /// Variables asked for.
        n: usize,
        /// Rows asked for.
        d: usize,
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

/// Floats of the buffer for problems of up to n variables and d rows.
pub const fn floats_len(n: usize, d: usize) -> usize {
    2 * n + problem_floats(n, d)
}

/// Indices of the buffer for problems of up to n variables and d rows.
pub const fn indices_len(n: usize, d: usize) -> usize {
    let k = if n < d { n } else { d };
    2 * k + 2 * d
}

/// Flags of the buffer for problems of up to d rows.
pub const fn flags_len(d: usize) -> usize {
    2 * d
}

/// Floats of one problem's layout (after the fallback box): see [`Work`].
const fn problem_floats(n: usize, d: usize) -> usize {
    let k = if n < d { n } else { d };
    2 * d * n + d * d + n * n + 2 * k * k + 5 * k + 3 * d + n
}

/// Where a solver keeps its buffers. See the module documentation.
pub trait Storage {
    /// The floats: [`floats_len`] of the capacities.
    type Floats: AsRef<[f64]> + AsMut<[f64]>;
    /// The indices: [`indices_len`] of the capacities.
    type Indices: AsRef<[usize]> + AsMut<[usize]>;
    /// The flags: [`flags_len`] of the capacities.
    type Flags: AsRef<[bool]> + AsMut<[bool]>;
    /// Zeroed buffers for problems of up to `n` variables and `d` rows, or `None` when this
    /// storage cannot hold them.
    fn allocate(n: usize, d: usize) -> Option<(Self::Floats, Self::Indices, Self::Flags)>;
    /// The capacities, when the type fixes them: the layout's strides are then constants the
    /// compiler folds into every index (as it would for arrays of arrays).
    const CAPACITY: Option<(usize, usize)> = None;
}

/// Arrays held by value, for up to [`FIXED_DECISION`] variables and [`FIXED_ROWS`] rows (about
/// 225 KiB): the policy's storage, without an allocator.
#[derive(Debug, Clone, Copy)]
pub struct FixedStorage;

const FIXED_FLOATS: usize = floats_len(FIXED_DECISION, FIXED_ROWS);
const FIXED_INDICES: usize = indices_len(FIXED_DECISION, FIXED_ROWS);
const FIXED_FLAGS: usize = flags_len(FIXED_ROWS);

impl Storage for FixedStorage {
    const CAPACITY: Option<(usize, usize)> = Some((FIXED_DECISION, FIXED_ROWS));
    type Floats = [f64; FIXED_FLOATS];
    type Indices = [usize; FIXED_INDICES];
    type Flags = [bool; FIXED_FLAGS];
    fn allocate(n: usize, d: usize) -> Option<(Self::Floats, Self::Indices, Self::Flags)> {
        (n <= FIXED_DECISION && d <= FIXED_ROWS).then_some((
            [0.0; FIXED_FLOATS],
            [0; FIXED_INDICES],
            [false; FIXED_FLAGS],
        ))
    }
}

/// Vectors allocated once from the capacities (the `alloc` feature): the expert's storage.
#[cfg(feature = "alloc")]
#[derive(Debug, Clone, Copy)]
pub struct HeapStorage;

#[cfg(feature = "alloc")]
impl Storage for HeapStorage {
    type Floats = alloc::vec::Vec<f64>;
    type Indices = alloc::vec::Vec<usize>;
    type Flags = alloc::vec::Vec<bool>;
    fn allocate(n: usize, d: usize) -> Option<(Self::Floats, Self::Indices, Self::Flags)> {
        Some((alloc::vec![0.0; floats_len(n, d)], alloc::vec![0; indices_len(n, d)], alloc::vec![false; flags_len(d)]))
    }
}

/// The dual active-set solver. See the module documentation.
///
/// # Memory allocation
/// None after it is built: its buffers come from its [`Storage`] once, and nothing it does
/// allocates.
pub struct ActiveSetSolver<S: Storage = FixedStorage> {
    floats: S::Floats,
    indices: S::Indices,
    flags: S::Flags,
    settings: SolverSettings,
    /// Capacities the buffers were sized for.
    n_cap: usize,
    d_cap: usize,
    // ---- set once per problem ----
    /// Variables n, rows d, and k_max = min(n, d), the most rows that can be active.
    n: usize,
    d: usize,
    k_max: usize,
    /// max_j ‖M_j‖₁: with ‖u₀‖∞ it bounds |M_j u₀|, and so the rounding of h.
    max_row_l1: f64,
    ready: bool,
    // ---- the active set, kept between solves ----
    k: usize,
    /// Adds and drops since the factor was last computed from D.
    updates: u32,
    /// The number of active rows of the saved warm start.
    saved_k: usize,
    saved_updates: u32,
}

/// Recompute the factor R_A from D after this many adds and drops, so rounding in the kept
/// factor cannot accumulate over millions of warm-started solves.
const REFACTOR_AFTER_UPDATES: u32 = 4096;

impl<S: Storage> core::fmt::Debug for ActiveSetSolver<S> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ActiveSetSolver")
            .field("n", &self.n)
            .field("d", &self.d)
            .field("ready", &self.ready)
            .field("settings", &self.settings)
            .finish()
    }
}

impl ActiveSetSolver<FixedStorage> {
    /// A solver on [`FixedStorage`] with no problem yet; set it with
    /// [`set_problem`](Self::set_problem).
    pub fn new(settings: SolverSettings) -> ActiveSetSolver<FixedStorage> {
        let buffers = ([0.0; FIXED_FLOATS], [0; FIXED_INDICES], [false; FIXED_FLAGS]);
        ActiveSetSolver::from_buffers(buffers, FIXED_DECISION, FIXED_ROWS, settings)
    }
}

impl<S: Storage> ActiveSetSolver<S> {
    /// A solver whose storage holds problems of up to `n_cap` variables and `d_cap` rows,
    /// allocated (or checked, for fixed arrays) now and never again.
    ///
    /// # Errors
    /// [`SetupError::Capacity`] when the storage cannot hold them.
    pub fn with_capacity(n_cap: usize, d_cap: usize, settings: SolverSettings) -> Result<Self, SetupError> {
        let capacity = SetupError::Capacity { n: n_cap, d: d_cap };
        let buffers = S::allocate(n_cap, d_cap).ok_or(capacity)?;
        let fits = buffers.0.as_ref().len() >= floats_len(n_cap, d_cap)
            && buffers.1.as_ref().len() >= indices_len(n_cap, d_cap)
            && buffers.2.as_ref().len() >= flags_len(d_cap);
        if !fits {
            return Err(capacity);
        }
        Ok(Self::from_buffers(buffers, n_cap, d_cap, settings))
    }

    fn from_buffers(
        (floats, indices, flags): (S::Floats, S::Indices, S::Flags),
        n_cap: usize,
        d_cap: usize,
        settings: SolverSettings,
    ) -> Self {
        let mut solver = ActiveSetSolver {
            floats,
            indices,
            flags,
            settings,
            n_cap,
            d_cap,
            n: 0,
            d: 0,
            k_max: 0,
            max_row_l1: 0.0,
            ready: false,
            k: 0,
            updates: 0,
            saved_k: 0,
            saved_updates: 0,
        };
        solver.set_fallback_box(&[], &[]);
        solver
    }

    /// The views of the buffers that a solve uses, for the current problem's layout.
    #[inline(always)]
    fn work(&mut self) -> Work<'_> {
        let (ns, ds) = self.strides();
        let (fallback, mut f) = self.floats.as_mut().split_at_mut(2 * ns);
        let (mut ix, mut fl) = (self.indices.as_mut(), self.flags.as_mut());
        let dims = Dims { n: self.n, d: self.d, ns, ds };
        Work::split(dims, &mut self.k, &mut self.updates, fallback, &mut f, &mut ix, &mut fl)
    }

    /// The layout's strides: the capacities, constants for a [`Storage`] that fixes them.
    #[inline(always)]
    fn strides(&self) -> (usize, usize) {
        S::CAPACITY.unwrap_or((self.n_cap, self.d_cap))
    }

    /// All views of the buffers for the current problem's layout: what a solve uses
    /// ([`work`](Self::work), which splits off only that: a bounds check per view), and L⁻¹
    /// and the saved warm start after it.
    fn views(&mut self) -> (Work<'_>, Cold<'_>) {
        let (ns, ds) = self.strides();
        let kc = ns.min(ds);
        let (fallback, mut f) = self.floats.as_mut().split_at_mut(2 * ns);
        let (mut ix, mut fl) = (self.indices.as_mut(), self.flags.as_mut());
        let dims = Dims { n: self.n, d: self.d, ns, ds };
        let work = Work::split(dims, &mut self.k, &mut self.updates, fallback, &mut f, &mut ix, &mut fl);
        let cold = Cold {
            l_inv: take(&mut f, ns * ns),
            lambda_saved: take(&mut f, kc),
            chol_saved: take(&mut f, kc * kc),
            active_saved: take(&mut ix, kc),
            is_active_saved: take(&mut fl, ds),
        };
        (work, cold)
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

    /// Sets the problem's fixed part: the Hessian H (`hessian`: n×n, row-major, symmetric
    /// positive definite) and the d constraint rows of M (`rows`: d×n, row-major). Factorizes
    /// H, scales the rows, forms the Gram matrix D and the back-mapping columns, and forgets
    /// the warm start. Allocation-free; O(n³ + d²·n).
    ///
    /// # Errors
    /// [`SetupError`] for dimensions outside the capacities, slices of the wrong length, an H
    /// that is not positive definite or a non-finite row. The solver is then not ready: solves
    /// return the fallback with [`SolveStatus::NotReady`].
    pub fn set_problem(&mut self, hessian: &[f64], n: usize, rows: &[f64]) -> Result<(), SetupError> {
        let shape = if n == 0 || n > self.n_cap {
            Err(SetupError::Dimension { what: "n", value: n, max: self.n_cap })
        } else if hessian.len() != n * n {
            Err(SetupError::Shape { what: "the Hessian", len: hessian.len(), expected: n * n })
        } else if !rows.len().is_multiple_of(n) {
            Err(SetupError::RowsLength { len: rows.len(), n })
        } else {
            Ok(rows.len() / n)
        };
        match shape {
            Ok(d) => self.set_problem_by(n, d, |i, j| hessian[i * n + j], |j| &rows[j * n..(j + 1) * n]),
            Err(e) => {
                self.unset();
                Err(e)
            }
        }
    }

    /// Not ready, with no layout a later call could read through: where every set-up starts,
    /// so that one that fails leaves the solver so.
    fn unset(&mut self) {
        self.ready = false;
        self.n = 0;
        self.d = 0;
        self.k_max = 0;
        self.k = 0;
        // A saved warm start belongs to the problem it was saved for, and the flags of the
        // last layout must not show through in the new one.
        self.saved_k = 0;
        self.flags.as_mut().fill(false);
    }

    /// [`set_problem`](Self::set_problem) reading H and M through accessors: `hessian(i, j)`
    /// for i ≥ j (the lower triangle; the upper is not read) and `row(j)`, a slice whose first
    /// n entries are row j of M. A caller that holds H and M in arrays of its own layout
    /// (the policy's θ_uu and constraint rows) sets the problem without copying them.
    ///
    /// # Errors
    /// As [`set_problem`](Self::set_problem); a row shorter than n is [`SetupError::Shape`].
    pub fn set_problem_by<'r>(
        &mut self,
        n: usize,
        d: usize,
        hessian: impl Fn(usize, usize) -> f64,
        row: impl Fn(usize) -> &'r [f64],
    ) -> Result<(), SetupError> {
        self.unset();
        if n == 0 || n > self.n_cap {
            return Err(SetupError::Dimension { what: "n", value: n, max: self.n_cap });
        }
        if let Some(short) = (0..d).map(&row).find(|r| r.len() < n) {
            return Err(SetupError::Shape { what: "a constraint row", len: short.len(), expected: n });
        }
        if d > self.d_cap {
            return Err(SetupError::Dimension { what: "d", value: d, max: self.d_cap });
        }
        self.n = n;
        self.d = d;
        self.k_max = n.min(d);
        let (mut ws, cold) = self.views();
        let factored = if factorize_hessian(cold.l_inv, n, ws.ns, hessian) {
            ws.set_rows(cold.l_inv, |j| &row(j)[..n])
        } else {
            Err(SetupError::NotPositiveDefinite)
        };
        match factored {
            Ok(max_row_l1) => self.max_row_l1 = max_row_l1,
            Err(e) => {
                // Not ready, and no layout a later call could read through.
                (self.n, self.d, self.k_max) = (0, 0, 0);
                return Err(e);
            }
        }
        self.ready = true;
        self.reset_warm_start();
        Ok(())
    }

    /// Sets the box the safe fallback is clamped into (±∞ where open). Non-finite or crossed
    /// bounds, and components beyond the slices, are left open.
    pub fn set_fallback_box(&mut self, u_lo: &[f64], u_hi: &[f64]) {
        let n_cap = self.strides().0;
        let (lo_buf, rest) = self.floats.as_mut().split_at_mut(n_cap);
        let hi_buf = &mut rest[..n_cap];
        for i in 0..n_cap {
            let (lo, hi) =
                (u_lo.get(i).copied().unwrap_or(f64::NEG_INFINITY), u_hi.get(i).copied().unwrap_or(f64::INFINITY));
            if lo.is_nan() || hi.is_nan() || lo > hi {
                lo_buf[i] = f64::NEG_INFINITY;
                hi_buf[i] = f64::INFINITY;
            } else {
                lo_buf[i] = lo;
                hi_buf[i] = hi;
            }
        }
    }

    /// Saves what the next solve starts from (the active set, its multipliers and factor) in
    /// the solver's own storage, to put back with [`restore_warm_start`](Self::restore_warm_start).
    pub fn save_warm_start(&mut self) {
        let k = self.k;
        let (ws, cold) = self.views();
        let kc = ws.kc;
        cold.lambda_saved[..k].copy_from_slice(&ws.lambda[..k]);
        cold.chol_saved[..k * kc].copy_from_slice(&ws.chol[..k * kc]);
        cold.active_saved[..k].copy_from_slice(&ws.active[..k]);
        cold.is_active_saved.copy_from_slice(ws.is_active);
        self.saved_k = k;
        self.saved_updates = self.updates;
    }

    /// Puts back the warm start saved by [`save_warm_start`](Self::save_warm_start) for the
    /// same problem: the next solve then runs exactly as if the solves in between had not
    /// happened (the per-solve data — u₀, h, the slacks — is recomputed by every solve).
    pub fn restore_warm_start(&mut self) {
        let k = self.saved_k.min(self.k_max);
        let (ws, cold) = self.views();
        let kc = ws.kc;
        ws.lambda[..k].copy_from_slice(&cold.lambda_saved[..k]);
        ws.chol[..k * kc].copy_from_slice(&cold.chol_saved[..k * kc]);
        ws.active[..k].copy_from_slice(&cold.active_saved[..k]);
        ws.is_active.copy_from_slice(cold.is_active_saved);
        for a in 0..k {
            ws.diag_inv[a] = 1.0 / ws.chol[a * kc + a];
        }
        self.k = k;
        self.updates = self.saved_updates;
    }

    /// Forgets the active set: the next solve starts cold.
    pub fn reset_warm_start(&mut self) {
        self.work().clear_active();
    }

    /// Variables n of the problem set.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Rows d of the problem set.
    pub fn d(&self) -> usize {
        self.d
    }

    /// Solves with the unconstrained minimizer u₀ = −H⁻¹f given (the policy has it as K s, the
    /// expert as an affine map of the state) and the right-hand side W (d entries). Writes n
    /// entries of `u`.
    ///
    /// Never panics for slices of at least n (u₀, u) and d (W) entries; shorter slices are a
    /// programming error and report [`SolveStatus::InvalidInput`] with the fallback.
    pub fn solve(&mut self, u0: &[f64], w: &[f64], u: &mut [f64]) -> SolveReport {
        let (n, d) = (self.n, self.d);
        if !self.ready {
            return self.fallback_zero(u, SolveStatus::NotReady);
        }
        if u0.len() < n || w.len() < d || u.len() < n {
            return self.fallback_zero(u, SolveStatus::InvalidInput);
        }
        if u0[..n].iter().chain(&w[..d]).any(|x| !x.is_finite()) {
            return self.fallback_zero(u, SolveStatus::InvalidInput);
        }
        let (settings, max_row_l1) = (self.settings, self.max_row_l1);
        let mut ws = self.work();
        // Entry by entry: n is a few entries in the policy, fewer than a call to memcpy pays for.
        for (x, &y) in ws.u0[..n].iter_mut().zip(&u0[..n]) {
            *x = y;
        }
        ws.iterate(&settings, max_row_l1, w, u)
    }

    /// Solves the QP in its original form, ½uᵀHu + fᵀu subject to M u ≤ W: computes
    /// u₀ = −H⁻¹f (O(n²)) and solves as [`solve`](Self::solve) does.
    pub fn solve_qp(&mut self, f: &[f64], w: &[f64], u: &mut [f64]) -> SolveReport {
        let (n, d) = (self.n, self.d);
        if !self.ready {
            return self.fallback_zero(u, SolveStatus::NotReady);
        }
        if f.len() < n || w.len() < d || u.len() < n || f[..n].iter().any(|x| !x.is_finite()) {
            return self.fallback_zero(u, SolveStatus::InvalidInput);
        }
        let (settings, max_row_l1) = (self.settings, self.max_row_l1);
        let (mut ws, cold) = self.views();
        // u₀ = −L⁻ᵀ L⁻¹ f, through the first n entries of `u` as scratch.
        let ns = ws.ns;
        for i in 0..n {
            let row = &cold.l_inv[i * ns..i * ns + i + 1];
            u[i] = row.iter().zip(&f[..=i]).map(|(a, b)| a * b).sum();
        }
        for i in 0..n {
            let mut x = 0.0;
            for c in i..n {
                x += cold.l_inv[c * ns + i] * u[c];
            }
            ws.u0[i] = -x;
        }
        if ws.u0[..n].iter().chain(&w[..d]).any(|x| !x.is_finite()) {
            return self.fallback_zero(u, SolveStatus::InvalidInput);
        }
        ws.iterate(&settings, max_row_l1, w, u)
    }

    /// Prefetches what the next [`solve`](Self::solve) reads (the current problem's part of the
    /// buffers, not the whole capacity), so an event-driven tick can overlap those cache misses
    /// with its receive. No allocation, no effect on results.
    pub fn prefetch(&self) {
        use crate::prefetch::prefetch;
        let (n, d, k) = (self.n, self.d, self.k);
        let at = Offsets::of(self.strides());
        let (ns, ds, kc) = (at.ns, at.ds, at.kc);
        prefetch(&self.settings);
        prefetch(&self.k);
        let f = self.floats.as_ref();
        if f.len() < at.end {
            return;
        }
        for start in [0, ns, at.u0] {
            prefetch(&f[start..start + n]);
        }
        for start in [at.h, at.h + ds, at.h + 2 * ds] {
            prefetch(&f[start..start + d]);
        }
        prefetch(&f[at.lambda..at.lambda + 4 * kc]);
        for a in 0..k.min(kc) {
            prefetch(&f[at.chol + a * kc..at.chol + a * kc + k]);
        }
        for j in 0..d {
            prefetch(&f[at.m_rows + j * ns..at.m_rows + j * ns + n]);
        }
        let indices = self.indices.as_ref();
        for &row in indices.iter().take(k.min(kc)) {
            let (b, g) = (at.back + row.min(ds) * ns, at.gram + row.min(ds) * ds);
            if g + d <= f.len() {
                prefetch(&f[b..b + n]);
                prefetch(&f[g..g + d]);
            }
        }
        prefetch(&indices[..kc.min(indices.len())]);
        if indices.len() >= kc + 2 * ds {
            prefetch(&indices[kc..kc + d]);
            prefetch(&indices[kc + ds..kc + ds + d]);
        }
        prefetch(&self.flags.as_ref()[..d.min(self.flags.as_ref().len())]);
    }

    /// The multipliers μ ≥ 0 of the last solve for the rows M u ≤ W as given (d entries; zero
    /// for inactive rows), such that H u + f + Mᵀμ = 0 at an optimal solve.
    pub fn multipliers(&self, mu: &mut [f64]) {
        let d = self.d;
        let at = Offsets::of(self.strides());
        let floats = self.floats.as_ref();
        let (g_scale, lambda) = (&floats[at.g_scale..at.g_scale + d], &floats[at.lambda..at.lambda + self.k]);
        for x in mu.iter_mut().take(d) {
            *x = 0.0;
        }
        for (&row, &la) in self.active_set().iter().zip(lambda) {
            if row < mu.len() {
                mu[row] = la * g_scale[row];
            }
        }
    }

    /// The active rows of the last solve, in factorization order.
    pub fn active_set(&self) -> &[usize] {
        &self.indices.as_ref()[..self.k]
    }

    fn fallback_zero(&mut self, u: &mut [f64], status: SolveStatus) -> SolveReport {
        {
            let ws = self.work();
            for (i, ui) in u.iter_mut().enumerate().take(ws.u_lo.len()) {
                *ui = 0.0f64.max(ws.u_lo[i]).min(ws.u_hi[i]);
            }
        }
        self.reset_warm_start();
        SolveReport { status, iterations: 0, active_rows: 0 }
    }
}

/// L⁻¹ of H = LLᵀ into `l_inv`; false when H is not numerically positive definite.
fn factorize_hessian(l: &mut [f64], n: usize, ns: usize, hessian: impl Fn(usize, usize) -> f64) -> bool {
    l.fill(0.0);
    for j in 0..n {
        let mut diag = hessian(j, j);
        for k in 0..j {
            diag -= l[j * ns + k] * l[j * ns + k];
        }
        if !(diag > 0.0) || !diag.is_finite() {
            return false;
        }
        let ljj = crate::math::sqrt(diag);
        l[j * ns + j] = ljj;
        for i in (j + 1)..n {
            // The lower triangle of a symmetric H; its upper triangle is not read.
            let mut v = hessian(i, j);
            for k in 0..j {
                v -= l[i * ns + k] * l[j * ns + k];
            }
            l[i * ns + j] = v / ljj;
        }
    }
    // In place, column by column: column j of L⁻¹ needs L's entries right of it (not yet
    // overwritten) and the entries of L⁻¹ above it in the same column (just written).
    for j in 0..n {
        l[j * ns + j] = 1.0 / l[j * ns + j];
        for i in (j + 1)..n {
            let mut v = 0.0;
            for k in j..i {
                v += l[i * ns + k] * l[k * ns + j];
            }
            l[i * ns + j] = -v / l[i * ns + i];
        }
    }
    true
}

/// Splits the first `len` elements off `rest`.
fn take<'a, T>(rest: &mut &'a mut [T], len: usize) -> &'a mut [T] {
    let (head, tail) = core::mem::take(rest).split_at_mut(len);
    *rest = tail;
    head
}

/// h_j from the gap x = W_j − M_j u₀: scaled to a distance, or, for a row that vanishes in u
/// (scale 0), +∞ after noting in `infeasible` whether its 0 ≤ W_j fails.
#[inline(always)]
fn scaled_gap(x: f64, w_j: f64, scale: f64, primal_tolerance: f64, infeasible: &mut bool) -> f64 {
    if scale == 0.0 {
        *infeasible |= x < -primal_tolerance * (1.0 + w_j.abs());
        f64::INFINITY
    } else {
        x * scale
    }
}

/// Where [`Work::split`] puts the views in the floats, for the readers that do not split
/// (multipliers, prefetch): the same order, the same lengths.
struct Offsets {
    ns: usize,
    ds: usize,
    kc: usize,
    u0: usize,
    h: usize,
    g_scale: usize,
    lambda: usize,
    chol: usize,
    m_rows: usize,
    back: usize,
    gram: usize,
    end: usize,
}

impl Offsets {
    fn of((ns, ds): (usize, usize)) -> Offsets {
        let kc = ns.min(ds);
        let u0 = 2 * ns;
        let h = u0 + ns;
        let g_scale = h + 2 * ds;
        let lambda = g_scale + ds;
        let chol = lambda + 4 * kc;
        let m_rows = chol + kc * kc;
        let back = m_rows + ds * ns;
        let gram = back + ds * ns;
        Offsets { ns, ds, kc, u0, h, g_scale, lambda, chol, m_rows, back, gram, end: gram + ds * ds }
    }
}

/// A problem's dimensions and the layout's strides (the capacities).
#[derive(Clone, Copy)]
struct Dims {
    n: usize,
    d: usize,
    ns: usize,
    ds: usize,
}

/// The buffers split into named views, each sized and strided by the capacities (so a matrix
/// row j starts at j·stride whatever the problem's n and d): the per-solve vectors first, then
/// the factor, the rows, the Gram matrix; L⁻¹ and the saved warm start after them ([`Cold`]).
struct Work<'a> {
    n: usize,
    d: usize,
    /// Strides of the n- and d-long rows: the capacities.
    ns: usize,
    ds: usize,
    /// Capacity (and stride) of the active set's factor: min(ns, ds).
    kc: usize,
    /// The most rows that can be active: min(n, d).
    k_full: usize,
    /// Active rows k.
    k: &'a mut usize,
    updates: &'a mut u32,
    u_lo: &'a mut [f64],
    u_hi: &'a mut [f64],
    /// Unconstrained minimizer of this solve (n).
    u0: &'a mut [f64],
    /// Scaled right-hand sides h_j (d).
    h: &'a mut [f64],
    /// Slacks s = h + D_{·A} λ_A (d).
    slack: &'a mut [f64],
    /// 1/‖M_j L⁻ᵀ‖, or 0 for a row that is zero in u (then it reads 0 ≤ W_j) (d).
    g_scale: &'a mut [f64],
    /// Multipliers of the active rows, in the column order of R_A (k).
    lambda: &'a mut [f64],
    /// l = R_A⁻ᵀ D_Ap of the last direction (k), scratch elsewhere.
    lvec: &'a mut [f64],
    /// The dual direction r = R_A⁻¹ l (k), scratch elsewhere.
    rdir: &'a mut [f64],
    /// 1/(R_A)_aa (k): the triangular solves multiply instead of dividing.
    diag_inv: &'a mut [f64],
    /// Upper triangular R_A with R_AᵀR_A = D_AA (k×k, stride kc).
    chol: &'a mut [f64],
    /// Rows of M as given (d×n), for h = W − M u₀.
    m_rows: &'a mut [f64],
    /// b_j = L⁻ᵀ g_jᵀ (d×n): u = u₀ − Σ λ_a b_a.
    back: &'a mut [f64],
    /// D = G Gᵀ (d×d).
    gram: &'a mut [f64],
    /// Active rows in the column order of R_A (k).
    active: &'a mut [usize],
    /// The nonzero entries of row j of M lie in row_first[j]..row_end[j].
    row_first: &'a mut [usize],
    row_end: &'a mut [usize],
    /// Whether row j is active (d).
    is_active: &'a mut [bool],
}

/// The buffers a solve does not touch: L⁻¹ (set-up, [`ActiveSetSolver::solve_qp`]) and the
/// saved warm start.
struct Cold<'a> {
    /// L⁻¹, lower triangular (n×n), where H = L Lᵀ.
    l_inv: &'a mut [f64],
    lambda_saved: &'a mut [f64],
    chol_saved: &'a mut [f64],
    active_saved: &'a mut [usize],
    is_active_saved: &'a mut [bool],
}

impl<'a> Work<'a> {
    /// Splits a solve's views off the front of the buffers (after the fallback box), leaving
    /// the rest in them.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn split(
        dims: Dims,
        k: &'a mut usize,
        updates: &'a mut u32,
        fallback: &'a mut [f64],
        f: &mut &'a mut [f64],
        ix: &mut &'a mut [usize],
        fl: &mut &'a mut [bool],
    ) -> Work<'a> {
        let Dims { n, d, ns, ds } = dims;
        let kc = ns.min(ds);
        let (u_lo, u_hi) = fallback.split_at_mut(ns);
        Work {
            n,
            d,
            ns,
            ds,
            kc,
            k_full: n.min(d),
            k,
            updates,
            u_lo,
            u_hi,
            u0: take(f, ns),
            h: take(f, ds),
            slack: take(f, ds),
            g_scale: take(f, ds),
            lambda: take(f, kc),
            lvec: take(f, kc),
            rdir: take(f, kc),
            diag_inv: take(f, kc),
            chol: take(f, kc * kc),
            m_rows: take(f, ds * ns),
            back: take(f, ds * ns),
            gram: take(f, ds * ds),
            active: take(ix, kc),
            row_first: take(ix, ds),
            row_end: take(ix, ds),
            is_active: take(fl, ds),
        }
    }

    /// The dual iteration and the input it gives, with u₀ in the workspace and W validated.
    #[inline(always)]
    fn iterate(&mut self, settings: &SolverSettings, max_row_l1: f64, w: &[f64], u: &mut [f64]) -> SolveReport {
        if self.n == 1 {
            return self.clamp_into_interval(settings, w, u);
        }
        let (status, iterations) = self.dual_iteration(settings, w);
        self.finish(settings, max_row_l1, w, u, status, iterations)
    }

    /// The dual iteration on λ, with u₀ in the workspace and W validated: its outcome and the
    /// iterations taken.
    #[inline(always)]
    fn dual_iteration(&mut self, settings: &SolverSettings, w: &[f64]) -> (SolveStatus, u32) {
        if self.form_h(w, settings.primal_tolerance) {
            self.clear_active();
            return (SolveStatus::Infeasible, 0);
        }
        if !settings.warm_start {
            self.clear_active();
        } else if *self.updates > REFACTOR_AFTER_UPDATES {
            self.refactor(settings.dependence_tolerance);
        }
        let mut iterations = self.exact_multipliers();
        // Whether λ is the exact solution on A (just recomputed) rather than the iteration's.
        let mut exact = true;
        let dependent_below = settings.dependence_tolerance * settings.dependence_tolerance;
        loop {
            let Some((p, worst)) = self.most_violated(settings.primal_tolerance) else {
                if exact {
                    return (SolveStatus::Optimal, iterations);
                }
                iterations += self.exact_multipliers();
                exact = true;
                continue;
            };
            exact = false;
            let mut lambda_p = 0.0;
            let mut slack_p = worst;
            // Steps towards making p active.
            loop {
                if iterations >= settings.max_iterations {
                    return (SolveStatus::IterationLimit, iterations);
                }
                let kappa = self.direction(p);
                // With k = min(n, d) rows active a further row cannot be independent: a κ
                // above the tolerance there is rounding.
                let dependent = kappa <= dependent_below || *self.k >= self.k_full;
                let k = *self.k;
                // Partial step t₁: the first active multiplier to reach zero.
                let mut t1 = f64::INFINITY;
                let mut leave = usize::MAX;
                for a in 0..k {
                    if self.rdir[a] > 1e-14 {
                        let t = self.lambda[a] / self.rdir[a];
                        if t < t1 {
                            t1 = t;
                            leave = a;
                        }
                    }
                }
                // Full step t₂: row p becomes active.
                let t2 = if dependent { f64::INFINITY } else { (-slack_p / kappa).max(0.0) };
                if t1 == f64::INFINITY && t2 == f64::INFINITY {
                    return (SolveStatus::Infeasible, iterations);
                }
                let t = t1.min(t2);
                for a in 0..k {
                    self.lambda[a] -= t * self.rdir[a];
                }
                lambda_p += t;
                iterations += 1;
                if t2 <= t1 {
                    self.add_row(p, lambda_p, kappa);
                    break;
                }
                self.drop_row(leave);
                // Still violated (a partial step stops short of p's boundary): step again.
                slack_p = self.slack_of(p, lambda_p);
            }
        }
    }

    /// u₀ clamped into the interval of the rows a_j u ≤ W_j (bounds correctly rounded), the
    /// binding row (`usize::MAX`: none) and whether the rows leave no u.
    fn interval_clamp(&self, tol: f64, w: &[f64], u0: f64) -> (f64, usize, bool) {
        let ns = self.ns;
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        let (mut lo_row, mut hi_row) = (usize::MAX, usize::MAX);
        let mut infeasible = false;
        for j in 0..self.d {
            if self.g_scale[j] == 0.0 {
                // A row that vanishes in u only says 0 ≤ W_j (as in `form_h`).
                infeasible |= w[j] < -tol * (1.0 + w[j].abs());
                continue;
            }
            let a = self.m_rows[j * ns];
            let bound = w[j] / a;
            if a > 0.0 {
                if bound < hi {
                    (hi, hi_row) = (bound, j);
                }
            } else if bound > lo {
                (lo, lo_row) = (bound, j);
            }
        }
        // Bounds that cross by more than rounding leave no u (the dual iteration's test on h).
        infeasible |= lo - hi > tol * (1.0 + lo.abs().max(hi.abs()));
        let (x, row) = if u0 > hi {
            (hi, hi_row)
        } else if u0 < lo {
            (lo, lo_row)
        } else {
            (u0, usize::MAX)
        };
        (x, row, infeasible)
    }

    /// One variable: every row reads a_j u ≤ W_j, so the feasible set is an interval and the
    /// minimizer is u₀ clamped into it, its bound W_j / a_j correctly rounded, with no iteration
    /// on D. It leaves the state the dual iteration would: the binding row active with its
    /// multiplier λ = (u₀ − u)/b_j, so that [`ActiveSetSolver::multipliers`], the active set,
    /// the saved warm start and the iteration count read as for any n.
    fn clamp_into_interval(&mut self, settings: &SolverSettings, w: &[f64], u: &mut [f64]) -> SolveReport {
        let (ns, tol, u0) = (self.ns, settings.primal_tolerance, self.u0[0]);
        // Most states leave u₀ inside every row: then no bound needs its division.
        let (x, row, infeasible) = if (0..self.d).all(|j| self.m_rows[j * ns] * u0 <= w[j]) {
            (u0, usize::MAX, false)
        } else {
            self.interval_clamp(tol, w, u0)
        };
        let before = (*self.k == 1 && settings.warm_start).then(|| self.active[0]);
        let after = (row != usize::MAX).then_some(row);
        let iterations = u32::from(before.is_some() && before != after) + u32::from(after.is_some() && after != before);
        let status = if infeasible || !x.is_finite() {
            SolveStatus::Infeasible
        } else if iterations > settings.max_iterations {
            SolveStatus::IterationLimit
        } else {
            SolveStatus::Optimal
        };
        self.clear_active();
        if status != SolveStatus::Optimal {
            // The fallback: the last primal iterate, u₀ (λ = 0), clamped into the box.
            u[0] = u0.max(self.u_lo[0]).min(self.u_hi[0]);
            return SolveReport { status, iterations: 0, active_rows: 0 };
        }
        if let Some(p) = after {
            let pivot = crate::math::sqrt(self.gram[p * self.ds + p]);
            self.chol[0] = pivot;
            self.diag_inv[0] = 1.0 / pivot;
            self.lambda[0] = (u0 - x) / self.back[p * ns];
            self.active[0] = p;
            self.is_active[p] = true;
            *self.k = 1;
        }
        // As `finish`: the box removes nothing from an optimal input but a last-bit rounding.
        u[0] = x.max(self.u_lo[0]).min(self.u_hi[0]);
        SolveReport { status, iterations, active_rows: *self.k as u32 }
    }

    /// Copies and scales the rows, forms D and the back-mapping columns. Returns max_j ‖M_j‖₁.
    fn set_rows<'r>(&mut self, l_inv: &[f64], rows: impl Fn(usize) -> &'r [f64]) -> Result<f64, SetupError> {
        let (n, d, ns, ds) = (self.n, self.d, self.ns, self.ds);
        let mut max_row_l1 = 0.0f64;
        for j in 0..d {
            let row = rows(j);
            if row.iter().any(|x| !x.is_finite()) {
                return Err(SetupError::NonFiniteRow { row: j });
            }
            max_row_l1 = max_row_l1.max(row.iter().map(|x| x.abs()).sum());
            self.m_rows[j * ns..j * ns + n].copy_from_slice(row);
            let first = row.iter().position(|&x| x != 0.0).unwrap_or(0);
            let end = row.iter().rposition(|&x| x != 0.0).map_or(0, |i| i + 1);
            self.row_first[j] = first;
            self.row_end[j] = end.max(first);
            // g = L⁻¹ M_jᵀ (L⁻¹ lower triangular), into `back` for now.
            let g = &mut self.back[j * ns..j * ns + n];
            let mut norm2 = 0.0;
            for c in 0..n {
                let mut x = 0.0;
                for i in first..=c.min(end.saturating_sub(1)) {
                    x += l_inv[c * ns + i] * row[i];
                }
                g[c] = x;
                norm2 += x * x;
            }
            let norm = crate::math::sqrt(norm2);
            // A row that vanishes in u does not constrain u: it only says 0 ≤ W_j.
            if norm <= 1e-300 || end == 0 {
                self.g_scale[j] = 0.0;
                g.fill(0.0);
            } else {
                self.g_scale[j] = 1.0 / norm;
                for x in g.iter_mut() {
                    *x /= norm;
                }
            }
        }
        for j in 0..d {
            for p in j..d {
                let x: f64 =
                    self.back[j * ns..j * ns + n].iter().zip(&self.back[p * ns..p * ns + n]).map(|(a, b)| a * b).sum();
                self.gram[j * ds + p] = x;
                self.gram[p * ds + j] = x;
            }
        }
        // b_j = L⁻ᵀ g_j, in place: entry i needs g's entries from i on, not yet overwritten.
        for j in 0..d {
            let b = &mut self.back[j * ns..j * ns + n];
            for i in 0..n {
                let mut x = 0.0;
                for c in i..n {
                    x += l_inv[c * ns + i] * b[c];
                }
                b[i] = x;
            }
        }
        Ok(max_row_l1)
    }

    fn clear_active(&mut self) {
        for a in 0..*self.k {
            self.is_active[self.active[a]] = false;
        }
        *self.k = 0;
        *self.updates = 0;
    }

    /// h_j = (W_j − M_j u₀)·scale_j over the row's nonzeros. Returns true when a zero row's
    /// 0 ≤ W_j fails: then no u is feasible.
    #[inline]
    fn form_h(&mut self, w: &[f64], primal_tolerance: f64) -> bool {
        let (n, d, ns) = (self.n, self.d, self.ns);
        // Two to four variables (a policy of one or two inputs over a step or two): every row
        // over all of them, with no spans to read, in loops of a length the compiler knows.
        // The zeros outside a row's span subtract nothing, so h is the same to the bit.
        let dense = match n {
            2 => self.form_h_dense::<2>(w, primal_tolerance),
            3 => self.form_h_dense::<3>(w, primal_tolerance),
            4 => self.form_h_dense::<4>(w, primal_tolerance),
            _ => None,
        };
        if let Some(infeasible_zero_row) = dense {
            return infeasible_zero_row;
        }
        let u0 = &*self.u0;
        let mut infeasible_zero_row = false;
        // Zipped, so that the per-row reads need no bounds checks: with a box most rows have
        // a single nonzero, and the checks cost more than the arithmetic.
        let rows = self.m_rows.chunks_exact(ns).zip(&self.row_first[..d]).zip(&self.row_end[..d]);
        let per_row = rows.zip(&w[..d]).zip(&self.g_scale[..d]).zip(&mut self.h[..d]);
        for (((((row, &first), &end), &wj), &scale), hj) in per_row {
            let (row, u) = (&row[first..end], &u0[first..end]);
            let mut x = wj;
            if row.len() <= SHORT_ROW {
                // Entry by entry: too few for the set-up of the partial sums to pay.
                for (a, b) in row.iter().zip(u) {
                    x -= a * b;
                }
            } else {
                // A state row of a learner horizon reaches back over every earlier input: a
                // single running sum would wait on each subtraction in turn.
                x -= dot(row, u);
            }
            *hj = scaled_gap(x, wj, scale, primal_tolerance, &mut infeasible_zero_row);
        }
        infeasible_zero_row
    }

    /// [`form_h`](Self::form_h) for a problem of exactly N variables, over every entry; `None`
    /// when u₀ holds fewer than N entries (it never does: its stride is the capacity).
    #[inline(always)]
    fn form_h_dense<const N: usize>(&mut self, w: &[f64], primal_tolerance: f64) -> Option<bool> {
        let (d, ns) = (self.d, self.ns);
        let u0 = *self.u0.first_chunk::<N>()?;
        let mut infeasible_zero_row = false;
        let rows = self.m_rows.chunks_exact(ns).zip(&w[..d]).zip(&self.g_scale[..d]).zip(&mut self.h[..d]);
        for (((row, &wj), &scale), hj) in rows {
            let mut x = wj;
            for (a, b) in row[..N].iter().zip(&u0) {
                x -= a * b;
            }
            *hj = scaled_gap(x, wj, scale, primal_tolerance, &mut infeasible_zero_row);
        }
        Some(infeasible_zero_row)
    }

    /// Solves R_AᵀR_A x = c for the current A: c in `x` on entry, x on exit; `tmp` k entries.
    #[inline(always)]
    fn chol_solve(chol: &[f64], diag_inv: &[f64], kc: usize, k: usize, x: &mut [f64], tmp: &mut [f64]) {
        Self::chol_solve_with(chol, kc, k, x, tmp, |v, a| v * diag_inv[a]);
    }

    /// [`chol_solve`](Self::chol_solve) dividing by the diagonal rather than multiplying by its
    /// reciprocal: one rounding less per entry, for the far-out path, where a vertex's input
    /// should come out as the bound itself.
    fn chol_solve_dividing(chol: &[f64], kc: usize, k: usize, x: &mut [f64], tmp: &mut [f64]) {
        Self::chol_solve_with(chol, kc, k, x, tmp, |v, a| v / chol[a * kc + a]);
    }

    /// Forward then back substitution; `by_diagonal(v, a)` is v / (R_A)_aa, computed one way or
    /// the other.
    #[inline(always)]
    fn chol_solve_with(
        chol: &[f64],
        kc: usize,
        k: usize,
        x: &mut [f64],
        tmp: &mut [f64],
        by_diagonal: impl Fn(f64, usize) -> f64,
    ) {
        for a in 0..k {
            let mut v = x[a];
            for b in 0..a {
                v -= chol[b * kc + a] * tmp[b];
            }
            tmp[a] = by_diagonal(v, a);
        }
        for a in (0..k).rev() {
            let mut v = tmp[a];
            for b in (a + 1)..k {
                v -= chol[a * kc + b] * x[b];
            }
            x[a] = by_diagonal(v, a);
        }
    }

    /// The multipliers of the kept active set for this h, exactly: D_AA λ = −h_A by two
    /// triangular solves with R_A. Drops rows (most negative multiplier first) until the set is dual
    /// feasible. Returns the number of rows dropped.
    #[inline(always)]
    fn exact_multipliers(&mut self) -> u32 {
        let mut dropped = 0;
        loop {
            let (k, kc) = (*self.k, self.kc);
            if k == 0 {
                return dropped;
            }
            for a in 0..k {
                self.lambda[a] = -self.h[self.active[a]];
            }
            Self::chol_solve(self.chol, self.diag_inv, kc, k, self.lambda, self.lvec);
            let mut most_negative = 0.0;
            let mut leave = usize::MAX;
            for a in 0..k {
                if self.lambda[a] < most_negative {
                    most_negative = self.lambda[a];
                    leave = a;
                }
            }
            if leave == usize::MAX {
                return dropped;
            }
            self.drop_row(leave);
            dropped += 1;
        }
    }

    /// The slacks of every row at the current λ, and the most violated inactive row with its
    /// slack, if any.
    #[inline]
    fn most_violated(&mut self, primal_tolerance: f64) -> Option<(usize, f64)> {
        let (d, ds, k) = (self.d, self.ds, *self.k);
        // Without active rows the slacks are h itself.
        let slack: &[f64] = if k == 0 {
            self.h
        } else {
            let (a0, l0) = (self.active[0], self.lambda[0]);
            for ((s, h), g) in self.slack[..d].iter_mut().zip(&*self.h).zip(&self.gram[a0 * ds..a0 * ds + d]) {
                *s = h + g * l0;
            }
            // Four rows of D to a pass over the slacks, which are then loaded and stored once
            // for four products rather than once for each.
            let row = |a: usize| &self.gram[self.active[a] * ds..self.active[a] * ds + d];
            let mut a = 1;
            while a + 4 <= k {
                let l = [self.lambda[a], self.lambda[a + 1], self.lambda[a + 2], self.lambda[a + 3]];
                let rows = row(a).iter().zip(row(a + 1)).zip(row(a + 2)).zip(row(a + 3));
                for (s, (((g0, g1), g2), g3)) in self.slack[..d].iter_mut().zip(rows) {
                    *s += (g0 * l[0] + g1 * l[1]) + (g2 * l[2] + g3 * l[3]);
                }
                a += 4;
            }
            for a in a..k {
                let la = self.lambda[a];
                for (s, g) in self.slack[..d].iter_mut().zip(row(a)) {
                    *s += g * la;
                }
            }
            self.slack
        };
        let mut p = usize::MAX;
        let mut worst = 0.0;
        let (slack, h, is_active) = (&slack[..d], &self.h[..d], &self.is_active[..d]);
        for j in 0..d {
            let s = slack[j];
            if is_active[j] || s >= worst {
                continue;
            }
            if s < -primal_tolerance * (1.0 + h[j].abs()) {
                worst = s;
                p = j;
            }
        }
        (p != usize::MAX).then_some((p, worst))
    }

    /// The slack of row p with multiplier λ_p on top of the active rows' λ.
    #[inline]
    fn slack_of(&self, p: usize, lambda_p: f64) -> f64 {
        let ds = self.ds;
        let mut s = self.h[p] + lambda_p * self.gram[p * ds + p];
        for a in 0..*self.k {
            s += self.gram[self.active[a] * ds + p] * self.lambda[a];
        }
        s
    }

    /// The step towards row p: l = R_A⁻ᵀ D_Ap into `lvec`, r = R_A⁻¹ l into `rdir`; returns
    /// κ = D_pp − ‖l‖², the squared length of the primal direction.
    #[inline]
    fn direction(&mut self, p: usize) -> f64 {
        let (k, kc, ds) = (*self.k, self.kc, self.ds);
        let mut kappa = self.gram[p * ds + p];
        // Iterators rather than indices, in the same order (so the same bits): without their
        // bounds checks the substitutions of a long active set cost half as much.
        for a in 0..k {
            let mut x = self.gram[self.active[a] * ds + p];
            for (r, l) in self.chol[a..].iter().step_by(kc).zip(&self.lvec[..a]) {
                x -= r * l;
            }
            let la = x * self.diag_inv[a];
            self.lvec[a] = la;
            kappa -= la * la;
        }
        for a in (0..k).rev() {
            let mut x = self.lvec[a];
            for (r, z) in self.chol[a * kc + a + 1..a * kc + k].iter().zip(&self.rdir[a + 1..k]) {
                x -= r * z;
            }
            self.rdir[a] = x * self.diag_inv[a];
        }
        kappa
    }

    /// Adds row p with multiplier `lambda_p`; `lvec` holds l of [`direction`](Self::direction)
    /// and κ its pivot², so R_A gains the column [l; √κ].
    fn add_row(&mut self, p: usize, lambda_p: f64, kappa: f64) {
        let (k, kc) = (*self.k, self.kc);
        if k >= self.k_full {
            // The caller treats a row as dependent when A is full; nothing to add to.
            return;
        }
        for a in 0..k {
            self.chol[a * kc + k] = self.lvec[a];
            self.chol[k * kc + a] = 0.0;
        }
        let pivot = crate::math::sqrt(kappa);
        self.chol[k * kc + k] = pivot;
        self.diag_inv[k] = 1.0 / pivot;
        self.active[k] = p;
        self.lambda[k] = lambda_p;
        self.is_active[p] = true;
        *self.k = k + 1;
        *self.updates += 1;
    }

    /// Drops the active row at position `l`, restoring R_A's triangular form by Givens rotations.
    fn drop_row(&mut self, l: usize) {
        let (k, kc) = (*self.k, self.kc);
        self.is_active[self.active[l]] = false;
        for a in l..(k - 1) {
            self.active[a] = self.active[a + 1];
            self.lambda[a] = self.lambda[a + 1];
            for row in 0..k {
                self.chol[row * kc + a] = self.chol[row * kc + a + 1];
            }
        }
        for row in 0..k {
            self.chol[row * kc + k - 1] = 0.0;
        }
        for a in l..(k - 1) {
            let (x, y) = (self.chol[a * kc + a], self.chol[(a + 1) * kc + a]);
            if y == 0.0 {
                continue;
            }
            let hyp = crate::math::hypot(x, y);
            let (c, s) = (x / hyp, y / hyp);
            for col in a..(k - 1) {
                let (p, q) = (self.chol[a * kc + col], self.chol[(a + 1) * kc + col]);
                self.chol[a * kc + col] = c * p + s * q;
                self.chol[(a + 1) * kc + col] = -s * p + c * q;
            }
            self.chol[(a + 1) * kc + a] = 0.0;
        }
        for a in l..(k - 1) {
            self.diag_inv[a] = 1.0 / self.chol[a * kc + a];
        }
        *self.k = k - 1;
        *self.updates += 1;
    }

    /// Recomputes R_A of the current active set from D, re-adding its rows in order (a row
    /// that has become dependent through rounding is left out).
    fn refactor(&mut self, dependence_tolerance: f64) {
        let k = *self.k;
        self.clear_active();
        for a in 0..k {
            // Read before the adds so far (at positions ≤ a) can overwrite it.
            let p = self.active[a];
            let kappa = self.direction(p);
            if kappa > dependence_tolerance * dependence_tolerance {
                self.add_row(p, 0.0, kappa);
            }
        }
        *self.updates = 0;
    }

    /// u = u₀ − Σ λ_a b_a.
    #[inline]
    fn primal(&self, u: &mut [f64]) {
        let (n, ns, k) = (self.n, self.ns, *self.k);
        let (u, u0) = (&mut u[..n], &self.u0[..n]);
        let back = |a: usize| &self.back[self.active[a] * ns..self.active[a] * ns + n];
        // Row by row of the active b_a, each entry's subtractions in the order of A (the bits
        // of a sum over a for each entry). The first is fused with the copy of u₀, which as
        // a copy alone would become a call to memcpy, dearer than a policy's few entries.
        if k == 0 {
            for (x, &y) in u.iter_mut().zip(u0) {
                *x = y;
            }
            return;
        }
        let l0 = self.lambda[0];
        for ((x, &y), &b) in u.iter_mut().zip(u0).zip(back(0)) {
            *x = y - l0 * b;
        }
        for a in 1..k {
            let la = self.lambda[a];
            for (x, &b) in u.iter_mut().zip(back(a)) {
                *x -= la * b;
            }
        }
    }

    /// The minimizer on the current active set computed without u₀'s part along the active
    /// rows' normals: that part is removed first (at a vertex, k = n, it is all of u₀, so u₀
    /// does not enter), then W's is added. u = [u₀ − Σ z_a b_a] + Σ y_a b_a with
    /// D_AA z = scale_A·M_A u₀ and D_AA y = scale_A·W_A.
    fn input_on_active_set(&mut self, w: &[f64], u: &mut [f64]) {
        let (n, ns, k, kc) = (self.n, self.ns, *self.k, self.kc);
        if k < n {
            for a in 0..k {
                let j = self.active[a];
                let row = &self.m_rows[j * ns..j * ns + n];
                self.rdir[a] = self.g_scale[j] * row.iter().zip(&*self.u0).map(|(x, y)| x * y).sum::<f64>();
            }
            Self::chol_solve_dividing(self.chol, kc, k, self.rdir, self.lvec);
            u[..n].copy_from_slice(&self.u0[..n]);
            for a in 0..k {
                let (za, row) = (self.rdir[a], self.active[a]);
                for (x, b) in u[..n].iter_mut().zip(&self.back[row * ns..row * ns + n]) {
                    *x -= za * b;
                }
            }
        } else {
            u[..n].fill(0.0);
        }
        for a in 0..k {
            let j = self.active[a];
            self.rdir[a] = self.g_scale[j] * w[j];
        }
        Self::chol_solve_dividing(self.chol, kc, k, self.rdir, self.lvec);
        for a in 0..k {
            let (ya, row) = (self.rdir[a], self.active[a]);
            for (x, b) in u[..n].iter_mut().zip(&self.back[row * ns..row * ns + n]) {
                *x += ya * b;
            }
        }
    }

    /// Whether u₀ is so far out that rounding matters: whether the rounding of h = W − M u₀ and
    /// of u₀ − Σ λ_a b_a, about ε·|M_j u₀| ≤ ε·‖M_j‖₁‖u₀‖∞, can reach a thousandth of
    /// `tolerance`. Below that the ordinary input is exact to far inside the tolerance, and
    /// checking u against the rows ([`Work::satisfies_rows`], d·n flops) could only pass:
    /// ordinary solves skip both.
    #[inline(always)]
    fn u0_is_far_out(&self, max_row_l1: f64, tolerance: f64) -> bool {
        let u0_max = self.u0[..self.n].iter().fold(0.0f64, |acc, x| acc.max(x.abs()));
        f64::EPSILON * max_row_l1 * u0_max > 1e-3 * tolerance
    }

    /// Whether u satisfies every row, M_j u ≤ W_j, within `tolerance` relative to the row's
    /// magnitude at u (|W_j| + Σ|M_jc u_c|, at least 1): rounding stays far inside it, an input
    /// placed by a u₀ too large for double precision does not.
    fn satisfies_rows(&self, w: &[f64], u: &[f64], tolerance: f64) -> bool {
        let (n, ns) = (self.n, self.ns);
        (0..self.d).all(|j| {
            let row = &self.m_rows[j * ns..j * ns + n];
            let (mut value, mut scale) = (0.0, w[j].abs().max(1.0));
            for c in 0..n {
                value += row[c] * u[c];
                scale += (row[c] * u[c]).abs();
            }
            value - w[j] <= tolerance * scale
        })
    }

    /// Maps the multipliers back to u, checks an optimal u against the rows when u₀ is far out,
    /// applies the fallback on failure, and reports.
    ///
    /// When u₀ is far out ([`Work::u0_is_far_out`]), an optimal u with active rows comes from
    /// [`Work::input_on_active_set`] rather than u₀ − Σ λ_a b_a, which then cancels almost all
    /// of u₀ and keeps only its rounding (|u₀| = 10¹⁸ leaves an error of about 100 on an input
    /// of 24), and it is checked against the rows.
    #[inline(always)]
    fn finish(
        &mut self,
        settings: &SolverSettings,
        max_row_l1: f64,
        w: &[f64],
        u: &mut [f64],
        status: SolveStatus,
        iterations: u32,
    ) -> SolveReport {
        let n = self.n;
        let far_out = status == SolveStatus::Optimal && self.u0_is_far_out(max_row_l1, settings.accuracy_tolerance);
        if far_out && *self.k > 0 {
            self.input_on_active_set(w, u);
        } else {
            self.primal(u);
        }
        let inaccurate = far_out && !self.satisfies_rows(w, u, settings.accuracy_tolerance);
        // On the fallback this is the documented clamp; on an optimal solve it only removes the
        // last-bit rounding that can leave a saturated input 1 ulp outside its box.
        let mut finite = true;
        for ((x, &lo), &hi) in u[..n].iter_mut().zip(&self.u_lo[..n]).zip(&self.u_hi[..n]) {
            let x_finite = x.is_finite();
            finite &= x_finite;
            *x = if x_finite { *x } else { 0.0 }.max(lo).min(hi);
        }
        let mut status = status;
        if status == SolveStatus::Optimal && !finite {
            status = SolveStatus::InvalidInput;
        }
        if inaccurate {
            status = SolveStatus::Inaccurate;
        }
        let active_rows = *self.k as u32;
        if status != SolveStatus::Optimal {
            self.clear_active();
        }
        SolveReport { status, iterations, active_rows }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec;
    use std::vec::Vec;

    /// Row-major, n columns.
    fn flat(rows: &[&[f64]]) -> Vec<f64> {
        rows.iter().flat_map(|r| r.iter().copied()).collect()
    }

    fn solver(h: &[&[f64]], m_rows: &[&[f64]]) -> ActiveSetSolver {
        let mut s = ActiveSetSolver::new(SolverSettings::default());
        s.set_problem(&flat(h), h.len(), &flat(m_rows)).unwrap();
        s
    }

    #[test]
    fn the_offsets_the_readers_use_are_where_the_solves_views_lie() {
        // `multipliers` and `prefetch` read the floats by offset; a solve through views split
        // off in order: one layout, two descriptions, kept equal here.
        fn check<S: Storage>(mut s: ActiveSetSolver<S>) {
            let base = s.floats.as_ref().as_ptr() as usize;
            let at = Offsets::of(s.strides());
            let (ws, _) = s.views();
            let offset = |v: &[f64]| (v.as_ptr() as usize - base) / core::mem::size_of::<f64>();
            let views = [ws.u0, ws.h, ws.g_scale, ws.lambda, ws.chol, ws.m_rows, ws.back, ws.gram].map(|v| offset(v));
            assert_eq!(views, [at.u0, at.h, at.g_scale, at.lambda, at.chol, at.m_rows, at.back, at.gram]);
            assert_eq!(offset(ws.gram) + ws.gram.len(), at.end);
        }
        check(ActiveSetSolver::new(SolverSettings::default()));
        check(ActiveSetSolver::<HeapStorage>::with_capacity(75, 300, SolverSettings::default()).unwrap());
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
    fn nearly_parallel_active_rows_give_the_vertex_exactly_and_the_multipliers_to_conditioning() {
        // min ½‖u − u₀‖² subject to u₁ ≤ 1 and u₁ + δu₂ ≤ 1 + δ, with u₀ = (3, 1 + δ): both rows
        // hold at the vertex (1, 1) with μ = (1, 1). The rows' angle is about δ, so D_AA's
        // condition number is about 4/δ², and μ is known to about ε·4/δ², u to rounding.
        for delta in [1e-2, 1e-4] {
            let mut s = solver(&[&[1.0, 0.0], &[0.0, 1.0]], &[&[1.0, 0.0], &[1.0, delta]]);
            let mut u = [0.0; 2];
            let rep = s.solve_qp(&[-3.0, -1.0 - delta], &[1.0, 1.0 + delta], &mut u);
            assert_eq!((rep.status, rep.active_rows), (SolveStatus::Optimal, 2), "δ = {delta}");
            assert!((u[0] - 1.0).abs() <= 1e-15 && (u[1] - 1.0).abs() <= 1e-12, "δ = {delta}: {u:?}");
            let mut mu = [0.0; 2];
            s.multipliers(&mut mu);
            let bound = 10.0 * f64::EPSILON * 4.0 / (delta * delta);
            assert!(mu.iter().all(|x| (x - 1.0).abs() <= bound), "δ = {delta}: μ = {mu:?}");
        }
        // At δ = 10⁻⁶ (κ below the dependence tolerance²) the second row counts as dependent:
        // one row active, and the input satisfies both rows to δ².
        let mut s = solver(&[&[1.0, 0.0], &[0.0, 1.0]], &[&[1.0, 0.0], &[1.0, 1e-6]]);
        let mut u = [0.0; 2];
        let rep = s.solve_qp(&[-3.0, -1.0 - 1e-6], &[1.0, 1.0 + 1e-6], &mut u);
        assert_eq!((rep.status, rep.active_rows), (SolveStatus::Optimal, 1));
        assert!(u[0] <= 1.0 && u[0] + 1e-6 * u[1] <= 1.0 + 1e-6 + 1e-11, "{u:?}");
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
    fn one_variable_under_any_rows_is_the_dual_iterations_answer_with_its_multipliers() {
        // The one-variable path clamps; the dual iteration on the same problem with a second,
        // decoupled variable (H = diag(h, 1), rows (a_j, 0)) must give the same input and μ.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let settings = SolverSettings::default();
        let (mut one, mut two) = (ActiveSetSolver::new(settings), ActiveSetSolver::new(settings));
        let mut active_seen = 0;
        for problem in 0..200 {
            let h: f64 = rng.gen_range(0.1..10.0);
            let d = rng.gen_range(1..7);
            let a: Vec<f64> = (0..d).map(|_| if rng.gen_bool(0.1) { 0.0 } else { rng.gen_range(-3.0..3.0) }).collect();
            let padded: Vec<f64> = a.iter().flat_map(|&x| [x, 0.0]).collect();
            one.set_problem(&[h], 1, &a).unwrap();
            two.set_problem(&[h, 0.0, 0.0, 1.0], 2, &padded).unwrap();
            for _ in 0..20 {
                // Right-hand sides around a feasible u*, so that most problems are feasible.
                let at: f64 = rng.gen_range(-1.0..1.0);
                let w: Vec<f64> = a.iter().map(|&x| x * at + rng.gen_range(0.0..0.5)).collect();
                let u0 = rng.gen_range(-4.0..4.0);
                let (mut u1, mut u2) = ([0.0], [0.0; 2]);
                let (r1, r2) = (one.solve(&[u0], &w, &mut u1), two.solve(&[u0, 0.0], &w, &mut u2));
                assert_eq!(r1.status, r2.status, "problem {problem}: a = {a:?}, w = {w:?}, u₀ = {u0}");
                assert!((u1[0] - u2[0]).abs() <= 1e-13 * (1.0 + u0.abs()), "problem {problem}: {u1:?} vs {u2:?}");
                assert_eq!(r1.active_rows, r2.active_rows, "problem {problem}");
                let (mut mu1, mut mu2) = (vec![0.0; d], vec![0.0; d]);
                one.multipliers(&mut mu1);
                two.multipliers(&mut mu2);
                for (x, y) in mu1.iter().zip(&mu2) {
                    assert!((x - y).abs() <= 1e-12 * (1.0 + y.abs()), "problem {problem}: μ {mu1:?} vs {mu2:?}");
                }
                // Stationarity of the clamp itself: H u + f + Σ a_j μ_j = 0 with f = −H u₀.
                let residual = h * (u1[0] - u0) + a.iter().zip(&mu1).map(|(x, m)| x * m).sum::<f64>();
                assert!(residual.abs() <= 1e-12 * (1.0 + h * u0.abs()), "problem {problem}: {residual}");
                active_seen += r1.active_rows;
            }
        }
        assert!(active_seen > 1000, "most solves bind a row: {active_seen} of 4000");
    }

    #[test]
    fn one_variable_counts_a_change_of_binding_row_as_a_drop_and_an_add() {
        let mut s = solver(&[&[2.0]], &[&[1.0], &[-1.0]]);
        let mut u = [0.0];
        let w = [1.0, 1.0];
        assert_eq!(s.solve(&[3.0], &w, &mut u).iterations, 1, "the upper bound added");
        assert_eq!(s.solve(&[2.0], &w, &mut u).iterations, 0, "kept by the warm start");
        let rep = s.solve(&[-3.0], &w, &mut u);
        assert_eq!((rep.iterations, rep.active_rows, u[0]), (2, 1, -1.0), "upper dropped, lower added");
        assert_eq!(s.active_set(), &[1]);
        assert_eq!(s.solve(&[0.5], &w, &mut u).iterations, 1, "dropped");
        let mut cold = solver(&[&[2.0]], &[&[1.0], &[-1.0]]);
        cold.set_settings(SolverSettings { max_iterations: 0, ..SolverSettings::default() });
        cold.set_fallback_box(&[-1.0], &[1.0]);
        let rep = cold.solve(&[3.0], &w, &mut u);
        assert_eq!((rep.status, u[0]), (SolveStatus::IterationLimit, 1.0), "u₀ clamped into the box");
        assert_eq!(cold.solve(&[0.5], &w, &mut u).status, SolveStatus::Optimal, "no row to add");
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
    fn a_zero_row_says_only_that_its_right_hand_side_is_not_negative_at_every_size() {
        // Sizes on both ways of forming h: every entry (n ≤ 4) and the rows' spans (n > 4).
        for n in 1..=6 {
            let hessian: Vec<f64> = (0..n * n).map(|i| if i % (n + 1) == 0 { 2.0 } else { 0.0 }).collect();
            // The box, then a zero row, then the first upper bound again: the zero row is
            // not the last one.
            let (zero_row, d) = (2 * n, 2 * n + 2);
            let mut rows = vec![0.0; d * n];
            for i in 0..n {
                rows[(2 * i) * n + i] = 1.0;
                rows[(2 * i + 1) * n + i] = -1.0;
            }
            rows[(d - 1) * n] = 1.0;
            let mut s = ActiveSetSolver::new(SolverSettings::default());
            s.set_problem(&hessian, n, &rows).unwrap();
            let u0: Vec<f64> = (0..n).map(|i| 3.0 - 2.0 * i as f64).collect();
            let mut w = vec![1.0; d];
            let mut u = vec![0.0; n];
            let rep = s.solve(&u0, &w, &mut u);
            assert_eq!(rep.status, SolveStatus::Optimal, "n = {n}");
            let clamped: Vec<f64> = u0.iter().map(|x| x.clamp(-1.0, 1.0)).collect();
            assert_eq!(u, clamped, "n = {n}: the box alone binds");
            w[zero_row] = -1.0;
            assert_eq!(s.solve(&u0, &w, &mut u).status, SolveStatus::Infeasible, "n = {n}");
        }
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
        assert_eq!(s.set_problem(&[-1.0], 1, &[]), Err(SetupError::NotPositiveDefinite));
        let n = FIXED_DECISION + 1;
        let identity: Vec<f64> = (0..n * n).map(|i| f64::from(u8::from(i % (n + 1) == 0))).collect();
        assert_eq!(
            s.set_problem(&identity, n, &[]),
            Err(SetupError::Dimension { what: "n", value: n, max: FIXED_DECISION })
        );
        assert_eq!(s.set_problem(&[1.0], 1, &[f64::NAN]), Err(SetupError::NonFiniteRow { row: 0 }));
        assert_eq!(
            s.set_problem(&[1.0, 0.0], 1, &[]),
            Err(SetupError::Shape { what: "the Hessian", len: 2, expected: 1 })
        );
        assert_eq!(
            s.set_problem(&[1.0, 0.0, 0.0, 1.0], 2, &[1.0, 0.0, 1.0]),
            Err(SetupError::RowsLength { len: 3, n: 2 })
        );
        let too_many_rows = vec![1.0; FIXED_ROWS + 1];
        assert_eq!(
            s.set_problem(&[1.0], 1, &too_many_rows),
            Err(SetupError::Dimension { what: "d", value: FIXED_ROWS + 1, max: FIXED_ROWS })
        );
    }

    #[test]
    fn a_problem_read_through_accessors_is_the_problem_given_in_slices() {
        // H = [[2, 1], [1, 3]] and the rows of a box and a coupling row, held in wider arrays.
        let (hessian, rows) =
            ([[2.0, 1.0, 9.0], [1.0, 3.0, 9.0]], [[1.0, 0.0, 9.0], [0.0, -1.0, 9.0], [1.0, 1.0, 9.0]]);
        let mut by_slices = ActiveSetSolver::new(SolverSettings::default());
        by_slices.set_problem(&[2.0, 1.0, 1.0, 3.0], 2, &[1.0, 0.0, 0.0, -1.0, 1.0, 1.0]).unwrap();
        let mut by_accessors = ActiveSetSolver::new(SolverSettings::default());
        by_accessors.set_problem_by(2, 3, |i, j| hessian[i][j], |j| &rows[j][..]).unwrap();
        let (q, w) = ([-4.0, 1.0], [0.5, 0.5, 0.2]);
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        let (ra, rb) = (by_slices.solve(&q, &w, &mut a), by_accessors.solve(&q, &w, &mut b));
        assert_eq!(ra.status, SolveStatus::Optimal);
        assert_eq!((ra.status, a), (rb.status, b));
        let short = [1.0];
        assert_eq!(
            by_accessors.set_problem_by(2, 1, |i, j| hessian[i][j], |_| &short[..]),
            Err(SetupError::Shape { what: "a constraint row", len: 1, expected: 2 })
        );
        assert_eq!(by_accessors.solve(&q, &w, &mut b).status, SolveStatus::NotReady, "a failed set-up is not ready");
        // A shape refused before the set-up starts leaves no earlier problem behind either.
        assert_eq!(
            by_slices.set_problem(&[2.0], 2, &[]),
            Err(SetupError::Shape { what: "the Hessian", len: 1, expected: 4 })
        );
        assert_eq!(by_slices.solve(&q, &w, &mut a).status, SolveStatus::NotReady);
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
        let h = flat(&[&[3.0, 0.5, 0.2], &[0.5, 2.0, 0.1], &[0.2, 0.1, 1.5]]);
        let mut m_rows = vec![];
        for i in 0..3 {
            let mut r = [0.0; 3];
            r[i] = 1.0;
            m_rows.extend(r);
            r[i] = -1.0;
            m_rows.extend(r);
        }
        for k in 0..6 {
            let a = k as f64;
            m_rows.extend([a.cos(), a.sin(), 0.5 * (2.0 * a).cos()]);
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

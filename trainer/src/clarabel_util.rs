//! Small helpers around clarabel: building CSC matrices column by column, and mapping
//! clarabel's status to ours.

use clarabel::algebra::CscMatrix;
use clarabel::solver::SolverStatus;

/// A sparse matrix being assembled column by column: `cols[j]` lists (row, value) pairs.
/// Entries are kept even when their value is zero, so the sparsity pattern is exactly what
/// the caller listed (clarabel's data updates need a fixed pattern).
#[derive(Debug, Clone)]
pub struct ColumnBuilder {
    nrows: usize,
    cols: Vec<Vec<(usize, f64)>>,
}

impl ColumnBuilder {
    /// An empty nrows×ncols matrix.
    pub fn new(nrows: usize, ncols: usize) -> ColumnBuilder {
        ColumnBuilder { nrows, cols: vec![Vec::new(); ncols] }
    }

    /// Adds `value` at (row, col); repeated entries are summed.
    pub fn add(&mut self, row: usize, col: usize, value: f64) {
        debug_assert!(row < self.nrows);
        self.cols[col].push((row, value));
    }

    /// The entries so far, column by column: (row, value) pairs in the order added.
    pub fn columns(&self) -> &[Vec<(usize, f64)>] {
        &self.cols
    }

    /// The CSC matrix, rows sorted within each column.
    pub fn build(mut self) -> CscMatrix<f64> {
        let ncols = self.cols.len();
        let mut colptr = Vec::with_capacity(ncols + 1);
        let nnz: usize = self.cols.iter().map(Vec::len).sum();
        let mut rowval = Vec::with_capacity(nnz);
        let mut nzval = Vec::with_capacity(nnz);
        colptr.push(0);
        for col in &mut self.cols {
            col.sort_by_key(|&(r, _)| r);
            let mut last: Option<usize> = None;
            for &(r, v) in col.iter() {
                if last == Some(r) {
                    *nzval.last_mut().expect("an entry was pushed") += v;
                } else {
                    rowval.push(r);
                    nzval.push(v);
                    last = Some(r);
                }
            }
            colptr.push(rowval.len());
        }
        CscMatrix::new(self.nrows, ncols, colptr, rowval, nzval)
    }
}

/// The outcome of a clarabel solve, as a value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveOutcome {
    /// Solved to the requested tolerances.
    Optimal,
    /// Solved to clarabel's reduced tolerances (`AlmostSolved`): usable, less accurate.
    ReducedAccuracy,
    /// The problem has no feasible point (a certificate was found).
    Infeasible,
    /// The problem is unbounded below (dual infeasible).
    Unbounded,
    /// The iteration or time limit was reached first.
    IterationLimit,
    /// clarabel stopped on a numerical error or lack of progress.
    NumericalError,
    /// The data given for this solve had a NaN or an infinity; nothing was solved.
    InvalidInput,
}

impl SolveOutcome {
    /// Maps clarabel's status.
    pub fn from_clarabel(status: SolverStatus) -> SolveOutcome {
        match status {
            SolverStatus::Solved => SolveOutcome::Optimal,
            SolverStatus::AlmostSolved => SolveOutcome::ReducedAccuracy,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => SolveOutcome::Infeasible,
            SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => SolveOutcome::Unbounded,
            SolverStatus::MaxIterations | SolverStatus::MaxTime => SolveOutcome::IterationLimit,
            _ => SolveOutcome::NumericalError,
        }
    }

    /// Whether the solution is usable (optimal, possibly at reduced accuracy).
    pub fn is_solved(self) -> bool {
        matches!(self, SolveOutcome::Optimal | SolveOutcome::ReducedAccuracy)
    }

    /// A short lowercase name, as printed in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            SolveOutcome::Optimal => "optimal",
            SolveOutcome::ReducedAccuracy => "reduced_accuracy",
            SolveOutcome::Infeasible => "infeasible",
            SolveOutcome::Unbounded => "unbounded",
            SolveOutcome::IterationLimit => "iteration_limit",
            SolveOutcome::NumericalError => "numerical_error",
            SolveOutcome::InvalidInput => "invalid_input",
        }
    }
}

impl std::fmt::Display for SolveOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

//! Random QP families and the KKT check shared by the solver's integration tests.
#![allow(dead_code)]

use learner::limits::MAX_INPUTS;
use learner::linalg::{zero_mat, SmallMat};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A QP ½uᵀHu + fᵀu s.t. M u ≤ W.
#[derive(Debug, Clone)]
pub struct Qp {
    pub m: usize,
    pub h: SmallMat,
    pub f: Vec<f64>,
    pub rows: Vec<[f64; MAX_INPUTS]>,
    pub w: Vec<f64>,
    /// Known minimizer, where the family constructs one.
    pub known_solution: Option<Vec<f64>>,
}

impl Qp {
    /// H row-major, m×m, as the solver takes it.
    pub fn flat_hessian(&self) -> Vec<f64> {
        self.h[..self.m].iter().flat_map(|row| row[..self.m].iter().copied()).collect()
    }

    /// M row-major, d×m, as the solver takes it.
    pub fn flat_rows(&self) -> Vec<f64> {
        self.rows.iter().flat_map(|row| row[..self.m].iter().copied()).collect()
    }
}

pub fn normal(rng: &mut ChaCha8Rng) -> f64 {
    // Box–Muller; good enough for test data.
    let (a, b): (f64, f64) = (rng.gen_range(1e-12..1.0), rng.gen());
    (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
}

/// H = 2(I + c·AᵀA) with a random scale c up to 10³: θ_uu ⪰ I as in Θ, condition up to ~10⁴.
pub fn random_hessian(rng: &mut ChaCha8Rng, m: usize) -> SmallMat {
    let c = 10f64.powf(rng.gen_range(-2.0..3.0));
    let mut a = zero_mat();
    for row in a.iter_mut().take(m) {
        for x in row.iter_mut().take(m) {
            *x = normal(rng);
        }
    }
    let mut h = zero_mat();
    for i in 0..m {
        for j in 0..m {
            let ata: f64 = (0..m).map(|k| a[k][i] * a[k][j]).sum();
            h[i][j] = 2.0 * (if i == j { 1.0 } else { 0.0 } + c * ata / m as f64);
        }
    }
    h
}

pub fn random_row(rng: &mut ChaCha8Rng, m: usize) -> [f64; MAX_INPUTS] {
    let mut r = [0.0; MAX_INPUTS];
    let scale = 10f64.powf(rng.gen_range(-1.0..1.0));
    for x in r.iter_mut().take(m) {
        *x = scale * normal(rng);
    }
    r
}

pub fn dot(a: &[f64; MAX_INPUTS], u: &[f64]) -> f64 {
    u.iter().enumerate().map(|(i, ui)| a[i] * ui).sum()
}

/// Box rows plus general rows around an interior point: always feasible.
pub fn feasible_general(rng: &mut ChaCha8Rng, m: usize, d: usize) -> Qp {
    let h = random_hessian(rng, m);
    let f: Vec<f64> = (0..m).map(|_| 10.0 * normal(rng)).collect();
    let u_f: Vec<f64> = (0..m).map(|_| normal(rng)).collect();
    let mut rows = Vec::new();
    let mut w = Vec::new();
    let with_box = rng.gen_bool(0.5);
    if with_box && d >= 2 * m {
        let half_width = rng.gen_range(0.5..3.0);
        for i in 0..m {
            let mut r = [0.0; MAX_INPUTS];
            r[i] = 1.0;
            rows.push(r);
            w.push(u_f[i] + half_width);
            r[i] = -1.0;
            rows.push(r);
            w.push(-u_f[i] + half_width);
        }
    }
    while rows.len() < d {
        let r = random_row(rng, m);
        w.push(dot(&r, &u_f) + rng.gen_range(0.0..2.0));
        rows.push(r);
    }
    Qp { m, h, f, rows, w, known_solution: None }
}

/// Duplicate, parallel (positively scaled) and redundant copies of a feasible set's rows.
pub fn duplicates_and_parallel(rng: &mut ChaCha8Rng, m: usize, d: usize) -> Qp {
    let base = (d / 3).max(1);
    let mut qp = feasible_general(rng, m, base);
    while qp.rows.len() < d {
        let j = rng.gen_range(0..base);
        let (r, wj) = (qp.rows[j], qp.w[j]);
        match rng.gen_range(0..3) {
            0 => {
                qp.rows.push(r);
                qp.w.push(wj);
            }
            1 => {
                let c = 10f64.powf(rng.gen_range(-2.0..2.0));
                let mut rc = r;
                for x in rc.iter_mut() {
                    *x *= c;
                }
                qp.rows.push(rc);
                qp.w.push(c * wj);
            }
            _ => {
                qp.rows.push(r);
                qp.w.push(wj + rng.gen_range(0.0..1.0));
            }
        }
    }
    qp
}

/// A vertex u_v with more rows through it than m, some redundant rows, and f chosen by KKT so
/// that u_v is the minimizer: H u_v + f = −Mᵀμ with μ ≥ 0 on the rows through u_v.
pub fn degenerate_vertex(rng: &mut ChaCha8Rng, m: usize, d: usize) -> Qp {
    let h = random_hessian(rng, m);
    let u_v: Vec<f64> = (0..m).map(|_| normal(rng)).collect();
    let through = (m + 1 + rng.gen_range(0..=m)).min(d);
    let mut rows = Vec::new();
    let mut w = Vec::new();
    let mut grad = vec![0.0; m];
    for _ in 0..through {
        let r = random_row(rng, m);
        let mu = if rng.gen_bool(0.3) { 0.0 } else { rng.gen_range(0.0..5.0) };
        for i in 0..m {
            grad[i] -= mu * r[i];
        }
        w.push(dot(&r, &u_v));
        rows.push(r);
    }
    while rows.len() < d {
        let r = random_row(rng, m);
        w.push(dot(&r, &u_v) + rng.gen_range(0.01..5.0));
        rows.push(r);
    }
    // f = −Mᵀμ − H u_v.
    let f: Vec<f64> = (0..m).map(|i| grad[i] - (0..m).map(|j| h[i][j] * u_v[j]).sum::<f64>()).collect();
    Qp { m, h, f, rows, w, known_solution: Some(u_v) }
}

/// An empty feasible set: a row and its negation with inconsistent right-hand sides, hidden
/// among feasible rows.
pub fn infeasible(rng: &mut ChaCha8Rng, m: usize, d: usize) -> Qp {
    let mut qp = feasible_general(rng, m, d.saturating_sub(2).max(1));
    let r = random_row(rng, m);
    let u_f: Vec<f64> = (0..m).map(|_| normal(rng)).collect();
    let c = dot(&r, &u_f);
    let gap = 10f64.powf(rng.gen_range(-3.0..0.0));
    let mut neg = r;
    for x in neg.iter_mut() {
        *x = -*x;
    }
    qp.rows.push(r);
    qp.w.push(c - gap);
    qp.rows.push(neg);
    qp.w.push(-c);
    qp
}

/// Relative KKT residuals of (u, μ): stationarity, primal feasibility, dual feasibility and
/// complementarity, each scaled by the magnitudes of the terms it compares.
#[derive(Debug, Clone, Copy)]
pub struct Kkt {
    pub stationarity: f64,
    pub primal: f64,
    pub dual: f64,
    pub complementarity: f64,
}

impl Kkt {
    pub fn worst(&self) -> f64 {
        self.stationarity.max(self.primal).max(self.dual).max(self.complementarity)
    }
}

pub fn kkt(qp: &Qp, u: &[f64], mu: &[f64]) -> Kkt {
    let m = qp.m;
    let mut stat: f64 = 0.0;
    let mut scale: f64 = 1.0;
    for i in 0..m {
        let hu: f64 = (0..m).map(|j| qp.h[i][j] * u[j]).sum();
        let mtmu: f64 = qp.rows.iter().zip(mu).map(|(r, mj)| r[i] * mj).sum();
        stat = stat.max((hu + qp.f[i] + mtmu).abs());
        scale = scale.max(hu.abs()).max(qp.f[i].abs()).max(mtmu.abs());
    }
    let (mut primal, mut dual, mut comp): (f64, f64, f64) = (0.0, 0.0, 0.0);
    for (j, r) in qp.rows.iter().enumerate() {
        let mu_j = mu[j];
        let ru = dot(r, u);
        let row_scale = 1f64.max(qp.w[j].abs()).max(r.iter().zip(u).map(|(a, b)| (a * b).abs()).sum());
        primal = primal.max((ru - qp.w[j]).max(0.0) / row_scale);
        dual = dual.max((-mu_j).max(0.0) / scale);
        comp = comp.max((mu_j * (ru - qp.w[j])).abs() / (row_scale * 1f64.max(mu_j.abs())));
    }
    Kkt { stationarity: stat / scale, primal, dual, complementarity: comp }
}

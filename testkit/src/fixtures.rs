//! The helicopter of the default configuration as the tests' independent reference.

use nalgebra::DMatrix;

/// Exact ZOH discretization (A_d, B_d) of the default helicopter's linearized pitch axis at
/// `ts`, from the matrix exponential of [[Ac, Bc], [0, 0]]·Ts written out here from the
/// configuration's parameters, independently of the model code under test.
pub fn helicopter(ts: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let c = model::config::Config::default_config();
    let h = &c.plant.helicopter;
    let mut aug = DMatrix::<f64>::zeros(3, 3);
    aug[(0, 1)] = 1.0;
    aug[(1, 0)] = -h.ksp / h.jp;
    aug[(1, 1)] = -h.dp / h.jp;
    aug[(1, 2)] = h.kpp / h.jp;
    let e = (aug * ts).exp();
    (e.view((0, 0), (2, 2)).into_owned(), e.view((0, 2), (2, 1)).into_owned())
}

//! The 1-DOF helicopter's pitch axis: Jp θ̈ + Dp θ̇ + Ksp sin θ = Kpp V,
//! state x = [θ; θ̇] (rad, rad/s), input V (volts), output θ.
//!
//! One set of parameters gives both the nonlinear right-hand side (integrated by RK4 under
//! zero-order hold in the simulator) and its linearization at θ = 0 (discretized exactly for
//! the expert MPC), so the two sides cannot disagree on the model.

use crate::config::HelicopterConfig;
use nalgebra::DMatrix;

/// The helicopter's physical parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Helicopter {
    /// Moment of inertia Jp, kg m² (> 0).
    pub jp: f64,
    /// Viscous damping Dp, N m s/rad.
    pub dp: f64,
    /// Restoring stiffness Ksp, N m/rad.
    pub ksp: f64,
    /// Thrust torque gain Kpp, N m/V.
    pub kpp: f64,
}

impl Helicopter {
    /// Takes the parameters of `[plant.helicopter]` (validated by
    /// [`validate_plant_config`](super::validate_plant_config); not checked here).
    pub fn from_config(c: &HelicopterConfig) -> Helicopter {
        Helicopter { jp: c.jp, dp: c.dp, ksp: c.ksp, kpp: c.kpp }
    }

    /// ẋ = f(x, V) = [θ̇; (Kpp V − Dp θ̇ − Ksp sin θ)/Jp].
    #[inline]
    pub fn derivative(&self, x: [f64; 2], v: f64) -> [f64; 2] {
        [x[1], (self.kpp * v - self.dp * x[1] - self.ksp * x[0].sin()) / self.jp]
    }

    /// One classical RK4 step of length `h` with the input held at `v`.
    #[inline]
    pub fn rk4_step(&self, x: [f64; 2], v: f64, h: f64) -> [f64; 2] {
        let k1 = self.derivative(x, v);
        let k2 = self.derivative([x[0] + 0.5 * h * k1[0], x[1] + 0.5 * h * k1[1]], v);
        let k3 = self.derivative([x[0] + 0.5 * h * k2[0], x[1] + 0.5 * h * k2[1]], v);
        let k4 = self.derivative([x[0] + h * k3[0], x[1] + h * k3[1]], v);
        [
            x[0] + h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            x[1] + h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
        ]
    }

    /// The state one sample period `ts` later under zero-order hold of `v`, by `substeps`
    /// RK4 steps (`substeps = 0` is treated as 1). No allocation.
    #[inline]
    pub fn integrate_zoh(&self, mut x: [f64; 2], v: f64, ts: f64, substeps: u32) -> [f64; 2] {
        let k = substeps.max(1);
        let h = ts / f64::from(k);
        for _ in 0..k {
            x = self.rk4_step(x, v, h);
        }
        x
    }

    /// The linearization at θ = 0 (sin θ ≈ θ): ẋ = A x + B V, y = C x with
    /// A = [[0, 1], [−Ksp/Jp, −Dp/Jp]], B = [0; Kpp/Jp], C = [1, 0].
    pub fn linearization(&self) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -self.ksp / self.jp, -self.dp / self.jp]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, self.kpp / self.jp]);
        let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        (a, b, c)
    }

    /// Natural frequency ωn = √(Ksp/Jp) of the linearization, rad/s (≈ 1.31 by default).
    pub fn natural_frequency(&self) -> f64 {
        (self.ksp / self.jp).sqrt()
    }

    /// Damping ratio ζ = Dp / (2 √(Ksp Jp)) of the linearization (≈ 0.12 by default).
    pub fn damping_ratio(&self) -> f64 {
        self.dp / (2.0 * (self.ksp * self.jp).sqrt())
    }

    /// Static gain Kpp/Ksp of the linearization, rad/V (≈ 0.0294 by default).
    pub fn dc_gain(&self) -> f64 {
        self.kpp / self.ksp
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn default_heli() -> Helicopter {
        Helicopter::from_config(&Config::default_config().plant.helicopter)
    }

    #[test]
    fn the_default_parameters_give_design_md_figures() {
        let h = default_heli();
        assert!((h.jp - 0.021887).abs() < 1e-6);
        assert!((h.natural_frequency() - 1.31).abs() < 0.005, "{}", h.natural_frequency());
        assert!((h.damping_ratio() - 0.12).abs() < 0.005, "{}", h.damping_ratio());
        assert!((h.dc_gain() - 0.0294).abs() < 5e-5, "{}", h.dc_gain());
        assert!((0.2 / h.dc_gain() - 6.8).abs() < 0.05);
    }

    /// Free decay of the damped oscillator from (θ₀, 0), closed form.
    fn free_decay(h: &Helicopter, theta0: f64, t: f64) -> [f64; 2] {
        let (wn, z) = (h.natural_frequency(), h.damping_ratio());
        let wd = wn * (1.0 - z * z).sqrt();
        let s = z * wn;
        let e = (-s * t).exp();
        let th = theta0 * e * ((wd * t).cos() + s / wd * (wd * t).sin());
        let om = -theta0 * e * (wn * wn / wd) * (wd * t).sin();
        [th, om]
    }

    #[test]
    fn small_angle_free_decay_follows_the_damped_oscillator() {
        let h = default_heli();
        let theta0 = 1e-3;
        let ts = 0.02;
        let mut x = [theta0, 0.0];
        let mut worst: f64 = 0.0;
        for k in 1..=2500 {
            x = h.integrate_zoh(x, 0.0, ts, 20);
            let exact = free_decay(&h, theta0, k as f64 * ts);
            worst = worst.max((x[0] - exact[0]).abs()).max((x[1] - exact[1]).abs());
        }
        // The only difference is sin θ − θ ≈ θ³/6, relative 1.7e-7 at 1 mrad, accumulated over
        // ~5 periods.
        assert!(worst < 1e-8, "worst deviation from the damped oscillator: {worst}");
    }

    #[test]
    fn rk4_converges_at_fourth_order() {
        let h = default_heli();
        let x0 = [0.6, -0.3];
        let fine = h.integrate_zoh(x0, 20.0, 1.0, 20000);
        let e1 = (h.integrate_zoh(x0, 20.0, 1.0, 10)[0] - fine[0]).abs();
        let e2 = (h.integrate_zoh(x0, 20.0, 1.0, 20)[0] - fine[0]).abs();
        let order = (e1 / e2).log2();
        assert!((order - 4.0).abs() < 0.3, "observed order {order} (errors {e1:e}, {e2:e})");
    }
}

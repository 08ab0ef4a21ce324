//! The plant simulator: the nonlinear helicopter (RK4 sub-steps under zero-order hold), or an
//! LTI plant (exact under zero-order hold through its ZOH discretization), with input
//! saturation at the configured box and optional seeded sensor noise and input disturbance.
//!
//! One [`Simulator::step`] is one sample period: u is clipped to [u_min, u_max], the input
//! disturbance w ~ N(0, σ_w²) is added to the clipped input (an actuator-side disturbance, so
//! it can push the applied input beyond the box), and the state advances by Ts with that input
//! held. [`Simulator::measure`] gives the state plus sensor noise v ~ N(0, σ_v²) per state.
//!
//! A process plant (`[plant.fopdt]`, `model::plant::process`) is simulated in the state its
//! controller sees, z = [x; d̂]: x, the manipulated inputs' channels, exactly as its model
//! says, and d̂ = C_d x_d, the outputs' part due to the unmeasured disturbances, whose own
//! realization x_d the simulator advances with the configured disturbances d(t) held over each
//! sample. The sensor noise is on the measured outputs, so on d̂ = y − C x only.
//! Nothing allocates after [`Simulator::from_config`].

use model::{config::ConfigError, config::PlantConfig, config::PlantKind};
use model::{plant::nominal_model_with_origin, plant::DiscreteModel, plant::Helicopter};
use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Why a step was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepError {
    /// u has the wrong number of entries.
    #[error("the input has {got} numbers but the plant has {expected} inputs")]
    WrongInputLength {
        /// Entries given.
        got: usize,
        /// Inputs m.
        expected: usize,
    },
    /// An entry of u is NaN or infinite.
    #[error("input u{index} is {value}, not finite")]
    NotFinite {
        /// Which input.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The state became NaN or infinite (an unstable plant driven too long).
    #[error("the state diverged at sample {sample}: x{index} = {value}")]
    Diverged {
        /// Sample index k of the state that is not finite.
        sample: u64,
        /// Which state.
        index: usize,
        /// Its value.
        value: f64,
    },
}

/// How the state advances over one sample.
#[derive(Debug, Clone)]
pub enum Dynamics {
    /// The nonlinear helicopter, `substeps` RK4 steps per sample.
    Helicopter {
        /// Parameters.
        model: Helicopter,
        /// RK4 sub-steps per sample.
        substeps: u32,
    },
    /// x⁺ = A x + B u (exact for a continuous LTI plant under ZOH).
    Linear(DiscreteModel),
}

/// The unmeasured disturbances of a process plant and their realization.
#[derive(Debug, Clone)]
struct Disturbances {
    model: DiscreteModel,
    schedule: Option<model::schedule::Schedule>,
    /// Where d̂ starts in z.
    at: usize,
    x: DVector<f64>,
    next: DVector<f64>,
    d: DVector<f64>,
}

/// The simulated plant.
#[derive(Debug, Clone)]
pub struct Simulator {
    disturbances: Option<Disturbances>,
    /// The first state the sensor noise reaches (0, or a process plant's d̂).
    noisy_from: usize,
    dynamics: Dynamics,
    ts: f64,
    c: DMatrix<f64>,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
    x0: DVector<f64>,
    x: DVector<f64>,
    x_next: DVector<f64>,
    u_applied: DVector<f64>,
    k: u64,
    sensor: Option<(Normal<f64>, ChaCha8Rng)>,
    disturbance: Option<(Normal<f64>, ChaCha8Rng)>,
    seed: u64,
}

impl Simulator {
    /// Builds the configured plant (`[plant]`), in its initial state x0.
    ///
    /// # Errors
    /// [`ConfigError`] naming `origin` and the field, as `model::plant::validate_plant_config`.
    pub fn from_config(config: &PlantConfig, origin: &str) -> Result<Simulator, ConfigError> {
        Simulator::with_model(config, nominal_model_with_origin(config, origin)?, origin)
    }

    /// [`Simulator::from_config`] with the nominal model already built (a
    /// [`model::Scenario`]'s), so it is not built again.
    ///
    /// # Errors
    /// As [`Simulator::from_config`].
    pub fn with_model(config: &PlantConfig, nominal: DiscreteModel, origin: &str) -> Result<Simulator, ConfigError> {
        let dynamics = match config.kind {
            PlantKind::Helicopter => Dynamics::Helicopter {
                model: Helicopter::from_config(&config.helicopter),
                substeps: config.helicopter.rk4_substeps,
            },
            // The realization of an FOPDT table is exact at the samples: it is the plant.
            PlantKind::Lti | PlantKind::Fopdt => Dynamics::Linear(nominal.clone()),
        };
        let noise = |std: f64, field: &str| -> Result<Option<Normal<f64>>, ConfigError> {
            if std == 0.0 {
                return Ok(None);
            }
            Normal::new(0.0, std).map(Some).map_err(|e| ConfigError::Invalid {
                path: origin.to_string(),
                field: field.to_string(),
                message: format!("{std}: {e}"),
            })
        };
        let seed = config.noise.seed;
        let sensor = noise(config.noise.sensor_std, "plant.noise.sensor_std")?;
        let dist = noise(config.noise.input_disturbance_std, "plant.noise.input_disturbance_std")?;
        let n = nominal.n();
        let x0 = DVector::from_column_slice(&config.x0);
        let process = model::plant::process_model(config, origin)?;
        let noisy_from = process.as_ref().map_or(0, |p| p.model_states());
        let disturbances = match process.and_then(|p| p.disturbance.map(|d| (d, p.inputs.n()))) {
            None => None,
            Some((model, at)) => Some(Disturbances {
                schedule: model::plant::disturbance_schedule(config, origin)?,
                at,
                x: DVector::zeros(model.n()),
                next: DVector::zeros(model.n()),
                d: DVector::zeros(model.m()),
                model,
            }),
        };
        let mut sim = Simulator {
            disturbances,
            noisy_from,
            dynamics,
            ts: config.sample_period,
            c: nominal.c.clone(),
            u_min: config.u_min.clone(),
            u_max: config.u_max.clone(),
            x: x0.clone(),
            x0,
            x_next: DVector::zeros(n),
            u_applied: DVector::zeros(nominal.m()),
            k: 0,
            sensor: sensor.map(|d| (d, ChaCha8Rng::seed_from_u64(seed))),
            disturbance: dist.map(|d| (d, ChaCha8Rng::seed_from_u64(seed))),
            seed,
        };
        sim.reset();
        Ok(sim)
    }

    /// Back to x0 at sample 0, noise generators re-seeded (a replay is reproducible).
    pub fn reset(&mut self) {
        self.x.copy_from(&self.x0);
        if let Some(d) = &mut self.disturbances {
            d.x.fill(0.0);
        }
        self.k = 0;
        self.u_applied.fill(0.0);
        // Two independent streams of the same seed: the sensor noise sequence does not depend
        // on whether a disturbance is configured, and vice versa.
        if let Some((_, rng)) = &mut self.sensor {
            *rng = ChaCha8Rng::seed_from_u64(self.seed);
            rng.set_stream(1);
        }
        if let Some((_, rng)) = &mut self.disturbance {
            *rng = ChaCha8Rng::seed_from_u64(self.seed);
            rng.set_stream(2);
        }
    }

    /// States n.
    pub fn n(&self) -> usize {
        self.x.len()
    }

    /// Inputs m.
    pub fn m(&self) -> usize {
        self.u_min.len()
    }

    /// Outputs p.
    pub fn p(&self) -> usize {
        self.c.nrows()
    }

    /// Sample period Ts, seconds.
    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// Samples taken since x0: the current state is x_k at t = k·Ts.
    pub fn sample(&self) -> u64 {
        self.k
    }

    /// The true (noise-free) state x_k.
    pub fn state(&self) -> &[f64] {
        self.x.as_slice()
    }

    /// The input applied in the last step (after saturation and disturbance).
    pub fn applied_input(&self) -> &[f64] {
        self.u_applied.as_slice()
    }

    /// How the state advances.
    pub fn dynamics(&self) -> &Dynamics {
        &self.dynamics
    }

    /// Writes the measured state x_k + v_k into `out` (n numbers; extra entries are left alone,
    /// missing ones ignored). Draws n noise samples when sensor noise is configured.
    pub fn measure(&mut self, out: &mut [f64]) {
        for (o, &x) in out.iter_mut().zip(self.x.iter()) {
            *o = x;
        }
        if let Some((d, rng)) = &mut self.sensor {
            for o in out.iter_mut().take(self.x.len()).skip(self.noisy_from) {
                *o += d.sample(rng);
            }
        }
    }

    /// y = C x for a given state (p outputs written into `out`, missing entries ignored).
    pub fn output_of(&self, x: &[f64], out: &mut [f64]) {
        for (i, o) in out.iter_mut().enumerate().take(self.c.nrows()) {
            *o = self.c.row(i).iter().zip(x).map(|(c, x)| c * x).sum();
        }
    }

    /// Advances one sample period with input `u` held (zero-order hold), clipped to the box.
    ///
    /// # Errors
    /// [`StepError`] for a wrong-length or non-finite `u` (the state is left unchanged), or
    /// when the new state is not finite (the state is then left at the non-finite value).
    pub fn step(&mut self, u: &[f64]) -> Result<(), StepError> {
        let m = self.m();
        if u.len() != m {
            return Err(StepError::WrongInputLength { got: u.len(), expected: m });
        }
        for (i, &v) in u.iter().enumerate() {
            if !v.is_finite() {
                return Err(StepError::NotFinite { index: i, value: v });
            }
            self.u_applied[i] = v.clamp(self.u_min[i], self.u_max[i]);
        }
        if let Some((d, rng)) = &mut self.disturbance {
            for i in 0..m {
                self.u_applied[i] += d.sample(rng);
            }
        }
        match &self.dynamics {
            Dynamics::Helicopter { model, substeps } => {
                let x = model.integrate_zoh([self.x[0], self.x[1]], self.u_applied[0], self.ts, *substeps);
                self.x[0] = x[0];
                self.x[1] = x[1];
            }
            Dynamics::Linear(model) => {
                self.x_next.gemv(1.0, &model.a, &self.x, 0.0);
                self.x_next.gemv(1.0, &model.b, &self.u_applied, 1.0);
                std::mem::swap(&mut self.x, &mut self.x_next);
            }
        }
        if let Some(dist) = &mut self.disturbances {
            // d(t_k) held over the sample, then d̂ = C_d x_d of the new state.
            if let Some(schedule) = &dist.schedule {
                schedule.values_into(self.k as f64 * self.ts, dist.d.as_mut_slice());
            }
            dist.next.gemv(1.0, &dist.model.a, &dist.x, 0.0);
            dist.next.gemv(1.0, &dist.model.b, &dist.d, 1.0);
            std::mem::swap(&mut dist.x, &mut dist.next);
            let p = dist.model.p();
            let mut d_hat = self.x.rows_mut(dist.at, p);
            d_hat.gemv(1.0, &dist.model.c, &dist.x, 0.0);
        }
        self.k += 1;
        if let Some((i, &v)) = self.x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(StepError::Diverged { sample: self.k, index: i, value: v });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use model::config::Config;

    #[test]
    fn inputs_are_saturated_and_bad_inputs_refused() {
        let c = Config::default_config();
        let mut sim = Simulator::from_config(&c.plant, "default").unwrap();
        sim.step(&[100.0]).unwrap();
        assert_eq!(sim.applied_input(), &[24.0]);
        sim.step(&[-100.0]).unwrap();
        assert_eq!(sim.applied_input(), &[-24.0]);
        let x = sim.state().to_vec();
        assert!(matches!(sim.step(&[f64::NAN]), Err(StepError::NotFinite { index: 0, .. })));
        assert!(matches!(sim.step(&[1.0, 2.0]), Err(StepError::WrongInputLength { got: 2, expected: 1 })));
        assert_eq!(sim.state(), x.as_slice());
        assert_eq!(sim.sample(), 2);
    }

    #[test]
    fn noise_is_seeded_and_reproducible() {
        let mut c = Config::default_config();
        c.plant.noise.sensor_std = 0.01;
        c.plant.noise.input_disturbance_std = 0.5;
        let run = |c: &Config| {
            let mut sim = Simulator::from_config(&c.plant, "t").unwrap();
            let mut y = [0.0; 2];
            let mut out = Vec::new();
            for _ in 0..50 {
                sim.step(&[5.0]).unwrap();
                sim.measure(&mut y);
                out.extend_from_slice(&y);
                out.push(sim.applied_input()[0]);
            }
            out
        };
        let a = run(&c);
        assert_eq!(a, run(&c));
        assert!(a.chunks(3).any(|r| r[2] != 5.0));
        c.plant.noise.seed = 2;
        assert_ne!(a, run(&c));
    }

    #[test]
    fn an_lti_plant_follows_its_discrete_model() {
        let c = Config::from_toml_str(
            "[plant]\nkind = \"lti\"\nx0 = [1.0, 0.0]\n[plant.lti]\nA = [[0.0, 1.0], [-2.0, -0.5]]\nB = [[0.0], [1.0]]\n",
            "lti.toml",
        )
        .unwrap();
        let mut sim = Simulator::from_config(&c.plant, "lti.toml").unwrap();
        let model = model::plant::nominal_model(&c.plant).unwrap();
        let mut x = DVector::from_column_slice(&[1.0, 0.0]);
        for k in 0..100 {
            let u = DVector::from_element(1, (k as f64 * 0.1).sin());
            sim.step(u.as_slice()).unwrap();
            x = model.step(&x, &u);
        }
        assert!((DVector::from_column_slice(sim.state()) - x).amax() < 1e-14);
    }
}

#[cfg(test)]
mod process_tests {
    use super::*;
    use model::config::Config;

    fn fractionator() -> Config {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/fractionator.toml");
        Config::from_toml_str(&std::fs::read_to_string(path).unwrap(), path).unwrap()
    }

    #[test]
    fn a_process_plant_is_simulated_in_its_controllers_state_with_the_disturbances_behind_it() {
        let c = fractionator();
        let mut sim = Simulator::from_config(&c.plant, "f").unwrap();
        let process = model::plant::process_model(&c.plant, "f").unwrap().unwrap();
        let dist = process.disturbance.clone().unwrap();
        let schedule = model::plant::disturbance_schedule(&c.plant, "f").unwrap().unwrap();
        let (mut x, mut xd) = (DVector::zeros(30), DVector::zeros(dist.n()));
        let u = DVector::from_column_slice(&[0.2, -0.1, 0.3]);
        let mut d = [0.0; 2];
        for k in 0..400u64 {
            schedule.values_into(k as f64 * 240.0, &mut d);
            sim.step(u.as_slice()).unwrap();
            x = process.inputs.step(&x, &u);
            xd = dist.step(&xd, &DVector::from_column_slice(&d));
            let z = sim.state();
            assert!((DVector::from_column_slice(&z[..30]) - &x).amax() < 1e-12, "k = {k}: the model state");
            let d_hat = &dist.c * &xd;
            assert!((DVector::from_column_slice(&z[30..]) - d_hat).amax() < 1e-12, "k = {k}: d̂ = C_d x_d");
        }
        assert!(sim.state()[30..].iter().any(|v| v.abs() > 0.1), "the disturbances reached the outputs");
    }

    #[test]
    fn a_process_plants_sensor_noise_is_on_its_outputs_only() {
        let mut c = fractionator();
        c.plant.noise.sensor_std = 0.01;
        let mut sim = Simulator::from_config(&c.plant, "f").unwrap();
        sim.step(&[0.1, 0.1, 0.1]).unwrap();
        let mut measured = [0.0; 33];
        sim.measure(&mut measured);
        assert_eq!(&measured[..30], &sim.state()[..30], "the model state is known exactly");
        assert!(measured[30..].iter().zip(&sim.state()[30..]).all(|(m, z)| m != z), "d̂ = y − C x is measured");
    }
}

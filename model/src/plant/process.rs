//! A process plant from a table of first-order-plus-dead-time channels ([`super::fopdt`]), as
//! the controller sees it.
//!
//! The table's columns are the m manipulated inputs, then the unmeasured disturbances. The
//! realization x of the manipulated inputs' channels (a state per channel and a delay line per
//! input, every line at least two long, so x holds u_{k−1} and u_{k−2}) follows from the inputs
//! applied alone: it is the model state of DMC, known exactly. The disturbances' realization
//! x_d is not known. With disturbances the controller's state is
//!
//! ```text
//!   z = [x; d̂],   d̂ = y − C x    (the measured outputs' part the inputs do not explain),
//!   z⁺ = [A 0; 0 I] z + [B; 0] u,   y = [C I] z,
//! ```
//!
//! the constant output disturbance model. Why this one: its estimate is exact at every sample
//! and needs no observer gain to tune; predicting d̂ constant, the MPC and its target
//! ([`crate::target`]) bring the tracked outputs to their setpoints with no steady offset
//! under any constant disturbance, whatever channel it enters by; and every entry of z is known
//! on a real rig (x from the inputs applied, d̂ from the measurements), so the learner's features
//! are measurable. The price is that a disturbance is seen only once it reaches the outputs; an
//! input-disturbance model with an observer rejects faster but needs the disturbances' channels
//! and a tuning. Without disturbance columns z = x.

use super::fopdt::{TableError, TransferTable};
use super::DiscreteModel;
use nalgebra::DMatrix;

/// A process plant's model for the controller and the plant behind it. See the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessModel {
    /// The model of the controller's state z, with y = C z.
    pub control: DiscreteModel,
    /// The realization of the manipulated inputs' channels (z's first n_x entries).
    pub inputs: DiscreteModel,
    /// The realization of the disturbance columns, with the same outputs; `None` without.
    pub disturbance: Option<DiscreteModel>,
    /// Where u_{k−1} and u_{k−2} of each manipulated input are in z.
    last_inputs: Vec<(usize, usize)>,
}

impl ProcessModel {
    /// Realizes `table` at sample period `ts`: its first `m` columns manipulated, the other
    /// `disturbances` unmeasured.
    ///
    /// # Errors
    /// [`TableError::SamplePeriod`] for a sample period that is not positive.
    ///
    /// # Panics
    /// When m + disturbances is not the table's number of columns (checked by the caller, which
    /// names the field).
    pub fn from_table(table: &TransferTable, m: usize, disturbances: usize, ts: f64) -> Result<Self, TableError> {
        assert_eq!(m + disturbances, table.inputs(), "columns = manipulated + disturbances");
        let manipulated = table.select_inputs(&(0..m).collect::<Vec<_>>());
        let inputs = manipulated.discretize_with_lines(ts, 2)?;
        let lines = manipulated.line_lengths(ts, 2);
        let p = table.outputs();
        let mut start = p * m;
        let last_inputs = lines
            .iter()
            .map(|&len| {
                let at = (start, start + 1);
                start += len;
                at
            })
            .collect();
        let disturbance = if disturbances > 0 {
            Some(table.select_inputs(&(m..m + disturbances).collect::<Vec<_>>()).discretize(ts)?)
        } else {
            None
        };
        let control = match disturbance {
            None => inputs.clone(),
            Some(_) => {
                let nx = inputs.n();
                let n = nx + p;
                let mut a = DMatrix::zeros(n, n);
                a.view_mut((0, 0), (nx, nx)).copy_from(&inputs.a);
                a.view_mut((nx, nx), (p, p)).fill_with_identity();
                let mut b = DMatrix::zeros(n, m);
                b.view_mut((0, 0), (nx, m)).copy_from(&inputs.b);
                let mut c = DMatrix::zeros(p, n);
                c.view_mut((0, 0), (p, nx)).copy_from(&inputs.c);
                c.view_mut((0, nx), (p, p)).fill_with_identity();
                DiscreteModel { a, b, c, ts }
            }
        };
        Ok(ProcessModel { control, inputs, disturbance, last_inputs })
    }

    /// States of the manipulated inputs' realization: z's first entries.
    pub fn model_states(&self) -> usize {
        self.inputs.n()
    }

    /// Whether z carries the output disturbance estimate d̂ (its last p entries).
    pub fn estimates_disturbance(&self) -> bool {
        self.disturbance.is_some()
    }

    /// The indices in z of u_{k−1} and u_{k−2} of manipulated input j.
    pub fn last_inputs(&self, j: usize) -> (usize, usize) {
        self.last_inputs[j]
    }

    /// The row e with e z_{k+1} = u_k − u_{k−1} for input j: a rate bound or a move weight on
    /// the next state.
    pub fn rate_row(&self, j: usize) -> Vec<f64> {
        let (last, before) = self.last_inputs[j];
        let mut row = vec![0.0; self.control.n()];
        row[last] = 1.0;
        row[before] = -1.0;
        row
    }

    /// z from the model state x and the measured outputs y: [x; y − C x] (x alone without
    /// disturbances). Allocation-free.
    pub fn observe(&self, x: &[f64], y: &[f64], z: &mut [f64]) {
        let nx = self.inputs.n();
        z[..nx].copy_from_slice(&x[..nx]);
        if self.disturbance.is_some() {
            for (i, out) in z[nx..nx + self.inputs.p()].iter_mut().enumerate() {
                *out = y[i] - self.inputs.c.row(i).iter().zip(&x[..nx]).map(|(c, x)| c * x).sum::<f64>();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::fopdt::SHELL_FRACTIONATOR;
    use super::*;
    use nalgebra::DVector;

    #[test]
    fn the_fractionator_seen_by_its_controller_has_33_states_with_the_disturbance_estimate() {
        let table = SHELL_FRACTIONATOR.table().select_outputs(&[0, 1, 6]);
        let plant = ProcessModel::from_table(&table, 3, 2, 4.0).unwrap();
        // Nine channel states and three delay lines of seven (the 28-minute delay is 7 samples),
        // then d̂ of the three outputs.
        assert_eq!((plant.model_states(), plant.control.n(), plant.control.m(), plant.control.p()), (30, 33, 3, 3));
        let disturbance = plant.disturbance.as_ref().unwrap();
        assert_eq!(disturbance.m(), 2);
        // The model state and the disturbance's explain the outputs; d̂ is what the inputs do not.
        let (mut x, mut xd) = (DVector::zeros(30), DVector::zeros(disturbance.n()));
        let (u, d) = (DVector::from_column_slice(&[0.1, -0.2, 0.3]), DVector::from_column_slice(&[0.5, -0.5]));
        let mut z = vec![0.0; 33];
        for _ in 0..40 {
            x = plant.inputs.step(&x, &u);
            xd = disturbance.step(&xd, &d);
            let y = &plant.inputs.c * &x + &disturbance.c * &xd;
            plant.observe(x.as_slice(), y.as_slice(), &mut z);
            let y_of_z = &plant.control.c * DVector::from_column_slice(&z);
            assert!((y_of_z - &y).amax() < 1e-14);
            assert!((DVector::from_column_slice(&z[30..]) - &disturbance.c * &xd).amax() < 1e-14);
        }
        // The last two inputs are in the state: the rate row reads u_k − u_{k−1} off z_{k+1}.
        let z0 = DVector::from_column_slice(&z);
        let u_next = DVector::from_column_slice(&[0.3, -0.2, 0.1]);
        let z1 = plant.control.step(&z0, &u_next);
        for j in 0..3 {
            let rate: f64 = plant.rate_row(j).iter().zip(z1.iter()).map(|(e, z)| e * z).sum();
            assert!((rate - (u_next[j] - u[j])).abs() < 1e-15, "input {j}");
        }
    }

    #[test]
    fn without_disturbances_the_controllers_state_is_the_model_state_with_two_past_inputs() {
        // A delay-free channel has no delay line of its own; the state still keeps two inputs.
        let table = TransferTable::new(&[vec![2.0]], &[vec![10.0]], &[vec![0.0]]).unwrap();
        let plant = ProcessModel::from_table(&table, 1, 0, 1.0).unwrap();
        assert_eq!(plant.control.n(), 3);
        assert!(!plant.estimates_disturbance());
        assert_eq!(plant.last_inputs(0), (1, 2));
    }
}

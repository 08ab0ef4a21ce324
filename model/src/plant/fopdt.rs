//! A plant given as a table of first-order-plus-dead-time channels, y_i = Σ_j G_ij(s) u_j with
//! G_ij(s) = K_ij e^{−θ_ij s} / (τ_ij s + 1), realized exactly in discrete time under a
//! zero-order hold — the form process plants are identified in (step tests), and the form of
//! the Shell heavy-oil fractionator ([`SHELL_FRACTIONATOR`]).
//!
//! # The realization
//! Each channel has its own state z_ij (its part of y_i), and each input a delay line of its
//! past values w_j,l = u_j,k−l, l = 1 … L_j. With a = e^{−Ts/τ} and the delay θ = (d + f)·Ts
//! (d whole samples, 0 ≤ f < 1), the held input reaches the channel as u_{k−d−1} for the first
//! f·Ts of the interval and as u_{k−d} for the rest, so over one sample exactly
//!
//! ```text
//!   z⁺ = a z + K (a^{1−f} − a) u_{k−d−1} + K (1 − a^{1−f}) u_{k−d},     y_i = Σ_j z_ij,
//! ```
//!
//! where u_{k−0} is the input itself. A delay that is not a whole number of samples is thus
//! exact too, with one more delay state (at f = 0 the first term vanishes). The samples of y
//! are those of the continuous plant at t = k·Ts, with no approximation of the delay.
//!
//! The state has p·m channel states and Σ_j L_j delay states, L_j = max_i ⌈θ_ij/Ts⌉.

use super::DiscreteModel;
use nalgebra::DMatrix;

/// What is wrong with a table. Names the field and the channel (output row, input column).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TableError {
    /// The table has no channel.
    #[error("the {0} table is empty")]
    Empty(&'static str),
    /// A table's shape differs from the gains'.
    #[error("{field} is {rows}×{cols} but the gains are {p}×{m}")]
    Shape {
        /// `time_constants` or `delays`, or `gains` for a ragged row.
        field: &'static str,
        /// Its rows.
        rows: usize,
        /// Its columns (of the first row that differs).
        cols: usize,
        /// The gains' rows (outputs).
        p: usize,
        /// The gains' columns (inputs).
        m: usize,
    },
    /// An entry is out of its range: a gain not finite, a time constant not positive, a delay
    /// negative or not finite.
    #[error("{field}[{output}][{input}] = {value}: {expected}")]
    Entry {
        /// `gains`, `time_constants` or `delays`.
        field: &'static str,
        /// The output (row).
        output: usize,
        /// The input (column).
        input: usize,
        /// The value given.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
    /// The sample period is not a positive number.
    #[error("the sample period {0} is not a positive number")]
    SamplePeriod(f64),
}

/// One channel K e^{−θ s} / (τ s + 1): gain, time constant and delay in the table's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Channel {
    /// K.
    pub gain: f64,
    /// τ > 0.
    pub time_constant: f64,
    /// θ ≥ 0.
    pub delay: f64,
}

/// A validated p × m table of channels (outputs by inputs).
#[derive(Debug, Clone, PartialEq)]
pub struct TransferTable {
    p: usize,
    m: usize,
    /// Row-major, output by output.
    channels: Vec<Channel>,
}

impl TransferTable {
    /// The table of `gains`, `time_constants` and `delays`, each p rows of m numbers.
    ///
    /// # Errors
    /// [`TableError`] naming the field and the channel.
    pub fn new(gains: &[Vec<f64>], time_constants: &[Vec<f64>], delays: &[Vec<f64>]) -> Result<Self, TableError> {
        let p = gains.len();
        let m = gains.first().map_or(0, Vec::len);
        if p == 0 || m == 0 {
            return Err(TableError::Empty("gains"));
        }
        for (field, table) in [("gains", gains), ("time_constants", time_constants), ("delays", delays)] {
            let ragged = table.iter().find(|row| row.len() != m).map(Vec::len);
            if table.len() != p || ragged.is_some() {
                return Err(TableError::Shape { field, rows: table.len(), cols: ragged.unwrap_or(m), p, m });
            }
        }
        let mut channels = Vec::with_capacity(p * m);
        for i in 0..p {
            for j in 0..m {
                let entry = |field, value, expected| TableError::Entry { field, output: i, input: j, value, expected };
                let (gain, time_constant, delay) = (gains[i][j], time_constants[i][j], delays[i][j]);
                if !gain.is_finite() {
                    return Err(entry("gains", gain, "a finite number"));
                }
                if !(time_constant.is_finite() && time_constant > 0.0) {
                    return Err(entry("time_constants", time_constant, "a positive number"));
                }
                if !(delay.is_finite() && delay >= 0.0) {
                    return Err(entry("delays", delay, "a number of time units at least 0"));
                }
                channels.push(Channel { gain, time_constant, delay });
            }
        }
        Ok(TransferTable { p, m, channels })
    }

    /// Outputs p.
    pub fn outputs(&self) -> usize {
        self.p
    }

    /// Inputs m.
    pub fn inputs(&self) -> usize {
        self.m
    }

    /// The channel from input j to output i.
    pub fn channel(&self, output: usize, input: usize) -> Channel {
        self.channels[output * self.m + input]
    }

    /// The table of the chosen outputs only (in that order), with every input.
    ///
    /// # Panics
    /// On an output index beyond the table: a programming error.
    pub fn select_outputs(&self, outputs: &[usize]) -> TransferTable {
        let channels = outputs.iter().flat_map(|&i| (0..self.m).map(move |j| (i, j))).map(|(i, j)| self.channel(i, j));
        TransferTable { p: outputs.len(), m: self.m, channels: channels.collect() }
    }

    /// The steady-state gains K (p × m).
    pub fn gains(&self) -> DMatrix<f64> {
        DMatrix::from_fn(self.p, self.m, |i, j| self.channel(i, j).gain)
    }

    /// Whole samples d and fraction f of a channel's delay at sample period `ts` (θ = (d + f)·ts).
    fn delay_in_samples(delay: f64, ts: f64) -> (usize, f64) {
        let samples = delay / ts;
        // A delay within rounding of a whole number of samples is that number.
        let whole = samples.round();
        if (samples - whole).abs() <= 1e-9 * whole.max(1.0) {
            return (whole as usize, 0.0);
        }
        (samples.floor() as usize, samples - samples.floor())
    }

    /// The table of the chosen inputs only (in that order), with every output.
    ///
    /// # Panics
    /// On an input index beyond the table: a programming error.
    pub fn select_inputs(&self, inputs: &[usize]) -> TransferTable {
        let channels = (0..self.p).flat_map(|i| inputs.iter().map(move |&j| (i, j))).map(|(i, j)| self.channel(i, j));
        TransferTable { p: self.p, m: inputs.len(), channels: channels.collect() }
    }

    /// The delay line lengths L_j at sample period `ts`: the oldest input any channel of input j
    /// reads, and at least `min_line`.
    pub fn line_lengths(&self, ts: f64, min_line: usize) -> Vec<usize> {
        (0..self.m)
            .map(|j| {
                (0..self.p)
                    .map(|i| {
                        let (d, f) = Self::delay_in_samples(self.channel(i, j).delay, ts);
                        d + usize::from(f > 0.0)
                    })
                    .fold(min_line, usize::max)
            })
            .collect()
    }

    /// The exact discrete realization at sample period `ts` (in the table's time unit): the
    /// state [z_00 … z_(p−1)(m−1), w_0,1 … w_0,L_0, w_1,1 …] (module docs).
    ///
    /// # Errors
    /// [`TableError::SamplePeriod`] for a sample period that is not positive.
    pub fn discretize(&self, ts: f64) -> Result<DiscreteModel, TableError> {
        self.discretize_with_lines(ts, 0)
    }

    /// [`discretize`](Self::discretize) with every delay line at least `min_line` long: with
    /// two, the state holds u_{k−1} and u_{k−2} of every input, which a rate bound or a move
    /// weight reads ([`line_lengths`](Self::line_lengths) gives where they are).
    ///
    /// # Errors
    /// [`TableError::SamplePeriod`] for a sample period that is not positive.
    pub fn discretize_with_lines(&self, ts: f64, min_line: usize) -> Result<DiscreteModel, TableError> {
        if !(ts.is_finite() && ts > 0.0) {
            return Err(TableError::SamplePeriod(ts));
        }
        let (p, m) = (self.p, self.m);
        let lines = self.line_lengths(ts, min_line);
        let line_start: Vec<usize> =
            lines.iter().scan(p * m, |next, &len| Some(std::mem::replace(next, *next + len))).collect();
        let n = p * m + lines.iter().sum::<usize>();
        let (mut a, mut b, mut c) = (DMatrix::zeros(n, n), DMatrix::zeros(n, m), DMatrix::zeros(p, n));
        // u_{k−l} of input j into row `row` with coefficient v: the input itself, or its line.
        let add_input = |a: &mut DMatrix<f64>, b: &mut DMatrix<f64>, row: usize, j: usize, l: usize, v: f64| {
            if l == 0 {
                b[(row, j)] += v;
            } else {
                a[(row, line_start[j] + l - 1)] += v;
            }
        };
        for i in 0..p {
            for j in 0..m {
                let ch = self.channel(i, j);
                let row = i * m + j;
                let decay = (-ts / ch.time_constant).exp();
                let (d, f) = Self::delay_in_samples(ch.delay, ts);
                let rest = decay.powf(1.0 - f);
                a[(row, row)] = decay;
                add_input(&mut a, &mut b, row, j, d, ch.gain * (1.0 - rest));
                if f > 0.0 {
                    add_input(&mut a, &mut b, row, j, d + 1, ch.gain * (rest - decay));
                }
                c[(i, row)] = 1.0;
            }
        }
        for j in 0..m {
            for l in 0..lines[j] {
                let row = line_start[j] + l;
                if l == 0 {
                    b[(row, j)] = 1.0;
                } else {
                    a[(row, row - 1)] = 1.0;
                }
            }
        }
        Ok(DiscreteModel { a, b, c, ts })
    }
}

/// The Shell heavy-oil fractionator (the Shell standard control problem, Prett & Morari, *The
/// Shell Process Control Workshop*, Butterworths, 1987): outputs y1 top end point, y2 side end
/// point, y3 top temperature, y4 upper reflux temperature, y5 side draw temperature, y6
/// intermediate reflux temperature, y7 bottoms reflux temperature; inputs u1 top draw, u2 side
/// draw, u3 bottoms reflux duty, then the disturbances d1 intermediate reflux duty and d2 upper
/// reflux duty. Time in minutes. The numbers as tabulated in Giraldo, Melo and Secchi, "Tuning
/// of Model Predictive Controllers Based on Hybrid Optimization", *Processes* 10(2):351, 2022
/// (doi:10.3390/pr10020351), from Prett and Morari's nominal model; the block of y1, y2, y7 and
/// u1 … u3 agrees entry by entry with the one in ABB's CAESAR MPC benchmark suite (Ferreau et
/// al., 2015, `Benchmark_shell`).
pub const SHELL_FRACTIONATOR: FopdtTable<7, 5> = FopdtTable {
    gains: [
        [4.05, 1.77, 5.88, 1.20, 1.44],
        [5.39, 5.72, 6.90, 1.52, 1.83],
        [3.66, 1.65, 5.53, 1.16, 1.27],
        [5.92, 2.54, 8.10, 1.73, 1.79],
        [4.13, 2.38, 6.23, 1.31, 1.26],
        [4.06, 4.18, 6.53, 1.19, 1.17],
        [4.38, 4.42, 7.20, 1.14, 1.26],
    ],
    time_constants: [
        [50.0, 60.0, 50.0, 45.0, 40.0],
        [50.0, 60.0, 40.0, 25.0, 20.0],
        [9.0, 30.0, 40.0, 11.0, 6.0],
        [12.0, 27.0, 20.0, 5.0, 19.0],
        [8.0, 19.0, 10.0, 2.0, 22.0],
        [13.0, 33.0, 9.0, 19.0, 24.0],
        [33.0, 44.0, 19.0, 24.0, 32.0],
    ],
    delays: [
        [27.0, 28.0, 27.0, 27.0, 27.0],
        [18.0, 14.0, 15.0, 15.0, 15.0],
        [2.0, 20.0, 2.0, 0.0, 0.0],
        [11.0, 12.0, 2.0, 0.0, 0.0],
        [5.0, 7.0, 2.0, 0.0, 0.0],
        [8.0, 4.0, 1.0, 0.0, 0.0],
        [20.0, 22.0, 0.0, 0.0, 0.0],
    ],
};

/// A table of fixed size, for the built-in plants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FopdtTable<const P: usize, const M: usize> {
    /// K_ij.
    pub gains: [[f64; M]; P],
    /// τ_ij.
    pub time_constants: [[f64; M]; P],
    /// θ_ij.
    pub delays: [[f64; M]; P],
}

impl<const P: usize, const M: usize> FopdtTable<P, M> {
    /// As a [`TransferTable`].
    pub fn table(&self) -> TransferTable {
        let rows = |t: &[[f64; M]; P]| t.iter().map(|r| r.to_vec()).collect::<Vec<_>>();
        TransferTable::new(&rows(&self.gains), &rows(&self.time_constants), &rows(&self.delays))
            .expect("the built-in tables are valid")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;

    /// y of the discrete model for a unit step on input `j` at k = 0, samples 0..len.
    fn step_response(model: &DiscreteModel, j: usize, len: usize) -> Vec<DVector<f64>> {
        let (mut x, mut u) = (DVector::zeros(model.n()), DVector::zeros(model.m()));
        u[j] = 1.0;
        (0..len)
            .map(|_| {
                let y = &model.c * &x;
                x = model.step(&x, &u);
                y
            })
            .collect()
    }

    #[test]
    fn the_samples_of_a_channel_are_the_continuous_step_response_also_for_a_fractional_delay() {
        // 27 min at Ts = 4 min is 6.75 samples.
        let table = TransferTable::new(&[vec![4.05]], &[vec![50.0]], &[vec![27.0]]).unwrap();
        let model = table.discretize(4.0).unwrap();
        assert_eq!(model.n(), 1 + 7, "one channel state and a delay line of ⌈6.75⌉ inputs");
        for (k, y) in step_response(&model, 0, 60).iter().enumerate() {
            let t = 4.0 * k as f64;
            let exact = if t <= 27.0 { 0.0 } else { 4.05 * (1.0 - (-(t - 27.0) / 50.0).exp()) };
            assert!((y[0] - exact).abs() < 1e-12, "t = {t}: {} against {exact}", y[0]);
        }
        // A whole number of samples needs no fractional tap.
        let whole = TransferTable::new(&[vec![2.0]], &[vec![10.0]], &[vec![8.0]]).unwrap().discretize(4.0).unwrap();
        assert_eq!(whole.n(), 1 + 2);
    }

    #[test]
    fn the_fractionator_realized_at_four_minutes_has_the_published_steady_state_gains() {
        let table = SHELL_FRACTIONATOR.table();
        let model = table.discretize(4.0).unwrap();
        // (I − A)⁻¹ B maps a constant input to the steady state; C of it is the gain matrix.
        let n = model.n();
        let steady = (DMatrix::<f64>::identity(n, n) - &model.a).lu().solve(&model.b).expect("stable");
        let gains = &model.c * steady;
        assert!((gains - SHELL_FRACTIONATOR.table().gains()).abs().max() < 1e-9);
        // Each output reaches its step response's value at 400 min (eight of the slowest
        // time constants), channel by channel.
        for j in 0..5 {
            let y = &step_response(&model, j, 101)[100];
            for i in 0..7 {
                let ch = table.channel(i, j);
                let exact = ch.gain * (1.0 - (-(400.0 - ch.delay) / ch.time_constant).exp());
                assert!((y[i] - exact).abs() < 1e-9, "y{} from input {j}: {} against {exact}", i + 1, y[i]);
            }
        }
        // The standard problem's outputs y1, y2 and y7 with the three inputs and two disturbances.
        let standard = table.select_outputs(&[0, 1, 6]);
        assert_eq!((standard.outputs(), standard.inputs()), (3, 5));
        assert_eq!(standard.channel(2, 2), Channel { gain: 7.20, time_constant: 19.0, delay: 0.0 });
    }

    #[test]
    fn bad_tables_are_refused_naming_the_field_and_the_channel() {
        let one = |v: f64| vec![vec![v]];
        let e = TransferTable::new(&one(1.0), &one(-5.0), &one(0.0)).unwrap_err();
        assert_eq!(e.to_string(), "time_constants[0][0] = -5: a positive number");
        let e = TransferTable::new(&one(1.0), &one(5.0), &one(-1.0)).unwrap_err();
        assert!(e.to_string().starts_with("delays[0][0] = -1"), "{e}");
        let e = TransferTable::new(&one(f64::NAN), &one(5.0), &one(0.0)).unwrap_err();
        assert!(e.to_string().starts_with("gains[0][0] = NaN"), "{e}");
        let e = TransferTable::new(&[vec![1.0, 2.0]], &one(5.0), &[vec![0.0, 0.0]]).unwrap_err();
        assert_eq!(e.to_string(), "time_constants is 1×1 but the gains are 1×2");
        let e = TransferTable::new(&[vec![1.0, 2.0], vec![1.0]], &one(5.0), &one(0.0)).unwrap_err();
        assert_eq!(e.to_string(), "gains is 2×1 but the gains are 2×2", "a ragged row");
        assert_eq!(TransferTable::new(&[], &[], &[]).unwrap_err(), TableError::Empty("gains"));
        let table = TransferTable::new(&one(1.0), &one(5.0), &one(0.0)).unwrap();
        assert_eq!(table.discretize(0.0).unwrap_err(), TableError::SamplePeriod(0.0));
    }
}

//! Piecewise-constant signals of several channels: the setpoints of several outputs, or a
//! process plant's unmeasured disturbances. Given inline as rows `[t, v₁, …, v_k]` or as a CSV
//! file with a `t,…` header and one column per channel.
//!
//! v(t) = v_i for t_i ≤ t < t_{i+1}; before the first row the first row's values, after the last
//! the last's. Times are strictly increasing and every number is finite.

use crate::config::ConfigError;
use support::csvread::{quote, CsvLines, CsvReadError};

/// A validated piecewise-constant signal of `width` channels.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    times: Vec<f64>,
    /// Row-major: `width` values per time.
    values: Vec<f64>,
    width: usize,
}

impl Schedule {
    /// From rows `[t, v₁ … v_width]`; `field` names the key in errors.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming `field[i]` for a row of the wrong length, a number that
    /// is not finite or a time that does not increase, or `field` when there is no row.
    pub fn from_rows(rows: &[Vec<f64>], width: usize, field: &str, origin: &str) -> Result<Schedule, ConfigError> {
        let bad = |field: String, message: String| ConfigError::Invalid { path: origin.to_string(), field, message };
        if rows.is_empty() {
            return Err(bad(field.to_string(), format!("no rows: give at least one [t, {width} values]")));
        }
        let mut schedule = Schedule { times: Vec::with_capacity(rows.len()), values: Vec::new(), width };
        for (i, row) in rows.iter().enumerate() {
            let at = format!("{field}[{i}]");
            if row.len() != width + 1 {
                return Err(bad(at, format!("{} numbers, expected {} (t and {width} values)", row.len(), width + 1)));
            }
            schedule.push(row[0], &row[1..]).map_err(|message| bad(at, message))?;
        }
        Ok(schedule)
    }

    /// From CSV text with the header `t,<names…>` (one name per channel); `file` names it in
    /// errors. The reading rules are those of every CSV reader ([`support::csvread`]: a byte
    /// order mark and blank lines skipped, line numbers from 1 with the header and blank lines
    /// counted).
    ///
    /// # Errors
    /// [`ConfigError::Parse`] naming the file, the line and the field.
    pub fn from_csv_str(text: &str, names: &[&str], file: &str) -> Result<Schedule, ConfigError> {
        let err = |line: u64, message: String| ConfigError::Parse {
            path: file.to_string(),
            message: format!("line {line}: {message}"),
        };
        let expected = std::iter::once("t").chain(names.iter().copied()).collect::<Vec<_>>();
        let width = names.len();
        let mut reader = CsvLines::new(text.as_bytes());
        let mut record = csv::StringRecord::new();
        let read_err = |e: CsvReadError| err(e.line, e.message);
        let Some(no) = reader.next_record(&mut record).map_err(read_err)? else {
            return Err(ConfigError::Parse {
                path: file.to_string(),
                message: format!("empty file: expected a `{}` header", expected.join(",")),
            });
        };
        if record.iter().ne(expected.iter().copied()) {
            let header = record.iter().collect::<Vec<_>>().join(",");
            return Err(err(no, format!("header is {}, expected `{}`", quote(&header), expected.join(","))));
        }
        let mut schedule = Schedule { times: Vec::new(), values: Vec::new(), width };
        let mut row: Vec<f64> = vec![0.0; width + 1];
        while let Some(no) = reader.next_record(&mut record).map_err(read_err)? {
            if record.len() != width + 1 {
                return Err(err(
                    no,
                    format!("{} fields, expected {} ({})", record.len(), width + 1, expected.join(",")),
                ));
            }
            for ((v, s), name) in row.iter_mut().zip(record.iter()).zip(&expected) {
                *v = s.parse().map_err(|_| err(no, format!("field {name}: {} is not a number", quote(s))))?;
                if !(*v).is_finite() {
                    return Err(err(no, format!("field {name}: {v} is not finite")));
                }
            }
            schedule.push(row[0], &row[1..]).map_err(|message| err(no, message))?;
        }
        if schedule.times.is_empty() {
            return Err(ConfigError::Parse {
                path: file.to_string(),
                message: format!("no data rows after the `{}` header", expected.join(",")),
            });
        }
        Ok(schedule)
    }

    /// Every value of every row (row-major).
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    fn push(&mut self, t: f64, values: &[f64]) -> Result<(), String> {
        if !t.is_finite() {
            return Err(format!("the time {t} is not finite"));
        }
        if let Some(&prev) = self.times.last() {
            if !(t > prev) {
                return Err(format!("field t: {t} does not increase (the previous row has t = {prev})"));
            }
        }
        if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(format!("value {} is {v}, not finite", i + 1));
        }
        self.times.push(t);
        self.values.extend_from_slice(values);
        Ok(())
    }

    /// Channels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// The values at time t, into the first `width` entries of `out`. Allocation-free (a binary
    /// search).
    pub fn values_into(&self, t: f64, out: &mut [f64]) {
        let i = self.times.partition_point(|&ti| ti <= t).saturating_sub(1);
        let w = self.width.min(out.len());
        out[..w].copy_from_slice(&self.values[i * self.width..i * self.width + w]);
    }

    /// The largest |value| of any channel at any time.
    pub fn magnitude_bound(&self) -> f64 {
        self.values.iter().fold(0.0, |m, v| m.max(v.abs()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_schedule_holds_each_row_until_the_next_and_the_first_before_it() {
        let s = Schedule::from_rows(&[vec![10.0, 1.0, -1.0], vec![20.0, 2.0, 0.5]], 2, "x.steps", "f.toml").unwrap();
        let mut v = [0.0; 2];
        for (t, want) in
            [(0.0, [1.0, -1.0]), (10.0, [1.0, -1.0]), (19.99, [1.0, -1.0]), (20.0, [2.0, 0.5]), (1e9, [2.0, 0.5])]
        {
            s.values_into(t, &mut v);
            assert_eq!(v, want, "t = {t}");
        }
        assert_eq!(s.magnitude_bound(), 2.0);
        let csv = Schedule::from_csv_str("t,a,b\n10,1,-1\n20,2,0.5\n", &["a", "b"], "d.csv").unwrap();
        assert_eq!(csv, s);
    }

    #[test]
    fn a_bad_schedule_is_refused_naming_the_row() {
        let rows = |r: &[&[f64]]| r.iter().map(|r| r.to_vec()).collect::<Vec<_>>();
        let e = Schedule::from_rows(&rows(&[&[0.0, 1.0], &[0.0, 2.0]]), 1, "x.steps", "f.toml").unwrap_err();
        assert!(e.to_string().contains("x.steps[1]") && e.to_string().contains("does not increase"), "{e}");
        let e = Schedule::from_rows(&rows(&[&[0.0, 1.0]]), 2, "x.steps", "f.toml").unwrap_err();
        assert!(e.to_string().contains("x.steps[0]") && e.to_string().contains("expected 3"), "{e}");
        let e = Schedule::from_rows(&rows(&[&[0.0, f64::NAN]]), 1, "x.steps", "f.toml").unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
        assert!(Schedule::from_rows(&[], 1, "x.steps", "f.toml").unwrap_err().to_string().contains("no rows"));
        let e = Schedule::from_csv_str("t,a\n0,1\n5,x\n", &["a"], "d.csv").unwrap_err();
        assert_eq!(e.to_string(), "d.csv: line 3: field a: `x` is not a number");
        let e = Schedule::from_csv_str("t,a,b\n0,1,2\n", &["a"], "d.csv").unwrap_err();
        assert_eq!(e.to_string(), "d.csv: line 1: header is `t,a,b`, expected `t,a`");
    }
}

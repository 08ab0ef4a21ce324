//! The CSV files of `controller eval`: states in (`s0,…,s{n_s−1}`, one state per row) and
//! inputs out (`u0,…,u{m−1},status`, one row per state).
//!
//! Reading is strict, because a silently misread state gives a plausible but wrong U.csv: the
//! header must be exactly the feature names in order, every row must have n_s cells, and every
//! cell must be a finite number. The rest is the rules all CSV readers share
//! (`support::csvread`): a byte order mark and blank lines are skipped, whitespace around cells
//! is trimmed (`1.0, 2.0` is common and harmless). Every error names the file, the line and,
//! for cells, the column, and echoes at most a short, printable prefix of the bad text.
//!
//! Writing goes through [`support::fsutil::write_output`]: a regular file is replaced atomically
//! (a failed run never leaves a truncated file in place of a previous one), `-` is standard
//! output, and a device or FIFO is written in place and stays what it is. Numbers are written in Rust's shortest round-trip form, so reading
//! the file back gives exactly the computed values.

use learner::SolveStatus;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{Read, Write};
use std::path::Path;
use support::{csvread::quote, csvread::CsvLines, csvread::CsvReadError};

/// The header of a state file for feature dimension `n_s`: `s0,s1,…,s{n_s−1}`.
pub fn state_header(n_s: usize) -> String {
    column_names("s", n_s).join(",")
}

/// The header of an input file for `m` inputs: `u0,…,u{m−1},status`.
pub fn input_header(m: usize) -> String {
    let mut names = column_names("u", m);
    names.push("status".to_string());
    names.join(",")
}

fn column_names(prefix: &str, n: usize) -> Vec<String> {
    (0..n).map(|i| format!("{prefix}{i}")).collect()
}

/// Why a state file could not be read. Every message names the file, and the line where the
/// problem is on one.
#[derive(Debug, thiserror::Error)]
pub enum StateFileError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file has no header line.
    #[error("{path}: the file is empty; expected the header `{expected}` and then one state per row")]
    Empty {
        /// The file.
        path: String,
        /// The header expected.
        expected: String,
    },
    /// The header is not the expected feature names.
    #[error("{path}: line {line}: the header is {found} but `{expected}` was expected (theta has n_s = {n_s})")]
    Header {
        /// The file.
        path: String,
        /// Line of the header.
        line: u64,
        /// The header found (cells joined by commas), quoted for the message.
        found: String,
        /// The header expected.
        expected: String,
        /// θ's feature dimension.
        n_s: usize,
    },
    /// A row has the wrong number of cells.
    #[error("{path}: line {line}: {found} columns where {expected} were expected (theta has n_s = {expected})")]
    Columns {
        /// The file.
        path: String,
        /// The line.
        line: u64,
        /// Cells found.
        found: usize,
        /// Cells expected (n_s).
        expected: usize,
    },
    /// A cell is not a number.
    #[error("{path}: line {line}, column {column}: {text} is not a number")]
    NotANumber {
        /// The file.
        path: String,
        /// The line.
        line: u64,
        /// The column's name (`s3`).
        column: String,
        /// The cell's text, quoted for the message (`support::csvread::quote`).
        text: String,
    },
    /// A cell is NaN or infinite.
    #[error("{path}: line {line}, column {column}: {text} is not a finite number")]
    NonFinite {
        /// The file.
        path: String,
        /// The line.
        line: u64,
        /// The column's name.
        column: String,
        /// The cell's text, quoted for the message (`support::csvread::quote`).
        text: String,
    },
    /// The header is there but no state follows.
    #[error("{path}: no states: the header on line {header_line} is followed by no rows")]
    NoStates {
        /// The file.
        path: String,
        /// Line of the header.
        header_line: u64,
    },
    /// The CSV reader failed (invalid UTF-8, an I/O error while reading).
    #[error("{path}: line {line}: {message}")]
    Csv {
        /// The file.
        path: String,
        /// The line, as far as the reader got.
        line: u64,
        /// What went wrong.
        message: String,
    },
}

/// The states of a state file, row-major, with the line each came from.
#[derive(Debug, Clone, PartialEq)]
pub struct StateTable {
    n_s: usize,
    values: Vec<f64>,
    lines: Vec<u64>,
}

impl StateTable {
    /// Feature dimension n_s (entries per state).
    pub fn n_s(&self) -> usize {
        self.n_s
    }

    /// Number of states.
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    /// Whether there are no states (never true for a table from [`read_states`]).
    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    /// State `i` (n_s entries).
    ///
    /// # Panics
    /// If `i >= len()`.
    pub fn state(&self, i: usize) -> &[f64] {
        &self.values[i * self.n_s..(i + 1) * self.n_s]
    }

    /// The file line state `i` was read from (1-based, header included).
    pub fn line(&self, i: usize) -> u64 {
        self.lines[i]
    }

    /// The states in file order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &[f64]> + '_ {
        // n_s ≥ 1 for every table built here; max(1) keeps chunks_exact from panicking regardless.
        self.values.chunks_exact(self.n_s.max(1))
    }
}

/// Reads a state file for feature dimension `n_s`. See the module documentation for the format.
///
/// # Errors
/// A [`StateFileError`] naming the file, the line and (for cells) the column.
pub fn read_states(path: &Path, n_s: usize) -> Result<StateTable, StateFileError> {
    let name = path.display().to_string();
    let file = File::open(path).map_err(|source| StateFileError::Io { path: name.clone(), source })?;
    read_states_from(file, &name, n_s)
}

/// [`read_states`] from any reader; `origin` names the source in messages.
///
/// # Errors
/// As [`read_states`].
pub fn read_states_from<R: Read>(reader: R, origin: &str, n_s: usize) -> Result<StateTable, StateFileError> {
    let path = || origin.to_string();
    let expected = state_header(n_s);
    let mut reader = CsvLines::new(reader);
    let mut record = csv::StringRecord::new();
    let csv_error = |e: CsvReadError| StateFileError::Csv { path: path(), line: e.line, message: e.message };
    let Some(header_line) = reader.next_record(&mut record).map_err(csv_error)? else {
        return Err(StateFileError::Empty { path: path(), expected });
    };
    let found = record.iter().collect::<Vec<&str>>().join(",");
    if found != expected {
        return Err(StateFileError::Header { path: path(), line: header_line, found: quote(&found), expected, n_s });
    }
    let mut table = StateTable { n_s, values: Vec::new(), lines: Vec::new() };
    while let Some(line) = reader.next_record(&mut record).map_err(csv_error)? {
        if record.len() != n_s {
            return Err(StateFileError::Columns { path: path(), line, found: record.len(), expected: n_s });
        }
        for (k, text) in record.iter().enumerate() {
            let value: f64 = text.parse().map_err(|_| StateFileError::NotANumber {
                path: path(),
                line,
                column: format!("s{k}"),
                text: quote(text),
            })?;
            // Rust parses `NaN`, `inf` and `infinity`; a state must be a real number.
            if !value.is_finite() {
                return Err(StateFileError::NonFinite {
                    path: path(),
                    line,
                    column: format!("s{k}"),
                    text: quote(text),
                });
            }
            table.values.push(value);
        }
        table.lines.push(line);
    }
    if table.is_empty() {
        return Err(StateFileError::NoStates { path: path(), header_line });
    }
    Ok(table)
}

/// Why an input file could not be written. A previous regular file is untouched in every case.
#[derive(Debug, thiserror::Error)]
pub enum InputFileError {
    /// Writing failed: a missing or read-only directory, a full disk, a directory in the way, …
    #[error("{path}: {source}")]
    Write {
        /// The target.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// `inputs` does not hold m numbers per status (a programming error, reported not panicked).
    #[error("{path}: {inputs} numbers for {rows} rows of {m} inputs")]
    Shape {
        /// The target.
        path: String,
        /// Numbers given.
        inputs: usize,
        /// Rows (statuses) given.
        rows: usize,
        /// Inputs per row.
        m: usize,
    },
}

/// Writes `u0,…,u{m−1},status` and one row per status (`inputs` holds m numbers per row,
/// row-major) through [`support::fsutil::write_output`]: a regular file atomically, `-` to
/// standard output, a device or FIFO in place.
///
/// # Errors
/// An [`InputFileError`] naming the file; a regular target is then unchanged and no temporary
/// file is left behind.
pub fn write_inputs(path: &Path, m: usize, inputs: &[f64], statuses: &[SolveStatus]) -> Result<(), InputFileError> {
    let name = path.display().to_string();
    if inputs.len() != m * statuses.len() || m == 0 {
        return Err(InputFileError::Shape { path: name, inputs: inputs.len(), rows: statuses.len(), m });
    }
    support::fsutil::write_output(path, |out| write_rows(out, m, inputs, statuses))
        .map_err(|source| InputFileError::Write { path: name, source })
}

fn write_rows(out: &mut dyn Write, m: usize, inputs: &[f64], statuses: &[SolveStatus]) -> std::io::Result<()> {
    let mut w = csv::Writer::from_writer(out);
    let header = input_header(m);
    w.write_record(header.split(','))?;
    let mut cell = String::new();
    for (u, status) in inputs.chunks_exact(m).zip(statuses) {
        for &x in u {
            cell.clear();
            // `{:?}` is the shortest text that parses back to the same f64 (like `{}`), but uses
            // an exponent for tiny and huge magnitudes instead of hundreds of digits.
            let _ = write!(cell, "{x:?}");
            w.write_field(&cell)?;
        }
        w.write_field(status.as_str())?;
        w.write_record(None::<&[u8]>)?;
    }
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str, n_s: usize) -> Result<StateTable, StateFileError> {
        read_states_from(text.as_bytes(), "S.csv", n_s)
    }

    #[test]
    fn a_well_formed_file_is_read_with_its_lines() {
        let t = read("s0,s1\n1.5,-2\n 3e-3 , 4\n", 2).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.state(0), &[1.5, -2.0]);
        assert_eq!(t.state(1), &[3e-3, 4.0]);
        assert_eq!((t.line(0), t.line(1)), (2, 3));
        assert_eq!(t.iter().count(), 2);
    }

    #[test]
    fn errors_name_the_file_line_and_column() {
        let e = read("s0,s2\n1,2\n", 2).unwrap_err().to_string();
        assert_eq!(e, "S.csv: line 1: the header is `s0,s2` but `s0,s1` was expected (theta has n_s = 2)");
        let e = read("s0,s1\n1,2\n1,2,3\n", 2).unwrap_err().to_string();
        assert_eq!(e, "S.csv: line 3: 3 columns where 2 were expected (theta has n_s = 2)");
        let e = read("s0,s1\n1,x\n", 2).unwrap_err().to_string();
        assert_eq!(e, "S.csv: line 2, column s1: `x` is not a number");
        let e = read("s0,s1\nNaN,1\n", 2).unwrap_err().to_string();
        assert_eq!(e, "S.csv: line 2, column s0: `NaN` is not a finite number");
        let e = read("s0,s1\n1,\n", 2).unwrap_err().to_string();
        assert_eq!(e, "S.csv: line 2, column s1: `` is not a number");
        assert!(matches!(read("", 2), Err(StateFileError::Empty { .. })));
        let e = read("s0,s1\n", 2).unwrap_err().to_string();
        assert_eq!(e, "S.csv: no states: the header on line 1 is followed by no rows");
        let e = read_states_from(&b"s0\n\xff\n"[..], "S.csv", 1).unwrap_err().to_string();
        assert!(e.starts_with("S.csv: line 2: not valid UTF-8"), "{e}");
    }

    #[test]
    fn a_bad_line_after_blank_lines_is_named_by_its_own_line_number() {
        let e = read("s0,s1\n1,2\n\n\nx,2\n", 2).unwrap_err().to_string();
        assert_eq!(e, "S.csv: line 5, column s0: `x` is not a number");
        let e = read("\ns0,s1\n1,2\n  \n1,2,3\n", 2).unwrap_err().to_string();
        assert_eq!(e, "S.csv: line 5: 3 columns where 2 were expected (theta has n_s = 2)");
        let t = read("s0\r\n\r\n1\r\n\r\n\r\n2", 1).unwrap();
        assert_eq!((t.line(0), t.line(1)), (3, 6));
    }

    #[test]
    fn a_byte_order_mark_is_skipped() {
        let t = read("\u{feff}s0,s1\n1,2\n", 2).unwrap();
        assert_eq!(t.state(0), &[1.0, 2.0]);
    }

    #[test]
    fn a_huge_cell_is_echoed_short_and_a_nul_byte_is_named() {
        let huge = format!("s0\n{}\n", "9x".repeat(25_000_000));
        let e = read(&huge, 1).unwrap_err().to_string();
        assert_eq!(e, format!("S.csv: line 2, column s0: `{}`… (50000000 bytes) is not a number", "9x".repeat(20)));
        let e = read("s0\n\0\n", 1).unwrap_err().to_string();
        assert_eq!(e, "S.csv: line 2, column s0: `\\0` (with a NUL byte) is not a number");
        let e = read(&format!("{}\n1\n", "h".repeat(1000)), 1).unwrap_err().to_string();
        assert!(e.len() < 200 && e.contains("… (1000 bytes)"), "{e}");
    }

    #[test]
    fn written_numbers_read_back_exactly_and_the_write_is_atomic() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("U.csv");
        let values = [0.1 + 0.2, -1e-300, 24.0, f64::MIN_POSITIVE, 1.0 / 3.0, -0.0];
        let statuses = [SolveStatus::Optimal, SolveStatus::Infeasible, SolveStatus::IterationLimit];
        write_inputs(&out, 2, &values, &statuses).unwrap();
        let mut reader = csv::Reader::from_path(&out).unwrap();
        assert_eq!(reader.headers().unwrap(), vec!["u0", "u1", "status"]);
        let mut back = Vec::new();
        let mut words = Vec::new();
        for record in reader.records() {
            let cells = record.unwrap();
            back.extend(cells.iter().take(2).map(|c| c.parse::<f64>().unwrap()));
            words.push(cells[2].to_string());
        }
        assert_eq!(back.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), values.map(f64::to_bits).to_vec());
        assert_eq!(words, ["optimal", "infeasible", "iteration_limit"]);
        // Only the target remains: the temporary file was renamed.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);

        let missing = dir.path().join("no/such/dir/U.csv");
        let e = write_inputs(&missing, 1, &[1.0], &[SolveStatus::Optimal]).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}: ", missing.display())) && e.contains("No such file"), "{e}");
    }
}

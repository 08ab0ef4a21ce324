//! The files a run leaves behind, read back for assertions. Every reader panics with the file
//! and what is wrong, which in a test is the failure message wanted.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

/// A CSV log read with the `csv` crate: the header's names and every row's cells as text.
#[derive(Debug, Clone)]
pub struct CsvLog {
    /// Where it was read from, for the messages.
    pub path: PathBuf,
    /// The column names.
    pub header: Vec<String>,
    /// The rows, each with as many cells as the header.
    pub rows: Vec<Vec<String>>,
}

impl CsvLog {
    /// Reads the whole file.
    ///
    /// # Panics
    /// When the file cannot be read, is not CSV, or a row has another number of cells than the
    /// header.
    pub fn read(path: &Path) -> CsvLog {
        let mut reader = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let header = reader.headers().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let header = header.iter().map(str::to_string).collect();
        let rows = reader
            .records()
            .map(|r| r.unwrap_or_else(|e| panic!("{}: {e}", path.display())).iter().map(str::to_string).collect())
            .collect();
        CsvLog { path: path.to_path_buf(), header, rows }
    }

    /// The index of the column `name`.
    ///
    /// # Panics
    /// When there is no such column.
    pub fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("{}: no column {name} in {:?}", self.path.display(), self.header))
    }

    /// Row `k`'s cell in column `name`.
    pub fn text(&self, k: usize, name: &str) -> &str {
        &self.rows[k][self.col(name)]
    }

    /// Row `k`'s cell in column `name` as a number.
    ///
    /// # Panics
    /// When the cell is not a number.
    pub fn num(&self, k: usize, name: &str) -> f64 {
        let cell = self.text(k, name);
        cell.parse().unwrap_or_else(|e| panic!("{}: row {k}, {name} = {cell:?}: {e}", self.path.display()))
    }

    /// Every cell of column `name`.
    pub fn texts(&self, name: &str) -> Vec<&str> {
        let c = self.col(name);
        self.rows.iter().map(|r| r[c].as_str()).collect()
    }

    /// Column `name` as numbers, NaN where a cell is empty or not a number.
    pub fn numbers(&self, name: &str) -> Vec<f64> {
        self.texts(name).iter().map(|s| s.parse().unwrap_or(f64::NAN)).collect()
    }
}

/// A JSON file (a process's report).
///
/// # Panics
/// When the file cannot be read or is not JSON.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A process's JSON report, read as its report type `T` first (`controller::run::RunReport`,
/// `plant_sim::run::RunReport`, `trainer::run::report::TrainerReport`), so that a missing or
/// renamed field fails here, by name, before any assertion; then as JSON for the test.
///
/// # Panics
/// When the file cannot be read or is not a `T`.
pub fn read_report_as<T: serde::de::DeserializeOwned>(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    if let Err(e) = serde_json::from_str::<T>(&text) {
        panic!("{}: not a {}: {e}", path.display(), std::any::type_name::<T>());
    }
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The last line of `output` that is a JSON object (the summary a command prints last).
///
/// # Panics
/// When there is none.
pub fn last_json_line(output: &[u8]) -> serde_json::Value {
    let text = String::from_utf8_lossy(output);
    let line = text.lines().rev().find(|l| l.trim_start().starts_with('{'));
    let line = line.unwrap_or_else(|| panic!("no JSON line in:\n{text}"));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"))
}

/// A finished command's standard error as text.
pub fn stderr_text(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Writes `text` to `dir/name` and returns the path.
///
/// # Panics
/// When the file cannot be written.
pub fn write_file(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    path
}

/// Waits until `path` exists, checking every few milliseconds; false if it has not appeared
/// within `limit` (a hang guard, not a timing check).
pub fn wait_for_file(path: &Path, limit: Duration) -> bool {
    let start = Instant::now();
    while !path.exists() {
        if start.elapsed() > limit {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_csv_log_is_read_by_column_name_with_quoted_cells_and_empty_ones() {
        let dir = std::env::temp_dir().join(format!("testkit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = write_file(&dir, "log.csv", "k,source,u0\n0,expert,1.5\n1,\"learner, late\",\n");
        let log = CsvLog::read(&path);
        assert_eq!(log.header, ["k", "source", "u0"]);
        assert_eq!(log.rows.len(), 2);
        assert_eq!(log.num(0, "u0"), 1.5);
        assert_eq!(log.text(1, "source"), "learner, late");
        assert_eq!(log.texts("k"), ["0", "1"]);
        let u = log.numbers("u0");
        assert_eq!(u[0], 1.5);
        assert!(u[1].is_nan());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_last_json_line_is_found_after_other_output() {
        let v = last_json_line(b"starting\n{\"a\": 1}\nprogress\n{\"b\": 2}\ndone\n");
        assert_eq!(v["b"], 2);
    }
}

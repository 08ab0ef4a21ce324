//! The θ file: the JSON form of the learned cost that the trainer writes and the controller,
//! `controller eval` and the tests read, with its size bound.
//!
//! θ itself and its validation are the learner's ([`learner::theta`]); this is only its file
//! format, which needs serde and the file system.

use learner::limits::{MAX_DECISION, MAX_FEATURES};
pub use learner::theta::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The largest θ file read: a file above it is refused before it is parsed, so that a huge file
/// cannot take memory in proportion to its size. The largest θ the limits allow (n_s =
/// `MAX_FEATURES`, q = m·H = `MAX_DECISION`), pretty-printed with the longest numbers, is
/// several times smaller (a test checks the margin).
pub const MAX_THETA_FILE_BYTES: u64 = 1 << 20;

/// The JSON form of θ: `theta_su` is n_s rows of q numbers, `theta_uu` q rows of q numbers,
/// q = m·H the decision dimension (m inputs, learner horizon H). Other keys (such as `version`)
/// are allowed and ignored here.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ThetaFile {
    /// n_s rows of q numbers.
    pub theta_su: Vec<Vec<f64>>,
    /// q rows of q numbers.
    pub theta_uu: Vec<Vec<f64>>,
    /// Version number, when the file came from a trainer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub version: Option<u64>,
}

/// Why a θ file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ThetaFileError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not JSON of the expected form.
    #[error(
        "{path}: not a theta file ({source}); expected {{\"theta_su\": [[...], ...], \"theta_uu\": [[...], ...]}}"
    )]
    Parse {
        /// The file.
        path: String,
        /// The parser's message, with line and column.
        source: serde_json::Error,
    },
    /// The file is larger than [`MAX_THETA_FILE_BYTES`]; it was not parsed.
    #[error(
        "{path}: {} the {limit} bytes a theta file may have (MAX_THETA_FILE_BYTES: the largest theta, \
         n_s = {} and q = m·H = {}, takes well under 200 kB); not read",
        .size.map_or_else(|| "longer than".to_string(), |s| format!("{s} bytes, more than")), MAX_FEATURES, MAX_DECISION
    )]
    TooLarge {
        /// The file.
        path: String,
        /// Its size, when known (a pipe's is not).
        size: Option<u64>,
        /// [`MAX_THETA_FILE_BYTES`].
        limit: u64,
    },
    /// The numbers are there but θ is not in Θ.
    #[error("{path}: {source}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong with θ.
        source: ThetaError,
    },
}

/// θ to and from its JSON form.
pub trait ThetaJson: Sized {
    /// Parses the JSON form ([`ThetaFile`]) and validates it.
    ///
    /// # Errors
    /// A message naming `origin` (a file name) and what is wrong.
    fn from_json_str(text: &str, origin: &str) -> Result<Self, ThetaFileError>;

    /// Reads and validates a θ file.
    ///
    /// # Errors
    /// A message naming the file and what is wrong.
    fn read_json_file(path: &Path) -> Result<Self, ThetaFileError>;

    /// The JSON form, with an optional version.
    fn to_file(&self, version: Option<u64>) -> ThetaFile;
}

impl ThetaJson for Theta {
    fn from_json_str(text: &str, origin: &str) -> Result<Theta, ThetaFileError> {
        let file: ThetaFile =
            serde_json::from_str(text).map_err(|source| ThetaFileError::Parse { path: origin.to_string(), source })?;
        Theta::new(&file.theta_su, &file.theta_uu)
            .map_err(|source| ThetaFileError::Invalid { path: origin.to_string(), source })
    }

    fn read_json_file(path: &Path) -> Result<Theta, ThetaFileError> {
        use std::io::Read;
        let name = path.display().to_string();
        let io = |source| ThetaFileError::Io { path: name.clone(), source };
        let file = std::fs::File::open(path).map_err(io)?;
        let too_large = |size| ThetaFileError::TooLarge { path: name.clone(), size, limit: MAX_THETA_FILE_BYTES };
        let size = file.metadata().map_err(io)?.len();
        if size > MAX_THETA_FILE_BYTES {
            return Err(too_large(Some(size)));
        }
        // The size of a pipe or a /proc file is not its length: the read is bounded as well.
        let mut text = String::new();
        file.take(MAX_THETA_FILE_BYTES + 1).read_to_string(&mut text).map_err(io)?;
        if text.len() as u64 > MAX_THETA_FILE_BYTES {
            return Err(too_large(None));
        }
        Theta::from_json_str(&text, &name)
    }

    fn to_file(&self, version: Option<u64>) -> ThetaFile {
        ThetaFile {
            theta_su: (0..self.n_s()).map(|i| self.theta_su_array()[i][..self.decision_dim()].to_vec()).collect(),
            theta_uu: (0..self.decision_dim())
                .map(|i| self.theta_uu_array()[i][..self.decision_dim()].to_vec())
                .collect(),
            version,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn helicopter_like() -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let su = vec![vec![0.5], vec![0.1], vec![2.0], vec![0.3], vec![-1.0], vec![0.0]];
        (su, vec![vec![1.5]])
    }

    #[test]
    fn json_round_trip_and_extra_keys() {
        let (su, uu) = helicopter_like();
        let theta = Theta::new(&su, &uu).unwrap();
        let mut json = serde_json::to_value(theta.to_file(Some(7))).unwrap();
        json["comment"] = serde_json::json!("from a test");
        let back = Theta::from_json_str(&json.to_string(), "t.json").unwrap();
        assert_eq!(back, theta);
    }

    #[test]
    fn every_entry_of_a_theta_file_reads_back_to_the_bit() {
        // The trainer writes the shortest text that reads back to each f64; a reader that is
        // not correctly rounded (serde_json without `float_roundtrip`) misreads about one such
        // text in ten by an ulp, and the controller's policy with it.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let mantissa = (x >> 11) as f64 / (1u64 << 53) as f64 + 0.1;
            let sign = if x & 0x100 == 0 { 1.0 } else { -1.0 };
            sign * mantissa * 10f64.powi((x & 0xff) as i32 % 14 - 6)
        };
        let (n_s, q) = (40, 12);
        let su: Vec<Vec<f64>> = (0..n_s).map(|_| (0..q).map(|_| next()).collect()).collect();
        // Diagonally dominant and symmetric, so within Θ: 10 + x on the diagonal, entry (i, j)
        // of the upper triangle on both sides.
        let diagonal: Vec<f64> = (0..q).map(|_| 10.0 + next().abs() / 1e7).collect();
        let off: Vec<f64> = (0..q * q).map(|_| next() / 1e8).collect();
        let entry = |i: usize, j: usize| if i == j { diagonal[i] } else { off[i.min(j) * q + i.max(j)] };
        let uu: Vec<Vec<f64>> = (0..q).map(|i| (0..q).map(|j| entry(i, j)).collect()).collect();
        let theta = Theta::new(&su, &uu).unwrap();
        let text = serde_json::to_string_pretty(&theta.to_file(None)).unwrap();
        let back = Theta::from_json_str(&text, "t.json").unwrap();
        for i in 0..n_s {
            for j in 0..q {
                assert_eq!(back.theta_su(i, j).to_bits(), theta.theta_su(i, j).to_bits(), "theta_su[{i}][{j}]");
            }
        }
        for i in 0..q {
            for j in 0..q {
                assert_eq!(back.theta_uu(i, j).to_bits(), theta.theta_uu(i, j).to_bits(), "theta_uu[{i}][{j}]");
            }
        }
    }

    #[test]
    fn json_errors_name_the_origin() {
        let err = Theta::from_json_str("{\"theta_su\": [[1.0]]}", "x.json").unwrap_err();
        let text = err.to_string();
        assert!(text.starts_with("x.json: not a theta file") && text.contains("theta_uu"), "{text}");
        let err = Theta::from_json_str("{\"theta_su\": [[1.0]], \"theta_uu\": [[0.5]]}", "y.json").unwrap_err();
        assert!(err.to_string().starts_with("y.json: theta_uu must satisfy"), "{err}");
    }

    #[test]
    fn the_largest_valid_theta_file_is_far_below_the_file_size_limit() {
        // The longest f64 text, in every entry of the largest θ, pretty-printed as the trainer does.
        let long = -1.234_567_890_123_456_7e-300;
        let su = vec![vec![long; MAX_DECISION]; MAX_FEATURES];
        let mut uu = vec![vec![long; MAX_DECISION]; MAX_DECISION];
        for (i, row) in uu.iter_mut().enumerate() {
            row[i] = 1e300;
        }
        let file = ThetaFile { theta_su: su, theta_uu: uu, version: Some(u64::MAX) };
        let text = serde_json::to_string_pretty(&file).unwrap();
        assert!((text.len() as u64) * 4 < MAX_THETA_FILE_BYTES, "{} bytes", text.len());
    }

    #[test]
    fn a_theta_file_above_the_size_limit_is_refused_unparsed_with_its_size_and_the_limit() {
        let dir = tempfile::tempdir().unwrap();
        // Ten million rows' worth of file, sparse: refused by its size alone.
        let path = dir.path().join("huge.json");
        std::fs::File::create(&path).unwrap().set_len(40_000_000).unwrap();
        let e = Theta::read_json_file(&path).unwrap_err();
        assert!(matches!(e, ThetaFileError::TooLarge { size: Some(40_000_000), limit: MAX_THETA_FILE_BYTES, .. }));
        let text = e.to_string();
        assert!(
            text.starts_with(&format!("{}: 40000000 bytes, more than the 1048576 bytes", path.display())),
            "{text}"
        );
        assert!(text.contains("MAX_THETA_FILE_BYTES"), "{text}");

        // A FIFO has no size: the bounded read refuses it all the same.
        let fifo = dir.path().join("pipe.json");
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        let writer = {
            let fifo = fifo.clone();
            std::thread::spawn(move || {
                use std::io::Write;
                let mut f = std::fs::OpenOptions::new().write(true).open(fifo).unwrap();
                // The reader stops at the limit; the broken pipe after it is expected.
                let _ = f.write_all(&vec![b' '; 2 * MAX_THETA_FILE_BYTES as usize]);
            })
        };
        let e = Theta::read_json_file(&fifo).unwrap_err();
        drop(writer.join());
        assert!(matches!(e, ThetaFileError::TooLarge { size: None, .. }), "{e}");
        assert!(e.to_string().contains("pipe.json: longer than the 1048576 bytes"), "{e}");
    }
}

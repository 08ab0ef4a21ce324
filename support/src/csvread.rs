//! The rules every CSV reader of mimic shares (the state files of `controller eval`, the data
//! and state files of `trainer fit` / `trainer expert`, the reference of `reference.kind =
//! "csv"`, the inputs of `plant_sim replay`), so that they accept the same files and report
//! problems the same way:
//!
//! - a UTF-8 byte order mark at the start is skipped;
//! - blank lines (empty or only spaces) are skipped, and line numbers still count them: the
//!   line of a record is the line its first field is on, 1-based, the header included;
//! - cells are trimmed of surrounding whitespace; `\r\n` line ends are fine;
//! - text from the file is echoed in messages by [`quote`]: at most [`QUOTED_CHARS`]
//!   characters, control characters escaped, a NUL byte named.

use std::io::Read;

/// A record's cells, as [`CsvLines::next_record`] fills them.
pub use csv::StringRecord;

/// How many characters of a cell or header [`quote`] echoes before it cuts.
pub const QUOTED_CHARS: usize = 40;

/// A problem the CSV reader itself found (text that is not UTF-8, an I/O error).
#[derive(Debug, thiserror::Error)]
#[error("line {line}: {message}")]
pub struct CsvReadError {
    /// The line where the reader was.
    pub line: u64,
    /// What went wrong.
    pub message: String,
}

/// Records with their true line numbers; see the module documentation.
pub struct CsvLines<R: Read> {
    reader: csv::Reader<std::io::Chain<R, &'static [u8]>>,
}

impl<R: Read> CsvLines<R> {
    /// A reader over `input` (no header handling: the header is the first record).
    pub fn new(input: R) -> CsvLines<R> {
        // Every record then ends with a `\n` that the reader has consumed when it returns the
        // record (with `\r\n` ends it stops at the `\r`, and the `\r` is trimmed as a space),
        // also the last one of a file without a line end, so the line after a record tells the
        // line the record is on.
        let reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .trim(csv::Trim::None)
            .terminator(csv::Terminator::Any(b'\n'))
            .from_reader(input.chain(&b"\n"[..]));
        CsvLines { reader }
    }

    /// The next record that is not blank, trimmed, and its line; `None` at the end.
    ///
    /// # Errors
    /// A [`CsvReadError`] with the line: text that is not UTF-8, or an I/O error.
    pub fn next_record(&mut self, record: &mut csv::StringRecord) -> Result<Option<u64>, CsvReadError> {
        loop {
            let start = self.reader.position().line();
            let more = match self.reader.read_record(record) {
                Ok(more) => more,
                // The bad record has been read: it ends on the line before the reader's.
                Err(e) => return Err(read_error(&e, self.reader.position().line().saturating_sub(1).max(start))),
            };
            if !more {
                return Ok(None);
            }
            // The csv crate's own position of a record is where it started looking, before
            // the blank lines it skipped: count back from the line after the record instead.
            let end = self.reader.position().line();
            let inner: u64 = record.iter().map(|f| f.bytes().filter(|&b| b == b'\n').count() as u64).sum();
            let line = end.saturating_sub(1 + inner).max(start);
            record.trim();
            if record.len() == 1 && record[0].is_empty() {
                continue;
            }
            return Ok(Some(line));
        }
    }
}

fn read_error(e: &csv::Error, line: u64) -> CsvReadError {
    let message = match e.kind() {
        csv::ErrorKind::Utf8 { err, .. } => format!("not valid UTF-8 text ({err})"),
        csv::ErrorKind::Io(io) => io.to_string(),
        _ => e.to_string(),
    };
    CsvReadError { line, message }
}

/// `text` for an error message, in backquotes: at most [`QUOTED_CHARS`] characters (then
/// `…` and the length in bytes), control characters escaped (`\0`, `\t`), and a note when a
/// NUL byte is in it, which is what a binary file read as text usually shows.
pub fn quote(text: &str) -> String {
    let mut out = String::from("`");
    let mut chars = text.chars();
    for c in chars.by_ref().take(QUOTED_CHARS) {
        if c == '\0' {
            out.push_str("\\0");
        } else if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out.push('`');
    if chars.next().is_some() {
        out.push_str(&format!("… ({} bytes)", text.len()));
    }
    if text.contains('\0') {
        out.push_str(" (with a NUL byte)");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lines(text: &[u8]) -> Vec<(u64, Vec<String>)> {
        let mut r = CsvLines::new(text);
        let mut rec = csv::StringRecord::new();
        let mut out = Vec::new();
        while let Some(line) = r.next_record(&mut rec).unwrap() {
            out.push((line, rec.iter().map(str::to_string).collect()));
        }
        out
    }

    #[test]
    fn records_after_blank_lines_have_the_line_they_are_on() {
        let got = lines(b"a,b\n1,2\n\n\n3,4\n   \n5,6");
        let want: Vec<(u64, Vec<String>)> = vec![
            (1, vec!["a".into(), "b".into()]),
            (2, vec!["1".into(), "2".into()]),
            (5, vec!["3".into(), "4".into()]),
            (7, vec!["5".into(), "6".into()]),
        ];
        assert_eq!(got, want);
        assert_eq!(lines(b"\n\na\r\n\r\n\r\n 1 , 2 \r\n").iter().map(|r| r.0).collect::<Vec<_>>(), [3, 6]);
        // A quoted cell over two lines: the record is on the line where it starts.
        assert_eq!(lines(b"a\n\n\"x\ny\"\n\n2\n").iter().map(|r| r.0).collect::<Vec<_>>(), [1, 3, 6]);
    }

    #[test]
    fn a_byte_order_mark_is_skipped() {
        assert_eq!(lines(b"\xef\xbb\xbft,r\n0,1\n")[0], (1, vec!["t".to_string(), "r".to_string()]));
        assert_eq!(lines(b"\xef\xbb\xbf\nt\n")[0].0, 2);
    }

    #[test]
    fn text_that_is_not_utf8_is_reported_with_its_line() {
        let mut r = CsvLines::new(&b"a\n1\n\n\xff\n"[..]);
        let mut rec = csv::StringRecord::new();
        r.next_record(&mut rec).unwrap();
        r.next_record(&mut rec).unwrap();
        let e = r.next_record(&mut rec).unwrap_err();
        assert!(e.message.starts_with("not valid UTF-8"), "{e}");
        assert_eq!(e.line, 4);
    }

    #[test]
    fn quoted_text_is_short_printable_and_names_a_nul_byte() {
        assert_eq!(quote("abc"), "`abc`");
        assert_eq!(quote(""), "``");
        assert_eq!(quote("\0"), "`\\0` (with a NUL byte)");
        assert_eq!(quote("1\t2"), "`1\\t2`");
        let huge = "7".repeat(50_000_000);
        assert_eq!(quote(&huge), format!("`{}`… (50000000 bytes)", "7".repeat(QUOTED_CHARS)));
        assert_eq!(quote(&"é".repeat(41)), format!("`{}`… (82 bytes)", "é".repeat(40)));
    }
}

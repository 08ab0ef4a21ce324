//! Property test of the state-file reader of `controller eval` (issue 7.4): thousands of random
//! byte strings and random mutations of a valid file (NaN/Inf, huge numbers, missing or extra
//! cells, broken quotes, invalid UTF-8) never panic, and each either parses into finite states of
//! the right width or gives an error naming the file and the line (and the column for a cell).

use controller::csv_io::{read_states_from, StateFileError};
use proptest::prelude::*;

const VALID: &str = "s0,s1,s2,s3,s4,s5\n0.1,0,0.2,-0.1,0,0.3\n1e-3, 2 ,3,4,5,6\n\n-1,-2,-3,-4,-5,-6\n";

const NASTY: &[&str] = &[
    "NaN", "nan", "inf", "-inf", "infinity", "1e400", "-1e400", "1e308", "", " ", "\"", "\"1\"", "\"1,2\"", ",", ",,",
    "x", "0x10", "1_000", "\r", "\n", "\u{feff}", "\u{0}", "s0", "s6", "1e-400",
];

#[derive(Debug, Clone)]
enum Edit {
    ReplaceCell { at: usize, token: &'static str },
    InsertByte { at: usize, byte: u8 },
    DeleteByte(usize),
    DuplicateLine(usize),
    Truncate(usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        4 => (any::<usize>(), proptest::sample::select(NASTY)).prop_map(|(at, token)| Edit::ReplaceCell { at, token }),
        2 => (any::<usize>(), any::<u8>()).prop_map(|(at, byte)| Edit::InsertByte { at, byte }),
        1 => any::<usize>().prop_map(Edit::DeleteByte),
        1 => any::<usize>().prop_map(Edit::DuplicateLine),
        1 => any::<usize>().prop_map(Edit::Truncate),
    ]
}

fn apply(edits: &[Edit]) -> Vec<u8> {
    let mut b = VALID.as_bytes().to_vec();
    for e in edits {
        let len = b.len().max(1);
        match *e {
            Edit::ReplaceCell { at, token } => {
                // The cell around byte `at`: between the separators on either side.
                let at = at % len;
                let is_sep = |c: u8| c == b',' || c == b'\n';
                let start = b[..at.min(b.len())].iter().rposition(|&c| is_sep(c)).map_or(0, |p| p + 1);
                let end = b[start..].iter().position(|&c| is_sep(c)).map_or(b.len(), |p| start + p);
                b.splice(start..end, token.bytes());
            }
            Edit::InsertByte { at, byte } => b.insert(at % (b.len() + 1), byte),
            Edit::DeleteByte(at) => {
                if !b.is_empty() {
                    b.remove(at % b.len());
                }
            }
            Edit::DuplicateLine(i) => {
                let text = String::from_utf8_lossy(&b).into_owned();
                let mut lines: Vec<&str> = text.lines().collect();
                if !lines.is_empty() {
                    let i = i % lines.len();
                    lines.insert(i, lines[i]);
                }
                b = (lines.join("\n") + "\n").into_bytes();
            }
            Edit::Truncate(n) => b.truncate(n % (b.len() + 1)),
        }
    }
    b
}

fn check(bytes: &[u8]) -> Result<(), TestCaseError> {
    match read_states_from(bytes, "s.csv", 6) {
        Ok(table) => {
            prop_assert!(!table.is_empty());
            for s in table.iter() {
                prop_assert_eq!(s.len(), 6);
                prop_assert!(s.iter().all(|x| x.is_finite()));
            }
        }
        Err(e) => {
            let text = e.to_string();
            prop_assert!(text.starts_with("s.csv: "), "{}", text);
            match &e {
                StateFileError::Empty { .. } => prop_assert!(text.contains("empty"), "{}", text),
                StateFileError::NoStates { .. } => prop_assert!(text.contains("line"), "{}", text),
                StateFileError::NotANumber { column, .. } | StateFileError::NonFinite { column, .. } => {
                    prop_assert!(text.contains("line ") && text.contains(column.as_str()), "{}", text)
                }
                _ => prop_assert!(text.contains("line "), "{}", text),
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_state_files_parse_or_name_the_line(edits in proptest::collection::vec(edit(), 1..5)) {
        check(&apply(&edits))?;
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        check(&bytes)?;
    }
}

//! Property test of the input-file reader of `plant_sim replay` (issue 7.4): thousands of random
//! texts and random mutations of a valid file never panic, and each either parses into finite
//! inputs of the plant's width or gives an error naming the file and the line.

use plant_sim::replay::{parse_inputs, ReplayError};
use proptest::prelude::*;

const VALID: &str = "u0,u1\n0.5,-1\n\n 2 , 3e-2\r\n-24,24\n";

const NASTY: &[&str] =
    &["NaN", "inf", "-inf", "1e400", "1e308", "", ",", "x", "u0", "u2", "\"1\"", "\r", "\u{feff}", "0,0,0", "--1"];

fn mutate() -> impl Strategy<Value = String> {
    proptest::collection::vec((any::<usize>(), proptest::sample::select(NASTY), 0u8..4), 1..5).prop_map(|edits| {
        let mut s = VALID.to_string();
        for (at, token, how) in edits {
            let mut at = at % (s.len() + 1);
            while !s.is_char_boundary(at) {
                at -= 1;
            }
            match how {
                0 => s.insert_str(at, token),
                1 => {
                    // Replace the field at `at` (up to the next separator).
                    let end = s[at..].find([',', '\n']).map_or(s.len(), |p| at + p);
                    s.replace_range(at..end, token);
                }
                2 => s.truncate(at),
                _ => {
                    let line = s[..at].lines().last().unwrap_or("").to_string();
                    s.insert_str(at, &format!("\n{line}\n"));
                }
            }
        }
        s
    })
}

fn check(text: &str, m: usize) -> Result<(), TestCaseError> {
    match parse_inputs(text, "u.csv", m) {
        Ok(inputs) => {
            for k in 0..inputs.len() {
                prop_assert_eq!(inputs.row(k).len(), m);
                prop_assert!(inputs.row(k).iter().all(|x| x.is_finite()));
            }
        }
        Err(e) => {
            let text = e.to_string();
            prop_assert!(matches!(e, ReplayError::Input { line, .. } if line >= 1), "{}", text);
            prop_assert!(text.starts_with("u.csv: line "), "{}", text);
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_input_files_parse_or_name_the_line(text in mutate(), m in 1usize..=3) {
        check(&text, m)?;
    }

    #[test]
    fn random_text_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300), m in 1usize..=3) {
        check(&String::from_utf8_lossy(&bytes), m)?;
    }
}

//! Property tests of every reader of outside data: the configuration parser and the reference
//! CSV reader (`model`), the θ JSON reader (`support`) and the shared-memory message validation
//! (`ipc`).
//!
//! Each property runs thousands of random inputs — random bytes and random mutations of valid
//! files or messages (NaN/Inf patterns, huge numbers, wrong dimensions, wrong type tags) — and
//! checks that nothing panics and that every input either parses into something usable or gives
//! an error that names the file and the line or field. The message properties compare
//! [`Message::validate`] with an independent statement of the rule (an oracle).

use ipc::{
    messages::expert_flags, messages::kind, messages::ActionMsg, messages::ExpertMsg, messages::InputDims,
    messages::Message, messages::MessageHeader, messages::SequenceTracker, messages::StateDims, messages::StateMsg,
    messages::ThetaDims, messages::ThetaMsg, messages::LAYOUT_VERSION, messages::MAX_OUTPUTS,
    messages::MAX_STATE_MAGNITUDE, messages::MAX_THETA_VERSION, messages::MESSAGE_MAGIC,
};
use learner::{limits::MAX_DECISION, limits::MAX_FEATURES, limits::MAX_INPUTS, limits::MAX_STATES};
use learner::{theta::Theta, theta::MAX_THETA_MAGNITUDE};
use model::reference::Reference;
use model::{config::Config, config::ConfigError, config::DEFAULT_CONFIG_TOML};
use proptest::prelude::*;
use std::time::Duration;
use support::theta_file::ThetaFileError;
use support::ThetaJson;

const CASES: u32 = 3000;

/// An LTI configuration that exercises the `[plant.lti]`, state-bound and fixed-safe-action paths.
const LTI_TOML: &str = r#"[plant]
kind = "lti"
sample_period = 0.1
u_min = [-1.0, -2.0]
u_max = [1.0, 2.0]
x0 = [0.0, 0.5]

[plant.lti]
A = [[0.0, 1.0], [-1.0, -0.1]]
B = [[0.0, 1.0], [1.0, 0.0]]
C = [[1.0, 0.0]]

[expert]
horizon = 20
q = [1.0, 1.0]
r = [1.0, 0.5]
x_min = [-5.0, -5.0]
x_max = [5.0, 5.0]

[run]
mode = "realtime"
rate_hz = 100.0
safe_action = "fixed"
safe_input = [0.0, 0.5]
"#;

const THETA_JSON: &str = r#"{"theta_su": [[0.5, 0.0], [0.1, 0.2], [2.0, -1.0]],
 "theta_uu": [[1.5, 0.1], [0.1, 2.0]], "version": 3}"#;

const REFERENCE_CSV: &str = "t,r\n0,0.1\n\n2.5, -0.3\n4,0\n10,1e3\n";

/// Values that break naive readers, as text for TOML, JSON and CSV.
const NASTY: &[&str] = &[
    "nan",
    "-nan",
    "NaN",
    "inf",
    "-inf",
    "infinity",
    "0",
    "-0.0",
    "-1",
    "1e308",
    "-1e308",
    "1e400",
    "1e-320",
    "1.7976931348623157e308",
    "18446744073709551615",
    "18446744073709551616",
    "-9223372036854775808",
    "4294967296",
    "\"\"",
    "\"x\"",
    "null",
    "true",
    "[]",
    "[nan]",
    "[inf, -inf]",
    "[1e300, -1e300]",
    "[[1.0]]",
    "[[]]",
    "{}",
    "[0.0, 0.0, 0.0]",
    "\"lti\"",
    "\"csv\"",
    "\"fixed\"",
    ",",
    "",
];

/// One edit of a text file.
#[derive(Debug, Clone)]
enum Edit {
    /// Replace the value of line `line` (after its `=`, or the whole line) by a token.
    Value { line: usize, token: String },
    /// Replace a number-looking token (the `index`-th) by a token.
    Number { index: usize, token: String },
    /// Delete a line.
    DeleteLine(usize),
    /// Duplicate a line.
    DuplicateLine(usize),
    /// Insert a character at a byte position.
    Insert { at: usize, c: char },
    /// Delete a byte range (snapped to character boundaries).
    Cut { at: usize, len: usize },
    /// Keep only a prefix.
    Truncate(usize),
}

fn token() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => proptest::sample::select(NASTY).prop_map(str::to_string),
        1 => any::<f64>().prop_map(|v| format!("{v:?}")),
        1 => any::<i64>().prop_map(|v| v.to_string()),
        1 => "[ -~]{0,12}",
    ]
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        4 => (any::<usize>(), token()).prop_map(|(line, token)| Edit::Value { line, token }),
        4 => (any::<usize>(), token()).prop_map(|(index, token)| Edit::Number { index, token }),
        1 => any::<usize>().prop_map(Edit::DeleteLine),
        1 => any::<usize>().prop_map(Edit::DuplicateLine),
        1 => (any::<usize>(), any::<char>()).prop_map(|(at, c)| Edit::Insert { at, c }),
        1 => (any::<usize>(), 0usize..16).prop_map(|(at, len)| Edit::Cut { at, len }),
        1 => any::<usize>().prop_map(Edit::Truncate),
    ]
}

fn floor_boundary(s: &str, mut i: usize) -> usize {
    i = i.min(s.len());
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// Byte ranges of number-looking tokens.
fn number_spans(s: &str) -> Vec<(usize, usize)> {
    let bytes = s.as_bytes();
    let mut spans = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i].is_ascii_digit() || (bytes[i] == b'-' && bytes.get(i + 1).is_some_and(u8::is_ascii_digit)) {
            let start = i;
            i += 1;
            while i < bytes.len() && (bytes[i].is_ascii_digit() || matches!(bytes[i], b'.' | b'e' | b'E' | b'+' | b'-'))
            {
                i += 1;
            }
            spans.push((start, i));
        } else {
            i += 1;
        }
    }
    spans
}

fn apply(text: &str, edits: &[Edit]) -> String {
    let mut s = text.to_string();
    for e in edits {
        match e {
            Edit::Value { line, token } => {
                let mut lines: Vec<String> = s.lines().map(str::to_string).collect();
                if lines.is_empty() {
                    continue;
                }
                let i = line % lines.len();
                lines[i] = match lines[i].split_once('=') {
                    Some((key, _)) => format!("{key}= {token}"),
                    None => token.clone(),
                };
                s = lines.join("\n") + "\n";
            }
            Edit::Number { index, token } => {
                let spans = number_spans(&s);
                if spans.is_empty() {
                    continue;
                }
                let (a, b) = spans[index % spans.len()];
                s.replace_range(a..b, token);
            }
            Edit::DeleteLine(i) | Edit::DuplicateLine(i) => {
                let mut lines: Vec<&str> = s.lines().collect();
                if lines.is_empty() {
                    continue;
                }
                let i = i % lines.len();
                if matches!(e, Edit::DeleteLine(_)) {
                    lines.remove(i);
                } else {
                    lines.insert(i, lines[i]);
                }
                s = lines.join("\n") + "\n";
            }
            Edit::Insert { at, c } => {
                let at = floor_boundary(&s, at % (s.len() + 1));
                s.insert(at, *c);
            }
            Edit::Cut { at, len } => {
                let a = floor_boundary(&s, at % (s.len() + 1));
                let b = floor_boundary(&s, a + len);
                s.replace_range(a..b, "");
            }
            Edit::Truncate(n) => {
                let n = floor_boundary(&s, n % (s.len() + 1));
                s.truncate(n);
            }
        }
    }
    s
}

fn mutated(seeds: &'static [&'static str]) -> impl Strategy<Value = String> {
    (proptest::sample::select(seeds), proptest::collection::vec(edit(), 1..4))
        .prop_map(|(seed, edits)| apply(seed, &edits))
}

fn random_text() -> impl Strategy<Value = String> {
    prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..400).prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
        "[ -~\n]{0,300}",
    ]
}

/// A configuration that validated must be usable by every process: nothing downstream panics.
fn use_config(c: &Config) {
    let model = model::plant::nominal_model(&c.plant).expect("a validated plant has a nominal model");
    assert_eq!(model.n(), c.plant.x0.len());
    assert_eq!(model.m(), c.plant.u_min.len());
    let reference = Reference::from_config(&c.reference).expect("a validated reference builds");
    assert!(reference.value(1.0).is_finite());
    let _ = Duration::from_secs_f64(c.run.lockstep_timeout);
    let _ = Duration::from_secs_f64(c.run.tick_period(c.plant.sample_period));
    model::constraints::ConstraintSpec::for_config(c, &model).expect("a validated configuration has constraints");
}

fn check_config_outcome(result: Result<Config, ConfigError>) {
    match result {
        Ok(c) => use_config(&c),
        Err(e) => {
            let text = e.to_string();
            assert!(text.starts_with("fuzz.toml: "), "error does not name the file: {text}");
            match &e {
                ConfigError::Invalid { field, message, .. } => {
                    assert!(!field.is_empty() && !message.is_empty(), "{text}");
                }
                ConfigError::Parse { message, .. } => assert!(!message.is_empty(), "{text}"),
                ConfigError::Io { .. } => panic!("no file is read here: {text}"),
                ConfigError::Flag { .. } => panic!("no flag is given here: {text}"),
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: CASES, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn config_mutations_parse_or_name_the_field(text in mutated(&[DEFAULT_CONFIG_TOML, LTI_TOML])) {
        check_config_outcome(Config::from_toml_str(&text, "fuzz.toml"));
    }

    #[test]
    fn config_random_text_never_panics(text in random_text()) {
        check_config_outcome(Config::from_toml_str(&text, "fuzz.toml"));
    }

    #[test]
    fn theta_json_parses_or_names_the_line_or_field(
        text in prop_oneof![3 => mutated(&[THETA_JSON]), 1 => random_text()]
    ) {
        match Theta::from_json_str(&text, "t.json") {
            Ok(theta) => {
                theta.validate().unwrap();
                prop_assert!(theta.n_s() >= 1 && theta.decision_dim() >= 1);
                prop_assert!(theta.theta_uu_min_eigenvalue() >= 1.0 - 1e-9);
            }
            Err(e) => {
                let text = e.to_string();
                prop_assert!(text.starts_with("t.json: "), "{}", text);
                match &e {
                    ThetaFileError::Parse { source, .. } => prop_assert!(source.line() >= 1, "{}", text),
                    ThetaFileError::Invalid { .. } => prop_assert!(
                        ["theta_su", "theta_uu", "n_s", "m ="].iter().any(|w| text.contains(w)),
                        "{}",
                        text
                    ),
                    ThetaFileError::Io { .. } | ThetaFileError::TooLarge { .. } => {
                        prop_assert!(false, "no file is read: {}", text)
                    }
                }
            }
        }
    }

    #[test]
    fn reference_csv_parses_or_names_the_line(
        text in prop_oneof![3 => mutated(&[REFERENCE_CSV]), 1 => random_text()],
        t in -1e6f64..1e6,
    ) {
        match Reference::from_csv_str(&text, "ref.csv") {
            Ok(r) => {
                prop_assert!(r.value(t).is_finite());
                let _ = r.value(f64::NAN);
            }
            Err(e) => {
                let text = e.to_string();
                prop_assert!(text.starts_with("ref.csv: "), "{}", text);
                prop_assert!(
                    text.contains("line ") || text.contains("empty file") || text.contains("no data rows"),
                    "{}",
                    text
                );
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// messages
// ---------------------------------------------------------------------------------------------

/// A message of type `T` with the given raw bytes (missing bytes zero). Sound: every payload is a
/// repr(C) struct of integers and floats, for which every bit pattern is a valid value.
fn from_bytes<T: Message>(zero: T, bytes: &[u8]) -> T {
    let mut msg = zero;
    let n = bytes.len().min(core::mem::size_of::<T>());
    // SAFETY: `msg` is a valid T of size_of::<T>() bytes; any bytes form a valid T (see above).
    unsafe { core::ptr::copy_nonoverlapping(bytes.as_ptr(), (&mut msg as *mut T).cast::<u8>(), n) };
    msg
}

/// Floats that break naive checks: NaNs with payloads and signs, infinities, huge, subnormal.
fn nasty_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(-f64::NAN),
        Just(f64::from_bits(0x7ff0_0000_0000_0001)),
        Just(f64::from_bits(0xfff8_dead_beef_0001)),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(f64::MAX),
        Just(f64::MIN),
        Just(MAX_STATE_MAGNITUDE),
        Just(-MAX_STATE_MAGNITUDE * (1.0 + f64::EPSILON)),
        Just(1e300),
        Just(f64::MIN_POSITIVE / 2.0),
        Just(-0.0),
        -10.0f64..10.0,
        any::<f64>(),
    ]
}

/// How a random message is made.
#[derive(Debug, Clone)]
struct Recipe {
    bytes: Vec<u8>,
    /// Write a valid header (magic, layout, kind, stamp) over the random bytes.
    fix_header: bool,
    /// Which header field to break afterwards (0..4 break one, others none).
    break_field: u8,
    /// Set the dimensions to the expected ones (else they stay random or are set to `dim`).
    fix_dims: bool,
    dim: u32,
    /// Make all used entries plain numbers first, then inject `nasty` at `at`.
    clean: bool,
    at: usize,
    nasty: Vec<f64>,
}

fn recipe(size: usize) -> impl Strategy<Value = Recipe> {
    (
        proptest::collection::vec(any::<u8>(), size..=size),
        any::<bool>(),
        0u8..8,
        any::<bool>(),
        prop_oneof![0u32..20, Just(u32::MAX), Just(1000), any::<u32>()],
        any::<bool>(),
        any::<usize>(),
        proptest::collection::vec(nasty_f64(), 0..3),
    )
        .prop_map(|(bytes, fix_header, break_field, fix_dims, dim, clean, at, nasty)| Recipe {
            bytes,
            fix_header,
            break_field,
            fix_dims,
            dim,
            clean,
            at,
            nasty,
        })
}

fn prepare_header(h: &mut MessageHeader, kind_code: u16, r: &Recipe) {
    if r.fix_header {
        h.magic = MESSAGE_MAGIC;
        h.layout_version = LAYOUT_VERSION;
        h.kind = kind_code;
        h.publish_ns = h.publish_ns.max(1);
        match r.break_field {
            0 => h.magic ^= 1,
            1 => h.layout_version = h.layout_version.wrapping_add(1),
            2 => {
                h.kind = [kind::STATE, kind::ACTION, kind::EXPERT, kind::THETA, kind::TELEMETRY, 0, 99]
                    [(kind_code as usize + 1) % 7]
            }
            3 => h.publish_ns = 0,
            _ => {}
        }
    }
}

/// The oracle's header rule.
fn header_ok(h: &MessageHeader, kind_code: u16) -> bool {
    h.magic == MESSAGE_MAGIC && h.layout_version == LAYOUT_VERSION && h.kind == kind_code && h.publish_ns != 0
}

/// Puts plain numbers in the used part of `values`, then the nasty ones from position `at`.
fn inject(values: &mut [&mut [f64]], r: &Recipe) {
    let total: usize = values.iter().map(|v| v.len()).sum();
    if r.clean {
        for v in values.iter_mut() {
            for (i, x) in v.iter_mut().enumerate() {
                *x = i as f64 * 0.25 - 1.0;
            }
        }
    }
    if total == 0 {
        return;
    }
    for (j, &value) in r.nasty.iter().enumerate() {
        let mut flat = (r.at.wrapping_add(j * 7)) % total;
        for v in values.iter_mut() {
            if flat < v.len() {
                v[flat] = value;
                break;
            }
            flat -= v.len();
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: CASES, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn state_validation_matches_the_rule(r in recipe(core::mem::size_of::<StateMsg>()), n in 1usize..=4, ny in 1usize..=2) {
        let dims = StateDims { n, ny };
        let mut msg = from_bytes(StateMsg::zeroed(), &r.bytes);
        prepare_header(&mut msg.header, kind::STATE, &r);
        if r.fix_dims {
            (msg.n, msg.ny) = (n as u32, ny as u32);
        } else if r.dim < 20 {
            msg.n = r.dim;
        }
        if r.clean {
            msg.sim_time = 0.5;
        }
        let (un, uny) = ((msg.n as usize).min(MAX_STATES), (msg.ny as usize).min(MAX_OUTPUTS));
        {
            let StateMsg { x, x_r, r: rr, y, .. } = &mut msg;
            inject(&mut [&mut x[..un], &mut x_r[..un], &mut rr[..uny], &mut y[..uny]], &r);
        }
        let result = msg.validate(&dims);
        let in_range = |v: &[f64]| v.iter().all(|x| x.is_finite() && x.abs() <= MAX_STATE_MAGNITUDE);
        let expected = header_ok(&msg.header, kind::STATE)
            && msg.n as usize == n
            && msg.ny as usize == ny
            && msg.sim_time.is_finite()
            && in_range(msg.x())
            && in_range(msg.x_r())
            && in_range(msg.r())
            && in_range(msg.y());
        prop_assert_eq!(result.is_ok(), expected, "{:?}", result);
        if let Err(e) = result {
            prop_assert!(!e.reason().is_empty());
            prop_assert!(e.to_string().starts_with("state"), "{}", e);
        }
        // Accessors never index past the capacity, whatever the lengths say.
        prop_assert!(msg.x().len() <= MAX_STATES && msg.y().len() <= MAX_OUTPUTS);
    }

    #[test]
    fn action_and_expert_validation_match_the_rule(r in recipe(core::mem::size_of::<ActionMsg>()), m in 1usize..=3) {
        let dims = InputDims { m };
        let mut msg = from_bytes(ActionMsg::zeroed(), &r.bytes);
        prepare_header(&mut msg.header, kind::ACTION, &r);
        if r.fix_dims {
            msg.m = m as u32;
        } else if r.dim < 20 {
            msg.m = r.dim;
        }
        let used = (msg.m as usize).min(MAX_INPUTS);
        inject(&mut [&mut msg.u[..used]], &r);
        let result = msg.validate(&dims);
        let expected = header_ok(&msg.header, kind::ACTION)
            && msg.m as usize == m
            && msg.theta_version <= MAX_THETA_VERSION
            && msg.u().iter().all(|x| x.is_finite());
        prop_assert_eq!(result.is_ok(), expected, "{:?}", result);
        if let Err(e) = result {
            prop_assert!(e.to_string().starts_with("action"), "{}", e);
        }

        // The same bytes as an expert message: flags gate the action.
        let mut ex = from_bytes(ExpertMsg::zeroed(), &r.bytes);
        prepare_header(&mut ex.header, kind::EXPERT, &r);
        if r.fix_dims {
            ex.m = m as u32;
            ex.flags &= expert_flags::ALL;
        }
        let used = (ex.m as usize).min(MAX_INPUTS);
        inject(&mut [&mut ex.u[..used]], &r);
        let result = ex.validate(&dims);
        let valid_action = ex.flags & expert_flags::ACTION_VALID != 0;
        let expected = header_ok(&ex.header, kind::EXPERT)
            && ex.flags & !expert_flags::ALL == 0
            && ex.theta_version <= MAX_THETA_VERSION
            && (!valid_action || (ex.m as usize == m && ex.u().iter().all(|x| x.is_finite())));
        prop_assert_eq!(result.is_ok(), expected, "{:?}", result);
    }

    #[test]
    fn theta_validation_matches_the_rule(
        r in recipe(core::mem::size_of::<ThetaMsg>()),
        n_s in 1usize..=6,
        m in 1usize..=2,
        diag in prop_oneof![Just(0.5), Just(1.0), 1.0f64..100.0, nasty_f64()],
    ) {
        let dims = ThetaDims { n_s, q: m };
        let mut msg = from_bytes(ThetaMsg::zeroed(), &r.bytes);
        prepare_header(&mut msg.header, kind::THETA, &r);
        if r.fix_dims {
            (msg.n_s, msg.q) = (n_s as u32, m as u32);
        } else if r.dim < 64 {
            msg.q = r.dim;
        }
        let (un_s, um) = ((msg.n_s as usize).min(MAX_FEATURES), (msg.q as usize).min(MAX_DECISION));
        if r.clean {
            for row in msg.theta_su.iter_mut().take(un_s) {
                row[..um].fill(0.3);
            }
            for (i, row) in msg.theta_uu.iter_mut().enumerate().take(um) {
                row[..um].fill(0.0);
                row[i] = diag;
            }
        }
        if !r.nasty.is_empty() && un_s > 0 && um > 0 {
            msg.theta_su[r.at % un_s][(r.at / 7) % um] = r.nasty[0];
        }
        let result = msg.validate(&dims);
        let finite = (0..un_s).all(|i| msg.theta_su[i][..um].iter().all(|x| x.is_finite()))
            && (0..um).all(|i| msg.theta_uu[i][..um].iter().all(|x| x.is_finite()));
        let expected = header_ok(&msg.header, kind::THETA)
            && msg.version() <= MAX_THETA_VERSION
            && msg.n_s as usize == n_s
            && msg.q as usize == m
            && finite;
        prop_assert_eq!(result.is_ok(), expected, "{:?}", result);
        // θ ∈ Θ is the second gate; it never panics, and what it accepts is valid.
        match msg.to_theta() {
            Ok(theta) => {
                theta.validate().unwrap();
                prop_assert!(expected || !header_ok(&msg.header, kind::THETA) || msg.n_s as usize != n_s
                    || msg.q as usize != m || msg.version() > MAX_THETA_VERSION);
            }
            Err(e) => prop_assert!(e.reason().starts_with("theta_"), "{}", e.reason()),
        }
        if r.fix_dims && r.clean && r.nasty.is_empty() {
            // A diagonal θ_uu = diag·I is in Θ exactly when 1 ≤ diag (within the tolerance) and
            // diag is within the bound on θ's entries.
            prop_assert_eq!(
                msg.to_theta().is_ok(),
                (1.0 - 1e-9..=MAX_THETA_MAGNITUDE).contains(&diag)
            );
        }
    }

    #[test]
    fn sequence_trackers_never_accept_a_step_back(
        events in proptest::collection::vec((0u64..3, 0u64..30), 1..60),
    ) {
        let mut strict = SequenceTracker::strict("theta");
        let mut loose = SequenceTracker::allowing_restarts("state");
        let mut last_strict: Option<u64> = None;
        let mut last_loose: Option<(u64, u64)> = None;
        for (session, sequence) in events {
            let header = MessageHeader { sequence, session, ..MessageHeader::new(kind::THETA) };
            if strict.observe(&header).is_ok() {
                // θ versions only go up, across sessions too.
                prop_assert!(!matches!(last_strict, Some(l) if sequence <= l));
                last_strict = Some(sequence);
            }
            if loose.observe(&header).is_ok() {
                if let Some((s, l)) = last_loose {
                    prop_assert!(s != session || sequence > l);
                }
                last_loose = Some((session, sequence));
            }
            prop_assert_eq!(strict.last(), last_strict);
        }
    }
}

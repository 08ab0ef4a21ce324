//! `plant_sim replay` end to end: the real binary, its output file and its error messages.

use std::path::Path;
use std::process::Command;

fn plant_sim(args: &[&str], dir: &Path) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_plant_sim")).args(args).current_dir(dir).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn replay_writes_one_row_per_sample_and_reads_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("u.csv"), "u0\n6.8\n6.8\n100\n").unwrap();
    let (ok, _, err) = plant_sim(&["replay", "--inputs", "u.csv", "--out", "x.csv"], dir.path());
    assert!(ok, "{err}");
    let text = std::fs::read_to_string(dir.path().join("x.csv")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "t,x0,x1,y0");
    assert_eq!(lines.len(), 5);
    assert_eq!(lines[1], "0,0,0,0");
    // Compare with the library: same numbers, bit for bit (saturation at 24 V included).
    let config = model::config::Config::default_config();
    let mut sim = plant_sim::Simulator::from_config(&config.plant, "default").unwrap();
    let log = testkit::CsvLog::read(&dir.path().join("x.csv"));
    for (k, u) in [6.8, 6.8, 100.0].iter().enumerate() {
        sim.step(&[*u]).unwrap();
        let f: Vec<f64> = log.rows[k + 1].iter().map(|s| s.parse().unwrap()).collect();
        assert_eq!(f[0], (k + 1) as f64 * 0.02);
        assert_eq!(&f[1..3], sim.state());
        assert_eq!(f[3], sim.state()[0]);
    }
    // --ts changes the sample period.
    let (ok, _, err) = plant_sim(&["replay", "--inputs", "u.csv", "--out", "x2.csv", "--ts", "0.5"], dir.path());
    assert!(ok, "{err}");
    let text = std::fs::read_to_string(dir.path().join("x2.csv")).unwrap();
    assert!(text.lines().nth(2).unwrap().starts_with("0.5,"), "{text}");
}

#[test]
fn replay_of_an_lti_plant_from_a_config_file() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("lti.toml"),
        "[plant]\nkind = \"lti\"\nsample_period = 1.0\nu_min = [-1.0, -1.0]\nu_max = [1.0, 1.0]\nx0 = [1.0]\n\
         [plant.lti]\ndiscrete = true\nA = [[0.5]]\nB = [[1.0, 2.0]]\nC = [[1.0], [3.0]]\n\
         [expert]\nq = [1.0]\nr = [1.0, 1.0]\n",
    )
    .unwrap();
    std::fs::write(dir.path().join("u.csv"), "u0,u1\n0.5,0.25\n").unwrap();
    let (ok, _, err) =
        plant_sim(&["replay", "--inputs", "u.csv", "--out", "x.csv", "--config", "lti.toml"], dir.path());
    assert!(ok, "{err}");
    let text = std::fs::read_to_string(dir.path().join("x.csv")).unwrap();
    assert_eq!(text, "t,x0,y0,y1\n0,1,1,3\n1,1.5,1.5,4.5\n");
}

#[test]
fn every_bad_input_fails_naming_file_line_and_field_and_keeps_the_old_output() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("x.csv"), "a good old result\n").unwrap();
    std::fs::write(d.join("bad_row.csv"), "u0\n1\n\n2,3\n").unwrap();
    std::fs::write(d.join("nan.csv"), "u0\n1\nNaN\n").unwrap();
    std::fs::write(d.join("text.csv"), "u0\n1\nabc\n").unwrap();
    std::fs::write(d.join("header.csv"), "u0,u1\n1,2\n").unwrap();
    std::fs::write(d.join("good.csv"), "u0\n1\n").unwrap();
    std::fs::write(d.join("bad.toml"), "[plant.helicopter]\njp = -1.0\n").unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["--inputs", "missing.csv"], "missing.csv: cannot read:"),
        (&["--inputs", "bad_row.csv"], "bad_row.csv: line 4: 2 fields, expected 1 (u0)"),
        (&["--inputs", "nan.csv"], "nan.csv: line 3: field u0: NaN is not finite"),
        (&["--inputs", "text.csv"], "text.csv: line 3: field u0: `abc` is not a number"),
        (&["--inputs", "header.csv"], "header.csv: line 1: header `u0,u1` has 2 columns but the plant has 1 input"),
        (&["--inputs", "good.csv", "--ts", "-1"], "--ts: -1 is not a positive number of seconds"),
        (&["--inputs", "good.csv", "--ts", "nan"], "--ts: NaN is not a positive number of seconds"),
        (&["--inputs", "good.csv", "--config", "bad.toml"], "bad.toml: plant.helicopter.jp: -1 kg m² is not positive"),
        (&["--inputs", "good.csv", "--config", "nope.toml"], "nope.toml:"),
    ];
    for (args, want) in cases {
        let mut full = vec!["replay", "--out", "x.csv"];
        full.extend_from_slice(args);
        let (ok, _, err) = plant_sim(&full, d);
        assert!(!ok, "{args:?} succeeded");
        assert!(err.contains(want), "{args:?}: stderr {err:?}, want {want:?}");
        assert_eq!(std::fs::read_to_string(d.join("x.csv")).unwrap(), "a good old result\n", "{args:?}");
    }
    // An output directory that does not exist: named, non-zero.
    let (ok, _, err) = plant_sim(&["replay", "--inputs", "good.csv", "--out", "no/such/dir/x.csv"], d);
    assert!(!ok && err.contains("no/such/dir/x.csv: cannot write"), "{err}");
    // No temporary files left behind.
    let leftovers: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

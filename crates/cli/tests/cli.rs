//! End-to-end tests of `smg data …` through the real binary.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Output};

use smg_data::Dataset;

fn smg(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smg"))
        .args(args)
        .output()
        .expect("run smg")
}

fn ok(args: &[&str]) -> String {
    let out = smg(args);
    assert!(
        out.status.success(),
        "smg {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn springs_import_inspect_export_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&[
        "data",
        "springs",
        "--train",
        "6",
        "--valid",
        "3",
        "--test",
        "2",
        "--length",
        "1000",
        "--length-test",
        "1500",
        "--seed",
        "5",
        "--format",
        "both",
        "--quiet",
        "--out",
        s(d),
    ]);
    for f in [
        "loc_train_springs5.npy",
        "vel_valid_springs5.npy",
        "edges_test_springs5.npy",
    ] {
        assert!(d.join(f).exists(), "{f} missing");
    }
    let native = Dataset::load(&d.join("train_springs5.smg")).unwrap();
    assert_eq!(native.dims().frames, 9);
    assert!(native.normalisation().is_some());
    let test = Dataset::load(&d.join("test_springs5.smg")).unwrap();
    assert_eq!(test.dims().frames, 14);
    assert_eq!(test.normalisation(), native.normalisation());

    // Import the .npy files: same values as the native file.
    let imported = d.join("imported.smg");
    ok(&[
        "data",
        "import-npy",
        "--dir",
        s(d),
        "--split",
        "train",
        "--suffix",
        "_springs5",
        "--vel",
        "velocities",
        "--fit-normalisation",
        "--out",
        s(&imported),
    ]);
    let back = Dataset::load(&imported).unwrap();
    assert_eq!(back.state(), native.state());
    assert_eq!(back.edges(), native.edges());
    assert_eq!(back.normalisation(), native.normalisation());

    let report = ok(&["data", "inspect", s(&imported)]);
    assert!(
        report.contains("6 samples × 9 frames × 5 nodes"),
        "{report}"
    );
    assert!(report.contains("symmetric: yes"), "{report}");
    assert!(report.contains("velocity"), "{report}");
    let npy_report = ok(&[
        "data",
        "inspect",
        "--npy-dir",
        s(d),
        "--split",
        "valid",
        "--suffix",
        "_springs5",
    ]);
    assert!(
        npy_report.contains("3 samples × 9 frames × 5 nodes"),
        "{npy_report}"
    );

    // Export again (float32) and re-import: identical state.
    let out = d.join("again");
    ok(&[
        "data",
        "export-npy",
        s(&imported),
        "--dir",
        s(&out),
        "--split",
        "train",
        "--dtype",
        "f32",
    ]);
    let again = d.join("again.smg");
    ok(&[
        "data",
        "import-npy",
        "--dir",
        s(&out),
        "--split",
        "train",
        "--vel",
        "velocities",
        "--normalisation-from",
        s(&imported),
        "--out",
        s(&again),
    ]);
    assert_eq!(Dataset::load(&again).unwrap(), back);
    // Without --split the files are named after the input: a test set stays a test set.
    let named = d.join("named");
    let printed = ok(&[
        "data",
        "export-npy",
        s(&d.join("test_springs5.smg")),
        "--dir",
        s(&named),
    ]);
    assert!(named.join("loc_test_springs5.npy").is_file(), "{printed}");
    assert!(named.join("edges_test_springs5.npy").is_file(), "{printed}");
    assert!(!named.join("loc_train.npy").exists(), "{printed}");
}

#[test]
fn errors_are_clear_and_do_not_panic() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Missing files.
    let out = smg(&[
        "data",
        "import-npy",
        "--dir",
        s(d),
        "--vel",
        "actions",
        "--out",
        "x.smg",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("loc_train.npy"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // .smg springs files without a training split to fit their normalisation on.
    let sp = d.join("sp0");
    let out = smg(&[
        "data",
        "springs",
        "--train",
        "0",
        "--format",
        "smg",
        "--out",
        s(&sp),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--train 0"));
    assert!(!sp.exists());
    // A corrupted native file.
    let bad = d.join("bad.smg");
    std::fs::write(&bad, b"SMGDATA\0\x01\0\0\0 truncated").unwrap();
    let out = smg(&["data", "inspect", s(&bad)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("truncated") && err.contains("bad.smg"),
        "{err}"
    );
    // Bad arguments.
    let out = smg(&[
        "data",
        "springs",
        "--length",
        "100",
        "--quiet",
        "--out",
        s(d),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("length"), "{err}");
}

/// An output that is one of the command's inputs (under another name, too) is refused and
/// the input is left as it was: `simulate --config h.json --out h.json` replaced the
/// description with a data set, `import-npy --out` its own loc file or normalisation source.
#[test]
fn an_output_that_would_replace_an_input_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let hand = d.join("h.json");
    std::fs::write(
        &hand,
        r#"{"samples": 2, "suite": {"timing": {"frames": 12}}}"#,
    )
    .unwrap();
    let same_hand = d.join(".").join("h.json");
    let data = d.join("t.smg");
    ok(&["simulate", "--config", s(&hand), "--out", s(&data)]);
    // inspect shows the simulator's time base and solver health from the metadata
    let report = ok(&["data", "inspect", s(&data)]);
    assert!(report.contains("frame period [s] {0.02: 2}"), "{report}");
    assert!(report.contains("solver fallbacks 0"), "{report}");
    ok(&["data", "export-npy", s(&data), "--dir", s(d)]);
    let svg = d.join("t.svg");
    std::fs::copy(&data, &svg).unwrap();
    let import = |out: &Path, extra: &[&str]| {
        let mut v = vec![
            "data",
            "import-npy",
            "--dir",
            s(d),
            "--split",
            "t",
            "--vel",
            "actions",
            "--out",
            s(out),
        ];
        v.extend_from_slice(extra);
        smg(&v)
    };
    let norm = d.join("imported.smg");
    let made = import(&norm, &["--fit-normalisation"]);
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let before: Vec<Vec<u8>> = [&hand, &svg, &d.join("loc_t.npy"), &norm]
        .iter()
        .map(|p| std::fs::read(p).unwrap())
        .collect();
    let outs = [
        smg(&["simulate", "--config", s(&hand), "--out", s(&same_hand)]),
        smg(&["simulate", "--plot", "--input", s(&svg), "--out", s(&svg)]),
        import(&d.join("loc_t.npy"), &[]),
        import(&norm, &["--normalisation-from", s(&norm)]),
    ];
    for (out, flag) in outs
        .iter()
        .zip(["--config", "--input", "loc file", "--normalisation-from"])
    {
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{flag}: {err}");
        assert!(
            err.contains(flag) && err.contains("the output would replace"),
            "{flag}: {err}"
        );
    }
    let after: Vec<Vec<u8>> = [&hand, &svg, &d.join("loc_t.npy"), &norm]
        .iter()
        .map(|p| std::fs::read(p).unwrap())
        .collect();
    assert!(before == after, "an input was changed");
    // Options of the .npy form given for a .smg file were silently ignored; a state split
    // was named as an internal field with a range that included its bound.
    let out = smg(&["data", "inspect", "--split", "valid", s(&data)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--npy-dir only"),
        "{err}"
    );
    for k in ["0", "3"] {
        let out = smg(&[
            "data",
            "export-npy",
            s(&data),
            "--dir",
            s(&d.join("split")),
            "--vel",
            "state",
            "--state-split",
            k,
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(&format!("--state-split {k}: expected 1 to 2")),
            "{err}"
        );
    }
    // --sample without --input is a Trainset index: named as the flag, with the bound
    let out = smg(&[
        "simulate",
        "--plot",
        "--sample",
        "300",
        "--out",
        s(&d.join("x.svg")),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--sample 300") && err.contains("below 300"),
        "{err}"
    );
}

#[test]
fn a_closed_output_pipe_ends_the_output_without_a_panic() {
    // `smg data inspect --per-sample … | head -c 100`: the report (≈ 140 KiB, more than a
    // pipe holds) meets a closed pipe; print! panicked there with exit status 101.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&[
        "data",
        "springs",
        "--train",
        "4000",
        "--valid",
        "1",
        "--test",
        "1",
        "--length",
        "200",
        "--length-test",
        "200",
        "--format",
        "smg",
        "--quiet",
        "--out",
        s(d),
    ]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_smg"))
        .args([
            "data",
            "inspect",
            "--per-sample",
            s(&d.join("train_springs5.smg")),
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut head = [0u8; 100];
    std::io::Read::read_exact(child.stdout.as_mut().unwrap(), &mut head).unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{:?}: {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(String::from_utf8_lossy(&head).starts_with("file"));
}

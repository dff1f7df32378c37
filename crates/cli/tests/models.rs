//! End-to-end tests of `smg train | evaluate | infer-graph | predict` through the real binary.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::path::Path;
use std::process::{Command, Output};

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
fn train_evaluate_infer_predict_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (train, valid) = (d.join("train.smg"), d.join("valid.smg"));
    smg_experiments::synthetic::hand_like(8, 40, 0)
        .unwrap()
        .save(&train)
        .unwrap();
    smg_experiments::synthetic::hand_like(4, 40, 5)
        .unwrap()
        .save(&valid)
        .unwrap();
    let small = [
        "--context",
        "10",
        "--encoder-frames",
        "10",
        "--stride",
        "10",
        "--hidden",
        "8",
        "--epochs",
        "2",
        "--batch-size",
        "8",
    ];
    let lin = d.join("lin");
    let mut args = vec![
        "train",
        "--model",
        "linear",
        "--train",
        s(&train),
        "--valid",
        s(&valid),
    ];
    args.extend(small);
    args.extend(["--out", s(&lin)]);
    ok(&args);
    let json: serde_json::Value = serde_json::from_str(&ok(&[
        "evaluate",
        "--checkpoint",
        s(&lin),
        "--data",
        s(&valid),
        "--horizon",
        "10",
        "--json",
    ]))
    .unwrap();
    assert!(json["mse"]["mse_10"].as_f64().unwrap() >= 0.0);
    assert!(json.get("edge_f1").is_none());

    let nri = d.join("nri");
    let mut args = vec![
        "train",
        "--model",
        "nri-rnn",
        "--supervised",
        "--train",
        s(&train),
        "--valid",
        s(&valid),
    ];
    args.extend(small);
    args.extend(["--out", s(&nri)]);
    ok(&args);
    let json: serde_json::Value = serde_json::from_str(&ok(&[
        "evaluate",
        "--checkpoint",
        s(&nri),
        "--data",
        s(&valid),
        "--json",
    ]))
    .unwrap();
    for k in [
        "edge_accuracy",
        "edge_f1",
        "edge_accuracy_perm",
        "edge_f1_perm",
    ] {
        assert!(json[k].is_number(), "{k}: {json}");
    }
    let g: serde_json::Value = serde_json::from_str(&ok(&[
        "infer-graph",
        "--checkpoint",
        s(&nri),
        "--data",
        s(&valid),
        "--sample",
        "1",
        "--json",
    ]))
    .unwrap();
    assert_eq!(g["types"].as_array().unwrap().len(), 132);
    let p: serde_json::Value = serde_json::from_str(&ok(&[
        "predict",
        "--checkpoint",
        s(&nri),
        "--data",
        s(&valid),
        "--horizon",
        "5",
        "--json",
    ]))
    .unwrap();
    assert_eq!(p["prediction"].as_array().unwrap().len(), 5);
    assert_eq!(p["first_predicted_frame"], 10);

    // Bad input: a clear error naming the flag, not a panic.
    let out = smg(&["evaluate", "--checkpoint", s(d), "--data", s(&valid)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("smg-model.json"));
    let out = smg(&["infer-graph", "--checkpoint", s(&lin), "--data", s(&valid)]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("graph-inferring"));
    let out = smg(&[
        "predict",
        "--checkpoint",
        s(&nri),
        "--data",
        s(&valid),
        "--sample",
        "99",
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--sample"));
}

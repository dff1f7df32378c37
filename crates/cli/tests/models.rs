//! End-to-end tests of `smg train | evaluate | infer-graph | predict` through the real binary.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::path::{Path, PathBuf};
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

/// Hand-like training and validation files of `train` and `valid` samples of `frames`
/// frames in `d`.
fn hand_sets(d: &Path, train: usize, valid: usize, frames: usize) -> (PathBuf, PathBuf) {
    let paths = (d.join("train.smg"), d.join("valid.smg"));
    for (path, samples, seed) in [(&paths.0, train, 0), (&paths.1, valid, 5)] {
        smg_experiments::synthetic::hand_like(samples, frames, seed)
            .unwrap()
            .save(path)
            .unwrap();
    }
    paths
}

#[test]
fn train_evaluate_infer_predict_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (train, valid) = hand_sets(d, 8, 4, 40);
    let small = [
        "--context",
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
    // The training-loop flags do not apply to LINEAR's least squares: refused when given
    // (they were silently ignored), named with what to do instead.
    let mut with_loop = args.clone();
    with_loop.extend(small);
    with_loop.extend(["--out", s(&lin)]);
    let e = fails(&with_loop);
    assert!(
        e.contains("--hidden, --epochs, --batch-size do not apply to --model linear")
            && e.contains("--config"),
        "{e}"
    );
    assert!(!lin.exists(), "nothing written");
    args.extend(&small[..4]);
    args.extend(["--out", s(&lin)]);
    ok(&args);
    // hold-last fits nothing: --stride (read by LINEAR) is refused there too.
    let e = fails(&[
        "train",
        "--model",
        "hold-last",
        "--train",
        s(&train),
        "--valid",
        s(&valid),
        "--stride",
        "10",
        "--out",
        s(&d.join("hold")),
    ]);
    assert!(
        e.contains("--stride does not apply to --model hold-last"),
        "{e}"
    );
    // A sample without its last finger: the prediction and the truth hold zeros there (the
    // de-normalisation turned the absent node's 0 into the middle of the range, and the
    // model's bias, both printed as plausible coordinates).
    // (Shifted by 100 mm: the synthetic hand is centred, so the middle of its range is 0.)
    let shifted = |from: &Path, to: &Path, mask: bool| {
        let mut parts = smg_data::Dataset::load(from).unwrap().into_parts();
        parts.state.iter_mut().for_each(|v| *v += 100.0);
        let ds = smg_data::Dataset::from_parts(parts).unwrap();
        let ds = if mask {
            ds.mask_nodes(&[9, 10, 11]).unwrap()
        } else {
            ds
        };
        ds.save(to).unwrap();
    };
    let (train_far, masked) = (d.join("train-far.smg"), d.join("masked.smg"));
    shifted(&train, &train_far, false);
    shifted(&valid, &masked, true);
    let lin_far = d.join("lin-far");
    ok(&[
        "train",
        "--model",
        "linear",
        "--train",
        s(&train_far),
        "--valid",
        s(&masked),
        "--context",
        "10",
        "--stride",
        "10",
        "--out",
        s(&lin_far),
    ]);
    let p: serde_json::Value = serde_json::from_str(&ok(&[
        "predict",
        "--checkpoint",
        s(&lin_far),
        "--data",
        s(&masked),
        "--horizon",
        "3",
        "--json",
    ]))
    .unwrap();
    assert_eq!(p["present"][9], false, "{p}");
    assert_eq!(p["present"][8], true, "{p}");
    for key in ["prediction", "truth"] {
        for step in p[key].as_array().unwrap() {
            let nodes = step.as_array().unwrap();
            for (n, node) in nodes.iter().enumerate().skip(9) {
                assert!(
                    node.as_array().unwrap().iter().all(|v| v == 0.0),
                    "{key} {n}: {p}"
                );
            }
            assert!(nodes[8].as_array().unwrap().iter().any(|v| v != 0.0));
        }
    }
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
    // A real error (0 would mean the targets leaked into the input), consistent with the
    // per-step and cumulative curves of the same JSON.
    let mse_10 = json["mse"]["mse_10"].as_f64().unwrap();
    assert!(mse_10 > 0.0 && mse_10.is_finite(), "{json}");
    let curve = |name: &str, k: usize| json[name][k].as_f64().unwrap();
    assert!(
        (curve("mse_k", 9) - mse_10).abs() <= 1e-12 * mse_10,
        "{json}"
    );
    // per_step is each step's own error e_t (it was the MSE_k curve under that name)
    let first_10: f64 = (0..10).map(|k| curve("per_step", k)).sum::<f64>() / 10.0;
    assert!((first_10 - mse_10).abs() <= 1e-12 * mse_10, "{json}");
    assert!(
        (curve("per_step", 9) - curve("mse_k", 9)).abs() > 1e-12 * mse_10,
        "{json}"
    );
    assert!(
        (curve("cumulative", 9) / 10.0 - mse_10).abs() <= 1e-12 * mse_10,
        "{json}"
    );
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
        "edge_accuracy_sample_mean",
        "edge_f1_sample_mean",
    ] {
        assert!(json[k].is_number(), "{k}: {json}");
        let v = json[k].as_f64().unwrap_or(-1.0);
        assert!((0.0..=1.0).contains(&v), "{k}: {json}");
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
    // the diagonal has no type (a 0 read as "no edge inferred"); every node is present here
    assert!(
        g["matrix"][0][0].is_null() && g["matrix"][0][1].is_u64(),
        "{g}"
    );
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
    assert_eq!(p["present"].as_array().unwrap().len(), 12, "{p}");
    let csv = ok(&[
        "predict",
        "--checkpoint",
        s(&nri),
        "--data",
        s(&valid),
        "--horizon",
        "2",
    ]);
    let mut lines = csv.lines();
    assert!(
        lines
            .next()
            .unwrap()
            .starts_with("step,frame,node,present,pred_0")
    );
    assert!(lines.next().unwrap().starts_with("1,10,0,1,"), "{csv}");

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
    // --out onto the data set or into the model: refused, both left as they were.
    let before = std::fs::read(&valid).unwrap();
    let record = nri.join("smg-model.json");
    // (a new file inside the model directory too: the check missed files not there yet)
    let new_inside = nri.join(".").join("new.csv");
    for target in [&valid, &record, &new_inside] {
        let e = fails(&[
            "predict",
            "--checkpoint",
            s(&nri),
            "--data",
            s(&valid),
            "--out",
            s(target),
        ]);
        assert!(e.contains("--out"), "{e}");
    }
    assert_eq!(std::fs::read(&valid).unwrap(), before);
    assert!(!nri.join("new.csv").exists());
    // Samples no longer than the context: the data is named, not "--horizon at most 0".
    let short = d.join("short.smg");
    smg_experiments::synthetic::hand_like(2, 10, 3)
        .unwrap()
        .save(&short)
        .unwrap();
    for cmd in ["evaluate", "predict"] {
        let e = fails(&[cmd, "--checkpoint", s(&nri), "--data", s(&short)]);
        assert!(
            e.contains("--data") && e.contains("at least 11 frames"),
            "{e}"
        );
    }
    // A data set without samples: said so (not "expected 0 ..= 0" or a sample "below 0").
    let empty = d.join("empty.smg");
    smg_experiments::synthetic::hand_like(0, 40, 3)
        .unwrap()
        .save(&empty)
        .unwrap();
    for cmd in ["evaluate", "predict", "infer-graph"] {
        let e = fails(&[cmd, "--checkpoint", s(&nri), "--data", s(&empty)]);
        assert!(e.contains("has no samples"), "{cmd}: {e}");
    }
    assert!(smg_data::Dataset::load(&valid).is_ok());
    ok(&["evaluate", "--checkpoint", s(&nri), "--data", s(&valid)]);
}

/// The stderr of a failing `smg` run (asserting that it fails).
fn fails(args: &[&str]) -> String {
    let out = smg(args);
    assert!(!out.status.success(), "smg {args:?} succeeded");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!err.contains("panicked"), "{err}");
    err
}

#[test]
fn options_are_checked_by_name_and_a_resumed_training_must_match() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (train, valid) = hand_sets(d, 6, 3, 30);
    let lin = d.join("lin");
    let base = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = [
            "train",
            "--model",
            "linear",
            "--train",
            s(&train),
            "--valid",
            s(&valid),
            "--out",
            s(&lin),
        ]
        .iter()
        .map(|x| x.to_string())
        .collect();
        v.extend(extra.iter().map(|x| x.to_string()));
        v
    };
    let run = |extra: &[&str]| {
        let v = base(extra);
        let args: Vec<&str> = v.iter().map(String::as_str).collect();
        smg(&args)
    };
    let err = |extra: &[&str]| {
        let v = base(extra);
        let args: Vec<&str> = v.iter().map(String::as_str).collect();
        fails(&args)
    };
    // LINEAR reads 5 frames: a shorter context would train a model no window can feed.
    assert!(err(&["--context", "3"]).contains("--context 3"));
    // Samples of 30 frames cannot hold the default 50 context frames.
    let e = err(&[]);
    assert!(
        e.contains("--context 50") && e.contains("at most 20"),
        "{e}"
    );
    // With --prediction-steps alone too long, no --context can help: the message says so.
    let e = err(&["--context", "10", "--prediction-steps", "30"]);
    assert!(
        e.contains("--prediction-steps alone") && e.contains("at most 29"),
        "{e}"
    );
    assert!(err(&["--context", "10", "--lr", "nan"]).contains("--lr NaN"));
    assert!(err(&["--context", "10", "--epochs", "0"]).contains("--epochs 0"));
    // The encoder option is the NRI models'; its default (50) no longer refuses a short
    // context of a model without an encoder.
    let e = err(&["--context", "10", "--encoder-frames", "5"]);
    assert!(e.contains("nri-mlp and nri-rnn only"), "{e}");
    // --edge-types and --supervised are refused when given, also at their default values.
    let e = err(&["--context", "10", "--edge-types", "2"]);
    assert!(
        e.contains("--edge-types applies to nri-mlp and nri-rnn only"),
        "{e}"
    );
    let e = err(&["--context", "10", "--supervised", "--edge-types", "3"]);
    assert!(e.contains("--supervised and --edge-types apply"), "{e}");
    assert!(
        !lin.exists(),
        "a refused training must leave nothing behind"
    );
    // A misspelt --config field is refused, naming it (serde alone would drop it).
    let cfg = d.join("typo.json");
    std::fs::write(&cfg, r#"{"input": {"state_frams": 3}}"#).unwrap();
    let e = err(&["--context", "10", "--config", s(&cfg)]);
    assert!(e.contains("input.state_frams"), "{e}");
    // A --config of the wrong shape is refused naming --config, and leaves nothing behind
    // (neither the request file, nor the model directory, nor --out's new parents).
    let shape = d.join("shape.json");
    std::fs::write(&shape, r#"{"ridges": "none"}"#).unwrap();
    let deep = d.join("new").join("parent").join("lin");
    let mut v = base(&["--context", "10", "--config", s(&shape)]);
    let at = v.iter().position(|x| x == "--out").unwrap();
    v[at + 1] = s(&deep).to_string();
    let e = fails(&v.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(e.contains("--config") && e.contains("shape.json"), "{e}");
    assert!(
        !lin.exists() && !d.join("new").exists(),
        "a refused training must leave nothing behind"
    );
    let hand = d.join("hand.json");
    std::fs::write(&hand, r#"{"sampels": 2}"#).unwrap();
    let e = fails(&[
        "simulate",
        "--config",
        s(&hand),
        "--out",
        s(&d.join("hand.smg")),
    ]);
    assert!(e.contains("sampels"), "{e}");
    assert!(run(&["--context", "10"]).status.success());
    // The same command again: the finished training is reused.
    assert!(run(&["--context", "10"]).status.success());
    // Other settings into the same directory: refused, naming what differs.
    let e = err(&["--context", "10", "--prediction-steps", "5"]);
    assert!(e.contains("prediction_steps: 10 → 5"), "{e}");
    let e = err(&["--context", "10", "--stride", "1"]);
    assert!(e.contains("stride: 5 → 1"), "{e}");

    let nri = |k: &'static str| {
        fails(&[
            "train",
            "--model",
            "nri-rnn",
            "--edge-types",
            k,
            "--train",
            s(&train),
            "--valid",
            s(&valid),
            "--context",
            "10",
            "--encoder-frames",
            "10",
            "--out",
            s(&d.join("nri")),
        ])
    };
    assert!(nri("9").contains("--edge-types 9"));
    assert!(nri("1").contains("--edge-types 1"));

    let eval = |extra: &[&str]| {
        let mut a = vec!["evaluate", "--checkpoint", s(&lin), "--data", s(&valid)];
        a.extend(extra);
        a.iter().map(|x| x.to_string()).collect::<Vec<_>>()
    };
    let call = |v: Vec<String>| {
        let args: Vec<&str> = v.iter().map(String::as_str).collect();
        smg(&args)
    };
    let out = call(eval(&["--horizon", "0"]));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--horizon 0"));
    let out = call(eval(&["--horizon", "25"]));
    let e = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        e.contains("--horizon 25") && e.contains("at most 20"),
        "{e}"
    );
    let out = call(eval(&["--json"]));
    assert!(out.status.success());
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // One quantity in mm: the original-units MSE is in mm².
    assert!(json["mse_mm2"].as_f64().is_some(), "{json}");
    assert_eq!(json["mse_mm2"], json["mse_original_units"]);
    assert_eq!(json["original_unit"], "mm²");

    let e = fails(&[
        "predict",
        "--checkpoint",
        s(&lin),
        "--data",
        s(&valid),
        "--start",
        "18446744073709551615",
        "--horizon",
        "1",
    ]);
    assert!(
        e.contains("--start 18446744073709551615") && e.contains("at most 19"),
        "{e}"
    );
}

#[test]
fn two_type_models_score_any_non_zero_edge_type_as_an_edge() {
    // Edge types 2 in the data: a K = 2 model trains on them as edges; its evaluation on the
    // same file used to refuse them ("label 2 is not below num_types = 2").
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut parts = smg_experiments::synthetic::hand_like(6, 30, 0)
        .unwrap()
        .into_parts();
    for e in parts.edges.as_mut().unwrap() {
        *e *= 2;
    }
    let data = d.join("typed.smg");
    smg_data::Dataset::from_parts(parts)
        .unwrap()
        .save(&data)
        .unwrap();
    let m = d.join("sup");
    ok(&[
        "train",
        "--model",
        "nri-rnn",
        "--supervised",
        "--edge-types",
        "2",
        "--train",
        s(&data),
        "--valid",
        s(&data),
        "--context",
        "10",
        "--encoder-frames",
        "10",
        "--prediction-steps",
        "5",
        "--epochs",
        "1",
        "--hidden",
        "8",
        "--out",
        s(&m),
    ]);
    let json: serde_json::Value = serde_json::from_str(&ok(&[
        "evaluate",
        "--checkpoint",
        s(&m),
        "--data",
        s(&data),
        "--horizon",
        "5",
        "--json",
    ]))
    .unwrap();
    let acc = json["edge_accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&acc), "{json}");
}

/// Under an address-space limit a width that passes `MAX_STORE_ELEMENTS` but not the memory
/// given is an error naming the parameter, not a failed allocation inside faer (a panic).
#[cfg(target_os = "linux")]
#[test]
fn a_model_the_memory_cannot_hold_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (train, valid) = hand_sets(d, 4, 2, 30);
    let script = format!(
        "ulimit -v 2000000 && exec '{}' train --model mlp --train '{}' --valid '{}' --context 10 \
         --hidden 30000 --epochs 1 --out '{}'",
        env!("CARGO_BIN_EXE_smg"),
        train.display(),
        valid.display(),
        d.join("big").display()
    );
    let out = Command::new("sh").arg("-c").arg(&script).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        !err.contains("panicked") && err.contains("cannot allocate"),
        "{err}"
    );
}

#[test]
fn a_refused_resume_of_an_old_training_leaves_its_settings_free() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (train, valid) = hand_sets(d, 6, 3, 30);
    let out = d.join("m");
    let args = |model: &str| -> Vec<String> {
        [
            "train",
            "--model",
            model,
            "--train",
            s(&train),
            "--valid",
            s(&valid),
            "--context",
            "10",
            "--hidden",
            "8",
            "--epochs",
            "1",
            "--out",
            s(&out),
        ]
        .iter()
        .map(|x| x.to_string())
        .collect()
    };
    let run = |model: &str| {
        let v = args(model);
        smg(&v.iter().map(String::as_str).collect::<Vec<_>>())
    };
    assert!(run("mlp").status.success());
    // A training of an older `smg train`: no request file, no lock file.
    let request = out.join("smg-train-request.json");
    std::fs::remove_file(&request).unwrap();
    std::fs::remove_file(out.join(smg_experiments::store::LOCK_FILE)).unwrap();
    let listing = |p: &Path| {
        let mut v: Vec<_> = std::fs::read_dir(p)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        v.sort();
        v
    };
    let before = listing(&out);
    // Another model into it: refused by the checkpoint, and the request and lock file it
    // wrote go again.
    assert!(!run("lstm").status.success());
    assert!(!request.exists(), "the refused run's request stayed behind");
    assert_eq!(listing(&out), before);
    // The training's own settings still resume it (they used to be refused as a change).
    let again = run("mlp");
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    // --out naming a file: said so, not "Not a directory".
    let e = fails(&[
        "train",
        "--model",
        "mlp",
        "--train",
        s(&train),
        "--valid",
        s(&valid),
        "--context",
        "10",
        "--out",
        s(&train),
    ]);
    assert!(e.contains("expected a directory, found a file"), "{e}");
}

#[test]
fn a_validation_set_that_does_not_fit_the_training_set_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (train, _) = hand_sets(d, 4, 2, 30);
    let mut parts = smg_experiments::synthetic::hand_like(2, 30, 9)
        .unwrap()
        .into_parts();
    parts.quantities = vec![
        smg_data::Quantity::new("position", 2, "mm"),
        smg_data::Quantity::new("velocity", 1, ""),
    ];
    let other = d.join("other-kind.smg");
    smg_data::Dataset::from_parts(parts)
        .unwrap()
        .save(&other)
        .unwrap();
    let e = fails(&[
        "train",
        "--model",
        "mlp",
        "--train",
        s(&train),
        "--valid",
        s(&other),
        "--context",
        "10",
        "--epochs",
        "1",
        "--hidden",
        "4",
        "--out",
        s(&d.join("m")),
    ]);
    assert!(
        e.contains("other-kind.smg") && e.contains("position(2, mm) + velocity(1)"),
        "{e}"
    );
}

/// Training settings from `--config` that would write an untrained model (0 epochs) or
/// diverge on purpose (a negative weight decay) are refused by name, leaving nothing behind;
/// a short `--context` no longer meets the NRI-only `--encoder-frames` default.
#[test]
fn refused_training_settings_of_a_config_file_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (train, valid) = hand_sets(d, 4, 2, 20);
    let out = d.join("m");
    let lstm = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<&str> = vec![
            "train",
            "--model",
            "lstm",
            "--train",
            s(&train),
            "--valid",
            s(&valid),
            "--context",
            "5",
            "--hidden",
            "4",
            "--out",
            s(&out),
        ];
        v.extend_from_slice(extra);
        v.into_iter().map(str::to_string).collect()
    };
    for (json, want) in [
        (r#"{"train": {"epochs": 0}}"#, "epochs = 0"),
        (
            r#"{"train": {"weight_decay": -1e-4}}"#,
            "optimizer.weight_decay = -0.0001",
        ),
    ] {
        let cfg = d.join("cfg.json");
        std::fs::write(&cfg, json).unwrap();
        let e = fails(&refs(&lstm(&["--config", s(&cfg)])));
        assert!(e.contains(want), "{json}: {e}");
        assert!(!out.exists(), "a refused training left {}", out.display());
    }
    let ok = smg(&refs(&lstm(&["--epochs", "1"])));
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
}

/// A second `smg train` into an `--out` that a training holds is refused naming it, and
/// touches nothing there; once free, the same command trains.
#[test]
fn a_training_into_a_busy_out_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (train, valid) = hand_sets(d, 4, 2, 20);
    let out = d.join("m");
    let args = [
        "train",
        "--model",
        "mlp",
        "--train",
        s(&train),
        "--valid",
        s(&valid),
        "--context",
        "6",
        "--hidden",
        "4",
        "--epochs",
        "1",
        "--out",
        s(&out),
    ];
    let held = smg_experiments::store::DirLock::acquire(&out).unwrap();
    let e = fails(&args);
    assert!(
        e.contains("in use by another run") && e.contains(s(&out)),
        "{e}"
    );
    let left: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        left,
        [smg_experiments::store::LOCK_FILE],
        "only the holder's lock"
    );
    drop(held);
    ok(&args);
    assert!(out.join("model").is_dir());
}

/// A `--context` shorter than the flat input the model reads says what sets that input.
#[test]
fn a_context_shorter_than_the_flat_input_names_the_remedy() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (train, valid) = hand_sets(d, 4, 2, 20);
    let out = d.join("m");
    let e = fails(&[
        "train",
        "--model",
        "mlp",
        "--train",
        s(&train),
        "--valid",
        s(&valid),
        "--context",
        "5",
        "--out",
        s(&out),
    ]);
    assert!(
        e.contains("--context 5: mlp reads the last 6 frames")
            && e.contains("expected --context 6 or more")
            && e.contains("`input`"),
        "{e}"
    );
    assert!(!out.exists());
}

/// The `&str`s of `v`.
fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// Data in another unit than the model's training data were normalised with the model's
/// statistics and scored as if in the model's unit: refused, naming the file and both units.
#[test]
fn data_in_another_unit_than_the_models_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (train, valid) = hand_sets(d, 4, 2, 30);
    let mut parts = smg_data::Dataset::load(&valid).unwrap().into_parts();
    parts.quantities = vec![smg_data::Quantity::new("position", 3, "cm")];
    let cm = d.join("valid-cm.smg");
    smg_data::Dataset::from_parts(parts)
        .unwrap()
        .save(&cm)
        .unwrap();
    let model = d.join("m");
    let train_args = |valid: &Path, out: &Path| -> Vec<String> {
        [
            "train",
            "--model",
            "mlp",
            "--train",
            s(&train),
            "--valid",
            s(valid),
            "--context",
            "10",
            "--hidden",
            "4",
            "--epochs",
            "1",
            "--out",
            s(out),
        ]
        .iter()
        .map(|x| x.to_string())
        .collect()
    };
    let e = fails(&refs(&train_args(&cm, &d.join("m-cm"))));
    assert!(
        e.contains("valid-cm.smg") && e.contains("position(3, cm)"),
        "{e}"
    );
    let ok = smg(&refs(&train_args(&valid, &model)));
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    for cmd in ["evaluate", "predict"] {
        let e = fails(&[cmd, "--checkpoint", s(&model), "--data", s(&cm)]);
        assert!(
            e.contains("--data") && e.contains("valid-cm.smg") && e.contains("position(3, mm)"),
            "{cmd}: {e}"
        );
    }
}

/// A LINEAR directory of an older `smg train`, whose request recorded `--lr 0.01` (a flag now
/// refused for LINEAR): rerunning without the flag resumes it, as the settings LINEAR ignores
/// are no part of what a rerun must repeat (both commands were refused). A setting it reads
/// (`--context`) still has to match.
#[test]
fn settings_a_model_ignores_do_not_block_its_rerun() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (train, valid) = hand_sets(d, 6, 3, 30);
    let out = d.join("lin");
    let run = |context: &str| {
        smg(&[
            "train",
            "--model",
            "linear",
            "--train",
            s(&train),
            "--valid",
            s(&valid),
            "--context",
            context,
            "--out",
            s(&out),
        ])
    };
    assert!(run("10").status.success());
    let request = out.join("smg-train-request.json");
    let mut req: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&request).unwrap()).unwrap();
    assert!(req.get("lr").is_none(), "not recorded: {req}");
    req["lr"] = serde_json::json!(0.01);
    req["seed"] = serde_json::json!(7);
    std::fs::write(&request, req.to_string()).unwrap();
    let again = run("10");
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let other = run("12");
    assert!(!other.status.success());
    let e = String::from_utf8_lossy(&other.stderr);
    assert!(e.contains("context: 10 → 12") && !e.contains("lr"), "{e}");
}

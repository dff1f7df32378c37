//! `smg bench train-step` and `smg check springs` end to end, at tiny sizes.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Output};

fn smg(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smg"))
        .args(args)
        .output()
        .expect("run smg")
}

#[test]
fn bench_train_step_prints_json_with_median() {
    let out = smg(&[
        "bench",
        "train-step",
        "--model",
        "nri-rnn",
        "--batch",
        "4",
        "--nodes",
        "3",
        "--enc-frames",
        "4",
        "--dec-frames",
        "7",
        "--enc-hidden",
        "8",
        "--dec-hidden",
        "8",
        "--threads",
        "2",
        "--steps",
        "2",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["median_ms"].as_f64().unwrap() > 0.0);
    assert!(v["gflop_per_step"].as_f64().unwrap() > 0.0);
    assert_eq!(v["settings"]["shards"], 2);
    // the burn-in the decoder got (fewer than 5 when --dec-frames leaves less) is shown
    let (ctx, pred) = (
        v["decoder_context_frames"].as_u64().unwrap(),
        v["predicted_frames"].as_u64().unwrap(),
    );
    assert_eq!(ctx + pred, v["settings"]["dec_frames"].as_u64().unwrap());
    let out = smg(&["bench", "train-step", "--dec-frames", "1", "--steps", "1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("error"));
}

#[test]
fn check_springs_fails_loudly_below_the_threshold() {
    let out = smg(&[
        "check",
        "springs",
        "--train",
        "16",
        "--valid",
        "4",
        "--test",
        "4",
        "--epochs",
        "1",
        "--hidden",
        "8",
        "--require",
        "1",
    ]);
    // One epoch on 16 trajectories recovers far from every spring (deterministic seed).
    assert!(
        !out.status.success(),
        "a perfect-accuracy threshold must fail"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("below the required"), "{err}");
    let out = smg(&[
        "check",
        "springs",
        "--train",
        "16",
        "--valid",
        "4",
        "--test",
        "4",
        "--epochs",
        "1",
        "--hidden",
        "8",
        "--decoder-hidden",
        "4",
        "--require",
        "0.0",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // K = 2: the relabelling-invariant accuracy is the better of the two labellings.
    let acc = v["edge_accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&acc), "{acc}");
    assert_eq!(
        v["edge_accuracy_perm"].as_f64().unwrap(),
        acc.max(1.0 - acc)
    );
    assert_eq!(v["settings"]["hidden"], 8);
    assert_eq!(v["settings"]["decoder_hidden"], 4);
}

#[test]
fn bench_options_that_cannot_be_timed_as_asked_are_refused() {
    for (args, needle) in [
        (&["--batch", "0"][..], "--batch 0"),
        (&["--threads", "0"][..], "--threads 0"),
        (&["--batch", "2", "--shards", "3"][..], "--shards 3"),
        // The default shard count is the thread count: the message names --threads.
        (&["--batch", "1", "--threads", "2"][..], "--threads 2"),
        (&["--dec-frames", "1"][..], "--dec-frames 1"),
        (
            &["--edge-types", "9"][..],
            "--edge-types 9: expected at most 8",
        ),
        // 10^5 threads were created for minutes (a hang)
        (
            &["--threads", "100000", "--shards", "1"][..],
            "--threads 100000",
        ),
        // a step far beyond memory passed one activation's check and panicked in faer
        (
            &[
                "--batch",
                "64",
                "--nodes",
                "3000",
                "--enc-frames",
                "2",
                "--dec-frames",
                "7",
                "--enc-hidden",
                "64",
                "--dec-hidden",
                "64",
            ][..],
            "fewer --nodes",
        ),
    ] {
        let mut a = vec!["bench", "train-step", "--steps", "1"];
        a.extend(args);
        let out = smg(&a);
        assert!(!out.status.success(), "{a:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{a:?}: {err}");
    }
    let out = smg(&["bench", "train-step", "--steps", "1000001"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--steps 1000001: expected at most 1000000"),
        "{err}"
    );
}

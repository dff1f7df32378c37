//! MLP and LSTM training: overfitting a small soft-hand set, determinism, save/load and
//! checkpoint resume.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use smg_baselines::{
    FitOptions, FlatInput, LinearConfig, LinearModel, Loss, LstmConfig, LstmModel, LstmVariant,
    MlpConfig, MlpModel, TrainSettings, Windows,
};
use smg_data::{ForwardModel, WindowSpec};

fn settings(epochs: usize, horizon: usize, stride: usize, lr: f64) -> TrainSettings {
    TrainSettings {
        epochs,
        batch_size: 64,
        lr,
        step_lr: None,
        patience: None,
        windows: Windows {
            horizon,
            stride,
            first_start: 0,
            max_per_sample: None,
            first_prediction: None,
        },
        loss: Loss::Mse,
        ..TrainSettings::default()
    }
}

fn mlp_cfg(epochs: usize) -> MlpConfig {
    MlpConfig {
        train: settings(epochs, 5, 2, 1e-3),
        ..MlpConfig::default()
    }
}

fn lstm_cfg(variant: LstmVariant, epochs: usize) -> LstmConfig {
    LstmConfig {
        variant,
        hidden: 32,
        joint_hidden: Some(64),
        burn_in: 8,
        train: settings(epochs, 5, 4, 3e-3),
        ..LstmConfig::default()
    }
}

fn fall(r: &smg_baselines::FitReport) -> (f64, f64) {
    let t = &r.train.as_ref().unwrap().train_losses;
    (t[0], *t.last().unwrap())
}

#[test]
fn mlp_overfits_a_small_soft_hand_set() {
    let data = common::soft_hand(2, 24);
    let fitted = MlpModel::fit(&data, &data, &mlp_cfg(250), &FitOptions::default()).unwrap();
    let (first, last) = fall(&fitted.report);
    assert!(
        first / last >= 100.0,
        "loss fell from {first:.3e} to {last:.3e} only"
    );
    // Thesis sizes on the soft hand: 204 → 256 → 256 → 36.
    assert_eq!(
        fitted.model.num_params(),
        204 * 256 + 256 + 256 * 256 + 256 + 256 * 36 + 36
    );
    // The selected model predicts the training windows well.
    let spec = WindowSpec::new(6, 5);
    let b = common::batch(&data, &spec);
    let p = fitted.model.predict(&b.input).unwrap();
    assert!(common::max_err(&b.input, &p, &b.target) < 0.2);
}

#[test]
fn lstm_overfits_a_small_soft_hand_set() {
    let data = common::soft_hand(2, 24);
    for variant in [LstmVariant::Single, LstmVariant::Joint] {
        let cfg = lstm_cfg(variant, 150);
        let fitted = LstmModel::fit(&data, &data, &cfg, &FitOptions::default()).unwrap();
        let (first, last) = fall(&fitted.report);
        assert!(
            first / last >= 100.0,
            "{variant:?}: loss fell from {first:.3e} to {last:.3e} only"
        );
    }
}

#[test]
fn training_is_deterministic_with_a_seed() {
    let data = common::soft_hand(2, 20);
    let a = MlpModel::fit(&data, &data, &mlp_cfg(3), &FitOptions::default()).unwrap();
    let b = MlpModel::fit(&data, &data, &mlp_cfg(3), &FitOptions::default()).unwrap();
    assert_eq!(without_time(&a.report.train), without_time(&b.report.train));
    let spec = WindowSpec::new(6, 4);
    let batch = common::batch(&data, &spec);
    assert_eq!(
        a.model.predict(&batch.input).unwrap(),
        b.model.predict(&batch.input).unwrap()
    );
    let mut other = mlp_cfg(3);
    other.train.seed = 1;
    let c = MlpModel::fit(&data, &data, &other, &FitOptions::default()).unwrap();
    assert_ne!(without_time(&a.report.train), without_time(&c.report.train));

    let cfg = lstm_cfg(LstmVariant::Single, 2);
    let a = LstmModel::fit(&data, &data, &cfg, &FitOptions::default()).unwrap();
    let b = LstmModel::fit(&data, &data, &cfg, &FitOptions::default()).unwrap();
    assert_eq!(without_time(&a.report.train), without_time(&b.report.train));
    let spec = WindowSpec::new(8, 4);
    let batch = common::batch(&data, &spec);
    assert_eq!(
        a.model.predict(&batch.input).unwrap(),
        b.model.predict(&batch.input).unwrap()
    );
}

#[test]
fn save_load_round_trip_for_every_model() {
    let data = common::soft_hand(2, 20);
    let dir = tempfile::tempdir().unwrap();
    let spec = WindowSpec::new(8, 4);
    let batch = common::batch(&data, &spec);

    let mlp = MlpModel::fit(&data, &data, &mlp_cfg(2), &FitOptions::default()).unwrap();
    mlp.model.save(&dir.path().join("mlp")).unwrap();
    let back = MlpModel::load(&dir.path().join("mlp")).unwrap();
    assert_eq!(back.config(), mlp.model.config());
    assert_eq!(
        back.predict(&batch.input).unwrap(),
        mlp.model.predict(&batch.input).unwrap()
    );

    for variant in [LstmVariant::Single, LstmVariant::Joint] {
        let lstm =
            LstmModel::fit(&data, &data, &lstm_cfg(variant, 1), &FitOptions::default()).unwrap();
        let d = dir.path().join(format!("lstm-{variant:?}"));
        lstm.model.save(&d).unwrap();
        let back = LstmModel::load(&d).unwrap();
        assert_eq!(
            back.predict(&batch.input).unwrap(),
            lstm.model.predict(&batch.input).unwrap()
        );
    }

    let lin_cfg = LinearConfig {
        selection: Windows {
            horizon: 4,
            stride: 4,
            first_start: 0,
            max_per_sample: None,
            first_prediction: None,
        },
        ..LinearConfig::default()
    };
    let lin = LinearModel::fit(&data, &data, &lin_cfg, &FitOptions::default()).unwrap();
    lin.model.save(&dir.path().join("linear")).unwrap();
    let back = LinearModel::load(&dir.path().join("linear")).unwrap();
    assert_eq!(back.weight(), lin.model.weight());
    assert_eq!(
        back.predict(&batch.input).unwrap(),
        lin.model.predict(&batch.input).unwrap()
    );

    // Loading as another kind, or with corrupted weights, fails with a clear error.
    let err = MlpModel::load(&dir.path().join("linear")).unwrap_err();
    assert!(
        err.to_string().contains("saved model is a `linear`"),
        "{err}"
    );
    let w = dir.path().join("mlp").join(smg_baselines::WEIGHTS_FILE);
    let mut bytes = std::fs::read(&w).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0xff;
    std::fs::write(&w, bytes).unwrap();
    assert!(MlpModel::load(&dir.path().join("mlp")).is_err());
}

#[test]
fn interrupted_training_resumes_bit_identically() {
    let data = common::soft_hand(2, 20);
    let dir = tempfile::tempdir().unwrap();
    let cfg = mlp_cfg(4);
    let full = MlpModel::fit(&data, &data, &cfg, &FitOptions::default()).unwrap();
    let opts = FitOptions {
        checkpoint: Some(dir.path().join("mlp.ckpt")),
        max_epochs_this_run: Some(2),
        progress: false,
    };
    let part = MlpModel::fit(&data, &data, &cfg, &opts).unwrap();
    assert!(!part.report.train.as_ref().unwrap().finished);
    let opts = FitOptions {
        max_epochs_this_run: None,
        ..opts
    };
    let resumed = MlpModel::fit(&data, &data, &cfg, &opts).unwrap();
    let r = resumed.report.train.as_ref().unwrap();
    assert_eq!(r.resumed_from, Some(2));
    assert_eq!(
        r.train_losses,
        full.report.train.as_ref().unwrap().train_losses
    );
    let batch = common::batch(&data, &WindowSpec::new(6, 3));
    assert_eq!(
        resumed.model.predict(&batch.input).unwrap(),
        full.model.predict(&batch.input).unwrap()
    );
}

#[test]
fn linear_refinement_trains_through_the_roll_out_and_is_kept_only_if_better() {
    let data = common::soft_hand(4, 24);
    let train = data.select(&[0, 1, 2]).unwrap();
    let valid = data.select(&[3]).unwrap();
    let windows = Windows {
        horizon: 5,
        stride: 3,
        first_start: 0,
        max_per_sample: None,
        first_prediction: None,
    };
    // A deliberately over-regularised closed form (λ = 0.1) that refinement can improve on
    // the windows it trains on (validation = training set here, so the objectives agree).
    let base = LinearConfig {
        input: FlatInput {
            residual: true,
            ..FlatInput::default()
        },
        ridges: vec![0.1],
        selection: windows,
        ..LinearConfig::default()
    };
    let closed = LinearModel::fit(&train, &train, &base, &FitOptions::default()).unwrap();
    let closed_mse = closed.report.ridge.as_ref().unwrap().chosen_valid_mse;
    let refined_cfg = LinearConfig {
        refine: Some(settings(20, 5, 3, 1e-5)),
        ..base.clone()
    };
    let refined = LinearModel::fit(&train, &train, &refined_cfg, &FitOptions::default()).unwrap();
    let r = refined.report.train.as_ref().unwrap();
    assert_eq!(r.epochs_done, 20);
    assert_eq!(
        refined.report.refinement_kept,
        Some(true),
        "{r:?} vs {closed_mse}"
    );
    assert!(
        r.best_valid < closed_mse,
        "{} vs {closed_mse}",
        r.best_valid
    );
    assert_ne!(refined.model.weight(), closed.model.weight());

    // With a learning rate far too large, refinement is worse and the closed form is restored.
    let closed = LinearModel::fit(&train, &valid, &base, &FitOptions::default()).unwrap();
    let bad_cfg = LinearConfig {
        refine: Some(settings(2, 5, 3, 0.5)),
        ..base
    };
    let bad = LinearModel::fit(&train, &valid, &bad_cfg, &FitOptions::default()).unwrap();
    assert_eq!(bad.report.refinement_kept, Some(false));
    assert_eq!(bad.model.weight(), closed.model.weight());

    // An interrupted refinement has decided nothing yet (it was reported as kept).
    let dir = tempfile::tempdir().unwrap();
    let part = LinearModel::fit(
        &train,
        &valid,
        &bad_cfg,
        &FitOptions {
            checkpoint: Some(dir.path().join("lin.ckpt")),
            max_epochs_this_run: Some(1),
            progress: false,
        },
    )
    .unwrap();
    assert!(!part.report.train.as_ref().unwrap().finished);
    assert_eq!(part.report.refinement_kept, None);
}

#[test]
fn sharded_training_is_deterministic_and_trains() {
    let data = common::soft_hand(2, 20);
    let mut cfg = lstm_cfg(LstmVariant::Single, 20);
    cfg.train.shards = 2;
    let a = LstmModel::fit(&data, &data, &cfg, &FitOptions::default()).unwrap();
    let b = LstmModel::fit(&data, &data, &cfg, &FitOptions::default()).unwrap();
    assert_eq!(without_time(&a.report.train), without_time(&b.report.train));
    let (first, last) = fall(&a.report);
    assert!(last < first / 5.0, "{first} → {last}");
    cfg.train.shards = 0;
    let e = LstmModel::fit(&data, &data, &cfg, &FitOptions::default())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("lstm.train.shards = 0 (expected at least 1)"),
        "{e}"
    );
    // More shards than a batch holds: refused (2^40 of them used to abort on the allocation
    // of their sessions).
    for shards in [cfg.train.batch_size + 1, 1 << 40] {
        cfg.train.shards = shards;
        let e = LstmModel::fit(&data, &data, &cfg, &FitOptions::default())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("shards") && e.contains("batch size"),
            "{shards}: {e}"
        );
    }
}

#[test]
fn any_baseline_fits_saves_and_loads_by_kind() {
    use smg_baselines::{Baseline, BaselineConfig};
    let data = common::soft_hand(2, 20);
    let json = r#"{"kind": "mlp", "hidden": [16], "train": {"epochs": 1}}"#;
    let cfg: BaselineConfig = serde_json::from_str(json).unwrap();
    assert_eq!(cfg.kind(), "mlp");
    let fitted = Baseline::fit(&data, &data, &cfg, &FitOptions::default()).unwrap();
    assert_eq!(fitted.model.name(), "mlp");
    assert_eq!(fitted.model.config(), cfg);
    let dir = tempfile::tempdir().unwrap();
    fitted.model.save(dir.path()).unwrap();
    let back = Baseline::load(dir.path()).unwrap();
    let batch = common::batch(&data, &WindowSpec::new(6, 3));
    assert_eq!(
        back.predict(&batch.input).unwrap(),
        fitted.model.predict(&batch.input).unwrap()
    );
    // Defaults are the thesis' settings.
    let d: BaselineConfig = serde_json::from_str(r#"{"kind": "lstm"}"#).unwrap();
    assert_eq!(d, BaselineConfig::Lstm(LstmConfig::default()));
}

#[test]
fn the_per_sample_window_limit_reaches_the_window_spec() {
    let data = common::soft_hand(3, 40);
    let all = Windows {
        horizon: 5,
        stride: 2,
        first_start: 0,
        max_per_sample: None,
        first_prediction: None,
    };
    let limited = Windows {
        max_per_sample: Some(2),
        ..all
    };
    let n_all = all.spec(5).windows(&data).unwrap().len();
    let n_lim = limited.spec(5).windows(&data).unwrap().len();
    assert!(n_all > 6, "{n_all} windows");
    assert_eq!(n_lim, 6, "2 windows × 3 samples");
    // The limit is part of the (serialised) configuration, so it is part of cell keys.
    let json = serde_json::to_string(&limited).unwrap();
    assert!(json.contains("\"max_per_sample\":2"), "{json}");
    let back: Windows =
        serde_json::from_str(r#"{"horizon":5,"stride":2,"first_start":0}"#).unwrap();
    assert_eq!(back, all);
}

#[test]
fn models_of_different_contexts_predict_the_same_frames_from_first_prediction() {
    let data = common::soft_hand(2, 40);
    let w = Windows {
        horizon: 5,
        stride: 5,
        first_start: 0,
        max_per_sample: Some(3),
        first_prediction: Some(20),
    };
    let predicted = |context: usize| -> Vec<(usize, usize)> {
        w.spec(context)
            .windows(&data)
            .unwrap()
            .iter()
            .map(|x| (x.sample, x.start + context))
            .collect()
    };
    // A 6-frame model (LINEAR, MLP) and a 20-frame one (the LSTM's burn-in) predict the
    // same frames, from frame 20 on.
    let (short, long) = (predicted(6), predicted(20));
    assert_eq!(short, long);
    assert_eq!(short.len(), 6, "3 windows × 2 samples: {short:?}");
    assert!(short.iter().all(|&(_, f)| f >= 20), "{short:?}");
    // Without the bound the short model starts at frame 0 and predicts from frame 6.
    let free = Windows {
        first_prediction: None,
        ..w
    };
    let first = free.spec(6).windows(&data).unwrap()[0];
    assert_eq!(first.start + 6, 6);
    // A bound before the context changes nothing; first_start still applies.
    let early = Windows {
        first_prediction: Some(3),
        first_start: 2,
        ..w
    };
    assert_eq!(early.spec(6).first_start, 2);
}

/// A training report without its wall time (the one field that is not deterministic).
fn without_time(r: &Option<smg_nn::TrainReport>) -> Option<smg_nn::TrainReport> {
    r.as_ref().map(smg_nn::TrainReport::without_time)
}

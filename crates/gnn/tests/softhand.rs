//! The supervised encoder recovers the soft hand's chain graph on unseen configurations,
//! motions and materials (Testset 0), as the thesis reports (F1 ≈ 0.99).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use smg_data::{Dataset, ForwardModel, WindowSpec};
use smg_gnn::{DecoderKind, NriConfig, NriTrainConfig, Supervision, fit};
use smg_metrics::{EdgeMetrics, EdgeView};
use smg_nn::{OptimizerConfig, TrainConfig};
use smg_softhand::suite::{SetName, SuiteConfig, generate_set};

fn normalised(train: &mut Dataset, other: &Dataset) -> (Dataset, Dataset) {
    train.fit_normalisation().unwrap();
    let norm = train.normalisation().cloned();
    let mut o = other.clone();
    o.set_normalisation(norm).unwrap();
    (train.to_normalised().unwrap(), o.to_normalised().unwrap())
}

#[test]
fn supervised_encoder_recovers_the_chain_graph_on_testset0() {
    let cfg = SuiteConfig::default();
    let mut train = generate_set(&cfg, SetName::Trainset, &|_| {}).unwrap();
    let test = generate_set(&cfg, SetName::Testset0, &|_| {}).unwrap();
    let (train, test) = normalised(&mut train, &test);
    let tcfg = NriTrainConfig {
        model: NriConfig {
            supervision: Supervision::EncoderOnly,
            decoder: DecoderKind::Rnn,
            encoder_hidden: 64,
            dropout: 0.1,
            init_seed: 1,
            ..NriConfig::default()
        },
        encoder_start: 0,
        encoder_frames: 50,
        context: 1,
        prediction_steps: 1,
        first_start: 49,
        stride: 0,
        max_windows_per_sample: None,
        group_by_sample: false,
        train: TrainConfig {
            epochs: 25,
            batch_size: 16,
            seed: 3,
            optimizer: OptimizerConfig::Adam {
                lr: 2e-3,
                weight_decay: 0.0,
            },
            ..TrainConfig::default()
        },
    };
    // Model selection on a held-out part of the training set, evaluation on Testset 0.
    let (fit_part, valid_part) = {
        let idx: Vec<usize> = (0..train.samples()).collect();
        let (a, b): (Vec<usize>, Vec<usize>) = idx.iter().partition(|&&i| i % 5 != 0);
        (train.select(&a).unwrap(), train.select(&b).unwrap())
    };
    let (model, report) = fit(&fit_part, &valid_part, &tcfg).unwrap();
    assert!(report.best_valid < report.valid_losses[0], "{report:?}");
    // an encoder-only model has no decoder to name it after
    assert_eq!(model.name(), "nri-encoder");

    let spec = WindowSpec {
        encoder: Some(smg_data::FrameRange::new(0, 50)),
        ..WindowSpec::new(50, 1)
    };
    let windows = spec.windows(&test).unwrap();
    let batch = test.forecast_batch(&spec, &windows).unwrap();
    let probs = model.infer_graph(&batch.input).unwrap();
    let pred: Vec<usize> = probs.argmax();
    let n = test.dims().nodes;
    let truth: Vec<usize> = {
        let e = batch.input.edges.as_ref().unwrap();
        let mut t = Vec::new();
        for b in 0..batch.input.batch() {
            for k in 0..smg_gnn::num_edges(n) {
                let (i, j) = smg_gnn::edge_endpoints(n, k).unwrap();
                t.push((e[b * n * n + i * n + j] != 0) as usize);
            }
        }
        t
    };
    let view = EdgeView::new(&pred, &truth, batch.input.batch(), n, 2).with_mask(&batch.input.mask);
    let m = EdgeMetrics::compute(&view).unwrap();
    let f1 = m.fixed.pooled.f1.unwrap();
    let acc = m.fixed.pooled.accuracy.unwrap();
    eprintln!("Testset 0: edge F1 {f1:.4}, accuracy {acc:.4}");
    assert!(f1 >= 0.98, "Testset 0 edge F1 {f1:.4} (accuracy {acc:.4})");
}

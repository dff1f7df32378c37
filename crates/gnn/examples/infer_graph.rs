//! Trains the Sensorimotor Graph on soft-hand data from the built-in simulator and prints the
//! graph it infers for an unseen hand:
//! `cargo run --release -p smg-gnn --example infer_graph -- [epochs]`.
//!
//! A supervised NRI-rnn (decoder on the ground-truth chain graph, encoder trained with
//! cross-entropy) is fitted on the thesis Trainset; the printed adjacency matrix is the
//! encoder's argmax graph for the first sample of Testset 0 (unseen configuration, motion
//! family and material), next to the ground truth.

use smg_data::{Dataset, FrameRange, WindowSpec};
use smg_gnn::{
    DecoderKind, NriConfig, NriTrainConfig, Supervision, edge_endpoints, fit, num_edges,
};
use smg_nn::{OptimizerConfig, TrainConfig};
use smg_softhand::suite::{SetName, SuiteConfig, generate_set};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let epochs = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let suite = SuiteConfig::default();
    eprintln!("simulating the Trainset and Testset 0 …");
    let mut train = generate_set(&suite, SetName::Trainset, &|_| {})?;
    let test = generate_set(&suite, SetName::Testset0, &|_| {})?;
    train.fit_normalisation()?;
    let mut test_n = test.clone();
    test_n.set_normalisation(train.normalisation().cloned())?;
    let (train, test): (Dataset, Dataset) = (train.to_normalised()?, test_n.to_normalised()?);
    let idx: Vec<usize> = (0..train.samples()).collect();
    let (fit_idx, valid_idx): (Vec<usize>, Vec<usize>) = idx.iter().partition(|&&i| i % 5 != 0);
    let (fit_set, valid_set) = (train.select(&fit_idx)?, train.select(&valid_idx)?);

    let cfg = NriTrainConfig {
        model: NriConfig {
            decoder: DecoderKind::Rnn,
            supervision: Supervision::Supervised,
            encoder_hidden: 64,
            decoder_hidden: 64,
            batch_shards: 2,
            ..NriConfig::default()
        },
        encoder_frames: 50,
        context: 5,
        prediction_steps: 10,
        first_start: 45,
        stride: 10,
        train: TrainConfig {
            epochs,
            batch_size: 32,
            optimizer: OptimizerConfig::Adam {
                lr: 1e-3,
                weight_decay: 0.0,
            },
            ..TrainConfig::default()
        },
        ..NriTrainConfig::default()
    };
    eprintln!("training {} for {epochs} epochs …", cfg.model.name());
    let (model, report) = fit(&fit_set, &valid_set, &cfg)?;
    eprintln!("validation loss per epoch: {:?}", report.valid_losses);

    let spec = WindowSpec {
        encoder: Some(FrameRange::new(0, 50)),
        ..WindowSpec::new(50, 1)
    };
    let windows = spec.windows(&test)?;
    let batch = test.forecast_batch(&spec, &windows[..1])?;
    let probs = model.infer_graph(&batch.input)?;
    let types = probs.argmax();
    let n = test.dims().nodes;
    let truth = test
        .sample_edges(0)
        .ok_or("Testset 0 has no ground-truth edges")?;
    println!(
        "inferred graph of Testset 0, sample 0 ({}), receiver rows × sender columns:",
        test.meta()[0].configuration
    );
    println!("  inferred{}  truth", " ".repeat(2 * n - 7));
    let mut inferred = vec![0usize; n * n];
    for (k, &t) in types.iter().enumerate() {
        if let Some((i, j)) = edge_endpoints(n, k) {
            inferred[i * n + j] = t;
        }
    }
    for i in 0..n {
        let row: String = (0..n)
            .map(|j| {
                if i == j {
                    " ."
                } else if inferred[i * n + j] != 0 {
                    " 1"
                } else {
                    " 0"
                }
            })
            .collect();
        let tr: String = (0..n)
            .map(|j| {
                if i == j {
                    " ."
                } else {
                    if truth[i * n + j] != 0 { " 1" } else { " 0" }
                }
            })
            .collect();
        println!("{row}   {tr}");
    }
    let wrong = (0..n * n)
        .filter(|&k| k / n != k % n && (inferred[k] != 0) != (truth[k] != 0))
        .count();
    println!(
        "{wrong} of {} directed edges differ from the ground truth",
        num_edges(n)
    );
    Ok(())
}

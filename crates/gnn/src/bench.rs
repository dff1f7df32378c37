//! Timing full training steps (forward, backward, Adam) on random data — the engine behind
//! `smg bench train-step`.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use smg_autodiff::Gradients;
use smg_data::{
    ActionShape, ActionTensor, ForecastInput, FrameBlock, StateShape, StateTensor, Units,
};
use smg_nn::{Adam, Mode, Optimizer, Session};

use crate::config::{DecoderKind, NriConfig};
use crate::error::GnnError;
use crate::model::{Nri, NriDims};

/// What to time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainStepBench {
    /// Decoder kind.
    pub decoder: DecoderKind,
    /// Batch size.
    pub batch: usize,
    /// Nodes per sample.
    pub nodes: usize,
    /// Encoder frames.
    pub enc_frames: usize,
    /// Decoder frames in all (context + predicted); the context is 5 frames for the RNN
    /// decoder (burn-in) and 1 for the MLP decoder.
    pub dec_frames: usize,
    /// Encoder hidden size.
    pub enc_hidden: usize,
    /// Decoder hidden size.
    pub dec_hidden: usize,
    /// Edge types.
    pub edge_types: usize,
    /// State dims per node.
    pub state_dims: usize,
    /// Actions per frame.
    pub action_dims: usize,
    /// Timed steps (after one warm-up step).
    pub steps: usize,
}

impl Default for TrainStepBench {
    fn default() -> Self {
        Self {
            decoder: DecoderKind::Rnn,
            batch: 32,
            nodes: 12,
            enc_frames: 50,
            dec_frames: 15,
            enc_hidden: 256,
            dec_hidden: 256,
            edge_types: 2,
            state_dims: 3,
            action_dims: 4,
            steps: 20,
        }
    }
}

/// Measured figures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainStepResult {
    /// The benchmark settings.
    pub settings: TrainStepBench,
    /// Parameters of the model.
    pub params: usize,
    /// Median wall time of a step, ms.
    pub median_ms: f64,
    /// Fastest step, ms.
    pub min_ms: f64,
    /// Matrix-product work of one step (forward + backward), GFLOP.
    pub gflop_per_step: f64,
    /// Achieved matrix-product rate at the median, GFLOP/s.
    pub gflops: f64,
    /// Values and gradients held by the tape after a step, MiB.
    pub tape_mib: f64,
    /// Peak resident memory of the process (Linux `VmHWM`), MiB, if available.
    pub peak_rss_mib: Option<f64>,
}

fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Random input of the benchmark's shape with all nodes present.
fn random_input(
    b: &TrainStepBench,
    context: usize,
    horizon: usize,
) -> (ForecastInput, StateTensor) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut u = move || (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0;
    let mut st = |frames: usize| {
        let shape = StateShape {
            batch: b.batch,
            frames,
            nodes: b.nodes,
            dims: b.state_dims,
        };
        StateTensor {
            shape,
            data: (0..shape.len()).map(|_| u()).collect(),
        }
    };
    let (ctx, enc, target) = (st(context), st(b.enc_frames), st(horizon));
    let acts = |frames: usize| {
        let shape = ActionShape {
            batch: b.batch,
            frames,
            dims: b.action_dims,
        };
        ActionTensor {
            shape,
            data: (0..shape.len()).map(|k| ((k % 7) as f32) / 7.0).collect(),
        }
    };
    (
        ForecastInput {
            context: FrameBlock {
                state: ctx,
                actions: acts(context),
            },
            step_actions: acts(horizon),
            mask: vec![true; b.batch * b.nodes],
            encoder: Some(FrameBlock {
                state: enc,
                actions: acts(b.enc_frames),
            }),
            edges: None,
            units: Units::Normalised,
        },
        target,
    )
}

/// Times `steps` full training steps of an unsupervised NRI model.
pub fn train_step(b: &TrainStepBench) -> Result<TrainStepResult, GnnError> {
    let context = match b.decoder {
        DecoderKind::Rnn => 5.min(b.dec_frames.saturating_sub(1)).max(1),
        DecoderKind::Mlp => 1,
    };
    if b.dec_frames <= context || b.steps == 0 || b.batch == 0 || b.nodes < 2 {
        return Err(GnnError::Config {
            field: "bench",
            value: format!("{b:?}"),
            expected: "dec_frames > context, at least one step, batch ≥ 1, nodes ≥ 2",
        });
    }
    let horizon = b.dec_frames - context;
    let cfg = NriConfig {
        edge_types: b.edge_types,
        encoder_hidden: b.enc_hidden,
        decoder_hidden: b.dec_hidden,
        decoder: b.decoder,
        ..NriConfig::default()
    };
    let dims = NriDims {
        state_dims: b.state_dims,
        action_dims: b.action_dims,
        encoder_frames: b.enc_frames,
    };
    let model = Nri::new(cfg, dims)?;
    let mut store = model.store.clone();
    let (input, target) = random_input(b, context, horizon);
    let mut s = Session::<f32>::new();
    let mut grads = Gradients::new();
    let mut opt = Optimizer::Adam(Adam::new(5e-4));
    let mut times = Vec::with_capacity(b.steps);
    let mut flops = 0u64;
    for step in 0..=b.steps {
        let t0 = Instant::now();
        s.begin(Mode::Train, step as u64);
        let prepared = model.prepare::<f32>(&input, Some(&target))?;
        let l = model.loss(&mut s, &store, &prepared)?;
        grads.zero();
        s.tape.backward(l.total, &mut grads);
        s.apply_updates(&mut store);
        opt.step(&mut store, &grads);
        let dt = t0.elapsed().as_secs_f64();
        if step == 0 {
            let (f, bw) = s.tape.matmul_flops();
            flops = f + bw;
        } else {
            times.push(dt);
        }
    }
    times.sort_by(|a, c| a.total_cmp(c));
    let median = times[times.len() / 2];
    let mem = s.tape.memory();
    let gflop = flops as f64 / 1e9;
    Ok(TrainStepResult {
        settings: b.clone(),
        params: store.num_params(),
        median_ms: median * 1e3,
        min_ms: times[0] * 1e3,
        gflop_per_step: gflop,
        gflops: gflop / median,
        tape_mib: mem.elements as f64 * 4.0 / (1024.0 * 1024.0),
        peak_rss_mib: peak_rss_mib(),
    })
}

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
    /// The batch is split into this many shards computed in parallel (as `batch_shards` in
    /// training).
    pub shards: usize,
    /// Threads: matrix products stay sequential, shards run on a rayon pool of this size.
    pub threads: usize,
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
            shards: 2,
            threads: 2,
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
    /// Decoder frames given as ground truth (the RNN decoder's burn-in: 5, fewer when
    /// `dec_frames` leaves less; 1 for the MLP decoder).
    pub decoder_context_frames: usize,
    /// Decoder frames predicted (`dec_frames` − the context).
    pub predicted_frames: usize,
    /// Median wall time of a step, ms.
    pub median_ms: f64,
    /// Fastest step, ms.
    pub min_ms: f64,
    /// CPU time per timed step (all threads), ms — unlike wall time, insensitive to other
    /// processes competing for the cores.
    pub cpu_ms_per_step: Option<f64>,
    /// Matrix-product work of one step (forward + backward), GFLOP.
    pub gflop_per_step: f64,
    /// Achieved matrix-product rate at the median, GFLOP/s.
    pub gflops: f64,
    /// Values and gradients held by the tape after a step, MiB.
    pub tape_mib: f64,
    /// Peak resident memory of the process (Linux `VmHWM`), MiB, if available.
    pub peak_rss_mib: Option<f64>,
}

/// CPU time (user + system) of the whole process so far, seconds (Linux `/proc/self/stat`).
fn cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = s.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ut: f64 = f.get(11)?.parse().ok()?;
    let st: f64 = f.get(12)?.parse().ok()?;
    Some((ut + st) / 100.0)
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

/// The most timed steps [`train_step`] runs.
pub const MAX_STEPS: usize = 1_000_000;

/// Times `steps` full training steps (forward, backward, gradient combination, Adam) of an
/// unsupervised NRI model on random data, with the batch split into `shards` parallel shards.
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
    if b.steps > MAX_STEPS {
        return Err(GnnError::Config {
            field: "bench.steps",
            value: b.steps.to_string(),
            expected: "at most 1,000,000 timed steps",
        });
    }
    // The random batch, then the step's largest activation (one H × edges matrix per shard
    // and type): both must fit in the machine before anything is allocated.
    smg_data::Dims {
        samples: b.batch,
        frames: b.enc_frames.saturating_add(b.dec_frames),
        nodes: b.nodes,
        state_dims: b.state_dims,
        action_dims: b.action_dims,
    }
    .check_buffers()
    .map_err(|e| GnnError::Data(format!("bench: {e}")))?;
    // The tape keeps about 8 such matrices for the encoder and 2 per edge type and decoder
    // frame, and the backward pass as many again (measured at the paper sizes: 303 MiB of
    // tape for nri-mlp against 70 activations of 4.3 MiB): one activation alone let a
    // 3000-node step pass and then fail an allocation inside faer (a panic).
    let activations = (b.edge_types as u64)
        .checked_mul(b.dec_frames as u64)
        .and_then(|x| x.checked_mul(2))
        .and_then(|x| x.checked_add(8))
        .and_then(|x| x.checked_mul(2))
        .unwrap_or(u64::MAX);
    let step_mib = [
        b.batch,
        b.nodes,
        b.nodes - 1,
        b.enc_hidden.max(b.dec_hidden),
        4,
    ]
    .iter()
    .try_fold(activations, |acc, &x| acc.checked_mul(x as u64))
    .map_or(u64::MAX, |bytes| bytes >> 20);
    if let Some(have) = smg_data::memory::total_mib()
        && step_mib > have
    {
        return Err(GnnError::Data(format!(
            "bench: a step of batch {} × {} edges × width {} ({} edge types, {} decoder frames) \
             needs about {step_mib} MiB, more than this machine's {have} MiB (fewer --nodes, a \
             smaller --batch or --enc-hidden/--dec-hidden)",
            b.batch,
            b.nodes * (b.nodes - 1),
            b.enc_hidden.max(b.dec_hidden),
            b.edge_types,
            b.dec_frames
        )));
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
    let shards = b.shards.clamp(1, b.batch);
    // Shard k holds `sizes[k]` items: the batch split as evenly as it goes (the first
    // `batch % shards` one larger), so the step times exactly `batch` items.
    let sizes: Vec<usize> = (0..shards)
        .map(|k| b.batch / shards + usize::from(k < b.batch % shards))
        .collect();
    // One (input, target) per shard: contiguous batch items.
    let parts: Vec<(ForecastInput, StateTensor)> = sizes
        .iter()
        .map(|&n| {
            random_input(
                &TrainStepBench {
                    batch: n,
                    ..b.clone()
                },
                context,
                horizon,
            )
        })
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(b.threads.max(1))
        .build()
        .map_err(|e| GnnError::Data(format!("thread pool: {e}")))?;
    let mut sessions: Vec<Session<f32>> = (0..shards).map(|_| Session::new()).collect();
    let mut shard_grads: Vec<Gradients<f32>> = (0..shards).map(|_| Gradients::new()).collect();
    let mut grads = Gradients::new();
    let mut opt = Optimizer::Adam(Adam::new(5e-4));
    let mut times = Vec::with_capacity(b.steps);
    let mut flops = 0u64;
    let mut tape_elems = 0usize;
    let mut cpu0 = None;
    for step in 0..=b.steps {
        if step == 1 {
            cpu0 = cpu_seconds();
        }
        let t0 = Instant::now();
        let p = &store;
        let results: Vec<Result<(), GnnError>> = pool.install(|| {
            use rayon::prelude::*;
            sessions
                .par_iter_mut()
                .zip(shard_grads.par_iter_mut())
                .zip(parts.par_iter())
                .map(|((s, g), (input, target))| {
                    s.begin(Mode::Train, step as u64);
                    let prepared = model.prepare::<f32>(input, Some(target))?;
                    let l = model.loss(s, p, &prepared)?;
                    g.zero();
                    s.tape.backward(l.total, g);
                    Ok(())
                })
                .collect()
        });
        for r in results {
            r?;
        }
        grads.zero();
        // Each shard's loss is its own mean: weighted by its share of the batch, the sum is
        // the whole batch's mean.
        for (g, &n) in shard_grads.iter_mut().zip(&sizes) {
            g.scale(n as f32 / b.batch as f32);
            for (id, m) in g.iter() {
                grads.accumulate(id, m);
            }
        }
        // BatchNorm's running statistics follow shard 0 alone (the training loop merges every
        // shard's); the work timed is the same.
        sessions[0].apply_updates(&mut store);
        opt.step(&mut store, &grads)?;
        let dt = t0.elapsed().as_secs_f64();
        if step == 0 {
            for s in &sessions {
                let (f, bw) = s.tape.matmul_flops();
                flops += f + bw;
                tape_elems += s.tape.memory().elements;
            }
        } else {
            times.push(dt);
        }
    }
    let cpu_ms_per_step = match (cpu0, cpu_seconds()) {
        (Some(a), Some(z)) => Some((z - a) * 1e3 / b.steps as f64),
        _ => None,
    };
    times.sort_by(|a, c| a.total_cmp(c));
    let median = times[times.len() / 2];
    let gflop = flops as f64 / 1e9;
    Ok(TrainStepResult {
        settings: b.clone(),
        params: store.num_params(),
        decoder_context_frames: context,
        predicted_frames: horizon,
        median_ms: median * 1e3,
        min_ms: times[0] * 1e3,
        cpu_ms_per_step,
        gflop_per_step: gflop,
        gflops: gflop / median,
        tape_mib: tape_elems as f64 * 4.0 / (1024.0 * 1024.0),
        peak_rss_mib: peak_rss_mib(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uneven_shards_time_exactly_the_batch() {
        let small = TrainStepBench {
            batch: 5,
            nodes: 3,
            enc_frames: 4,
            dec_frames: 7,
            enc_hidden: 8,
            dec_hidden: 8,
            steps: 1,
            shards: 1,
            threads: 1,
            ..TrainStepBench::default()
        };
        let flop = |batch: usize, shards: usize| {
            train_step(&TrainStepBench {
                batch,
                shards,
                ..small.clone()
            })
            .unwrap()
            .gflop_per_step
        };
        let (f1, f2, f3) = (flop(1, 1), flop(2, 1), flop(3, 1));
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b;
        // Five items on 4 shards are shards of 2, 1, 1, 1 (not 2, 2, 1 and an empty one
        // padded to 1); on 2 shards 3 and 2.
        assert!(close(flop(5, 4), f2 + 3.0 * f1));
        assert!(close(flop(5, 2), f3 + f2));
        assert!(close(flop(5, 5), 5.0 * f1));
    }
}

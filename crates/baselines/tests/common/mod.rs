//! Synthetic and simulated data for the baseline tests.

#![allow(
    dead_code,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::too_many_arguments
)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smg_baselines::{FlatInput, LinearConfig, Windows};
use smg_data::{Dataset, DatasetParts, Dims, ForecastInput, StateTensor, WindowSpec};

/// LINEAR on `c` state frames and `a` action frames, windows of 10 steps every 7 frames.
pub fn linear_cfg(c: usize, a: usize, residual: bool) -> LinearConfig {
    LinearConfig {
        input: FlatInput {
            state_frames: c,
            action_frames: a,
            residual,
        },
        selection: Windows {
            horizon: 10,
            stride: 7,
            first_start: 0,
            max_per_sample: None,
            first_prediction: None,
        },
        ..LinearConfig::default()
    }
}

/// Uniform in [−1, 1).
pub fn uniform(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

/// A linear system with actions over the flat state x (N·Ds), with `c` state frames and `a`
/// action frames: `x_{t+1} = Σ_k A_k x_{t−k} + Σ_k B_k a_{t−k} + b`.
/// Returns the data set and the true matrix `[A_{c−1} … A_0 | B_{a−1} … B_0]` (oldest first,
/// the FlatInput order) and bias.
pub struct LinearSystem {
    pub data: Dataset,
    pub weight: Vec<Vec<f64>>,
    pub bias: Vec<f64>,
}

pub fn linear_system(
    samples: usize,
    frames: usize,
    nodes: usize,
    ds: usize,
    f: usize,
    c: usize,
    a: usize,
    seed: u64,
) -> LinearSystem {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = nodes * ds;
    let n_in = c * n + a * f;
    // Small coefficients keep the recursion stable.
    let scale = 0.8 / n_in as f64;
    let weight: Vec<Vec<f64>> = (0..n)
        .map(|_| (0..n_in).map(|_| uniform(&mut rng) * scale * 2.0).collect())
        .collect();
    let bias: Vec<f64> = (0..n).map(|_| uniform(&mut rng) * 0.05).collect();
    let mut state = Vec::with_capacity(samples * frames * n);
    let mut actions = Vec::with_capacity(samples * frames * f);
    for _ in 0..samples {
        let acts: Vec<Vec<f64>> = (0..frames)
            .map(|_| (0..f).map(|_| uniform(&mut rng) * 0.5).collect())
            .collect();
        let mut xs: Vec<Vec<f64>> = Vec::with_capacity(frames);
        for t in 0..frames {
            let x: Vec<f64> = if t < c.max(a) {
                (0..n).map(|_| uniform(&mut rng) * 0.5).collect()
            } else {
                let tt = t - 1;
                let mut feat = Vec::with_capacity(n_in);
                for x in &xs[tt + 1 - c..=tt] {
                    feat.extend_from_slice(x);
                }
                for ac in &acts[tt + 1 - a..=tt] {
                    feat.extend_from_slice(ac);
                }
                (0..n)
                    .map(|o| bias[o] + weight[o].iter().zip(&feat).map(|(w, v)| w * v).sum::<f64>())
                    .collect()
            };
            xs.push(x);
        }
        for x in &xs {
            state.extend(x.iter().map(|&v| v as f32));
        }
        for ac in &acts {
            actions.extend(ac.iter().map(|&v| v as f32));
        }
    }
    let dims = Dims {
        samples,
        frames,
        nodes,
        state_dims: ds,
        action_dims: f,
    };
    let data = Dataset::from_parts(DatasetParts {
        dims,
        state,
        actions,
        ..Default::default()
    })
    .unwrap();
    LinearSystem { data, weight, bias }
}

/// `x_{n,t+1} = ρ_n·x_{n,t} + k_n·a_t` per node n and dim (the action of frame t drives
/// t → t+1; ρ_n = 0.95 − 0.05·n, k_n = 1 + 0.5·n), with i.i.d. random actions: only a model
/// that pairs each step with its own action can fit it.
pub fn integrator(samples: usize, frames: usize, nodes: usize, seed: u64) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ds = 2;
    let mut state = Vec::new();
    let mut actions = Vec::new();
    for _ in 0..samples {
        let mut x: Vec<f64> = (0..nodes * ds).map(|_| uniform(&mut rng) * 0.3).collect();
        for _ in 0..frames {
            let a = [uniform(&mut rng) * 0.1, uniform(&mut rng) * 0.1];
            state.extend(x.iter().map(|&v| v as f32));
            actions.extend(a.iter().map(|&v| v as f32));
            for n in 0..nodes {
                for d in 0..ds {
                    let rho = 0.95 - 0.05 * n as f64;
                    x[n * ds + d] = rho * x[n * ds + d] + a[d] * (1.0 + n as f64 * 0.5);
                }
            }
        }
    }
    Dataset::from_parts(DatasetParts {
        dims: Dims {
            samples,
            frames,
            nodes,
            state_dims: ds,
            action_dims: 2,
        },
        state,
        actions,
        ..Default::default()
    })
    .unwrap()
}

/// A small simulated soft hand (4 fingers, 12 nodes, Ds = 3, F = 4), normalised.
pub fn soft_hand(samples: usize, frames: usize) -> Dataset {
    let mut run = smg_softhand::suite::HandRun {
        samples,
        ..Default::default()
    };
    run.suite.timing.frames = frames;
    let mut ds = run.generate(&|_| {}).unwrap();
    ds.fit_normalisation().unwrap();
    ds.to_normalised().unwrap()
}

/// Max |a − b| over the values of present nodes.
pub fn max_err(input: &ForecastInput, pred: &StateTensor, target: &StateTensor) -> f32 {
    let sh = pred.shape;
    let mut m = 0.0f32;
    for b in 0..sh.batch {
        for t in 0..sh.frames {
            for n in 0..sh.nodes {
                if input.is_present(b, n) {
                    for (p, q) in pred.at(b, t, n).iter().zip(target.at(b, t, n)) {
                        m = m.max((p - q).abs());
                    }
                }
            }
        }
    }
    m
}

/// All windows of `ds` under `spec` as one batch.
pub fn batch(ds: &Dataset, spec: &WindowSpec) -> smg_data::ForecastBatch {
    ds.forecast_batch(spec, &spec.windows(ds).unwrap()).unwrap()
}

/// Marks `nodes` absent (state zero) in the given samples only.
pub fn mask_nodes_in(ds: &Dataset, samples: &[usize], nodes: &[usize]) -> Dataset {
    let d = ds.dims();
    let mut parts = ds.clone().into_parts();
    let mut mask = parts
        .mask
        .clone()
        .unwrap_or_else(|| vec![true; d.samples * d.nodes]);
    for &s in samples {
        for &n in nodes {
            mask[s * d.nodes + n] = false;
            for t in 0..d.frames {
                let o = ((s * d.frames + t) * d.nodes + n) * d.state_dims;
                parts.state[o..o + d.state_dims].fill(0.0);
            }
        }
    }
    parts.mask = Some(mask);
    Dataset::from_parts(parts).unwrap()
}

/// The same data with every action delayed by `k` frames (`a'_t = a_{t−k}`, zero before).
pub fn delay_actions(ds: &Dataset, k: usize) -> Dataset {
    let d = ds.dims();
    let mut parts = ds.clone().into_parts();
    let f = d.action_dims;
    for s in 0..d.samples {
        for t in (0..d.frames).rev() {
            let o = (s * d.frames + t) * f;
            if t >= k {
                let src = (s * d.frames + t - k) * f;
                let v: Vec<f32> = parts.actions[src..src + f].to_vec();
                parts.actions[o..o + f].copy_from_slice(&v);
            } else {
                parts.actions[o..o + f].fill(0.0);
            }
        }
    }
    Dataset::from_parts(parts).unwrap()
}

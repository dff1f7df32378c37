//! The fused LSTM cell ([`Tape::lstm_cell`]) against the same cell written op by op, at the
//! LSTM baseline's thesis size: two layers of width 256 over 32 samples × 12 nodes = 384
//! columns, 59 steps (50 burn-in frames and 10 predictions), forward and backward through the
//! tape with the gate products included. One thread; the two sides alternate and the fastest of
//! `REPS` runs of each is reported with the tape's memory, and the two sides' gradients are
//! checked to be bit-identical.
//!
//! Run: `cargo run --release -p smg-autodiff --example lstm_cell_bench`

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use faer::{Mat, Par};
use smg_autodiff::{Gradients, ParamId, Tape, Var};

#[path = "../tests/common/lstm_unfused.rs"]
mod lstm_unfused;
use lstm_unfused::cell_unfused;

#[path = "common/lcg.rs"]
mod lcg;
use lcg::lcg;

const H: usize = 256;
const COLS: usize = 384;
const LAYERS: usize = 2;
const STEPS: usize = 59;
const REPS: usize = 7;

/// One forward and backward pass; returns the gradients.
fn pass(t: &mut Tape<f32>, params: &[Mat<f32>], xs: &[Mat<f32>], fused: bool) -> Gradients<f32> {
    t.reset();
    let p: Vec<Var> = params
        .iter()
        .enumerate()
        .map(|(k, m)| t.param(ParamId(k as u32), m))
        .collect();
    let mut h: Vec<Var> = (0..LAYERS).map(|_| t.full(H, COLS, 0.0)).collect();
    let mut c = h.clone();
    let mut loss = None;
    for x in xs {
        let mut input = t.constant_from(x);
        for l in 0..LAYERS {
            let w = &p[4 * l..4 * l + 4];
            let gi = t.matmul(w[0], input);
            let gh = t.matmul(w[1], h[l]);
            (h[l], c[l]) = if fused {
                t.lstm_cell(gi, gh, w[2], w[3], c[l])
            } else {
                cell_unfused(t, gi, gh, w[2], w[3], c[l])
            };
            input = h[l];
        }
        let s = t.sum(input);
        loss = Some(match loss {
            None => s,
            Some(l) => t.add(l, s),
        });
    }
    let mut grads = Gradients::new();
    t.backward(loss.unwrap(), &mut grads);
    grads
}

fn main() {
    faer::set_global_parallelism(Par::Seq);
    let mut params = Vec::new();
    for l in 0..LAYERS {
        let seed = 10 * l as u64;
        params.extend([
            lcg(4 * H, H, seed + 1),
            lcg(4 * H, H, seed + 2),
            lcg(4 * H, 1, seed + 3),
            lcg(4 * H, 1, seed + 4),
        ]);
    }
    let xs: Vec<Mat<f32>> = (0..STEPS).map(|k| lcg(H, COLS, 100 + k as u64)).collect();
    let mut tapes = [Tape::<f32>::new(), Tape::<f32>::new()];
    let mut best = [f64::INFINITY; 2];
    let mut grads: [Option<Gradients<f32>>; 2] = [None, None];
    for _ in 0..REPS {
        for (side, fused) in [(0, false), (1, true)] {
            let t0 = Instant::now();
            let g = pass(&mut tapes[side], &params, &xs, fused);
            best[side] = best[side].min(t0.elapsed().as_secs_f64());
            grads[side] = Some(g);
        }
    }
    let (gu, gf) = (grads[0].as_ref().unwrap(), grads[1].as_ref().unwrap());
    for k in 0..params.len() {
        let (a, b) = (
            gu.get(ParamId(k as u32)).unwrap(),
            gf.get(ParamId(k as u32)).unwrap(),
        );
        let same = (0..a.ncols()).all(|j| {
            a.col_as_slice(j)
                .iter()
                .zip(b.col_as_slice(j))
                .all(|(x, y)| x.to_bits() == y.to_bits())
        });
        assert!(same, "parameter {k}: gradients differ");
    }
    let mib = |t: &Tape<f32>| t.memory().elements as f64 * 4.0 / (1 << 20) as f64;
    println!(
        "LSTM {LAYERS} × {H}, {COLS} columns, {STEPS} steps, forward + backward, one thread, fastest of {REPS}:"
    );
    println!(
        "  op by op   {:8.1} ms   tape {:7.0} MiB",
        best[0] * 1e3,
        mib(&tapes[0])
    );
    println!(
        "  fused      {:8.1} ms   tape {:7.0} MiB",
        best[1] * 1e3,
        mib(&tapes[1])
    );
    println!(
        "  speed-up {:.2}×, memory {:.2}× less; gradients bit-identical",
        best[0] / best[1],
        mib(&tapes[0]) / mib(&tapes[1])
    );
}

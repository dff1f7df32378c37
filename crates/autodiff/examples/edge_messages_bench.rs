//! How close the fused edge-message op ([`Tape::edge_messages`]) runs to faer's matrix
//! product: one NRI decoder message layer (H = 256, ReLU, 16 samples × 132 edges = 2112 edge
//! columns — one batch shard of the `smg bench train-step` configuration), forward and
//! backward through the tape, against faer alone computing the same products (three
//! 256 × 256 × 2112 products in 256-column blocks: the forward product, the weight gradient
//! and the input gradient) on preallocated buffers. One thread; the two sides alternate and
//! the fastest of `REPS` runs of each is reported, which is robust to other load on the
//! machine.
//!
//! Run: `cargo run --release -p smg-autodiff --example edge_messages_bench`

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;
use std::time::Instant;

use faer::linalg::matmul::matmul as mm;
use faer::{Accum, Mat, Par};
use smg_autodiff::{Gradients, MessageAct, ParamId, Tape};

#[path = "common/lcg.rs"]
mod lcg;
use lcg::lcg;

const H: usize = 256;
const SAMPLES: usize = 16;
const NODES: usize = 12;
const BLOCK: usize = 256;
const REPS: usize = 200;

fn main() {
    faer::set_global_parallelism(Par::Seq);
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    for b in 0..SAMPLES {
        for i in 0..NODES {
            for j in 0..NODES {
                if i != j {
                    src.push(b * NODES + j);
                    dst.push(b * NODES + i);
                }
            }
        }
    }
    let (e, n) = (src.len(), SAMPLES * NODES);
    let inputs = [
        lcg(H, n, 1),
        lcg(H, n, 2),
        lcg(H, 1, 3),
        lcg(H, H, 4),
        lcg(H, 1, 5),
        lcg(1, e, 6),
    ];
    let mut tape = Tape::<f32>::new();
    let mut grads = Gradients::new();
    // The raw side: the same three products, block by block.
    let (w, x) = (lcg(H, H, 7), lcg(H, e, 8));
    let (mut y, mut dw, mut dx) = (Mat::<f32>::zeros(H, e), Mat::zeros(H, H), Mat::zeros(H, e));
    let (mut op_fwd, mut op_bwd, mut raw) = (f64::MAX, f64::MAX, f64::MAX);
    for _ in 0..REPS {
        tape.reset();
        grads.zero();
        let t0 = Instant::now();
        let v: Vec<_> = inputs
            .iter()
            .enumerate()
            .map(|(i, m)| tape.param(ParamId(i as u32), m))
            .collect();
        let out = tape.edge_messages(
            v[0],
            v[1],
            Some(v[2]),
            v[3],
            Some(v[4]),
            v[5],
            &src,
            &dst,
            n,
            MessageAct::Relu,
        );
        let loss = tape.sum(out);
        let t1 = Instant::now();
        tape.backward(loss, &mut grads);
        let t2 = Instant::now();
        op_fwd = op_fwd.min((t1 - t0).as_secs_f64());
        op_bwd = op_bwd.min((t2 - t1).as_secs_f64());
        black_box(tape.scalar(loss));

        let t0 = Instant::now();
        for c0 in (0..e).step_by(BLOCK) {
            let k = BLOCK.min(e - c0);
            let xb = x.as_ref().subcols(c0, k);
            mm(
                y.as_mut().subcols_mut(c0, k),
                Accum::Replace,
                w.as_ref(),
                xb,
                1.0,
                Par::Seq,
            );
            let yb = y.as_ref().subcols(c0, k);
            mm(dw.as_mut(), Accum::Add, yb, xb.transpose(), 1.0, Par::Seq);
            let dxb = dx.as_mut().subcols_mut(c0, k);
            mm(dxb, Accum::Replace, w.transpose(), yb, 1.0, Par::Seq);
        }
        raw = raw.min(t0.elapsed().as_secs_f64());
        black_box((&y, &dw, &dx));
    }
    let flop = 3.0 * 2.0 * (H * H * e) as f64;
    let op = op_fwd + op_bwd;
    println!(
        "edge_messages, H = {H}, {e} edges, 1 thread, fastest of {REPS} (alternating):\n  \
         op forward {:.3} ms + backward {:.3} ms = {:.3} ms ({:.0} GFLOP/s of products)\n  \
         faer, the same three products alone: {:.3} ms ({:.0} GFLOP/s)\n  \
         op / raw products = {:.3}",
        op_fwd * 1e3,
        op_bwd * 1e3,
        op * 1e3,
        flop / op / 1e9,
        raw * 1e3,
        flop / raw / 1e9,
        op / raw
    );
}

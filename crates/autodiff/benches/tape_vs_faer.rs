//! Tape overhead on the NRI edge-MLP shape: input 512 → 256 hidden over 4224 columns
//! (batch 32 × 132 edges), forward + backward, through the tape versus the same work called
//! directly on faer (with hand-written loops for the elementwise parts).
//!
//! Both sides compute, from node features `H` (512 × 384 = 32 samples × 12 nodes):
//! `X = gather(H, senders)` (node → edge), `Z = W·X (+ b)`, `Y = elu(Z)` or `Y = Z`,
//! `loss = Σ Y`, and the gradients `dW`, `db`, `dH` (scatter-add back onto nodes).
//! Runs alternate between the two sides and the median of each is reported.
//!
//! Run: `cargo bench -p smg-autodiff --bench tape_vs_faer`

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::hint::black_box;
use std::time::Instant;

use faer::{Accum, Mat, Par};
use smg_autodiff::{Gradients, ParamId, Tape};

const IN: usize = 512;
const OUT: usize = 256;
const BATCH: usize = 32;
const NODES: usize = 12;

fn senders() -> Vec<usize> {
    // NRI order: edge (i, j), i ≠ j, receiver i, sender j; batched by offsetting nodes.
    let mut s = Vec::with_capacity(BATCH * NODES * (NODES - 1));
    for b in 0..BATCH {
        for i in 0..NODES {
            for j in 0..NODES {
                if i != j {
                    s.push(b * NODES + j);
                }
            }
        }
    }
    s
}

fn lcg_mat(r: usize, c: usize, seed: u64) -> Mat<f32> {
    let mut state = seed;
    Mat::from_fn(r, c, |_, _| {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.1
    })
}

struct Raw {
    x: Mat<f32>,
    z: Mat<f32>,
    dz: Mat<f32>,
    dx: Mat<f32>,
    dw: Mat<f32>,
    db: Mat<f32>,
    dh: Mat<f32>,
}

impl Raw {
    fn new(e: usize, n: usize) -> Self {
        Self {
            x: Mat::zeros(IN, e),
            z: Mat::zeros(OUT, e),
            dz: Mat::zeros(OUT, e),
            dx: Mat::zeros(IN, e),
            dw: Mat::zeros(OUT, IN),
            db: Mat::zeros(OUT, 1),
            dh: Mat::zeros(IN, n),
        }
    }

    /// The same computation written directly against faer, buffers preallocated.
    fn step(&mut self, h: &Mat<f32>, w: &Mat<f32>, b: &Mat<f32>, src: &[usize], full: bool) -> f32 {
        let par = Par::Seq;
        for (k, &s) in src.iter().enumerate() {
            self.x
                .col_as_slice_mut(k)
                .copy_from_slice(h.col_as_slice(s));
        }
        faer::linalg::matmul::matmul(
            self.z.as_mut(),
            Accum::Replace,
            w.as_ref(),
            self.x.as_ref(),
            1.0,
            par,
        );
        let mut loss = 0.0f32;
        let bias = b.col_as_slice(0);
        for j in 0..src.len() {
            let z = self.z.col_as_slice_mut(j);
            let dz = self.dz.col_as_slice_mut(j);
            if full {
                for ((z, d), &bb) in z.iter_mut().zip(dz.iter_mut()).zip(bias) {
                    let v = *z + bb;
                    let y = if v > 0.0 {
                        v
                    } else {
                        smg_autodiff::exp_f32(v) - 1.0
                    };
                    loss += y;
                    *d = if v > 0.0 { 1.0 } else { y + 1.0 };
                    *z = y;
                }
            } else {
                for (z, d) in z.iter().zip(dz.iter_mut()) {
                    loss += *z;
                    *d = 1.0;
                }
            }
        }
        faer::linalg::matmul::matmul(
            self.dw.as_mut(),
            Accum::Replace,
            self.dz.as_ref(),
            self.x.transpose(),
            1.0,
            par,
        );
        if full {
            let db = self.db.col_as_slice_mut(0);
            db.fill(0.0);
            for j in 0..src.len() {
                for (d, &g) in db.iter_mut().zip(self.dz.col_as_slice(j)) {
                    *d += g;
                }
            }
        }
        faer::linalg::matmul::matmul(
            self.dx.as_mut(),
            Accum::Replace,
            w.transpose(),
            self.dz.as_ref(),
            1.0,
            par,
        );
        for j in 0..self.dh.ncols() {
            self.dh.col_as_slice_mut(j).fill(0.0);
        }
        for (k, &s) in src.iter().enumerate() {
            for (d, &g) in self
                .dh
                .col_as_slice_mut(s)
                .iter_mut()
                .zip(self.dx.col_as_slice(k))
            {
                *d += g;
            }
        }
        loss
    }
}

fn tape_step(
    tape: &mut Tape<f32>,
    grads: &mut Gradients<f32>,
    h: &Mat<f32>,
    w: &Mat<f32>,
    b: &Mat<f32>,
    src: &[usize],
    full: bool,
) -> f32 {
    tape.reset();
    grads.zero();
    let hv = tape.param(ParamId(0), h);
    let wv = tape.param(ParamId(1), w);
    let x = tape.gather_cols(hv, src);
    let mut y = tape.matmul(wv, x);
    if full {
        let bv = tape.param(ParamId(2), b);
        y = tape.add_col(y, bv);
        y = tape.elu(y, 1.0);
    }
    let loss = tape.sum(y);
    tape.backward(loss, grads);
    tape.scalar(loss)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    // `cargo bench` passes `--bench`; anything else (e.g. `cargo test --benches`) runs once.
    let quick = !std::env::args().any(|a| a == "--bench");
    smg_autodiff::set_parallelism(smg_autodiff::Parallelism::Sequential);
    let src = senders();
    let e = src.len();
    let n = BATCH * NODES;
    let h = lcg_mat(IN, n, 1);
    let w = lcg_mat(OUT, IN, 2);
    let b = lcg_mat(OUT, 1, 3);
    let flops = 3.0 * 2.0 * (OUT * IN * e) as f64;
    let (warm, reps) = if quick { (1, 2) } else { (5, 41) };
    println!(
        "NRI edge layer: {IN} -> {OUT} over {e} columns (batch {BATCH} x {} edges), one thread",
        NODES * (NODES - 1)
    );
    for (name, full) in [
        ("linear (W·gather(H))", false),
        ("linear + bias + ELU", true),
    ] {
        let mut raw = Raw::new(e, n);
        let mut tape = Tape::new();
        let mut grads = Gradients::new();
        let (mut tr, mut tt) = (Vec::new(), Vec::new());
        for rep in 0..warm + reps {
            let t0 = Instant::now();
            let lr = black_box(raw.step(&h, &w, &b, &src, full));
            let t1 = Instant::now();
            let lt = black_box(tape_step(&mut tape, &mut grads, &h, &w, &b, &src, full));
            let t2 = Instant::now();
            assert!(
                (lr - lt).abs() <= 1e-3 * lr.abs().max(1.0),
                "raw {lr} vs tape {lt}"
            );
            if rep >= warm {
                tr.push((t1 - t0).as_secs_f64());
                tt.push((t2 - t1).as_secs_f64());
            }
        }
        let (mr, mt) = (median(tr), median(tt));
        println!(
            "{name:24} raw faer {:7.2} ms ({:5.1} GFLOP/s)   tape {:7.2} ms ({:5.1} GFLOP/s)   ratio tape/raw = {:.3}",
            mr * 1e3,
            flops / mr / 1e9,
            mt * 1e3,
            flops / mt / 1e9,
            mt / mr
        );
    }
}

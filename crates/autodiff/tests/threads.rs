//! Matrix products give bit-identical results whatever their parallelism
//! ([`set_parallelism`]). Its own test binary: the parallelism setting is process-wide.
//!
//! The shapes cover the training steps at the thesis' sizes (LSTM gates, the NRI message
//! layers and their weight gradients, whose inner dimension is the batch's edge count),
//! awkward sizes around faer's blocking, and matrix–vector products (the RNN decoder's
//! first step from the zero state), for which faer itself would split the inner dimension
//! over threads and change the rounding.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::num::NonZeroUsize;

use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use smg_autodiff::{Gradients, Parallelism, ParamId, Tape, random_mat, set_parallelism};

/// Forward `a·b` (and `aᵀ·c`, `a·dᵀ` through `matmul_t`) and the gradients of a weighted sum
/// with respect to both operands, under `par`.
fn products(par: Parallelism, m: usize, k: usize, n: usize, seed: u64) -> Vec<Mat<f32>> {
    set_parallelism(par);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let a = f32_mat(m, k, &mut rng);
    let b = f32_mat(k, n, &mut rng);
    let c = f32_mat(m, n, &mut rng);
    let d = f32_mat(n, k, &mut rng);
    let w = f32_mat(m, n, &mut rng);
    let mut t = Tape::<f32>::new();
    let (av, bv) = (t.param(ParamId(0), &a), t.param(ParamId(1), &b));
    let (cv, dv) = (t.param(ParamId(2), &c), t.param(ParamId(3), &d));
    let ab = t.matmul(av, bv);
    let atc = t.matmul_t(av, true, cv, false);
    let adt = t.matmul_t(av, false, dv, true);
    let wv = t.constant_from(&w);
    let s = t.add(ab, adt);
    let s = t.mul(s, wv);
    let l1 = t.sum(s);
    let l2 = t.sum(atc);
    let loss = t.add(l1, l2);
    let mut g = Gradients::new();
    t.backward(loss, &mut g);
    let mut out = vec![
        t.value(ab).clone(),
        t.value(atc).clone(),
        t.value(adt).clone(),
    ];
    for id in 0..4 {
        out.push(g.get(ParamId(id)).unwrap().clone());
    }
    set_parallelism(Parallelism::Sequential);
    out
}

fn f32_mat(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> Mat<f32> {
    let x = random_mat(rows, cols, -1.0, 1.0, rng);
    Mat::from_fn(rows, cols, |i, j| x[(i, j)] as f32)
}

fn bits(m: &Mat<f32>) -> Vec<u32> {
    let mut v = Vec::with_capacity(m.nrows() * m.ncols());
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            v.push(m[(i, j)].to_bits());
        }
    }
    v
}

#[test]
fn products_and_their_gradients_do_not_depend_on_the_thread_count() {
    let shapes = [
        (1024, 256, 384), // LSTM gates: 4H × H · H × (batch · nodes)
        (256, 256, 4224), // message layer over a batch's edges
        (256, 4224, 256), // its weight gradient: inner dimension = edges
        (256, 2112, 256), // the same per batch shard
        (4, 256, 4224),   // thin (own dot-product path)
        (37, 513, 129),   // off every block size
        (300, 64, 2000),
        (256, 256, 1), // matrix–vector: faer splits the inner dimension over threads
        (256, 640, 1),
        (1, 640, 256),
        (1024, 1024, 1),
    ];
    for (i, &(m, k, n)) in shapes.iter().enumerate() {
        let seq = products(Parallelism::Sequential, m, k, n, i as u64);
        for threads in [2, 3] {
            let par = Parallelism::Rayon(NonZeroUsize::new(threads).unwrap());
            let got = products(par, m, k, n, i as u64);
            for (r, (x, y)) in seq.iter().zip(&got).enumerate() {
                assert!(
                    bits(x) == bits(y),
                    "{m}×{k}·{k}×{n}: result {r} differs between 1 and {threads} threads"
                );
            }
        }
    }
}

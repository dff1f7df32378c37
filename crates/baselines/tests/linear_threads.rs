//! LINEAR's closed-form fit gives bit-identical weights whatever the process-wide parallelism
//! (`smg_autodiff::set_parallelism`, which also sets faer's global parallelism). Its own test
//! binary: the setting is process-wide.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::num::NonZeroUsize;

use smg_autodiff::{Parallelism, set_parallelism};
use smg_baselines::{FitOptions, LinearModel};

#[test]
fn closed_form_fit_does_not_depend_on_the_thread_count() {
    // The thesis' input size: 12 nodes × 3 dims over 5 frames and 6 frames of 4 actions:
    // 204 inputs, so the normal equations are 205 × 205 (faer's blocked Cholesky path).
    let (c, a) = (5, 6);
    let sys = common::linear_system(16, 40, 12, 3, 4, c, a, 11);
    let train = sys.data.select(&(0..12).collect::<Vec<_>>()).unwrap();
    let valid = sys.data.select(&(12..16).collect::<Vec<_>>()).unwrap();
    let cfg = common::linear_cfg(c, a, true);
    let fit = |p: Parallelism| {
        set_parallelism(p);
        let m = LinearModel::fit(&train, &valid, &cfg, &FitOptions::default())
            .unwrap()
            .model;
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let w = m.weight();
        let w: Vec<f32> = (0..w.ncols())
            .flat_map(|j| (0..w.nrows()).map(move |i| w[(i, j)]))
            .collect();
        (bits(&w), bits(&m.bias()))
    };
    let seq = fit(Parallelism::Sequential);
    for threads in [2, 3] {
        let par = fit(Parallelism::Rayon(NonZeroUsize::new(threads).unwrap()));
        assert!(seq == par, "weights differ with {threads} threads");
    }
    set_parallelism(Parallelism::Sequential);
}

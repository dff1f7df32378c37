//! Computes, on our Testset 2 (120 samples × 100 frames), the figures that
//! `shared/reference/softhand.md` measured on the thesis' SOFA Testset 2, for comparison.
//!
//! `cargo run -p smg-softhand --release --example calibrate`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use smg_softhand::suite::{SetName, SuiteConfig, generate_set};

fn stats(v: &[f64]) -> (f64, f64, f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    let (lo, hi) = v
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(*x), b.max(*x)));
    (mean, std, lo, hi)
}

fn main() {
    let ds = generate_set(&SuiteConfig::default(), SetName::Testset2, &|_| {}).unwrap();
    let d = ds.dims();
    let p = |s: usize, t: usize, n: usize| {
        let v = ds.state_at(s, t, n);
        [v[0] as f64, v[1] as f64, v[2] as f64]
    };
    let rad = |q: [f64; 3]| (q[0] * q[0] + q[2] * q[2]).sqrt();
    let dist = |a: [f64; 3], b: [f64; 3]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let (
        mut radius,
        mut base_y,
        mut base_dev,
        mut spacing,
        mut chord,
        mut tip_rad,
        mut speed,
        mut tip_speed,
    ) = (
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
    );
    let (mut span_h, mut span_v, mut out_of_plane) = (vec![], vec![], vec![]);
    for s in 0..d.samples {
        for f in 0..4 {
            let (ti, mi, bi) = (3 * f, 3 * f + 1, 3 * f + 2);
            let mean_base: Vec<f64> = (0..3)
                .map(|k| (0..d.frames).map(|t| p(s, t, bi)[k]).sum::<f64>() / d.frames as f64)
                .collect();
            let (mut h_lo, mut h_hi, mut v_lo, mut v_hi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            for t in 0..d.frames {
                let (tp, mp, bp) = (p(s, t, ti), p(s, t, mi), p(s, t, bi));
                radius.push(rad(bp));
                base_y.push(bp[1]);
                base_dev.push(dist(bp, [mean_base[0], mean_base[1], mean_base[2]]));
                spacing.push(dist(tp, mp));
                spacing.push(dist(mp, bp));
                chord.push(dist(tp, bp));
                tip_rad.push(rad(tp) - rad(bp));
                // out-of-plane offset of the tip from the base's radial plane
                let (c, sn) = (bp[0] / rad(bp), bp[2] / rad(bp));
                out_of_plane.push(-sn * tp[0] + c * tp[2]);
                h_lo = h_lo.min(rad(tp));
                h_hi = h_hi.max(rad(tp));
                v_lo = v_lo.min(tp[1]);
                v_hi = v_hi.max(tp[1]);
                if t > 0 {
                    for n in [ti, mi, bi] {
                        speed.push(dist(p(s, t, n), p(s, t - 1, n)));
                    }
                    tip_speed.push(dist(tp, p(s, t - 1, ti)));
                }
            }
            span_h.push(h_hi - h_lo);
            span_v.push(v_hi - v_lo);
        }
    }
    let show = |name: &str, v: &[f64]| {
        let (m, sd, lo, hi) = stats(v);
        println!("| {name} | {m:.2} | {sd:.2} | {lo:.2} | {hi:.2} |");
    };
    println!("| Testset 2 figure (mm) | mean | std | min | max |\n|---|---|---|---|---|");
    show("base radius", &radius);
    show("base y", &base_y);
    show("base distance from its mean", &base_dev);
    show("spacing of consecutive points", &spacing);
    show("base-to-tip chord", &chord);
    show("tip radial offset from base (+ = outward)", &tip_rad);
    show("tip out-of-plane offset", &out_of_plane);
    show("speed per frame, all points", &speed);
    show("speed per frame, tip", &tip_speed);
    show("tip radial span per sample", &span_h);
    show("tip vertical span per sample", &span_v);
}

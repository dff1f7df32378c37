//! Property tests on random inputs (seeded, so failures reproduce): each property compares the
//! crate against an independent computation or an invariance that a wrong implementation breaks.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smg_metrics::{
    EdgeMetrics, EdgeView, MmScale, PredictionView, SeedSummary, edges_to_matrix,
    fixed_label_scores, matrix_to_edges, mse_dist, num_edges, step_errors,
};

const CASES: u64 = 200;

struct Case {
    b: usize,
    h: usize,
    n: usize,
    d: usize,
    pred: Vec<f32>,
    target: Vec<f32>,
    ctx: Vec<f32>,
    mask: Vec<bool>,
}

fn random_case(rng: &mut ChaCha8Rng) -> Case {
    let b = rng.random_range(1..4usize);
    let h = rng.random_range(1..7usize);
    let n = rng.random_range(1..6usize);
    let d = rng.random_range(1..4usize);
    let len = b * h * n * d;
    let target: Vec<f32> = (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let pred: Vec<f32> = target
        .iter()
        .map(|&y| y + rng.random_range(-0.3f32..0.3))
        .collect();
    let ctx: Vec<f32> = (0..b * n * d)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    let mut mask: Vec<bool> = (0..b * n).map(|_| rng.random_range(0..4) > 0).collect();
    mask[rng.random_range(0..b * n)] = true;
    Case {
        b,
        h,
        n,
        d,
        pred,
        target,
        ctx,
        mask,
    }
}

impl Case {
    fn view(&self) -> PredictionView<'_> {
        PredictionView::new(&self.pred, &self.target, self.b, self.h, self.n, self.d)
            .with_mask(&self.mask)
    }
    fn idx(&self, b: usize, t: usize, n: usize, d: usize) -> usize {
        ((b * self.h + t) * self.n + n) * self.d + d
    }
}

fn rel_close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn mse_k_cumulative_and_brute_force_agree() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..CASES {
        let c = random_case(&mut rng);
        let s = step_errors(&c.view()).unwrap();
        let cum = s.cumulative();
        let curve = s.mse_k_curve();
        for k in 1..=c.h {
            // MSE_k · k = C_k; C_k − C_{k−1} = e_k; C is non-decreasing.
            assert!(rel_close(s.mse_k(k).unwrap() * k as f64, cum[k - 1], 1e-12));
            assert!(rel_close(curve[k - 1], s.mse_k(k).unwrap(), 1e-12));
            let prev = if k > 1 { cum[k - 2] } else { 0.0 };
            assert!(rel_close(
                cum[k - 1] - prev,
                s.error_at_step(k).unwrap(),
                1e-9
            ));
            assert!(cum[k - 1] >= prev);
            // MSE_k lies between the smallest and largest step error of the window.
            let w = &s.per_step[..k];
            let lo = w.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = w.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let m = s.mse_k(k).unwrap();
            assert!(m >= lo - 1e-15 && m <= hi + 1e-15);
            // Brute force: pooled mean over every valid value of the first k steps.
            let (mut sum, mut cnt) = (0.0f64, 0usize);
            for b in 0..c.b {
                for n in 0..c.n {
                    if !c.mask[b * c.n + n] {
                        continue;
                    }
                    for t in 0..k {
                        for d in 0..c.d {
                            let i = c.idx(b, t, n, d);
                            let e = c.pred[i] as f64 - c.target[i] as f64;
                            sum += e * e;
                            cnt += 1;
                        }
                    }
                }
            }
            assert!(rel_close(m, sum / cnt as f64, 1e-12));
        }
    }
}

#[test]
fn masked_values_never_matter() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..CASES {
        let c = random_case(&mut rng);
        let s0 = step_errors(&c.view()).unwrap();
        let d0 = mse_dist(&c.view(), &c.ctx, 1e-6).unwrap();
        let mut c2 = Case { ..c };
        for b in 0..c2.b {
            for n in 0..c2.n {
                if c2.mask[b * c2.n + n] {
                    continue;
                }
                for t in 0..c2.h {
                    for d in 0..c2.d {
                        let i = c2.idx(b, t, n, d);
                        c2.pred[i] = 1e6;
                        c2.target[i] = -1e6;
                    }
                }
                for d in 0..c2.d {
                    c2.ctx[(b * c2.n + n) * c2.d + d] = 123.0;
                }
            }
        }
        assert_eq!(step_errors(&c2.view()).unwrap(), s0);
        assert_eq!(mse_dist(&c2.view(), &c2.ctx, 1e-6).unwrap(), d0);
    }
}

#[test]
fn position_metrics_are_invariant_to_node_order() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..CASES {
        let c = random_case(&mut rng);
        // A random permutation of the nodes (Fisher–Yates).
        let mut perm: Vec<usize> = (0..c.n).collect();
        for i in (1..c.n).rev() {
            perm.swap(i, rng.random_range(0..=i));
        }
        let mut p = Case {
            pred: c.pred.clone(),
            target: c.target.clone(),
            ctx: c.ctx.clone(),
            mask: c.mask.clone(),
            ..c
        };
        for b in 0..c.b {
            for (new, &old) in perm.iter().enumerate() {
                p.mask[b * c.n + new] = c.mask[b * c.n + old];
                for d in 0..c.d {
                    p.ctx[(b * c.n + new) * c.d + d] = c.ctx[(b * c.n + old) * c.d + d];
                    for t in 0..c.h {
                        p.pred[c.idx(b, t, new, d)] = c.pred[c.idx(b, t, old, d)];
                        p.target[c.idx(b, t, new, d)] = c.target[c.idx(b, t, old, d)];
                    }
                }
            }
        }
        let (s0, s1) = (
            step_errors(&c.view()).unwrap(),
            step_errors(&p.view()).unwrap(),
        );
        for (a, b) in s0.per_step.iter().zip(&s1.per_step) {
            assert!(rel_close(*a, *b, 1e-12));
        }
        let (d0, d1) = (
            mse_dist(&c.view(), &c.ctx, 1e-6).unwrap(),
            mse_dist(&p.view(), &p.ctx, 1e-6).unwrap(),
        );
        assert_eq!(d0.included, d1.included);
        for (a, b) in d0.per_k.iter().zip(&d1.per_k) {
            assert_eq!(a.is_some(), b.is_some());
            if let (Some(a), Some(b)) = (a, b) {
                assert!(rel_close(*a, *b, 1e-12));
            }
        }
    }
}

/// An independent `MSE_dist` written straight from the formula, window by window.
fn mse_dist_reference(c: &Case, k: usize, min_travel: f64) -> Option<f64> {
    let mut ratios = Vec::new();
    for b in 0..c.b {
        for n in 0..c.n {
            if !c.mask[b * c.n + n] {
                continue;
            }
            let pos = |t: usize, d: usize| -> f64 {
                if t == 0 {
                    c.ctx[(b * c.n + n) * c.d + d] as f64
                } else {
                    c.target[c.idx(b, t - 1, n, d)] as f64
                }
            };
            let travel: f64 = (1..=k)
                .map(|t| {
                    (0..c.d)
                        .map(|d| (pos(t, d) - pos(t - 1, d)).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .sum();
            if travel <= min_travel {
                continue;
            }
            let mut sse = 0.0;
            for t in 0..k {
                for d in 0..c.d {
                    let i = c.idx(b, t, n, d);
                    sse += (c.pred[i] as f64 - c.target[i] as f64).powi(2);
                }
            }
            ratios.push(sse / (k * c.d) as f64 / travel);
        }
    }
    (!ratios.is_empty()).then(|| ratios.iter().sum::<f64>() / ratios.len() as f64)
}

#[test]
fn mse_dist_matches_reference_and_scales_linearly() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for case in 0..CASES {
        let mut c = random_case(&mut rng);
        // Some cases freeze a random valid node so the exclusion path is exercised.
        if case % 3 == 0 {
            let (b, n) = (rng.random_range(0..c.b), rng.random_range(0..c.n));
            for d in 0..c.d {
                let v = c.ctx[(b * c.n + n) * c.d + d];
                for t in 0..c.h {
                    let i = c.idx(b, t, n, d);
                    c.target[i] = v;
                }
            }
        }
        let got = mse_dist(&c.view(), &c.ctx, 1e-6).unwrap();
        for k in 1..=c.h {
            match (got.at(k).unwrap(), mse_dist_reference(&c, k, 1e-6)) {
                (Some(a), Some(b)) => assert!(rel_close(a, b, 1e-12), "k={k}: {a} vs {b}"),
                (None, None) => {}
                other => panic!("k={k}: {other:?}"),
            }
        }
        // Scaling the data by s (exact power of two) scales MSE by s² and MSE_dist by s.
        let s = 4.0f32;
        let scaled = Case {
            pred: c.pred.iter().map(|v| v * s).collect(),
            target: c.target.iter().map(|v| v * s).collect(),
            ctx: c.ctx.iter().map(|v| v * s).collect(),
            mask: c.mask.clone(),
            ..c
        };
        let scale = MmScale::from_mm_per_unit(s as f64).unwrap();
        let direct = mse_dist(&scaled.view(), &scaled.ctx, 4e-6).unwrap();
        let converted = got.to_mm(scale).unwrap();
        assert_eq!(direct.included, converted.included);
        for (a, b) in direct.per_k.iter().zip(&converted.per_k) {
            match (a, b) {
                (Some(a), Some(b)) => assert!(rel_close(*a, *b, 1e-12)),
                (None, None) => {}
                other => panic!("{other:?}"),
            }
        }
        let se = step_errors(&scaled.view()).unwrap();
        let sm = step_errors(&c.view()).unwrap().to_mm(scale).unwrap();
        for (a, b) in se.per_step.iter().zip(&sm.per_step) {
            assert!(rel_close(*a, *b, 1e-12));
        }
    }
}

struct EdgeCase {
    b: usize,
    n: usize,
    k: usize,
    pred: Vec<u8>,
    truth: Vec<u8>,
    mask: Vec<bool>,
}

fn random_edges(rng: &mut ChaCha8Rng) -> EdgeCase {
    let b = rng.random_range(1..4usize);
    let n = rng.random_range(2..7usize);
    let k = rng.random_range(2..5usize);
    let e = num_edges(n);
    let truth: Vec<u8> = (0..b * e).map(|_| rng.random_range(0..k as u8)).collect();
    // Predictions: mostly a hidden relabelling of the truth, with noise.
    let mut hidden: Vec<u8> = (0..k as u8).collect();
    for i in (1..k).rev() {
        hidden.swap(i, rng.random_range(0..=i));
    }
    let pred: Vec<u8> = truth
        .iter()
        .map(|&t| {
            if rng.random_range(0..5) == 0 {
                rng.random_range(0..k as u8)
            } else {
                hidden[t as usize]
            }
        })
        .collect();
    let mask: Vec<bool> = (0..b * n).map(|_| rng.random_range(0..5) > 0).collect();
    EdgeCase {
        b,
        n,
        k,
        pred,
        truth,
        mask,
    }
}

impl EdgeCase {
    fn view(&self) -> EdgeView<'_, u8, u8> {
        EdgeView::new(&self.pred, &self.truth, self.b, self.n, self.k).with_mask(&self.mask)
    }
}

#[test]
fn best_permutation_is_invariant_to_relabelling_predictions() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..CASES {
        let c = random_edges(&mut rng);
        let m0 = EdgeMetrics::compute(&c.view()).unwrap();
        let mut sigma: Vec<u8> = (0..c.k as u8).collect();
        for i in (1..c.k).rev() {
            sigma.swap(i, rng.random_range(0..=i));
        }
        let relabelled = EdgeCase {
            pred: c.pred.iter().map(|&p| sigma[p as usize]).collect(),
            truth: c.truth.clone(),
            mask: c.mask.clone(),
            ..c
        };
        let m1 = EdgeMetrics::compute(&relabelled.view()).unwrap();
        let (a, b) = (&m0.best_permutation.pooled, &m1.best_permutation.pooled);
        assert_eq!(a.correct, b.correct);
        assert_eq!(a.f1, b.f1);
        // The best permutation never scores below the fixed labelling.
        assert!(a.correct >= m0.fixed.pooled.correct);
        assert!(b.correct >= m1.fixed.pooled.correct);
        // Exhaustive check: no permutation of the pooled confusion beats the chosen one.
        let pooled = {
            let mut p = smg_metrics::Confusion::new(c.k);
            for s in c.view().confusions().unwrap() {
                p.merge(&s).unwrap();
            }
            p
        };
        let mut perm: Vec<usize> = (0..c.k).collect();
        loop {
            assert!(pooled.permuted(&perm).correct() <= a.correct);
            // next permutation (lexicographic), written independently of the crate's.
            let Some(i) = (1..perm.len()).rev().find(|&i| perm[i - 1] < perm[i]) else {
                break;
            };
            let j = (i..perm.len())
                .rev()
                .find(|&j| perm[j] > perm[i - 1])
                .unwrap();
            perm.swap(i - 1, j);
            perm[i..].reverse();
        }
    }
}

#[test]
fn edge_counts_are_consistent_and_ignore_masked_nodes() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for _ in 0..CASES {
        let c = random_edges(&mut rng);
        let s = fixed_label_scores(&c.view()).unwrap();
        // Pooled counts are the sums of per-sample counts.
        let sum = |f: fn(&smg_metrics::EdgeScores) -> u64| s.per_sample.iter().map(f).sum::<u64>();
        assert_eq!(s.pooled.tp, sum(|x| x.tp));
        assert_eq!(s.pooled.fp, sum(|x| x.fp));
        assert_eq!(s.pooled.tn, sum(|x| x.tn));
        assert_eq!(s.pooled.fn_, sum(|x| x.fn_));
        assert_eq!(s.pooled.correct, sum(|x| x.correct));
        // Each sample counts exactly the edges among its present nodes.
        for (b, x) in s.per_sample.iter().enumerate() {
            let present = c.mask[b * c.n..(b + 1) * c.n]
                .iter()
                .filter(|&&v| v)
                .count();
            assert_eq!(x.edges as usize, num_edges(present));
            assert_eq!(x.tp + x.fp + x.tn + x.fn_, x.edges);
            if let (Some(p), Some(r), Some(f)) = (x.precision, x.recall, x.f1)
                && p > 0.0
                && r > 0.0
            {
                assert!(rel_close(f, 2.0 * p * r / (p + r), 1e-12));
            }
        }
        // Values on edges touching masked nodes never matter.
        let mut scrambled = EdgeCase {
            pred: c.pred.clone(),
            truth: c.truth.clone(),
            mask: c.mask.clone(),
            ..c
        };
        let e = num_edges(c.n);
        for b in 0..c.b {
            for idx in 0..e {
                let (i, j) = smg_metrics::edge_endpoints(c.n, idx).unwrap();
                if !c.mask[b * c.n + i] || !c.mask[b * c.n + j] {
                    scrambled.pred[b * e + idx] = rng.random_range(0..c.k as u8);
                    scrambled.truth[b * e + idx] = rng.random_range(0..c.k as u8);
                }
            }
        }
        assert_eq!(fixed_label_scores(&scrambled.view()).unwrap(), s);
    }
}

#[test]
fn edge_metrics_are_invariant_to_node_order() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..CASES {
        let c = random_edges(&mut rng);
        let n = c.n;
        let mut perm: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            perm.swap(i, rng.random_range(0..=i));
        }
        let relabel = |edges: &[u8]| -> Vec<u8> {
            let m = edges_to_matrix(edges, c.b, n, 0).unwrap();
            let mut out = vec![0u8; m.len()];
            for b in 0..c.b {
                for i in 0..n {
                    for j in 0..n {
                        out[(b * n + i) * n + j] = m[(b * n + perm[i]) * n + perm[j]];
                    }
                }
            }
            matrix_to_edges(&out, c.b, n).unwrap()
        };
        let mut mask = c.mask.clone();
        for b in 0..c.b {
            for i in 0..n {
                mask[b * n + i] = c.mask[b * n + perm[i]];
            }
        }
        let p = EdgeCase {
            pred: relabel(&c.pred),
            truth: relabel(&c.truth),
            mask,
            ..c
        };
        let (m0, m1) = (
            EdgeMetrics::compute(&c.view()).unwrap(),
            EdgeMetrics::compute(&p.view()).unwrap(),
        );
        assert_eq!(m0.fixed.pooled, m1.fixed.pooled);
        assert_eq!(m0.best_permutation.pooled, m1.best_permutation.pooled);
        assert_eq!(m0.fixed.per_sample, m1.fixed.per_sample);
    }
}

#[test]
fn seed_summary_properties() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..CASES {
        let n = rng.random_range(2..40usize);
        let xs: Vec<f64> = (0..n).map(|_| rng.random_range(-5.0..5.0)).collect();
        let s = SeedSummary::of(&xs).unwrap();
        let shift = rng.random_range(-100.0..100.0);
        let shifted: Vec<f64> = xs.iter().map(|x| x + shift).collect();
        let t = SeedSummary::of(&shifted).unwrap();
        assert!(rel_close(t.mean, s.mean + shift, 1e-12));
        assert!(rel_close(t.std.unwrap(), s.std.unwrap(), 1e-9));
        assert!(s.ci95_low.unwrap() <= s.mean && s.mean <= s.ci95_high.unwrap());
        // Naive variance formula as an independent check.
        let m = xs.iter().sum::<f64>() / n as f64;
        let var = (xs.iter().map(|x| x * x).sum::<f64>() - n as f64 * m * m) / (n - 1) as f64;
        assert!(rel_close(s.std.unwrap(), var.sqrt(), 1e-9));
        let q = smg_metrics::t_quantile_975(n - 1).unwrap();
        assert!(rel_close(
            s.ci95_half_width.unwrap(),
            q * var.sqrt() / (n as f64).sqrt(),
            1e-9
        ));
    }
}

#[test]
fn accumulating_batches_equals_one_view() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for _ in 0..CASES {
        let c = random_case(&mut rng);
        if c.b < 2 {
            continue;
        }
        let split = rng.random_range(1..c.b);
        let per_sample = c.h * c.n * c.d;
        let mut steps = smg_metrics::StepAccumulator::new(c.h, c.d);
        let mut dist = smg_metrics::DistAccumulator::new(c.h, c.d, 1e-6).unwrap();
        for (lo, hi) in [(0, split), (split, c.b)] {
            let v = PredictionView::new(
                &c.pred[lo * per_sample..hi * per_sample],
                &c.target[lo * per_sample..hi * per_sample],
                hi - lo,
                c.h,
                c.n,
                c.d,
            )
            .with_mask(&c.mask[lo * c.n..hi * c.n]);
            steps.add(&v).unwrap();
            dist.add(&v, &c.ctx[lo * c.n * c.d..hi * c.n * c.d])
                .unwrap();
        }
        let (s0, d0) = (
            step_errors(&c.view()).unwrap(),
            mse_dist(&c.view(), &c.ctx, 1e-6).unwrap(),
        );
        let (s1, d1) = (steps.finish().unwrap(), dist.finish().unwrap());
        assert_eq!(s0.count_per_step, s1.count_per_step);
        for (a, b) in s0.per_step.iter().zip(&s1.per_step) {
            assert!(rel_close(*a, *b, 1e-12));
        }
        assert_eq!(d0.included, d1.included);
        assert_eq!(d0.excluded, d1.excluded);
        for (a, b) in d0.per_k.iter().zip(&d1.per_k) {
            assert_eq!(a.is_some(), b.is_some());
            if let (Some(a), Some(b)) = (a, b) {
                assert!(rel_close(*a, *b, 1e-12));
            }
        }
    }
}

/// The edge path of the same contract: concatenating the `EdgeView::confusions()` of batches
/// of random sizes (with masked nodes) gives exactly the one-view `EdgeMetrics`, best
/// permutation included.
#[test]
fn edge_confusions_of_batches_equal_one_view() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut split_cases = 0u64;
    for _ in 0..CASES {
        let c = random_edges(&mut rng);
        let whole = EdgeMetrics::compute(&c.view()).unwrap();
        let e = num_edges(c.n);
        // cut the samples into 1..=b batches at random points
        let mut cuts: Vec<usize> = (1..c.b).filter(|_| rng.random_range(0..2) == 0).collect();
        cuts.insert(0, 0);
        cuts.push(c.b);
        split_cases += u64::from(cuts.len() > 2);
        let mut parts = Vec::new();
        for w in cuts.windows(2) {
            let (lo, hi) = (w[0], w[1]);
            let v = EdgeView::new(
                &c.pred[lo * e..hi * e],
                &c.truth[lo * e..hi * e],
                hi - lo,
                c.n,
                c.k,
            )
            .with_mask(&c.mask[lo * c.n..hi * c.n]);
            parts.extend(v.confusions().unwrap());
        }
        assert_eq!(EdgeMetrics::from_confusions(&parts, c.k).unwrap(), whole);
    }
    assert!(split_cases > CASES / 4, "{split_cases} cases were split");
}

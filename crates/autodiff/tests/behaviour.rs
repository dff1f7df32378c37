//! Behavioural tests: adjoint identities, training, numerical stability, buffer reuse, errors.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use faer::Mat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smg_autodiff::{Gradients, ParamId, Tape, random_mat};

fn dot(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
    let mut s = 0.0;
    for j in 0..a.ncols() {
        for i in 0..a.nrows() {
            s += a[(i, j)] * b[(i, j)];
        }
    }
    s
}

#[test]
fn gather_scatter_adjoint_identity() {
    // ⟨scatter(x), y⟩ = ⟨x, gather(y)⟩ for random index lists with repeats.
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    for trial in 0..20 {
        let rows = 1 + trial % 4;
        let n = 1 + (rng.next_u32() % 9) as usize;
        let e = 1 + (rng.next_u32() % 30) as usize;
        let idx: Vec<usize> = (0..e).map(|_| (rng.next_u32() as usize) % n).collect();
        let x = random_mat(rows, e, -1.0, 1.0, &mut rng);
        let y = random_mat(rows, n, -1.0, 1.0, &mut rng);
        let mut t = Tape::<f64>::new();
        let xv = t.constant_from(&x);
        let yv = t.constant_from(&y);
        let s = t.scatter_add_cols(xv, &idx, n);
        let g = t.gather_cols(yv, &idx);
        let lhs = dot(t.value(s), &y);
        let rhs = dot(&x, t.value(g));
        assert!(
            (lhs - rhs).abs() <= 1e-12 * (1.0 + lhs.abs()),
            "trial {trial}: <scatter(x), y> = {lhs} but <x, gather(y)> = {rhs}"
        );
    }
}

#[test]
fn scatter_add_sums_repeats_and_zeroes_unnamed_columns() {
    let mut t = Tape::<f64>::new();
    let x = t.constant(Mat::from_fn(1, 4, |_, j| (j + 1) as f64));
    let s = t.scatter_add_cols(x, &[2, 0, 2, 2], 4);
    let v = t.value(s);
    assert_eq!(
        [v[(0, 0)], v[(0, 1)], v[(0, 2)], v[(0, 3)]],
        [2.0, 0.0, 1.0 + 3.0 + 4.0, 0.0]
    );
}

/// A fixed nonlinear regression: y = sin(2x₁) + x₂² − 0.5 over 64 points.
fn regression_data() -> (Mat<f32>, Mat<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let x = Mat::<f32>::from_fn(2, 64, |_, _| {
        (rng.next_u32() as f32 / u32::MAX as f32) * 2.0 - 1.0
    });
    let y = Mat::<f32>::from_fn(1, 64, |_, j| {
        (2.0 * x[(0, j)]).sin() + x[(1, j)] * x[(1, j)] - 0.5
    });
    (x, y)
}

#[test]
fn two_layer_mlp_trains_by_sgd() {
    let (x, y) = regression_data();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let hidden = 32;
    let mut uni = |r: usize, c: usize, s: f32| {
        Mat::<f32>::from_fn(r, c, |_, _| {
            ((rng.next_u32() as f32 / u32::MAX as f32) * 2.0 - 1.0) * s
        })
    };
    let mut params = [
        uni(hidden, 2, 1.0),
        uni(hidden, 1, 0.5),
        uni(1, hidden, 1.0 / (hidden as f32).sqrt()),
        uni(1, 1, 0.1),
    ];
    let mut tape = Tape::<f32>::new();
    let mut grads = Gradients::new();
    let mut first = None;
    let mut last = f32::NAN;
    let lr = 0.1f32;
    for _step in 0..3000 {
        tape.reset();
        grads.zero();
        let w1 = tape.param(ParamId(0), &params[0]);
        let b1 = tape.param(ParamId(1), &params[1]);
        let w2 = tape.param(ParamId(2), &params[2]);
        let b2 = tape.param(ParamId(3), &params[3]);
        let xv = tape.constant_from(&x);
        let yv = tape.constant_from(&y);
        let h = tape.matmul(w1, xv);
        let h = tape.add_col(h, b1);
        let h = tape.tanh(h);
        let o = tape.matmul(w2, h);
        let o = tape.add_col(o, b2);
        let e = tape.sub(o, yv);
        let e = tape.square(e);
        let loss = tape.mean(e);
        last = tape.scalar(loss);
        first.get_or_insert(last);
        tape.backward(loss, &mut grads);
        for (k, p) in params.iter_mut().enumerate() {
            let g = grads.get(ParamId(k as u32)).unwrap();
            for j in 0..p.ncols() {
                for i in 0..p.nrows() {
                    p[(i, j)] -= lr * g[(i, j)];
                }
            }
        }
    }
    let first = first.unwrap();
    assert!(
        last * 100.0 <= first,
        "loss fell only from {first} to {last} (needs 100x)"
    );
}

#[test]
fn softmax_is_finite_for_huge_inputs() {
    let mut t = Tape::<f32>::new();
    let x = t.var(Mat::from_fn(3, 4, |i, j| {
        let s = if (i + j) % 2 == 0 { 1.0 } else { -1.0 };
        s * 1e4 * (1.0 + i as f32)
    }));
    let s = t.softmax(x);
    let l = t.log_softmax(x);
    let ls = t.sum(l);
    let ss = t.sum(s);
    let loss = t.add(ls, ss);
    for v in [s, l] {
        let m = t.value(v);
        for j in 0..m.ncols() {
            assert!(
                m.col_as_slice(j).iter().all(|x| x.is_finite()),
                "non-finite value"
            );
        }
    }
    // Each softmax column sums to 1.
    let m = t.value(s);
    for j in 0..m.ncols() {
        let c: f32 = m.col_as_slice(j).iter().sum();
        assert!((c - 1.0).abs() < 1e-6);
    }
    t.backward(loss, &mut Gradients::new());
    let g = t.grad(x).unwrap();
    for j in 0..g.ncols() {
        assert!(
            g.col_as_slice(j).iter().all(|x| x.is_finite()),
            "non-finite gradient"
        );
    }
}

#[test]
fn sigmoid_is_finite_and_saturates() {
    let mut t = Tape::<f32>::new();
    let x = t.constant(Mat::from_fn(1, 2, |_, j| if j == 0 { -1e4 } else { 1e4 }));
    let s = t.sigmoid(x);
    assert!(t.value(s)[(0, 0)] >= 0.0 && t.value(s)[(0, 0)] < 1e-37);
    assert_eq!(t.value(s)[(0, 1)], 1.0);
}

fn one_step(tape: &mut Tape<f32>, grads: &mut Gradients<f32>, w: &Mat<f32>, x: &Mat<f32>) -> f32 {
    tape.reset();
    grads.zero();
    let wv = tape.param(ParamId(0), w);
    let xv = tape.constant_from(x);
    let h = tape.matmul(wv, xv);
    let h = tape.relu(h);
    let idx: Vec<usize> = (0..20).map(|k| k % 7).collect();
    let e = tape.gather_cols(h, &idx);
    let e = tape.concat_rows(&[e, e]);
    let n = tape.scatter_add_cols(e, &idx, 7);
    let n = tape.softmax(n);
    // A matrix handed in by value every step must not accumulate in the pool.
    let half = tape.constant(Mat::from_fn(1, 7, |_, _| 0.5));
    let n = tape.mul_row(n, half);
    let loss = tape.sum(n);
    tape.backward(loss, grads);
    tape.scalar(loss)
}

#[test]
fn tape_reuse_does_not_grow_memory() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let w = Mat::<f32>::from_fn(8, 5, |_, _| rng.next_u32() as f32 / u32::MAX as f32 - 0.5);
    let x = Mat::<f32>::from_fn(5, 7, |_, _| rng.next_u32() as f32 / u32::MAX as f32 - 0.5);
    let mut tape = Tape::new();
    let mut grads = Gradients::new();
    let first_loss = one_step(&mut tape, &mut grads, &w, &x);
    let after_first = tape.memory();
    for _ in 0..1000 {
        let l = one_step(&mut tape, &mut grads, &w, &x);
        assert_eq!(l, first_loss, "same inputs, same loss, bit for bit");
    }
    assert_eq!(
        tape.memory(),
        after_first,
        "the tape grew while being reused"
    );
    assert!(after_first.buffers > 0);
}

#[test]
fn gradients_accumulate_until_zeroed() {
    let w = Mat::<f32>::from_fn(1, 1, |_, _| 3.0);
    let mut tape = Tape::new();
    let mut grads = Gradients::new();
    for k in 1..=3 {
        tape.reset();
        let wv = tape.param(ParamId(5), &w);
        let sq = tape.square(wv);
        let loss = tape.sum(sq);
        tape.backward(loss, &mut grads);
        assert_eq!(grads.get(ParamId(5)).unwrap()[(0, 0)], 6.0 * k as f32);
    }
    grads.zero();
    assert!(grads.get(ParamId(5)).is_none());
    assert!(
        grads.get(ParamId(0)).is_none(),
        "untouched ids have no gradient"
    );
    // The same parameter used twice in one graph accumulates both paths.
    tape.reset();
    let a = tape.param(ParamId(5), &w);
    let b = tape.param(ParamId(5), &w);
    let p = tape.mul(a, b);
    let loss = tape.sum(p);
    tape.backward(loss, &mut grads);
    assert_eq!(grads.get(ParamId(5)).unwrap()[(0, 0)], 6.0);
    assert!((grads.global_norm() - 6.0).abs() < 1e-12);
}

#[test]
fn recording_off_gives_same_values_and_no_gradients() {
    let w = Mat::<f32>::from_fn(3, 2, |i, j| (i as f32) - 0.5 * (j as f32));
    let x = Mat::<f32>::from_fn(2, 4, |i, j| 0.25 * (i + j) as f32);
    let run = |t: &mut Tape<f32>| {
        let wv = t.param(ParamId(0), &w);
        let xv = t.constant_from(&x);
        let h = t.matmul(wv, xv);
        let h = t.tanh(h);
        t.sum(h)
    };
    let mut on = Tape::new();
    let l_on = run(&mut on);
    let mut off = Tape::new();
    off.set_recording(false);
    let l_off = run(&mut off);
    assert_eq!(on.scalar(l_on), off.scalar(l_off));
    assert!(!off.requires_grad(l_off));
    let mut g = Gradients::new();
    off.backward(l_off, &mut g);
    assert_eq!(g.iter().count(), 0);
}

#[test]
fn f32_and_f64_agree() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let a64 = random_mat(4, 6, -1.0, 1.0, &mut rng);
    let a32 = Mat::<f32>::from_fn(4, 6, |i, j| a64[(i, j)] as f32);
    let mut t64 = Tape::<f64>::new();
    let mut t32 = Tape::<f32>::new();
    let v64 = t64.var_from(&a64);
    let v32 = t32.var_from(&a32);
    let l64 = {
        let s = t64.log_softmax(v64);
        let e = t64.elu(s, 1.0);
        t64.mean(e)
    };
    let l32 = {
        let s = t32.log_softmax(v32);
        let e = t32.elu(s, 1.0);
        t32.mean(e)
    };
    assert!((t64.scalar(l64) - t32.scalar(l32) as f64).abs() < 1e-5);
    t64.backward(l64, &mut Gradients::new());
    t32.backward(l32, &mut Gradients::new());
    let (g64, g32) = (t64.grad(v64).unwrap(), t32.grad(v32).unwrap());
    for j in 0..6 {
        for i in 0..4 {
            assert!((g64[(i, j)] - g32[(i, j)] as f64).abs() < 1e-5);
        }
    }
}

fn panics(f: impl FnOnce() + std::panic::UnwindSafe) -> String {
    let err = std::panic::catch_unwind(f).expect_err("expected a panic");
    err.downcast_ref::<String>()
        .cloned()
        .or_else(|| err.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_default()
}

#[test]
fn shape_errors_name_the_op_and_shapes() {
    let msg = panics(|| {
        let mut t = Tape::<f32>::new();
        let a = t.constant(Mat::zeros(2, 3));
        let b = t.constant(Mat::zeros(2, 3));
        t.matmul(a, b);
    });
    assert!(msg.contains("matmul") && msg.contains("2x3"), "{msg}");
    let msg = panics(|| {
        let mut t = Tape::<f32>::new();
        let a = t.constant(Mat::zeros(2, 3));
        let b = t.constant(Mat::zeros(3, 2));
        t.add(a, b);
    });
    assert!(
        msg.contains("add") && msg.contains("2x3") && msg.contains("3x2"),
        "{msg}"
    );
    let msg = panics(|| {
        let mut t = Tape::<f32>::new();
        let a = t.constant(Mat::zeros(2, 3));
        let b = t.constant(Mat::zeros(3, 1));
        t.add_col(a, b);
    });
    assert!(msg.contains("add_col"), "{msg}");
    let msg = panics(|| {
        let mut t = Tape::<f32>::new();
        let a = t.constant(Mat::zeros(2, 3));
        t.gather_cols(a, &[0, 3]);
    });
    assert!(
        msg.contains("gather_cols") && msg.contains("index 3"),
        "{msg}"
    );
    let msg = panics(|| {
        let mut t = Tape::<f32>::new();
        let a = t.constant(Mat::zeros(2, 3));
        let l = t.relu(a);
        t.backward(l, &mut Gradients::new());
    });
    assert!(msg.contains("loss must be 1x1"), "{msg}");
    let msg = panics(|| {
        let mut t = Tape::<f32>::new();
        let a = t.constant(Mat::zeros(2, 3));
        t.reset();
        t.relu(a);
    });
    assert!(msg.contains("stale"), "{msg}");
}

#[test]
fn fast_f32_exp_and_tanh_are_accurate() {
    use smg_autodiff::{exp_f32, tanh_f32};
    let mut worst_exp = 0.0f64;
    let mut worst_tanh = 0.0f64;
    let mut x = -87.0f64;
    while x <= 88.0 {
        let xf = x as f32;
        let e = exp_f32(xf) as f64;
        let r = (xf as f64).exp();
        worst_exp = worst_exp.max(((e - r) / r).abs());
        let t = tanh_f32(xf) as f64;
        let rt = (xf as f64).tanh();
        // Relative near zero, absolute elsewhere.
        let err = if rt.abs() < 0.3 {
            ((t - rt) / rt.abs().max(1e-30)).abs()
        } else {
            (t - rt).abs()
        };
        worst_tanh = worst_tanh.max(err);
        x += 0.0137;
    }
    for &xf in &[1e-8f32, -1e-5, 0.2999, 0.3, 0.3001, -0.3] {
        let t = tanh_f32(xf) as f64;
        let rt = (xf as f64).tanh();
        worst_tanh = worst_tanh.max(((t - rt) / rt).abs());
    }
    assert!(worst_exp < 4e-7, "exp relative error {worst_exp}");
    assert!(worst_tanh < 4e-7, "tanh error {worst_tanh}");
    assert!(exp_f32(f32::NAN).is_nan() && tanh_f32(f32::NAN).is_nan());
    assert_eq!(exp_f32(-1e4), exp_f32(-87.3));
    assert!(exp_f32(1e4).is_finite());
    assert_eq!(tanh_f32(1e4), 1.0);
    assert_eq!(tanh_f32(-1e4), -1.0);
}

#[test]
fn relu_keeps_nan_and_zeroes_the_rest_as_max() {
    let mut t = Tape::<f32>::new();
    let a = t.constant(Mat::from_fn(1, 4, |_, j| [f32::NAN, -1.0, -0.0, 2.5][j]));
    let r = t.relu(a);
    let v = t.value(r);
    assert!(v[(0, 0)].is_nan());
    assert_eq!((v[(0, 1)], v[(0, 2)], v[(0, 3)]), (0.0, 0.0, 2.5));
    assert!(v[(0, 2)].is_sign_positive());
}

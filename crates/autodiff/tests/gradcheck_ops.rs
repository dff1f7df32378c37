//! Finite-difference checks of every operation, at several shapes including 1×1, 1×n, n×1 and
//! non-square, and the broadcast cases.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use smg_autodiff::{GradcheckOptions, MessageAct, Tape, Var, gradcheck, random_mat};

const SHAPES: [(usize, usize); 6] = [(1, 1), (1, 5), (4, 1), (3, 7), (6, 2), (5, 5)];

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// Checks `f` on inputs of the given shapes with entries in `[lo, hi)`.
fn check(
    name: &str,
    shapes: &[(usize, usize)],
    lo: f64,
    hi: f64,
    f: impl Fn(&mut Tape<f64>, &[Var]) -> Var,
) {
    let mut r = rng(name.len() as u64 * 7919 + shapes.len() as u64);
    let inputs: Vec<Mat<f64>> = shapes
        .iter()
        .map(|&(a, b)| random_mat(a, b, lo, hi, &mut r))
        .collect();
    match gradcheck(&inputs, GradcheckOptions::default(), &f) {
        Ok(rep) => assert!(rep.checked > 0, "{name}: nothing checked"),
        Err(e) => panic!("{name} with shapes {shapes:?}: {e}"),
    }
}

fn unary_all(name: &str, lo: f64, hi: f64, f: impl Fn(&mut Tape<f64>, Var) -> Var) {
    for &s in &SHAPES {
        check(name, &[s], lo, hi, |t, v| f(t, v[0]));
    }
}

fn binary_all(name: &str, lo: f64, hi: f64, f: impl Fn(&mut Tape<f64>, Var, Var) -> Var) {
    for &s in &SHAPES {
        check(name, &[s, s], lo, hi, |t, v| f(t, v[0], v[1]));
    }
}

#[test]
fn matmul_all_transpose_combinations() {
    // M ≤ 4 takes the fixed-order thin kernels, larger M faer's general product.
    for &(m, k, n) in &[
        (1, 1, 1),
        (1, 4, 1),
        (3, 1, 5),
        (4, 3, 2),
        (2, 6, 7),
        (6, 3, 5),
        (9, 4, 2),
    ] {
        check("matmul", &[(m, k), (k, n)], -1.0, 1.0, |t, v| {
            t.matmul(v[0], v[1])
        });
        check("matmul_ta", &[(k, m), (k, n)], -1.0, 1.0, |t, v| {
            t.matmul_t(v[0], true, v[1], false)
        });
        check("matmul_tb", &[(m, k), (n, k)], -1.0, 1.0, |t, v| {
            t.matmul_t(v[0], false, v[1], true)
        });
        check("matmul_tab", &[(k, m), (n, k)], -1.0, 1.0, |t, v| {
            t.matmul_t(v[0], true, v[1], true)
        });
    }
    for &(m, k, n) in &[(1, 1, 1), (3, 1, 5), (4, 3, 2), (2, 6, 7), (7, 5, 3)] {
        check("linear", &[(m, k), (k, n), (m, 1)], -1.0, 1.0, |t, v| {
            t.linear(v[0], v[1], Some(v[2]))
        });
        check("linear_no_bias", &[(m, k), (k, n)], -1.0, 1.0, |t, v| {
            t.linear(v[0], v[1], None)
        });
    }
    // The same variable on both sides: xᵀx.
    check("matmul_self", &[(4, 3)], -1.0, 1.0, |t, v| {
        t.matmul_t(v[0], true, v[0], false)
    });
    check("matmul_self_wide", &[(4, 6)], -1.0, 1.0, |t, v| {
        t.matmul_t(v[0], true, v[0], false)
    });
}

/// The checker itself: a wrong gradient is reported. (`x·stop(x)` has gradient `x`, while
/// finite differences of the same function give `2x`.)
#[test]
fn gradcheck_reports_a_wrong_gradient() {
    let x = random_mat(3, 2, 0.5, 1.5, &mut rng(5));
    let wrong = gradcheck(
        std::slice::from_ref(&x),
        GradcheckOptions::default(),
        |t, v| {
            let d = t.detach(v[0]);
            t.mul(v[0], d)
        },
    );
    let err = wrong.expect_err("a detached factor makes the analytic gradient half the numeric");
    assert!(
        (err.numeric - 2.0 * err.analytic).abs() < 1e-6 * err.numeric.abs(),
        "{err:?}"
    );
    // The same function without the detach passes.
    assert!(gradcheck(&[x], GradcheckOptions::default(), |t, v| t.mul(v[0], v[0])).is_ok());
}

#[test]
fn elementwise_binary() {
    binary_all("add", -1.0, 1.0, |t, a, b| t.add(a, b));
    binary_all("sub", -1.0, 1.0, |t, a, b| t.sub(a, b));
    binary_all("mul", -1.0, 1.0, |t, a, b| t.mul(a, b));
    binary_all("div", 0.5, 2.0, |t, a, b| t.div(a, b));
    // Same input on both sides.
    unary_all("mul_self", -1.0, 1.0, |t, a| t.mul(a, a));
    unary_all("div_self_shifted", 0.5, 2.0, |t, a| {
        let b = t.shift(a, 1.0);
        t.div(a, b)
    });
}

#[test]
fn elementwise_unary() {
    unary_all("neg", -1.0, 1.0, |t, a| t.neg(a));
    unary_all("scale", -1.0, 1.0, |t, a| t.scale(a, -2.5));
    unary_all("shift", -1.0, 1.0, |t, a| t.shift(a, 0.75));
    // ReLU/ELU of mixed signs: a fixed offset of ±0.6 keeps every entry at least 0.1 from the kink.
    for &(r, c) in &SHAPES {
        let off = Mat::from_fn(r, c, |i, j| if (i + j) % 2 == 0 { 0.6 } else { -0.6 });
        check("relu_mixed", &[(r, c)], -0.5, 0.5, |t, v| {
            let o = t.constant_from(&off);
            let x = t.add(v[0], o);
            t.relu(x)
        });
        check("elu_mixed", &[(r, c)], -0.5, 0.5, |t, v| {
            let o = t.constant_from(&off);
            let x = t.add(v[0], o);
            t.elu(x, 1.0)
        });
    }
    for &s in &SHAPES {
        check("relu_pos", &[s], 0.1, 1.0, |t, v| t.relu(v[0]));
        check("relu_neg", &[s], -1.0, -0.1, |t, v| t.relu(v[0]));
        check("elu_pos", &[s], 0.1, 1.0, |t, v| t.elu(v[0], 1.0));
        check("elu_neg", &[s], -2.0, -0.1, |t, v| t.elu(v[0], 0.7));
    }
    unary_all("tanh", -2.0, 2.0, |t, a| t.tanh(a));
    unary_all("sigmoid", -4.0, 4.0, |t, a| t.sigmoid(a));
    unary_all("exp", -2.0, 2.0, |t, a| t.exp(a));
    unary_all("log", 0.2, 3.0, |t, a| t.log(a));
    unary_all("square", -2.0, 2.0, |t, a| t.square(a));
    unary_all("sqrt", 0.2, 3.0, |t, a| t.sqrt(a));
}

#[test]
fn mul_mask() {
    for &(r, c) in &SHAPES {
        let mask = Mat::from_fn(r, c, |i, j| if (i * 3 + j) % 3 == 0 { 0.0 } else { 2.0 });
        check("mul_mask", &[(r, c)], -1.0, 1.0, |t, v| {
            t.mul_mask(v[0], &mask)
        });
    }
}

/// Detach and straight-through deliberately differ from finite differences (the perturbed
/// value moves, the gradient does not follow it), so they are checked against closed forms.
#[test]
fn detach_gradient_is_closed_form() {
    let x0 = Mat::from_fn(3, 2, |i, j| 0.3 + i as f64 - 0.7 * j as f64);
    let mut t = Tape::<f64>::new();
    let x = t.var_from(&x0);
    let d = t.detach(x);
    let s = t.square(x);
    let p = t.mul(s, d);
    let loss = t.sum(p);
    t.backward(loss, &mut smg_autodiff::Gradients::new());
    let g = t.grad(x).unwrap();
    for j in 0..2 {
        for i in 0..3 {
            let v = x0[(i, j)];
            assert!(
                (g[(i, j)] - 2.0 * v * v).abs() < 1e-12,
                "d/dx x²·stop(x) = 2x·x"
            );
        }
    }
}

#[test]
fn detach_and_straight_through_semantics() {
    let mut t = Tape::<f64>::new();
    let a = t.var(Mat::from_fn(2, 2, |i, j| (i + 2 * j) as f64));
    let b = t.var(Mat::from_fn(2, 2, |_, _| 5.0));
    let st = t.straight_through(a, b);
    assert_eq!(
        t.value(st),
        t.value(a),
        "forward value is the first argument's"
    );
    let d = t.detach(a);
    let x = t.add(st, d);
    // Weighted by R, so the gradient reaching `b` must be R element by element (an all-ones
    // upstream gradient would not tell a correct backward from a constant one).
    let r = Mat::from_fn(2, 2, |i, j| 0.25 + i as f64 - 1.5 * j as f64);
    let rv = t.constant(r.clone());
    let x = t.mul(x, rv);
    let loss = t.sum(x);
    let mut g = smg_autodiff::Gradients::new();
    t.backward(loss, &mut g);
    assert!(
        t.grad(a).is_none(),
        "no gradient through straight-through's forward or detach"
    );
    assert_eq!(
        t.grad(b).unwrap(),
        &r,
        "the upstream gradient passes to b unchanged"
    );
}

#[test]
fn broadcasts() {
    for &(r, c) in &SHAPES {
        check("add_col", &[(r, c), (r, 1)], -1.0, 1.0, |t, v| {
            t.add_col(v[0], v[1])
        });
        check("mul_col", &[(r, c), (r, 1)], -1.0, 1.0, |t, v| {
            t.mul_col(v[0], v[1])
        });
        check("add_row", &[(r, c), (1, c)], -1.0, 1.0, |t, v| {
            t.add_row(v[0], v[1])
        });
        check("mul_row", &[(r, c), (1, c)], -1.0, 1.0, |t, v| {
            t.mul_row(v[0], v[1])
        });
    }
    // Broadcast of a matrix with itself when it is 1×1.
    check("add_col_self", &[(1, 1)], -1.0, 1.0, |t, v| {
        t.add_col(v[0], v[0])
    });
    check("mul_row_self", &[(1, 1)], -1.0, 1.0, |t, v| {
        t.mul_row(v[0], v[0])
    });
}

#[test]
fn softmaxes() {
    unary_all("softmax", -3.0, 3.0, |t, a| t.softmax(a));
    unary_all("log_softmax", -3.0, 3.0, |t, a| t.log_softmax(a));
}

#[test]
fn reductions() {
    unary_all("sum", -1.0, 1.0, |t, a| t.sum(a));
    unary_all("mean", -1.0, 1.0, |t, a| t.mean(a));
    unary_all("sum_features", -1.0, 1.0, |t, a| t.sum_features(a));
    unary_all("mean_features", -1.0, 1.0, |t, a| t.mean_features(a));
    unary_all("sum_items", -1.0, 1.0, |t, a| t.sum_items(a));
    unary_all("mean_items", -1.0, 1.0, |t, a| t.mean_items(a));
}

#[test]
fn concat_and_slice() {
    check(
        "concat_rows",
        &[(2, 3), (1, 3), (4, 3)],
        -1.0,
        1.0,
        |t, v| t.concat_rows(v),
    );
    check(
        "concat_cols",
        &[(3, 2), (3, 1), (3, 4)],
        -1.0,
        1.0,
        |t, v| t.concat_cols(v),
    );
    check("concat_rows_repeat", &[(2, 3)], -1.0, 1.0, |t, v| {
        t.concat_rows(&[v[0], v[0]])
    });
    check("concat_cols_1x1", &[(1, 1), (1, 1)], -1.0, 1.0, |t, v| {
        t.concat_cols(v)
    });
    check("slice_rows", &[(5, 3)], -1.0, 1.0, |t, v| {
        t.slice_rows(v[0], 1, 3)
    });
    check("slice_rows_1xn", &[(1, 6)], -1.0, 1.0, |t, v| {
        t.slice_rows(v[0], 0, 1)
    });
    check("slice_cols", &[(3, 6)], -1.0, 1.0, |t, v| {
        t.slice_cols(v[0], 2, 3)
    });
    check("slice_cols_nx1", &[(4, 1)], -1.0, 1.0, |t, v| {
        t.slice_cols(v[0], 0, 1)
    });
    // Two overlapping slices of one input.
    check("slice_overlap", &[(6, 4)], -1.0, 1.0, |t, v| {
        let a = t.slice_rows(v[0], 0, 4);
        let b = t.slice_rows(v[0], 2, 4);
        t.mul(a, b)
    });
}

#[test]
fn gather_and_scatter() {
    let idx = [3usize, 0, 0, 2, 3, 3, 1];
    check("gather_cols", &[(2, 4)], -1.0, 1.0, |t, v| {
        t.gather_cols(v[0], &idx)
    });
    check("gather_cols_1x1", &[(1, 1)], -1.0, 1.0, |t, v| {
        t.gather_cols(v[0], &[0, 0, 0])
    });
    check("scatter_add_cols", &[(3, 7)], -1.0, 1.0, |t, v| {
        t.scatter_add_cols(v[0], &idx, 5)
    });
    check("scatter_add_cols_nx1", &[(4, 1)], -1.0, 1.0, |t, v| {
        t.scatter_add_cols(v[0], &[2], 3)
    });
    check("gather_add_cols", &[(2, 4), (2, 3)], -1.0, 1.0, |t, v| {
        t.gather_add_cols(v[0], &idx, v[1], &[2, 2, 0, 1, 1, 0, 2])
    });
    check("gather_add_cols_same", &[(3, 4)], -1.0, 1.0, |t, v| {
        t.gather_add_cols(v[0], &idx, v[0], &[1, 1, 0, 2, 3, 3, 0])
    });
    // A message-passing round trip: node → edge → node.
    let src = [1usize, 2, 0, 2, 0, 1];
    let dst = [0usize, 0, 1, 1, 2, 2];
    check("node_edge_node", &[(2, 3)], -1.0, 1.0, |t, v| {
        let xs = t.gather_cols(v[0], &src);
        let xr = t.gather_cols(v[0], &dst);
        let e = t.concat_rows(&[xs, xr]);
        let e = t.tanh(e);
        t.scatter_add_cols(e, &dst, 3)
    });
}

#[test]
fn composite_chain_reuses_values() {
    // A small network using one input several times exercises gradient accumulation.
    check("composite", &[(3, 4), (2, 3), (2, 1)], -1.0, 1.0, |t, v| {
        let h = t.matmul(v[1], v[0]);
        let h = t.add_col(h, v[2]);
        let h = t.elu(h, 1.0);
        let s = t.softmax(h);
        let l = t.log_softmax(h);
        let p = t.mul(s, l);
        let m = t.mean_items(p);
        let back = t.matmul_t(v[1], true, m, false);
        let x = t.sum_items(v[0]);
        t.mul(back, x)
    });
}

/// A deterministic fully connected directed graph over `nodes` nodes in `samples` samples
/// (sender-major within each sample), as NRI batches it.
fn full_graph(samples: usize, nodes: usize) -> (Vec<usize>, Vec<usize>) {
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    for b in 0..samples {
        for i in 0..nodes {
            for j in 0..nodes {
                if i != j {
                    src.push(b * nodes + i);
                    dst.push(b * nodes + j);
                }
            }
        }
    }
    (src, dst)
}

/// The fused message layer written as separate tape operations.
#[allow(clippy::too_many_arguments)]
fn messages_unfused(
    t: &mut Tape<f64>,
    ps: Var,
    pr: Var,
    b1: Option<Var>,
    w2: Var,
    b2: Option<Var>,
    wt: Var,
    src: &[usize],
    dst: &[usize],
    n_out: usize,
    act: MessageAct,
) -> Var {
    let a = |t: &mut Tape<f64>, x| match act {
        MessageAct::Relu => t.relu(x),
        MessageAct::Tanh => t.tanh(x),
    };
    let mut h = t.gather_add_cols(ps, src, pr, dst);
    if let Some(b) = b1 {
        h = t.add_col(h, b);
    }
    let h = a(t, h);
    let m = t.linear(w2, h, b2);
    let m = a(t, m);
    let m = t.mul_row(m, wt);
    t.scatter_add_cols(m, dst, n_out)
}

#[test]
fn edge_messages_gradients() {
    // 4 samples × 9 nodes = 288 edges: a full block of the fused kernel (256 edge columns)
    // and a partial one, so the gradients cross a block boundary.
    let (src, dst) = full_graph(4, 9);
    let e = src.len();
    assert!(e > 256 && e < 512, "{e}");
    for act in [MessageAct::Tanh, MessageAct::Relu] {
        check(
            "edge_messages",
            &[(3, 36), (3, 36), (3, 1), (2, 3), (2, 1), (1, e)],
            -1.0,
            1.0,
            |t, v| {
                t.edge_messages(
                    v[0],
                    v[1],
                    Some(v[2]),
                    v[3],
                    Some(v[4]),
                    v[5],
                    &src,
                    &dst,
                    36,
                    act,
                )
            },
        );
    }
    // No biases, the same node products as senders and receivers, and outputs to extra
    // columns nobody sends to.
    let (src, dst) = full_graph(1, 4);
    check(
        "edge_messages_shared",
        &[(2, 4), (3, 2), (1, 12)],
        -1.0,
        1.0,
        |t, v| {
            t.edge_messages(
                v[0],
                v[0],
                None,
                v[1],
                None,
                v[2],
                &src,
                &dst,
                6,
                MessageAct::Tanh,
            )
        },
    );
}

#[test]
fn edge_messages_match_the_unfused_composition() {
    let (src, dst) = full_graph(4, 12); // 528 edges: two full blocks and a partial one
    let e = src.len();
    let mut r = rng(41);
    let (h1, h2, n) = (16, 8, 48);
    let ps = random_mat(h1, n, -1.0, 1.0, &mut r);
    let pr = random_mat(h1, n, -1.0, 1.0, &mut r);
    let b1 = random_mat(h1, 1, -1.0, 1.0, &mut r);
    let w2 = random_mat(h2, h1, -0.5, 0.5, &mut r);
    let b2 = random_mat(h2, 1, -1.0, 1.0, &mut r);
    let wt = random_mat(1, e, 0.0, 1.0, &mut r);
    let seed = random_mat(h2, n, -1.0, 1.0, &mut r);
    for act in [MessageAct::Tanh, MessageAct::Relu] {
        for recording in [true, false] {
            let mut outs = Vec::new();
            for fused in [true, false] {
                let mut t = Tape::<f64>::new();
                t.set_recording(recording);
                let v: Vec<Var> = [&ps, &pr, &b1, &w2, &b2, &wt]
                    .iter()
                    .map(|m| t.var((*m).clone()))
                    .collect();
                let y = if fused {
                    t.edge_messages(
                        v[0],
                        v[1],
                        Some(v[2]),
                        v[3],
                        Some(v[4]),
                        v[5],
                        &src,
                        &dst,
                        n,
                        act,
                    )
                } else {
                    messages_unfused(
                        &mut t,
                        v[0],
                        v[1],
                        Some(v[2]),
                        v[3],
                        Some(v[4]),
                        v[5],
                        &src,
                        &dst,
                        n,
                        act,
                    )
                };
                let out = t.value(y).clone();
                let mut grads = Vec::new();
                if recording {
                    let s = t.constant_from(&seed);
                    let l = t.mul(y, s);
                    let l = t.sum(l);
                    t.backward(l, &mut smg_autodiff::Gradients::new());
                    for &x in &v {
                        grads.push(t.grad(x).expect("input reaches the loss").clone());
                    }
                }
                outs.push((out, grads));
            }
            let (a, b) = (&outs[0], &outs[1]);
            assert!((&a.0 - &b.0).norm_max() < 1e-12, "{act:?} values differ");
            for (k, (ga, gb)) in a.1.iter().zip(&b.1).enumerate() {
                let d = (ga - gb).norm_max();
                assert!(d < 1e-12, "{act:?}: gradient of input {k} differs by {d}");
            }
        }
    }
}

/// The batch normalisation written as separate tape operations (as smg-nn composed it).
fn batch_norm_unfused(
    t: &mut Tape<f64>,
    x: Var,
    g: Var,
    b: Var,
    mask: Option<&[bool]>,
    eps: f64,
) -> Var {
    let c = t.value(x).ncols();
    let present: Vec<bool> = mask.map_or(vec![true; c], <[bool]>::to_vec);
    let n = present.iter().filter(|&&p| p).count() as f64;
    let mv = t.constant_fn(1, c, |_, j| if present[j] { 1.0 } else { 0.0 });
    let xm = t.mul_row(x, mv);
    let sum = t.sum_items(xm);
    let mean = t.scale(sum, 1.0 / n);
    let nm = t.neg(mean);
    let xc = t.add_col(x, nm);
    let sq = t.square(xc);
    let sqm = t.mul_row(sq, mv);
    let ss = t.sum_items(sqm);
    let var = t.scale(ss, 1.0 / n);
    let ve = t.shift(var, eps);
    let sd = t.sqrt(ve);
    let (r, _) = t.shape(x);
    let one = t.full(r, 1, 1.0);
    let inv = t.div(one, sd);
    let xn = t.mul_col(xc, inv);
    let y = t.mul_col(xn, g);
    t.add_col(y, b)
}

#[test]
fn batch_norm_gradients_with_and_without_a_mask() {
    let mask = [true, false, true, true, false, true, true];
    for m in [None, Some(&mask[..])] {
        for &(r, c) in &[(1, 7), (3, 7)] {
            check(
                "batch_norm",
                &[(r, c), (r, 1), (r, 1)],
                -1.0,
                1.0,
                |t, v| t.batch_norm(v[0], v[1], v[2], m, 1e-5).y,
            );
        }
    }
    // One present item: zero variance, the output is β (ε keeps it finite).
    let one = [false, false, true, false];
    check(
        "batch_norm_one",
        &[(2, 4), (2, 1), (2, 1)],
        -1.0,
        1.0,
        |t, v| t.batch_norm(v[0], v[1], v[2], Some(&one), 1e-3).y,
    );
}

#[test]
fn batch_norm_matches_the_unfused_composition() {
    let mut r = rng(43);
    let (f, c) = (5, 300);
    let x0 = random_mat(f, c, -2.0, 3.0, &mut r);
    let g0 = random_mat(f, 1, 0.5, 1.5, &mut r);
    let b0 = random_mat(f, 1, -0.5, 0.5, &mut r);
    let up = random_mat(f, c, -1.0, 1.0, &mut r);
    let mask: Vec<bool> = (0..c).map(|j| j % 7 != 3).collect();
    for m in [None, Some(&mask[..])] {
        let run = |fused: bool| {
            let mut t = Tape::<f64>::new();
            let (x, g, b) = (t.var_from(&x0), t.var_from(&g0), t.var_from(&b0));
            let y = if fused {
                let out = t.batch_norm(x, g, b, m, 1e-5);
                // The statistics it returns are those of the present items.
                let n = m.map_or(c, |m| m.iter().filter(|&&p| p).count()) as f64;
                let present = |j: usize| m.is_none_or(|m| m[j]);
                for i in 0..f {
                    let mu = (0..c)
                        .filter(|&j| present(j))
                        .map(|j| x0[(i, j)])
                        .sum::<f64>()
                        / n;
                    let var = (0..c)
                        .filter(|&j| present(j))
                        .map(|j| (x0[(i, j)] - mu).powi(2))
                        .sum::<f64>()
                        / n;
                    assert!((out.mean[(i, 0)] - mu).abs() < 1e-12);
                    assert!((out.var[(i, 0)] - var).abs() < 1e-12);
                }
                out.y
            } else {
                batch_norm_unfused(&mut t, x, g, b, m, 1e-5)
            };
            let u = t.constant_from(&up);
            let p = t.mul(y, u);
            let loss = t.sum(p);
            t.backward(loss, &mut smg_autodiff::Gradients::new());
            let grads = [x, g, b].map(|v| t.grad(v).unwrap().clone());
            (t.value(y).clone(), grads)
        };
        let ((ya, ga), (yb, gb)) = (run(true), run(false));
        let close = |a: &Mat<f64>, b: &Mat<f64>| {
            (0..a.ncols()).all(|j| (0..a.nrows()).all(|i| (a[(i, j)] - b[(i, j)]).abs() < 1e-10))
        };
        assert!(close(&ya, &yb));
        for (a, b) in ga.iter().zip(&gb) {
            assert!(close(a, b));
        }
    }
}

/// `op(x)` plus `op` of a later consumer of `x` (`tanh(x)`, recorded after it): the reverse
/// sweep gives `x` its first gradient through the later consumer, so `op`'s backward takes its
/// accumulating (`+=`) branch — every op whose first-write and accumulate paths differ.
#[test]
fn accumulating_branches() {
    let twice = |t: &mut Tape<f64>, x: Var, op: &dyn Fn(&mut Tape<f64>, Var) -> Var| {
        let first = op(t, x);
        let later = t.tanh(x);
        let second = op(t, later);
        t.add(first, second)
    };
    for &(r, c) in &[(1, 1), (3, 7), (6, 2)] {
        check("mul_col_acc", &[(r, c), (r, 1)], -1.0, 1.0, |t, v| {
            let b = v[1];
            twice(t, v[0], &|t, a| t.mul_col(a, b))
        });
        check("mul_row_acc", &[(r, c), (1, c)], -1.0, 1.0, |t, v| {
            let b = v[1];
            twice(t, v[0], &|t, a| t.mul_row(a, b))
        });
        check("log_softmax_acc", &[(r, c)], -3.0, 3.0, |t, v| {
            twice(t, v[0], &|t, a| t.log_softmax(a))
        });
        check("sum_features_acc", &[(r, c)], -1.0, 1.0, |t, v| {
            twice(t, v[0], &|t, a| t.sum_features(a))
        });
        check("mean_features_acc", &[(r, c)], -1.0, 1.0, |t, v| {
            twice(t, v[0], &|t, a| t.mean_features(a))
        });
        check("sum_items_acc", &[(r, c)], -1.0, 1.0, |t, v| {
            twice(t, v[0], &|t, a| t.sum_items(a))
        });
        check("mean_items_acc", &[(r, c)], -1.0, 1.0, |t, v| {
            twice(t, v[0], &|t, a| t.mean_items(a))
        });
        check("concat_cols_acc", &[(r, c), (r, 2)], -1.0, 1.0, |t, v| {
            let b = v[1];
            twice(t, v[0], &|t, a| t.concat_cols(&[a, b]))
        });
    }
    let idx = [3usize, 0, 0, 2, 3, 3, 1];
    check("scatter_add_cols_acc", &[(3, 7)], -1.0, 1.0, |t, v| {
        twice(t, v[0], &|t, a| t.scatter_add_cols(a, &idx, 5))
    });
    let mask = [true, false, true, true, false, true, true];
    for m in [None, Some(&mask[..])] {
        check(
            "batch_norm_acc",
            &[(3, 7), (3, 1), (3, 1)],
            -1.0,
            1.0,
            |t, v| {
                let (g, b) = (v[1], v[2]);
                twice(t, v[0], &|t, x| t.batch_norm(x, g, b, m, 1e-5).y)
            },
        );
    }
    // The LSTM cell's previous cell state (hidden 2, batch 3: gates 8 × 3).
    check(
        "lstm_cell_c_prev_acc",
        &[(8, 3), (8, 3), (8, 1), (8, 1), (2, 3)],
        -1.0,
        1.0,
        |t, v| {
            let (gi, gh, bi, bh) = (v[0], v[1], v[2], v[3]);
            twice(t, v[4], &|t, c| {
                let (h, c2) = t.lstm_cell(gi, gh, bi, bh, c);
                t.add(h, c2)
            })
        },
    );
}

/// The fused edge-message op's general arm: biases whose node products take no gradient (a
/// frozen node product), one bias without the other, and ReLU without biases.
#[test]
fn edge_messages_partial_gradients() {
    let (src, dst) = full_graph(2, 4);
    let e = src.len();
    let mut r = rng(97);
    let ps0 = random_mat(3, 8, -1.0, 1.0, &mut r);
    let pr0 = random_mat(3, 8, -1.0, 1.0, &mut r);
    for act in [MessageAct::Tanh, MessageAct::Relu] {
        // Constant node products, both biases.
        check(
            "edge_messages_const_products",
            &[(3, 1), (2, 3), (2, 1), (1, e)],
            -1.0,
            1.0,
            |t, v| {
                let ps = t.constant(ps0.clone());
                let pr = t.constant(pr0.clone());
                t.edge_messages(
                    ps,
                    pr,
                    Some(v[0]),
                    v[1],
                    Some(v[2]),
                    v[3],
                    &src,
                    &dst,
                    8,
                    act,
                )
            },
        );
        // Only the receivers' product is constant, and only the first bias is given.
        check(
            "edge_messages_b1_only",
            &[(3, 8), (3, 1), (2, 3), (1, e)],
            -1.0,
            1.0,
            |t, v| {
                let pr = t.constant(pr0.clone());
                t.edge_messages(v[0], pr, Some(v[1]), v[2], None, v[3], &src, &dst, 8, act)
            },
        );
        // Only the second bias, everything else an input.
        check(
            "edge_messages_b2_only",
            &[(3, 8), (3, 8), (2, 3), (2, 1), (1, e)],
            -1.0,
            1.0,
            |t, v| t.edge_messages(v[0], v[1], None, v[2], Some(v[3]), v[4], &src, &dst, 8, act),
        );
    }
}

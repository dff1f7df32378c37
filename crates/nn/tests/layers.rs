//! Layer tests: reference values, gradient checks, BatchNorm statistics, parameter naming.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use smg_autodiff::{GradcheckOptions, random_mat};
use smg_nn::{
    Activation, BatchNorm1d, GruCell, Init, Linear, Lstm, Mlp, MlpBlock, Mode, ParamStore, Session,
    gradcheck_params,
};

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Row `k` of a stored matrix times a vector.
fn row_dot(m: &Mat<f64>, k: usize, x: &[f64]) -> f64 {
    (0..m.ncols()).map(|j| m[(k, j)] * x[j]).sum()
}

#[test]
fn linear_forward_and_gradients() {
    for init in [Init::PyTorch, Init::XavierNormal { bias: 0.1 }] {
        let mut store = ParamStore::<f64>::new();
        let lin = Linear::new(&mut store, "fc", 4, 3, true, init, &mut rng(1)).unwrap();
        assert_eq!(lin.num_params(), 15);
        assert_eq!(store.num_params(), 15);
        let x0 = random_mat(4, 5, -1.0, 1.0, &mut rng(2));
        let mut s = Session::<f64>::new();
        s.begin(Mode::Train, 0);
        let x = s.tape.constant_from(&x0);
        let y = lin.forward(&mut s, &store, x);
        let w = store.value(lin.weight);
        let b = store.value(lin.bias.unwrap());
        for j in 0..5 {
            let xc: Vec<f64> = (0..4).map(|i| x0[(i, j)]).collect();
            for k in 0..3 {
                let expect = row_dot(w, k, &xc) + b[(k, 0)];
                assert!((s.tape.value(y)[(k, j)] - expect).abs() < 1e-12);
            }
        }
        gradcheck_params(&store, Mode::Train, GradcheckOptions::default(), |s, p| {
            let x = s.tape.constant_from(&x0);
            lin.forward(s, p, x)
        })
        .unwrap();
    }
    // Initialiser statistics: PyTorch bound 1/√fan_in; Xavier bias constant.
    let mut store = ParamStore::<f64>::new();
    let lin = Linear::new(&mut store, "a", 400, 300, true, Init::PyTorch, &mut rng(3)).unwrap();
    let w = store.value(lin.weight);
    let bound = 1.0 / 20.0;
    let mut max = 0.0f64;
    for j in 0..w.ncols() {
        for i in 0..w.nrows() {
            max = max.max(w[(i, j)].abs());
        }
    }
    assert!(
        max <= bound && max > 0.99 * bound,
        "max |w| {max}, bound {bound}"
    );
    let lin = Linear::new(
        &mut store,
        "b",
        400,
        300,
        true,
        Init::XavierNormal { bias: 0.1 },
        &mut rng(4),
    )
    .unwrap();
    let w = store.value(lin.weight);
    let (mut s1, mut s2) = (0.0, 0.0);
    for j in 0..w.ncols() {
        for i in 0..w.nrows() {
            s1 += w[(i, j)];
            s2 += w[(i, j)] * w[(i, j)];
        }
    }
    let n = (w.nrows() * w.ncols()) as f64;
    let std = (s2 / n - (s1 / n).powi(2)).sqrt();
    let expect = (2.0f64 / 700.0).sqrt();
    assert!(
        (std / expect - 1.0).abs() < 0.02,
        "xavier std {std} vs {expect}"
    );
    assert!(
        store
            .value(lin.bias.unwrap())
            .col_as_slice(0)
            .iter()
            .all(|&b| b == 0.1)
    );
}

#[test]
fn forward_concat_equals_forward_of_concat() {
    let mut store = ParamStore::<f64>::new();
    let lin = Linear::new(&mut store, "fc", 5, 3, true, Init::PyTorch, &mut rng(5)).unwrap();
    let a0 = random_mat(2, 4, -1.0, 1.0, &mut rng(6));
    let b0 = random_mat(3, 4, -1.0, 1.0, &mut rng(7));
    let mut s = Session::<f64>::new();
    s.begin(Mode::Train, 0);
    let a = s.tape.constant_from(&a0);
    let b = s.tape.constant_from(&b0);
    let cat = s.tape.concat_rows(&[a, b]);
    let y1 = lin.forward(&mut s, &store, cat);
    let y2 = lin.forward_concat(&mut s, &store, &[a, b]);
    for j in 0..4 {
        for i in 0..3 {
            assert!((s.tape.value(y1)[(i, j)] - s.tape.value(y2)[(i, j)]).abs() < 1e-12);
        }
    }
    gradcheck_params(&store, Mode::Train, GradcheckOptions::default(), |s, p| {
        let a = s.tape.constant_from(&a0);
        let b = s.tape.constant_from(&b0);
        lin.forward_concat(s, p, &[a, b])
    })
    .unwrap();
}

#[test]
fn gru_cell_matches_scalar_reference() {
    let (input, hidden, items) = (3, 4, 2);
    let mut store = ParamStore::<f64>::new();
    let gru = GruCell::new(&mut store, "gru", input, hidden, &mut rng(8)).unwrap();
    assert_eq!(gru.num_params(), store.num_params());
    let x0 = random_mat(input, items, -1.0, 1.0, &mut rng(9));
    let h0 = random_mat(hidden, items, -1.0, 1.0, &mut rng(10));
    let mut s = Session::<f64>::new();
    s.begin(Mode::Train, 0);
    let x = s.tape.constant_from(&x0);
    let h = s.tape.constant_from(&h0);
    let out = gru.forward(&mut s, &store, x, h);
    let (wih, whh) = (store.value(gru.weight_ih), store.value(gru.weight_hh));
    let (bih, bhh) = (store.value(gru.bias_ih), store.value(gru.bias_hh));
    for j in 0..items {
        let xc: Vec<f64> = (0..input).map(|i| x0[(i, j)]).collect();
        let hc: Vec<f64> = (0..hidden).map(|i| h0[(i, j)]).collect();
        for k in 0..hidden {
            let gi = |g: usize| row_dot(wih, g * hidden + k, &xc) + bih[(g * hidden + k, 0)];
            let gh = |g: usize| row_dot(whh, g * hidden + k, &hc) + bhh[(g * hidden + k, 0)];
            let r = sigmoid(gi(0) + gh(0));
            let z = sigmoid(gi(1) + gh(1));
            let n = (gi(2) + r * gh(2)).tanh();
            let expect = (1.0 - z) * n + z * hc[k];
            let got = s.tape.value(out)[(k, j)];
            assert!(
                (got - expect).abs() < 1e-12,
                "h'[{k},{j}] = {got}, reference {expect}"
            );
        }
    }
    gradcheck_params(&store, Mode::Train, GradcheckOptions::default(), |s, p| {
        let x = s.tape.constant_from(&x0);
        let h = s.tape.constant_from(&h0);
        let h1 = gru.forward(s, p, x, h);
        gru.forward(s, p, x, h1)
    })
    .unwrap();
}

#[test]
fn lstm_matches_scalar_reference() {
    let (input, hidden, items, layers, steps) = (3, 2, 2, 2, 3);
    let mut store = ParamStore::<f64>::new();
    let lstm = Lstm::new(&mut store, "lstm", input, hidden, layers, &mut rng(11)).unwrap();
    assert_eq!(lstm.num_params(), store.num_params());
    assert!(store.id("lstm.weight_hh_l1").is_some());
    let xs: Vec<Mat<f64>> = (0..steps)
        .map(|t| random_mat(input, items, -1.0, 1.0, &mut rng(20 + t as u64)))
        .collect();
    let mut s = Session::<f64>::new();
    s.begin(Mode::Train, 0);
    let mut state = lstm.zero_state(&mut s, items);
    let mut outs = Vec::new();
    for x0 in &xs {
        let x = s.tape.constant_from(x0);
        outs.push(lstm.step(&mut s, &store, x, &mut state));
    }
    // Scalar reference.
    for j in 0..items {
        let mut h = vec![vec![0.0; hidden]; layers];
        let mut c = vec![vec![0.0; hidden]; layers];
        for (t, x0) in xs.iter().enumerate() {
            let mut inp: Vec<f64> = (0..input).map(|i| x0[(i, j)]).collect();
            for l in 0..layers {
                let [wih, whh, bih, bhh] = lstm.layers[l].map(|id| store.value(id).clone());
                let pre = |g: usize, k: usize, inp: &[f64], h: &[f64]| {
                    let r = g * hidden + k;
                    row_dot(&wih, r, inp) + bih[(r, 0)] + row_dot(&whh, r, h) + bhh[(r, 0)]
                };
                let mut nh = vec![0.0; hidden];
                let mut nc = vec![0.0; hidden];
                for k in 0..hidden {
                    let i = sigmoid(pre(0, k, &inp, &h[l]));
                    let f = sigmoid(pre(1, k, &inp, &h[l]));
                    let g = pre(2, k, &inp, &h[l]).tanh();
                    let o = sigmoid(pre(3, k, &inp, &h[l]));
                    nc[k] = f * c[l][k] + i * g;
                    nh[k] = o * nc[k].tanh();
                }
                h[l] = nh.clone();
                c[l] = nc;
                inp = nh;
            }
            for k in 0..hidden {
                let got = s.tape.value(outs[t])[(k, j)];
                assert!(
                    (got - inp[k]).abs() < 1e-12,
                    "step {t}: {got} vs {}",
                    inp[k]
                );
            }
        }
    }
    gradcheck_params(&store, Mode::Train, GradcheckOptions::default(), |s, p| {
        let mut st = lstm.zero_state(s, items);
        let mut last = None;
        for x0 in &xs {
            let x = s.tape.constant_from(x0);
            last = Some(lstm.step(s, p, x, &mut st));
        }
        let c = st.c[1];
        let h = last.unwrap();
        s.tape.concat_rows(&[h, c])
    })
    .unwrap();
}

fn feature_stats(m: &Mat<f64>, row: usize, cols: &[usize]) -> (f64, f64) {
    let n = cols.len() as f64;
    let mean = cols.iter().map(|&j| m[(row, j)]).sum::<f64>() / n;
    let var = cols
        .iter()
        .map(|&j| (m[(row, j)] - mean).powi(2))
        .sum::<f64>()
        / n;
    (mean, var)
}

#[test]
fn batchnorm_train_eval_and_running_stats() {
    let mut store = ParamStore::<f64>::new();
    let bn = BatchNorm1d::new(&mut store, "bn", 3).unwrap();
    assert_eq!(
        store.num_params(),
        6,
        "γ and β are parameters, running stats are buffers"
    );
    assert_eq!(store.len(), 4);
    // Data with feature means (1, −2, 5) and standard deviations (0.5, 2, 3).
    let (mu, sd) = ([1.0, -2.0, 5.0], [0.5, 2.0, 3.0]);
    let mut r = rng(12);
    let mut s = Session::<f64>::new();
    for step in 0..200 {
        let z = random_mat(3, 64, -1.0, 1.0, &mut r);
        // Uniform on [−1, 1) has std 1/√3.
        let x0 = Mat::from_fn(3, 64, |i, j| mu[i] + sd[i] * 3f64.sqrt() * z[(i, j)]);
        s.begin(Mode::Train, step);
        let x = s.tape.constant_from(&x0);
        let y = bn.forward(&mut s, &store, x, None);
        if step == 0 {
            let all: Vec<usize> = (0..64).collect();
            for i in 0..3 {
                let (m, v) = feature_stats(s.tape.value(y), i, &all);
                assert!(m.abs() < 1e-10, "train-mode mean {m}");
                assert!((v - 1.0).abs() < 1e-3, "train-mode variance {v}");
            }
        }
        assert_eq!(s.pending_updates(), 2);
        s.apply_updates(&mut store);
    }
    let rm = store.value(bn.running_mean);
    let rv = store.value(bn.running_var);
    for i in 0..3 {
        assert!(
            (rm[(i, 0)] - mu[i]).abs() < 0.1 * sd[i],
            "running mean {} vs {}",
            rm[(i, 0)],
            mu[i]
        );
        assert!(
            (rv[(i, 0)] / (sd[i] * sd[i]) - 1.0).abs() < 0.1,
            "running var {} vs {}",
            rv[(i, 0)],
            sd[i] * sd[i]
        );
    }
    // Eval mode uses the running statistics.
    let x0 = Mat::from_fn(3, 2, |i, j| mu[i] + j as f64);
    s.begin(Mode::Eval, 0);
    let x = s.tape.constant_from(&x0);
    let y = bn.forward(&mut s, &store, x, None);
    assert_eq!(
        s.pending_updates(),
        0,
        "eval mode leaves running statistics alone"
    );
    for i in 0..3 {
        for j in 0..2 {
            let expect = (x0[(i, j)] - rm[(i, 0)]) / (rv[(i, 0)] + 1e-5).sqrt();
            assert!((s.tape.value(y)[(i, j)] - expect).abs() < 1e-12);
        }
    }
}

#[test]
fn batchnorm_mask_excludes_absent_items() {
    let mut store = ParamStore::<f64>::new();
    let bn = BatchNorm1d::new(&mut store, "bn", 2).unwrap();
    let x0 = random_mat(2, 6, -1.0, 1.0, &mut rng(13));
    let mut x1 = x0.clone();
    // Absent items hold garbage that must not matter.
    let mask = [true, false, true, true, false, true];
    for j in [1, 4] {
        x1[(0, j)] = 1e3;
        x1[(1, j)] = -7e2;
    }
    let present: Vec<usize> = (0..6).filter(|&j| mask[j]).collect();
    let mut s = Session::<f64>::new();
    let mut outs = Vec::new();
    for x in [&x0, &x1] {
        s.begin(Mode::Train, 0);
        let xv = s.tape.constant_from(x);
        let y = bn.forward(&mut s, &store, xv, Some(&mask));
        outs.push(s.tape.value(y).clone());
        for i in 0..2 {
            let (m, v) = feature_stats(s.tape.value(y), i, &present);
            assert!(m.abs() < 1e-10 && (v - 1.0).abs() < 1e-3);
        }
    }
    for &j in &present {
        for i in 0..2 {
            assert!((outs[0][(i, j)] - outs[1][(i, j)]).abs() < 1e-12);
        }
    }
    gradcheck_params(&store, Mode::Train, GradcheckOptions::default(), |s, p| {
        let xv = s.tape.constant_from(&x0);
        let y = bn.forward(s, p, xv, Some(&mask));
        s.tape.square(y)
    })
    .unwrap();
}

/// A batch whose items are all absent has no batch statistics: training normalises it like
/// evaluation does and leaves the running statistics as they are (it used to panic).
#[test]
fn batchnorm_with_every_item_masked_out_uses_the_running_statistics() {
    let mut store = ParamStore::<f64>::new();
    let bn = BatchNorm1d::new(&mut store, "bn", 2).unwrap();
    let x = random_mat(2, 4, -1.0, 1.0, &mut rng(17));
    let mut s = Session::<f64>::new();
    s.begin(Mode::Eval, 0);
    let xv = s.tape.constant_from(&x);
    let y = bn.forward(&mut s, &store, xv, Some(&[false; 4]));
    let eval = s.tape.value(y).clone();
    s.begin(Mode::Train, 0);
    let xv = s.tape.constant_from(&x);
    let y = bn.forward(&mut s, &store, xv, Some(&[false; 4]));
    assert_eq!(s.tape.value(y), &eval);
    // The update is queued all the same (sharded training pairs the shards' updates by
    // position), with the statistics unchanged.
    let ups = s.take_updates();
    assert_eq!(ups.len(), 2);
    for (id, m) in &ups {
        assert_eq!(m, store.value(*id));
    }
    // One present item: batch statistics again, and an update.
    s.begin(Mode::Train, 0);
    let xv = s.tape.constant_from(&x);
    bn.forward(&mut s, &store, xv, Some(&[false, true, false, false]));
    assert_eq!(s.pending_updates(), 2);
    // No items at all (a shard with no edges), with or without a mask: unchanged statistics,
    // queued as well (they were not, and the shards' updates no longer lined up).
    for mask in [None, Some(&[][..])] {
        s.begin(Mode::Train, 0);
        let xv = s.tape.constant_from(&faer::Mat::<f64>::zeros(2, 0));
        bn.forward(&mut s, &store, xv, mask);
        let ups = s.take_updates();
        assert_eq!(ups.len(), 2, "mask {mask:?}");
        for (id, m) in &ups {
            assert_eq!(m, store.value(*id));
        }
    }
}

#[test]
fn batchnorm_input_gradient() {
    // BatchNorm's gradient with respect to its input goes through the batch statistics.
    let x0 = random_mat(3, 5, -1.0, 1.0, &mut rng(14));
    smg_autodiff::gradcheck(&[x0], GradcheckOptions::default(), |t, v| {
        let mut store = ParamStore::<f64>::new();
        let bn = BatchNorm1d::new(&mut store, "bn", 3).unwrap();
        let mut s = Session::<f64>::new();
        std::mem::swap(&mut s.tape, t);
        let y = bn.forward(&mut s, &store, v[0], None);
        let y = s.tape.square(y);
        std::mem::swap(&mut s.tape, t);
        y
    })
    .unwrap();
}

#[test]
fn mlp_block_and_mlp_gradients_and_names() {
    let mut store = ParamStore::<f64>::new();
    let block = MlpBlock::new(&mut store, "encoder.mlp1", 4, 6, 5, 0.3, &mut rng(15)).unwrap();
    let mlp = Mlp::new(
        &mut store,
        "out",
        &[5, 7, 2],
        Activation::Tanh,
        false,
        &mut rng(16),
    )
    .unwrap();
    for name in [
        "encoder.mlp1.fc1.weight",
        "encoder.mlp1.fc1.bias",
        "encoder.mlp1.fc2.weight",
        "encoder.mlp1.bn.weight",
        "encoder.mlp1.bn.running_var",
        "out.1.bias",
    ] {
        assert!(store.id(name).is_some(), "missing {name}");
    }
    assert_eq!(block.num_params(), 4 * 6 + 6 + 6 * 5 + 5 + 2 * 5);
    assert_eq!(store.num_params_with_prefix("encoder."), block.num_params());
    assert_eq!(store.num_params(), block.num_params() + mlp.num_params());
    // Xavier init and bias 0.1 in the NRI block.
    assert!(
        store
            .value(block.fc1.bias.unwrap())
            .col_as_slice(0)
            .iter()
            .all(|&b| b == 0.1)
    );
    let x0 = random_mat(4, 6, -1.0, 1.0, &mut rng(17));
    for act in [Activation::Relu, Activation::Elu, Activation::Tanh] {
        let mut st2 = store.clone();
        let m2 = Mlp::new(&mut st2, "extra", &[5, 3], act, true, &mut rng(18)).unwrap();
        gradcheck_params(&st2, Mode::Train, GradcheckOptions::default(), |s, p| {
            let x = s.tape.constant_from(&x0);
            let h = block.forward(s, p, x, None);
            let o = mlp.forward(s, p, h);
            let e = m2.forward(s, p, h);
            s.tape.concat_rows(&[o, e])
        })
        .unwrap();
    }
    // Eval mode: dropout is the identity and BN uses running statistics.
    gradcheck_params(&store, Mode::Eval, GradcheckOptions::default(), |s, p| {
        let x = s.tape.constant_from(&x0);
        let h = block.forward(s, p, x, None);
        mlp.forward(s, p, h)
    })
    .unwrap();
    assert!(
        store.add_param("out.1.bias", Mat::zeros(1, 1)).is_err(),
        "duplicate names are refused"
    );
}

#[test]
fn dropout_masks_are_seeded_and_scaled() {
    let mut s = Session::<f32>::new();
    let d = smg_nn::Dropout::new(0.25).unwrap();
    let ones = Mat::<f32>::from_fn(50, 40, |_, _| 1.0);
    let run = |s: &mut Session<f32>, seed| {
        s.begin(Mode::Train, seed);
        let x = s.tape.constant_from(&ones);
        let y = d.forward(s, x);
        s.tape.value(y).clone()
    };
    let (a, b, c) = (run(&mut s, 7), run(&mut s, 7), run(&mut s, 8));
    assert_eq!(a, b, "same seed, same mask");
    assert_ne!(a, c, "another seed, another mask");
    let mut zeros = 0;
    for j in 0..40 {
        for &v in a.col_as_slice(j) {
            assert!(v == 0.0 || (v - 1.0 / 0.75).abs() < 1e-6);
            zeros += (v == 0.0) as usize;
        }
    }
    let frac = zeros as f64 / 2000.0;
    assert!((frac - 0.25).abs() < 0.04, "dropped fraction {frac}");
    s.begin(Mode::Eval, 7);
    let x = s.tape.constant_from(&ones);
    assert_eq!(d.forward(&mut s, x), x, "identity in eval mode");
    assert!(smg_nn::Dropout::new(1.0).is_err());
}

/// The parameter checker itself reports a wrong gradient: `w·stop(w)` has gradient `w`,
/// finite differences of it `2w`.
#[test]
fn gradcheck_params_reports_a_wrong_gradient() {
    let mut store = ParamStore::<f64>::new();
    let w = store
        .add_param("w", random_mat(2, 3, 0.5, 1.5, &mut rng(3)))
        .unwrap();
    let err = gradcheck_params(&store, Mode::Train, GradcheckOptions::default(), |s, p| {
        let v = s.param(p, w);
        let d = s.tape.detach(v);
        s.tape.mul(v, d)
    })
    .expect_err("a detached factor halves the analytic gradient");
    assert_eq!(err.input, w.index());
    assert!(
        (err.numeric - 2.0 * err.analytic).abs() < 1e-6 * err.numeric.abs(),
        "{err:?}"
    );
    assert!(
        gradcheck_params(&store, Mode::Train, GradcheckOptions::default(), |s, p| {
            let v = s.param(p, w);
            s.tape.mul(v, v)
        })
        .is_ok()
    );
}

#[test]
fn layers_beyond_the_store_limit_are_refused_before_allocating() {
    use smg_nn::{MAX_STORE_ELEMENTS, NnError};
    let mut store = ParamStore::<f32>::new();
    let mut r = rng(1);
    // Within the limit: built. A second layer that would cross it: refused, nothing added.
    Linear::new(
        &mut store,
        "ok",
        1 << 10,
        1 << 10,
        true,
        Init::PyTorch,
        &mut r,
    )
    .unwrap();
    let before = (store.len(), store.num_elements());
    assert_eq!(before.1, (1 << 20) + (1 << 10));
    let too_large = |e: NnError, name: &str| match e {
        NnError::TooLarge { name: n, limit, .. } => {
            assert!(n.starts_with(name), "{n}");
            assert_eq!(limit, MAX_STORE_ELEMENTS);
        }
        other => panic!("{name}: {other:?}"),
    };
    let huge = 1usize << 40;
    for (rows, cols) in [(huge, 3), (3, huge), (1 << 16, 1 << 16), (usize::MAX, 2)] {
        let e =
            Linear::new(&mut store, "big", cols, rows, true, Init::PyTorch, &mut r).unwrap_err();
        too_large(e, "big.weight");
    }
    too_large(BatchNorm1d::new(&mut store, "bn", huge).unwrap_err(), "bn");
    too_large(
        GruCell::new(&mut store, "gru", 4, huge, &mut r).unwrap_err(),
        "gru",
    );
    too_large(
        GruCell::new(&mut store, "gru", 4, usize::MAX / 2, &mut r).unwrap_err(),
        "gru",
    );
    too_large(
        Lstm::new(&mut store, "lstm", 4, huge, 2, &mut r).unwrap_err(),
        "lstm",
    );
    // Layers whose sizes are small but whose count is not: refused as a whole, at once.
    too_large(
        Lstm::new(&mut store, "lstm", 4, 8, 1 << 40, &mut r).unwrap_err(),
        "lstm",
    );
    assert_eq!((store.len(), store.num_elements()), before);
    // The message names the tensor, its shape and the limit.
    let e = Linear::new(
        &mut store,
        "w",
        1 << 20,
        1 << 20,
        false,
        Init::PyTorch,
        &mut r,
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("w.weight") && msg.contains("1048576 × 1048576"),
        "{msg}"
    );
    assert!(msg.contains(&MAX_STORE_ELEMENTS.to_string()), "{msg}");
}

//! The fused LSTM cell (`Tape::lstm_cell`): finite-difference gradients, and values and
//! gradients bit-identical to the composition of single operations it replaces.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use smg_autodiff::{GradcheckOptions, Gradients, ParamId, Tape, Var, gradcheck, random_mat};

mod common {
    pub mod lstm_unfused;
}
use common::lstm_unfused::cell_unfused;

#[test]
fn lstm_cell_gradients() {
    // One cell, both outputs reaching the loss.
    for (hd, b) in [(1, 1), (3, 4), (2, 7)] {
        let shapes = [(4 * hd, b), (4 * hd, b), (4 * hd, 1), (4 * hd, 1), (hd, b)];
        let mut r = ChaCha8Rng::seed_from_u64(hd as u64 * 31 + b as u64);
        let inputs: Vec<Mat<f64>> = shapes
            .iter()
            .map(|&(m, n)| random_mat(m, n, -1.5, 1.5, &mut r))
            .collect();
        let rep = gradcheck(&inputs, GradcheckOptions::default(), |t, v| {
            let (h, c) = t.lstm_cell(v[0], v[1], v[2], v[3], v[4]);
            t.concat_rows(&[h, c])
        })
        .unwrap_or_else(|e| panic!("lstm_cell H={hd} B={b}: {e}"));
        assert!(rep.checked > 0);
    }
    // Two steps through shared weights and biases: `c` reaches the loss only through the
    // next step, `h` through the next step's product and directly.
    let (hd, b, d) = (2, 3, 3);
    let shapes = [
        (4 * hd, d),
        (4 * hd, hd),
        (4 * hd, 1),
        (4 * hd, 1),
        (d, b),
        (d, b),
    ];
    let mut r = ChaCha8Rng::seed_from_u64(7);
    let inputs: Vec<Mat<f64>> = shapes
        .iter()
        .map(|&(m, n)| random_mat(m, n, -1.0, 1.0, &mut r))
        .collect();
    let rep = gradcheck(&inputs, GradcheckOptions::default(), |t, v| {
        let (wih, whh, bih, bhh) = (v[0], v[1], v[2], v[3]);
        let mut h = t.constant(Mat::zeros(hd, b));
        let mut c = t.constant(Mat::zeros(hd, b));
        let mut outs = Vec::new();
        for &x in &v[4..6] {
            let gi = t.matmul(wih, x);
            let gh = t.matmul(whh, h);
            (h, c) = t.lstm_cell(gi, gh, bih, bhh, c);
            outs.push(h);
        }
        t.concat_rows(&outs)
    })
    .unwrap_or_else(|e| panic!("two lstm_cell steps: {e}"));
    assert!(rep.checked > 0);
}

fn f32_mat(m: usize, n: usize, r: &mut ChaCha8Rng) -> Mat<f32> {
    let x = random_mat(m, n, -2.0, 2.0, r);
    Mat::from_fn(m, n, |i, j| x[(i, j)] as f32)
}

/// Which outputs reach the loss.
#[derive(Clone, Copy, Debug)]
enum Loss {
    /// The top layer's `h` of every step.
    H,
    /// That and the last step's top `c`.
    HAndLastC,
    /// The top `h` of every step but the last, and the last step's top `c`: the last cell's
    /// `h` takes no gradient.
    LastCNotLastH,
}

/// Three steps of a two-layer LSTM on the tape, fused or not: every layer's `h` and `c` per
/// step, and the gradients of the parameters and of the inputs.
fn run(fused: bool, recording: bool, loss: Loss) -> (Vec<Mat<f32>>, Vec<Mat<f32>>) {
    let (hd, b, d, steps) = (8, 5, 3, 3);
    let mut r = ChaCha8Rng::seed_from_u64(99);
    let mut t = Tape::<f32>::new();
    t.set_recording(recording);
    let mut params = Vec::new();
    let mut layers = Vec::new();
    for (l, input) in [d, hd].into_iter().enumerate() {
        let ws: Vec<Var> = [(4 * hd, input), (4 * hd, hd), (4 * hd, 1), (4 * hd, 1)]
            .iter()
            .enumerate()
            .map(|(k, &(m, n))| t.param(ParamId((l * 4 + k) as u32), &f32_mat(m, n, &mut r)))
            .collect();
        params.extend(ws.iter().map(|&w| (w, t.value(w).clone())));
        layers.push(ws);
    }
    let xs: Vec<Var> = (0..steps).map(|_| t.var(f32_mat(d, b, &mut r))).collect();
    let seed = f32_mat(hd, b, &mut r);
    let mut h: Vec<Var> = (0..2).map(|_| t.constant(Mat::zeros(hd, b))).collect();
    let mut c = h.clone();
    let mut values = Vec::new();
    let mut loss_terms = Vec::new();
    for (step, &x) in xs.iter().enumerate() {
        let mut input = x;
        for (l, w) in layers.iter().enumerate() {
            let gi = t.matmul(w[0], input);
            let gh = t.matmul(w[1], h[l]);
            let (hn, cn) = if fused {
                t.lstm_cell(gi, gh, w[2], w[3], c[l])
            } else {
                cell_unfused(&mut t, gi, gh, w[2], w[3], c[l])
            };
            values.push(t.value(hn).clone());
            values.push(t.value(cn).clone());
            (h[l], c[l]) = (hn, cn);
            input = hn;
        }
        if step + 1 < steps || !matches!(loss, Loss::LastCNotLastH) {
            let s = t.constant_from(&seed);
            let term = t.mul(input, s);
            loss_terms.push(t.sum(term));
        }
    }
    if !matches!(loss, Loss::H) {
        let s = t.constant_from(&seed);
        let term = t.mul(c[1], s);
        loss_terms.push(t.sum(term));
    }
    let mut grads = Vec::new();
    if recording {
        let mut loss = loss_terms[0];
        for &l in &loss_terms[1..] {
            loss = t.add(loss, l);
        }
        let mut store = Gradients::new();
        t.backward(loss, &mut store);
        for k in 0..params.len() {
            grads.push(
                store
                    .get(ParamId(k as u32))
                    .expect("every parameter is used")
                    .clone(),
            );
        }
        for &x in &xs {
            grads.push(t.grad(x).expect("inputs reach the loss").clone());
        }
    }
    (values, grads)
}

fn bits(ms: &[Mat<f32>]) -> Vec<Vec<u32>> {
    ms.iter()
        .map(|m| {
            (0..m.ncols())
                .flat_map(|j| m.col_as_slice(j).iter().map(|x| x.to_bits()))
                .collect()
        })
        .collect()
}

#[test]
fn lstm_cell_is_bit_identical_to_the_unfused_composition() {
    for (recording, loss) in [
        (true, Loss::H),
        (true, Loss::HAndLastC),
        (true, Loss::LastCNotLastH),
        (false, Loss::H),
    ] {
        let (fv, fg) = run(true, recording, loss);
        let (uv, ug) = run(false, recording, loss);
        assert_eq!(bits(&fv), bits(&uv), "values (recording {recording})");
        assert_eq!(fg.len(), ug.len());
        assert_eq!(bits(&fg), bits(&ug), "gradients ({loss:?})");
    }
}

/// One cell with the same product as both gate inputs and the same bias twice, and an output
/// gate that is NaN: with only `c` in the loss, `h` (NaN) takes no gradient, so every gradient
/// stays finite — as in the unfused graph, bit for bit.
#[test]
fn lstm_cell_aliases_and_an_unused_h_match_the_unfused_composition() {
    let (hd, b) = (4, 3);
    let mut r = ChaCha8Rng::seed_from_u64(5);
    let (w, x) = (f32_mat(4 * hd, 2, &mut r), f32_mat(2, b, &mut r));
    let mut bias = f32_mat(4 * hd, 1, &mut r);
    bias[(3 * hd + 1, 0)] = f32::NAN;
    let (c0, seed) = (f32_mat(hd, b, &mut r), f32_mat(hd, b, &mut r));
    let grads = |fused: bool| {
        let mut t = Tape::<f32>::new();
        let (wv, bv) = (t.param(ParamId(0), &w), t.param(ParamId(1), &bias));
        let (xv, cv) = (t.var(x.clone()), t.var(c0.clone()));
        let g = t.matmul(wv, xv);
        let (h, c) = if fused {
            t.lstm_cell(g, g, bv, bv, cv)
        } else {
            cell_unfused(&mut t, g, g, bv, bv, cv)
        };
        assert!(t.value(h).col_as_slice(1)[1].is_nan());
        let s = t.constant_from(&seed);
        let l = t.mul(c, s);
        let l = t.sum(l);
        let mut store = Gradients::new();
        t.backward(l, &mut store);
        let out = vec![
            t.value(c).clone(),
            store.get(ParamId(0)).unwrap().clone(),
            store.get(ParamId(1)).unwrap().clone(),
            t.grad(xv).unwrap().clone(),
            t.grad(cv).unwrap().clone(),
        ];
        assert!(
            out.iter()
                .all(|m| (0..m.ncols()).all(|j| m.col_as_slice(j).iter().all(|v| v.is_finite())))
        );
        out
    };
    assert_eq!(bits(&grads(true)), bits(&grads(false)));
}

//! LINEAR: exact recovery of a linear system with actions, masks, and action alignment.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use smg_baselines::{FitOptions, LinearConfig, LinearModel};
use smg_data::{ForwardModel, WindowSpec};

fn cfg(c: usize, a: usize) -> LinearConfig {
    common::linear_cfg(c, a, false)
}

#[test]
fn recovers_the_exact_matrix_of_a_linear_system_with_actions() {
    // N = 3 nodes × Ds = 2, F = 2 actions, 3 state frames and 2 action frames: 22 inputs.
    let (c, a) = (3, 2);
    let sys = common::linear_system(12, 40, 3, 2, 2, c, a, 7);
    // Validation data from the same system: split the samples.
    let train = sys.data.select(&(0..9).collect::<Vec<_>>()).unwrap();
    let valid = sys.data.select(&(9..12).collect::<Vec<_>>()).unwrap();
    let fitted = LinearModel::fit(&train, &valid, &cfg(c, a), &FitOptions::default()).unwrap();
    let w = fitted.model.weight();
    let b = fitted.model.bias();
    assert_eq!((w.nrows(), w.ncols()), (6, 22));
    let mut worst = 0.0f64;
    for o in 0..6 {
        for i in 0..22 {
            worst = worst.max((f64::from(w[(o, i)]) - sys.weight[o][i]).abs());
        }
        worst = worst.max((f64::from(b[o]) - sys.bias[o]).abs());
    }
    assert!(worst < 1e-4, "largest coefficient error {worst}");
    let ridge = fitted.report.ridge.as_ref().unwrap();
    assert!(ridge.chosen <= 1e-4, "chose ridge {}", ridge.chosen);
    assert!(ridge.chosen_valid_mse < 1e-9, "{}", ridge.chosen_valid_mse);
    assert_eq!(ridge.rows, 9 * (40 - 3));
    // A large ridge is measurably worse, so the validation choice matters.
    let big = ridge.candidates.iter().find(|c| c.ridge == 1.0).unwrap();
    assert!(big.valid_mse.unwrap() > 100.0 * ridge.chosen_valid_mse.max(1e-12));
    assert_eq!(fitted.model.num_params(), 6 * 22 + 6);

    // Its roll-outs follow the system.
    let spec = WindowSpec::new(3, 15);
    let batch = common::batch(&valid, &spec);
    let pred = fitted.model.predict(&batch.input).unwrap();
    assert!(common::max_err(&batch.input, &pred, &batch.target) < 1e-4);
}

#[test]
fn absent_nodes_are_excluded_from_the_least_squares() {
    // Mask node 1 in half of the samples (zero state, absent): the other
    // nodes' roll-outs must still be exact, and node 1 is fitted on the samples where it is
    // present. (A system without cross-node coupling, so that the masked samples follow the
    // same dynamics.)
    let sys = common::integrator(10, 30, 3, 3);
    let masked = common::mask_nodes_in(&sys, &[0, 2, 4, 6, 8], &[1]);
    let train = masked.select(&(0..8).collect::<Vec<_>>()).unwrap();
    let valid = masked.select(&[8, 9]).unwrap();
    let fitted = LinearModel::fit(&train, &valid, &cfg(1, 1), &FitOptions::default()).unwrap();
    let spec = WindowSpec::new(2, 12);
    let batch = common::batch(&valid, &spec);
    let pred = fitted.model.predict(&batch.input).unwrap();
    let err = common::max_err(&batch.input, &pred, &batch.target);
    assert!(err < 1e-4, "roll-out error with masks {err}");
}

#[test]
fn roll_out_pairs_each_step_with_its_own_action() {
    // x_{t+1} = ρ_n·x_t + k_n·a_t with i.i.d. random actions.
    let data = common::integrator(10, 40, 2, 11);
    let train = data.select(&(0..8).collect::<Vec<_>>()).unwrap();
    let valid = data.select(&[8, 9]).unwrap();
    let fitted = LinearModel::fit(&train, &valid, &cfg(1, 1), &FitOptions::default()).unwrap();
    let spec = WindowSpec {
        stride: 5,
        ..WindowSpec::new(1, 20)
    };
    let batch = common::batch(&valid, &spec);
    let pred = fitted.model.predict(&batch.input).unwrap();
    let err = common::max_err(&batch.input, &pred, &batch.target);
    assert!(err < 1e-4, "aligned roll-out error {err}");

    // The same model fed the actions shifted by one frame (the original SMG off-by-one:
    // step h driven by the action of the frame before) cannot follow the system.
    let mut shifted = batch.input.clone();
    let (b, h, f) = (
        shifted.step_actions.shape.batch,
        shifted.step_actions.shape.frames,
        shifted.step_actions.shape.dims,
    );
    let c = shifted.context.actions.shape.frames;
    for bi in 0..b {
        for hi in (0..h).rev() {
            let prev: Vec<f32> = if hi == 0 {
                if c >= 2 {
                    shifted.context.actions.at(bi, c - 2).to_vec()
                } else {
                    vec![0.0; f]
                }
            } else {
                shifted.step_actions.at(bi, hi - 1).to_vec()
            };
            let o = shifted.step_actions.shape.offset(bi, hi);
            shifted.step_actions.data[o..o + f].copy_from_slice(&prev);
        }
    }
    let bad = fitted.model.predict(&shifted).unwrap();
    let bad_err = common::max_err(&shifted, &bad, &batch.target);
    assert!(
        bad_err > 1e-2,
        "a misaligned roll-out should fail, error {bad_err}"
    );

    // And a model fitted with the wrong pairing (x_{t+1} from a_{t−1}) cannot fit it either:
    // fit on data whose actions are delayed by one frame relative to the dynamics.
    let delayed = common::delay_actions(&data, 1);
    let tr = delayed.select(&(0..8).collect::<Vec<_>>()).unwrap();
    let va = delayed.select(&[8, 9]).unwrap();
    let mis = LinearModel::fit(&tr, &va, &cfg(1, 1), &FitOptions::default()).unwrap();
    let vb = common::batch(&va, &spec);
    let mp = mis.model.predict(&vb.input).unwrap();
    assert!(common::max_err(&vb.input, &mp, &vb.target) > 1e-2);
}

#[test]
fn rejects_too_short_contexts_and_wrong_shapes() {
    let data = common::integrator(4, 20, 2, 1);
    let fitted = LinearModel::fit(&data, &data, &cfg(3, 4), &FitOptions::default()).unwrap();
    let batch = common::batch(&data, &WindowSpec::new(3, 2));
    let err = fitted.model.predict(&batch.input).unwrap_err();
    assert!(err.to_string().contains("needs at least 4 frames"), "{err}");
    let other = common::integrator(4, 20, 3, 1);
    let batch = common::batch(&other, &WindowSpec::new(5, 2));
    let err = fitted.model.predict(&batch.input).unwrap_err();
    assert!(err.to_string().contains("nodes"), "{err}");
    let bad = LinearConfig {
        ridges: vec![-1.0],
        ..cfg(1, 1)
    };
    assert!(LinearModel::fit(&data, &data, &bad, &FitOptions::default()).is_err());
}

/// A training set with no transition, or with every node absent, gave W = 0 as a "fitted"
/// model (every ridge scoring the same); the other families refuse an empty training set.
#[test]
fn a_training_set_without_transitions_or_present_nodes_is_refused() {
    let data = common::integrator(4, 20, 2, 1);
    let empty = data.select(&[]).unwrap();
    let e = LinearModel::fit(&empty, &data, &cfg(1, 1), &FitOptions::default())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("training transitions"), "{e}");
    let all = (0..4).collect::<Vec<_>>();
    let absent = common::mask_nodes_in(&data, &all, &[0, 1]);
    let e = LinearModel::fit(&absent, &data, &cfg(1, 1), &FitOptions::default())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("training transitions"), "{e}");
}

/// The normal equations of every node-mask pattern together must fit in half the machine's
/// memory (only one pattern's matrix was bounded: hundreds of finger configurations times a
/// wide input aborted the allocation). 64 patterns of a 28,848-wide input ask for ≈ 400 GiB:
/// refused on any machine with less than twice that, before anything is allocated.
#[test]
fn the_normal_equations_of_all_mask_patterns_must_fit_in_memory() {
    let Some(have) = smg_data::memory::total_mib() else {
        return; // no memory figure on this platform: the guard is not applied
    };
    let (samples, frames, nodes, ds_) = (64, 802, 12, 3);
    let dims = smg_data::Dims {
        samples,
        frames,
        nodes,
        state_dims: ds_,
        action_dims: 0,
    };
    // Sample s lacks the nodes of the set bits of s (6 bits: 64 distinct patterns).
    let mask: Vec<bool> = (0..samples)
        .flat_map(|s| (0..nodes).map(move |n| n >= 6 || s & (1 << n) == 0))
        .collect();
    let state: Vec<f32> = (0..dims.state_len())
        .map(|i| {
            let n = (i / ds_) % nodes;
            let s = i / (frames * nodes * ds_);
            if mask[s * nodes + n] {
                ((i % 97) as f32 - 48.0) / 64.0
            } else {
                0.0
            }
        })
        .collect();
    let data = smg_data::Dataset::from_parts(smg_data::DatasetParts {
        dims,
        state,
        mask: Some(mask),
        ..smg_data::DatasetParts::default()
    })
    .unwrap();
    let (c, n_in) = (801, 801 * nodes * ds_);
    let need_mib = ((n_in as u64 + 1) * (n_in as u64 + 1 + 36) * 8 * 64) >> 20;
    assert!(need_mib > 400_000);
    if need_mib <= have / 2 {
        return; // a machine this large can hold them
    }
    let mut config = cfg(c, 0);
    config.selection.horizon = 1;
    let e = LinearModel::fit(&data, &data, &config, &FitOptions::default())
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("64 node-mask patterns") && e.contains("half"),
        "{e}"
    );
}

//! The ForwardModel contract for every baseline: action alignment and causality, absent
//! nodes, shapes, units, and parameter counts at the thesis' sizes.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use smg_baselines::{
    FlatInput, LinearConfig, LinearModel, LstmConfig, LstmModel, LstmVariant, MlpConfig, MlpModel,
    ModelDims,
};
use smg_data::{ForecastInput, ForwardModel, StateShape, StateTensor, Units, WindowSpec};

const HAND: ModelDims = ModelDims {
    nodes: 12,
    state_dims: 3,
    action_dims: 4,
};

fn small_lstm(variant: LstmVariant) -> LstmConfig {
    LstmConfig {
        variant,
        hidden: 16,
        joint_hidden: Some(32),
        burn_in: 6,
        ..LstmConfig::default()
    }
}

fn models() -> Vec<Box<dyn ForwardModel>> {
    let u = Units::Normalised;
    let mlp = MlpConfig {
        hidden: vec![32, 32],
        ..MlpConfig::default()
    };
    vec![
        Box::new(LinearModel::new(&LinearConfig::default(), HAND, u, 3).unwrap()),
        Box::new(MlpModel::new(&mlp, HAND, u).unwrap()),
        Box::new(LstmModel::new(&small_lstm(LstmVariant::Single), HAND, u).unwrap()),
        Box::new(LstmModel::new(&small_lstm(LstmVariant::Joint), HAND, u).unwrap()),
    ]
}

fn hand_input(context: usize, horizon: usize) -> ForecastInput {
    let data = common::soft_hand(2, 40);
    let spec = WindowSpec {
        stride: 5,
        ..WindowSpec::new(context, horizon)
    };
    common::batch(&data, &spec).input
}

fn step_diff(a: &smg_data::StateTensor, b: &smg_data::StateTensor, h: usize) -> f32 {
    let mut m = 0.0f32;
    for bi in 0..a.shape.batch {
        for n in 0..a.shape.nodes {
            for (x, y) in a.at(bi, h, n).iter().zip(b.at(bi, h, n)) {
                m = m.max((x - y).abs());
            }
        }
    }
    m
}

#[test]
fn step_h_is_driven_by_step_actions_h_and_nothing_later() {
    let input = hand_input(10, 6);
    for model in models() {
        let base = model.predict(&input).unwrap();
        input.check_prediction(model.name(), &base).unwrap();
        for h0 in [0, 3] {
            let mut pert = input.clone();
            for b in 0..pert.batch() {
                let o = pert.step_actions.shape.offset(b, h0);
                for v in &mut pert.step_actions.data[o..o + 4] {
                    *v += 0.5;
                }
            }
            let p = model.predict(&pert).unwrap();
            for h in 0..h0 {
                assert_eq!(
                    step_diff(&base, &p, h),
                    0.0,
                    "{}: step {h} saw action {h0}",
                    model.name()
                );
            }
            assert!(
                step_diff(&base, &p, h0) > 1e-6,
                "{}: step {h0} ignores its action",
                model.name()
            );
        }
        // Context actions before the last frame are history, the last one is step_actions[0]:
        // changing the last context action alone changes nothing.
        let mut pert = input.clone();
        let c = pert.context_len();
        for b in 0..pert.batch() {
            let o = pert.context.actions.shape.offset(b, c - 1);
            for v in &mut pert.context.actions.data[o..o + 4] {
                *v += 0.5;
            }
        }
        assert_eq!(model.predict(&pert).unwrap(), base, "{}", model.name());
    }
}

#[test]
fn absent_nodes_do_not_influence_present_ones() {
    let mut input = hand_input(10, 4);
    // Mark the fourth finger (nodes 9..12) absent; its state is whatever was there.
    for b in 0..input.batch() {
        for n in 9..12 {
            input.mask[b * 12 + n] = false;
        }
    }
    for model in models() {
        let base = model.predict(&input).unwrap();
        let mut pert = input.clone();
        for b in 0..pert.batch() {
            for t in 0..pert.context_len() {
                for n in 9..12 {
                    for v in pert.context.state.at_mut(b, t, n) {
                        *v = 123.0;
                    }
                }
            }
        }
        let p = model.predict(&pert).unwrap();
        for b in 0..p.shape.batch {
            for t in 0..p.shape.frames {
                for n in 0..9 {
                    assert_eq!(p.at(b, t, n), base.at(b, t, n), "{}", model.name());
                }
                for n in 9..12 {
                    assert!(p.at(b, t, n).iter().all(|&v| v == 0.0), "{}", model.name());
                }
            }
        }
    }
}

#[test]
fn parameter_counts_at_the_thesis_sizes() {
    let u = Units::Normalised;
    let lin = LinearModel::new(&LinearConfig::default(), HAND, u, 0).unwrap();
    assert_eq!(FlatInput::default().in_features(HAND), 204);
    assert_eq!(lin.num_params(), 204 * 36 + 36); // 7,380
    let mlp = MlpModel::new(&MlpConfig::default(), HAND, u).unwrap();
    assert_eq!(mlp.num_params(), 127_524);
    let lstm = LstmModel::new(&LstmConfig::default(), HAND, u).unwrap();
    let h = 256;
    let single = (7 * h + h) + (h * h + h) + 2 * 4 * h * (h + h + 2) + (h * h + h) + (h * 3 + 3);
    assert_eq!(single, 1_187_075);
    assert_eq!(lstm.num_params(), single);
    // Joint (NRI `RecurrentBaseline` widened to 12 nodes: LSTM of 12·256 = 3072).
    let joint_cfg = LstmConfig {
        variant: LstmVariant::Joint,
        ..LstmConfig::default()
    };
    let joint = LstmModel::new(&joint_cfg, HAND, u).unwrap();
    let j = 12 * h;
    let expect = (7 * h + h) + (h * h + h) + 2 * 4 * j * (j + j + 2) + (j * j + j) + (j * 36 + 36);
    assert_eq!(joint.num_params(), expect);
    assert_eq!(expect, 160_662_820);
}

#[test]
fn shapes_units_and_node_counts() {
    let input = hand_input(10, 3);
    // The single LSTM works on any number of nodes (per-node shared parameters).
    let lstm = LstmModel::new(&small_lstm(LstmVariant::Single), HAND, Units::Normalised).unwrap();
    let six = common::soft_hand(1, 20);
    let six_input = {
        let spec = WindowSpec::new(8, 3);
        let b = common::batch(&six, &spec).input;
        // Keep the first 6 nodes only.
        let mut st = b.context.state.clone();
        st.shape.nodes = 6;
        st.data = (0..8)
            .flat_map(|t| b.context.state.frame(0, t)[..18].to_vec())
            .collect();
        ForecastInput {
            context: smg_data::FrameBlock {
                state: st,
                actions: b.context.actions.clone(),
            },
            mask: vec![true; 6],
            edges: None,
            ..b
        }
    };
    let p = lstm.predict(&six_input).unwrap();
    assert_eq!(p.shape.nodes, 6);
    // The flat models and the joint LSTM are built for N = 12.
    for model in models() {
        if model.name() == "lstm" && model.num_params() == lstm.num_params() {
            continue;
        }
        let err = model.predict(&six_input).unwrap_err();
        assert!(err.to_string().contains("nodes"), "{}: {err}", model.name());
    }
    // Units must match the training units.
    let mut orig = input.clone();
    orig.units = Units::Original;
    for model in models() {
        let err = model.predict(&orig).unwrap_err();
        assert!(err.to_string().contains("units"), "{err}");
    }
    // Wrong action dims.
    let mut bad = input.clone();
    bad.context.actions.shape.dims = 3;
    assert!(models()[1].predict(&bad).is_err());
}

#[test]
fn context_frames_before_the_models_window_are_ignored() {
    // C = 10: LINEAR/MLP read the last max(5, 6) = 6 frames, the LSTMs a burn-in of 6.
    let input = hand_input(10, 3);
    for model in models() {
        let base = model.predict(&input).unwrap();
        let mut pert = input.clone();
        for b in 0..pert.batch() {
            for t in 0..4 {
                for n in 0..12 {
                    for v in pert.context.state.at_mut(b, t, n) {
                        *v += 0.3;
                    }
                }
                let o = pert.context.actions.shape.offset(b, t);
                for v in &mut pert.context.actions.data[o..o + 4] {
                    *v += 0.3;
                }
            }
        }
        assert_eq!(model.predict(&pert).unwrap(), base, "{}", model.name());
        // The oldest frames the models read do matter: the state of frame 5 (LINEAR/MLP read
        // states 5..9, the LSTMs 4..9) and the action of frame 4 (LINEAR/MLP read a_4..a_9).
        let mut pert = input.clone();
        for b in 0..pert.batch() {
            for v in pert.context.state.at_mut(b, 5, 0) {
                *v += 0.3;
            }
        }
        assert!(
            model.predict(&pert).unwrap() != base,
            "{}: state 5",
            model.name()
        );
        let mut pert = input.clone();
        for b in 0..pert.batch() {
            let o = pert.context.actions.shape.offset(b, 4);
            pert.context.actions.data[o] += 0.3;
        }
        assert!(
            model.predict(&pert).unwrap() != base,
            "{}: action 4",
            model.name()
        );
    }
}

#[test]
fn data_without_actions_work_for_every_model() {
    // NRI-springs-like data: N = 5, Ds = 4, F = 0 (damped oscillators, no actions).
    let (samples, frames, nodes, ds) = (3, 30, 5, 4);
    let mut state = Vec::new();
    for s in 0..samples {
        for t in 0..frames {
            for n in 0..nodes {
                for d in 0..ds {
                    let ph = 0.3 * t as f32 + n as f32 + 0.5 * d as f32 + s as f32;
                    state.push(0.5 * ph.sin() * (-0.02 * t as f32).exp());
                }
            }
        }
    }
    let data = smg_data::Dataset::from_parts(smg_data::DatasetParts {
        dims: smg_data::Dims {
            samples,
            frames,
            nodes,
            state_dims: ds,
            action_dims: 0,
        },
        state,
        ..Default::default()
    })
    .unwrap();
    let opts = smg_baselines::FitOptions::default();
    let spec = WindowSpec::new(8, 4);
    let batch = common::batch(&data, &spec);
    let lin = LinearModel::fit(&data, &data, &LinearConfig::default(), &opts).unwrap();
    assert_eq!(lin.model.num_params(), (5 * nodes * ds + 1) * nodes * ds);
    let mut mlp = MlpConfig {
        hidden: vec![16],
        ..MlpConfig::default()
    };
    mlp.train.epochs = 1;
    let mlp = MlpModel::fit(&data, &data, &mlp, &opts).unwrap();
    let mut lstm = small_lstm(LstmVariant::Single);
    lstm.train.epochs = 1;
    let single = LstmModel::fit(&data, &data, &lstm, &opts).unwrap();
    lstm.variant = LstmVariant::Joint;
    let joint = LstmModel::fit(&data, &data, &lstm, &opts).unwrap();
    let models: [&dyn ForwardModel; 4] = [&lin.model, &mlp.model, &single.model, &joint.model];
    for m in models {
        let p = m.predict(&batch.input).unwrap();
        batch.input.check_prediction(m.name(), &p).unwrap();
    }
}

/// Inputs a caller controls that went through as plausible predictions (a NaN became ReLU's
/// 0), aborted the process (a 2^36-step horizon without actions) or indexed out of range (a
/// 2^62-frame context whose product wrapped) are refused by `ForecastInput::validate`, which
/// every model calls first.
#[test]
fn non_finite_inputs_huge_horizons_and_wrapping_shapes_are_errors() {
    let input = hand_input(10, 3);
    let mut nan_state = input.clone();
    nan_state.context.state.data[5] = f32::NAN;
    let mut nan_action = input.clone();
    nan_action.step_actions.data[1] = f32::INFINITY;
    for (bad, field) in [(nan_state, "context.state"), (nan_action, "step_actions")] {
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains(field) && e.contains("non-finite"), "{e}");
        for model in models() {
            let e = model.predict(&bad).unwrap_err().to_string();
            assert!(e.contains("non-finite"), "{}: {e}", model.name());
        }
        assert!(smg_data::HoldLast.predict(&bad).is_err());
    }
    // A NaN at an absent node is not read by any model: fine.
    let mut absent = input.clone();
    absent.mask[0] = false;
    absent.context.state.at_mut(0, 0, 0)[0] = f32::NAN;
    absent.validate().unwrap();
    // No actions: nothing backs the horizon with data.
    let mut long = input.clone();
    long.context.actions.shape.dims = 0;
    long.context.actions.data.clear();
    long.step_actions.shape.dims = 0;
    long.step_actions.shape.frames = 1 << 36;
    long.step_actions.data.clear();
    let e = long.validate().unwrap_err().to_string();
    assert!(e.contains("step_actions") && e.contains("MiB"), "{e}");
    let mut wrapping = long.clone();
    wrapping.step_actions.shape.frames = 1;
    wrapping.context.state.shape.frames = 1 << 62;
    wrapping.context.state.data.clear();
    wrapping.context.actions.shape.frames = 1 << 62;
    let e = wrapping.validate().unwrap_err().to_string();
    assert!(e.contains("overflowing"), "{e}");
    assert!(smg_data::HoldLast.predict(&wrapping).is_err());
    // 2^62 predicted values of 4 bytes wrapped the memory check to 0 MiB (and passed; the
    // prediction's allocation then aborted): refused. So is an encoder block whose shape
    // product wraps to its empty buffer's length.
    let mut tiny = long.clone();
    tiny.context.state = StateTensor::new(
        StateShape {
            batch: 1,
            frames: 1,
            nodes: 1,
            dims: 1,
        },
        vec![0.5],
    )
    .unwrap();
    tiny.context.actions.shape.batch = 1;
    tiny.context.actions.shape.frames = 1;
    tiny.step_actions.shape.batch = 1;
    tiny.step_actions.shape.frames = 1 << 62;
    tiny.mask = vec![true];
    tiny.encoder = None;
    tiny.edges = None;
    let e = tiny.validate().unwrap_err().to_string();
    assert!(e.contains("step_actions") && e.contains("MiB"), "{e}");
    assert!(smg_data::HoldLast.predict(&tiny).is_err());
    let mut enc = tiny.clone();
    enc.step_actions.shape.frames = 1;
    enc.validate().unwrap();
    let mut block = enc.context.clone();
    block.state.shape.frames = 1 << 62;
    block.state.shape.dims = 4;
    block.state.data.clear();
    block.actions.shape.frames = 1 << 62;
    enc.encoder = Some(block);
    let e = enc.validate().unwrap_err().to_string();
    assert!(
        e.contains("encoder.state") && e.contains("overflowing"),
        "{e}"
    );
    // A tensor whose shape product wraps is not built around a short buffer.
    let wraps = StateShape {
        batch: 1 << 32,
        frames: 1 << 32,
        nodes: 1,
        dims: 1,
    };
    assert!(StateTensor::new(wraps, Vec::new()).is_err());
}

/// A model of no node or no state dimension was built with no parameters.
#[test]
fn models_of_nothing_are_refused() {
    for dims in [
        ModelDims { nodes: 0, ..HAND },
        ModelDims {
            state_dims: 0,
            ..HAND
        },
    ] {
        let u = Units::Normalised;
        let e = LinearModel::new(&LinearConfig::default(), dims, u, 3)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("dims."), "{e}");
        assert!(MlpModel::new(&MlpConfig::default(), dims, u).is_err());
        assert!(LstmModel::new(&small_lstm(LstmVariant::Single), dims, u).is_err());
    }
    // A stack of a million layers (width 1) built and then crawled: refused, naming the field.
    let deep = LstmConfig {
        layers: 1_000_000,
        hidden: 1,
        ..small_lstm(LstmVariant::Single)
    };
    let e = LstmModel::new(&deep, HAND, Units::Normalised)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("lstm.layers") && e.contains("64"), "{e}");
    let most = LstmConfig {
        layers: smg_baselines::MAX_LSTM_LAYERS,
        hidden: 1,
        ..small_lstm(LstmVariant::Single)
    };
    assert!(LstmModel::new(&most, HAND, Units::Normalised).is_ok());
    let deep = MlpConfig {
        hidden: vec![1; 1_000_000],
        ..MlpConfig::default()
    };
    let e = MlpModel::new(&deep, HAND, Units::Normalised)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("1000000 hidden layers") && e.len() < 300, "{e}");
}

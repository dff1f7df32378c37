//! Model tests: parameter counts, gradient checks through both decoders, permutation
//! equivariance, masks, action alignment, files.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smg_autodiff::GradcheckOptions;
use smg_data::{
    ActionShape, ActionTensor, ForecastInput, ForwardModel, FrameBlock, StateShape, StateTensor,
    Units,
};
use smg_gnn::{AggNorm, DecoderKind, Nri, NriConfig, NriDims, Supervision, num_edges};
use smg_nn::{Mode, gradcheck_params};

fn u(r: &mut ChaCha8Rng) -> f32 {
    (r.next_u64() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
}

/// A random forecast input: B samples, N nodes, C context frames, H steps, Ds, F.
#[allow(clippy::too_many_arguments)]
fn input(
    b: usize,
    n: usize,
    c: usize,
    h: usize,
    ds: usize,
    f: usize,
    enc: Option<usize>,
    seed: u64,
) -> (ForecastInput, StateTensor) {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    let st = |frames: usize, r: &mut ChaCha8Rng| {
        let shape = StateShape {
            batch: b,
            frames,
            nodes: n,
            dims: ds,
        };
        StateTensor::new(shape, (0..shape.len()).map(|_| u(r)).collect()).unwrap()
    };
    let ac = |frames: usize, r: &mut ChaCha8Rng| {
        let shape = ActionShape {
            batch: b,
            frames,
            dims: f,
        };
        ActionTensor::new(shape, (0..shape.len()).map(|_| u(r)).collect()).unwrap()
    };
    let context = FrameBlock {
        state: st(c, &mut r),
        actions: ac(c, &mut r),
    };
    let mut step_actions = ac(h, &mut r);
    // step_actions[0] repeats the last context action.
    for bi in 0..b {
        let last = context.actions.at(bi, c - 1).to_vec();
        let o = bi * h * f;
        step_actions.data[o..o + f].copy_from_slice(&last);
    }
    let encoder = enc.map(|e| FrameBlock {
        state: st(e, &mut r),
        actions: ac(e, &mut r),
    });
    let mut edges = vec![0u8; b * n * n];
    for bi in 0..b {
        for i in 0..n {
            for j in 0..n {
                if i != j && (i + j + bi) % 3 == 0 {
                    edges[bi * n * n + i * n + j] = 1;
                }
            }
        }
    }
    let target = st(h, &mut r);
    (
        ForecastInput {
            context,
            step_actions,
            mask: vec![true; b * n],
            encoder,
            edges: Some(edges),
            units: Units::Normalised,
        },
        target,
    )
}

#[test]
fn springs_encoder_parameter_count_matches_reference() {
    let dims = NriDims {
        state_dims: 4,
        action_dims: 0,
        encoder_frames: 49,
    };
    let m = Nri::new(
        NriConfig {
            decoder: DecoderKind::Mlp,
            ..NriConfig::default()
        },
        dims,
    )
    .unwrap();
    assert_eq!(m.encoder_params(), 710_146);
    // MLP decoder: 2 × (2D·H + H + H·H + H) + (D+H)·H + H + H·H + H + H·D + D with D = 4.
    let (d, h) = (4usize, 256usize);
    let expect = 2 * (2 * d * h + h + h * h + h) + (d + h) * h + h + h * h + h + h * d + d;
    assert_eq!(m.decoder_params(), expect);
    // Without the factor graph mlp4 takes 2H.
    let nf = Nri::new(
        NriConfig {
            factor: false,
            ..NriConfig::default()
        },
        dims,
    )
    .unwrap();
    assert_eq!(nf.encoder_params(), 710_146 - 256 * 256);
    assert!(
        Nri::new(
            NriConfig {
                edge_types: 1,
                ..NriConfig::default()
            },
            dims
        )
        .is_err()
    );
}

fn tiny(decoder: DecoderKind, supervision: Supervision, k: usize, skip_first: bool) -> NriConfig {
    NriConfig {
        edge_types: k,
        encoder_hidden: 5,
        decoder_hidden: 4,
        decoder,
        skip_first,
        supervision,
        dropout: 0.2,
        // σ² = 0.5 keeps the loss O(1): with 5e−5 it is ~1e5 and the central difference's
        // rounding error ε·|f|/h ≈ 2e−5 swamps small gradients.
        variance: 0.5,
        init_seed: 3,
        ..NriConfig::default()
    }
}

#[test]
fn gradient_check_through_both_decoders() {
    let cases = [
        (DecoderKind::Rnn, Supervision::Unsupervised, 2, false, true),
        (DecoderKind::Rnn, Supervision::Unsupervised, 2, true, true),
        (DecoderKind::Rnn, Supervision::Unsupervised, 2, false, false),
        (DecoderKind::Mlp, Supervision::Unsupervised, 2, true, false),
        (DecoderKind::Mlp, Supervision::EncoderOnly, 2, false, false),
        (DecoderKind::Mlp, Supervision::Supervised, 3, true, true),
        (DecoderKind::Rnn, Supervision::Supervised, 3, false, true),
        (DecoderKind::Mlp, Supervision::EncoderOnly, 3, false, false),
    ];
    // Dropout 0.2 takes the op-by-op message path, dropout 0 the fused edge-message kernel.
    for ((dec, sup, k, skip, factor), dropout) in
        cases.into_iter().flat_map(|c| [(c, 0.2), (c, 0.0)])
    {
        let mut cfg = tiny(dec, sup, k, skip);
        cfg.factor = factor;
        cfg.dropout = dropout;
        let dims = NriDims {
            state_dims: 2,
            action_dims: 1,
            encoder_frames: 3,
        };
        let model = Nri::new(cfg, dims).unwrap();
        let (mut inp, target) = input(2, 3, 2, 2, 2, 1, Some(3), 5);
        if k == 3 {
            for e in inp.edges.as_mut().unwrap().iter_mut() {
                if *e == 1 {
                    *e = 2;
                }
            }
        }
        let store64 = model.store.cast::<f64>();
        let prepared = smg_gnn_test_support::prepare(&model, &inp, &target);
        gradcheck_params(
            &store64,
            Mode::Train,
            GradcheckOptions {
                rtol: 1e-4,
                atol: 1e-6,
                ..Default::default()
            },
            |s, p| smg_gnn_test_support::loss(&model, s, p, &prepared),
        )
        .unwrap_or_else(|e| {
            let name = store64.name(smg_autodiff::ParamId(e.input as u32));
            panic!(
                "{dec:?} {sup:?} K={k} skip_first={skip} factor={factor} dropout={dropout}: {e} ({name})"
            )
        });
    }
}

/// Access to crate internals for the gradient check, through the public test hooks.
mod smg_gnn_test_support {
    pub use smg_gnn::testing::{loss, prepare};
}

fn permute_input(inp: &ForecastInput, perm: &[usize]) -> ForecastInput {
    // perm[new] = old
    let n = inp.nodes();
    let mut out = inp.clone();
    let permute_state = |t: &StateTensor| {
        let mut o = t.clone();
        for b in 0..t.shape.batch {
            for f in 0..t.shape.frames {
                for new in 0..n {
                    o.at_mut(b, f, new).copy_from_slice(t.at(b, f, perm[new]));
                }
            }
        }
        o
    };
    out.context.state = permute_state(&inp.context.state);
    if let Some(e) = &inp.encoder {
        out.encoder = Some(FrameBlock {
            state: permute_state(&e.state),
            actions: e.actions.clone(),
        });
    }
    let b = inp.batch();
    for bi in 0..b {
        for new in 0..n {
            out.mask[bi * n + new] = inp.mask[bi * n + perm[new]];
        }
    }
    if let Some(e) = &inp.edges {
        let mut o = e.clone();
        for bi in 0..b {
            for i in 0..n {
                for j in 0..n {
                    o[bi * n * n + i * n + j] = e[bi * n * n + perm[i] * n + perm[j]];
                }
            }
        }
        out.edges = Some(o);
    }
    out
}

#[test]
fn permutation_equivariance() {
    let n = 5;
    let perm = [3usize, 0, 4, 1, 2];
    for dec in [DecoderKind::Mlp, DecoderKind::Rnn] {
        let cfg = NriConfig {
            encoder_hidden: 16,
            decoder_hidden: 16,
            decoder: dec,
            init_seed: 1,
            ..NriConfig::default()
        };
        let dims = NriDims {
            state_dims: 3,
            action_dims: 2,
            encoder_frames: 6,
        };
        let model = Nri::new(cfg, dims).unwrap();
        let (mut inp, _) = input(2, n, 4, 3, 3, 2, Some(6), 7);
        inp.mask[n + 2] = false; // node 2 of sample 1 is absent
        for t in 0..4 {
            inp.context.state.at_mut(1, t, 2).fill(0.0);
        }
        if let Some(e) = inp.encoder.as_mut() {
            for t in 0..6 {
                e.state.at_mut(1, t, 2).fill(0.0);
            }
        }
        let ed = inp.edges.as_mut().unwrap();
        for j in 0..n {
            ed[n * n + 2 * n + j] = 0;
            ed[n * n + j * n + 2] = 0;
        }
        let pin = permute_input(&inp, &perm);
        let p0 = model.predict(&inp).unwrap();
        let p1 = model.predict(&pin).unwrap();
        let g0 = model.infer_graph(&inp).unwrap();
        let g1 = model.infer_graph(&pin).unwrap();
        let e = num_edges(n);
        for b in 0..2 {
            for new in 0..n {
                let old = perm[new];
                if !inp.mask[b * n + old] {
                    continue;
                }
                for h in 0..3 {
                    for (x, y) in p1.at(b, h, new).iter().zip(p0.at(b, h, old)) {
                        assert!((x - y).abs() < 1e-5, "{dec:?}: prediction not equivariant");
                    }
                }
                for new_j in 0..n {
                    if new_j == new || !inp.mask[b * n + perm[new_j]] {
                        continue;
                    }
                    let (old_i, old_j) = (old, perm[new_j]);
                    let ke = |i: usize, j: usize| i * (n - 1) + if j < i { j } else { j - 1 };
                    for k in 0..2 {
                        let a = g1.probs[(b * e + ke(new, new_j)) * 2 + k];
                        let c = g0.probs[(b * e + ke(old_i, old_j)) * 2 + k];
                        assert!(
                            (a - c).abs() < 1e-5,
                            "{dec:?}: edge probabilities not equivariant"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn absent_nodes_do_not_influence_present_ones() {
    let n = 4;
    let cfg = NriConfig {
        encoder_hidden: 12,
        decoder_hidden: 12,
        init_seed: 2,
        ..NriConfig::default()
    };
    let dims = NriDims {
        state_dims: 3,
        action_dims: 1,
        encoder_frames: 5,
    };
    for dec in [DecoderKind::Mlp, DecoderKind::Rnn] {
        let model = Nri::new(
            NriConfig {
                decoder: dec,
                ..cfg.clone()
            },
            dims,
        )
        .unwrap();
        let (mut a, _) = input(1, n, 3, 4, 3, 1, Some(5), 11);
        a.mask[3] = false;
        let mut b = a.clone();
        // Garbage in the absent node must not matter.
        for t in 0..3 {
            b.context.state.at_mut(0, t, 3).fill(123.0);
        }
        for t in 0..5 {
            b.encoder
                .as_mut()
                .unwrap()
                .state
                .at_mut(0, t, 3)
                .fill(-77.0);
        }
        let (pa, pb) = (model.predict(&a).unwrap(), model.predict(&b).unwrap());
        for h in 0..4 {
            for node in 0..3 {
                assert_eq!(pa.at(0, h, node), pb.at(0, h, node), "{dec:?}");
            }
            assert!(
                pa.at(0, h, 3).iter().all(|&x| x == 0.0),
                "absent nodes predict zeros"
            );
        }
        // Their edges have probability 0 for every type (the softmax of whatever the encoder
        // computed there looked like a real edge's); the others sum to 1, garbage or not.
        let (ga, gb) = (
            model.infer_graph(&a).unwrap(),
            model.infer_graph(&b).unwrap(),
        );
        assert_eq!(ga, gb, "{dec:?}");
        for (e, p) in ga.probs.chunks(ga.types).enumerate() {
            let (i, j) = (e / (n - 1), e % (n - 1));
            let j = if j >= i { j + 1 } else { j };
            if i == 3 || j == 3 {
                assert!(p.iter().all(|&x| x == 0.0), "{dec:?} edge {e}: {p:?}");
            } else {
                assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-5, "{dec:?}: {p:?}");
            }
        }
    }
}

#[test]
fn prediction_uses_the_action_of_the_frame_it_steps_from() {
    // Changing step_actions[h] may change predictions from step h on, never before — h = 0
    // too (the decoders read the last context frame's own action there, so a caller's
    // step_actions[0] was ignored while the baselines used it).
    let cfg = NriConfig {
        encoder_hidden: 8,
        decoder_hidden: 8,
        init_seed: 4,
        ..NriConfig::default()
    };
    let dims = NriDims {
        state_dims: 2,
        action_dims: 2,
        encoder_frames: 4,
    };
    for dec in [DecoderKind::Mlp, DecoderKind::Rnn] {
        let model = Nri::new(
            NriConfig {
                decoder: dec,
                ..cfg.clone()
            },
            dims,
        )
        .unwrap();
        let (a, _) = input(1, 3, 4, 5, 2, 2, Some(4), 13);
        let base = model.predict(&a).unwrap();
        for h in 0..5 {
            let mut b = a.clone();
            let o = h * 2;
            b.step_actions.data[o] += 0.5;
            let p = model.predict(&b).unwrap();
            for step in 0..5 {
                let same = (0..3).all(|n| p.at(0, step, n) == base.at(0, step, n));
                assert_eq!(
                    same,
                    step < h,
                    "{dec:?}: action {h} changed step {step}: {}",
                    !same
                );
            }
        }
    }
}

/// The public `config`/`dims` of a built model changed afterwards: refused by both inference
/// entry points with an error that says so (an index or shape panic in a forward pass before).
#[test]
fn a_model_whose_config_was_changed_after_building_is_refused() {
    let cfg = NriConfig {
        encoder_hidden: 8,
        decoder_hidden: 8,
        ..NriConfig::default()
    };
    let dims = NriDims {
        state_dims: 2,
        action_dims: 2,
        encoder_frames: 4,
    };
    for dec in [DecoderKind::Mlp, DecoderKind::Rnn] {
        let model = Nri::new(
            NriConfig {
                decoder: dec,
                ..cfg.clone()
            },
            dims,
        )
        .unwrap();
        let (a, _) = input(1, 3, 4, 5, 2, 2, Some(4), 13);
        model.predict(&a).unwrap();
        model.infer_graph(&a).unwrap();
        type Change = (&'static str, fn(&mut Nri));
        let changes: [Change; 7] = [
            ("edge types", |m| m.config.edge_types = 3),
            // (Ds + F overflowed: a panic in debug builds)
            ("action dims", |m| m.dims.action_dims = usize::MAX),
            ("encoder frames", |m| m.dims.encoder_frames = 3),
            ("decoder kind", |m| {
                m.config.decoder = match m.config.decoder {
                    DecoderKind::Mlp => DecoderKind::Rnn,
                    DecoderKind::Rnn => DecoderKind::Mlp,
                }
            }),
            ("decoder width", |m| m.config.decoder_hidden = 16),
            ("encoder width", |m| m.config.encoder_hidden = 16),
            ("tau", |m| m.config.tau = 0.0),
        ];
        for (what, change) in changes {
            let mut m = model.clone();
            change(&mut m);
            let mut b = a.clone();
            if what == "encoder frames" {
                // an input the changed dims accept
                b.encoder = None;
            }
            for e in [
                m.predict(&b).map(|_| ()).unwrap_err(),
                m.infer_graph(&b).map(|_| ()).unwrap_err(),
            ] {
                let text = e.to_string();
                assert!(
                    text.contains("changed after it was built"),
                    "{dec:?} {what}: {text}"
                );
            }
        }
    }
}

#[test]
fn a_saved_model_with_17_digit_floats_loads_again() {
    // serde_json without float_roundtrip parsed 0.9452706955539223 one bit off: the loaded
    // configuration hashed as another architecture and its own weights were refused.
    let dir = tempfile::tempdir().unwrap();
    let p0 = 0.945_270_695_553_922_3;
    let p1 = 0.031_234_567_890_123_45;
    let cfg = NriConfig {
        encoder_hidden: 8,
        decoder_hidden: 8,
        edge_types: 3,
        prior: Some(vec![p0, p1, 1.0 - p0 - p1]),
        tau: 0.512_345_678_901_234_5,
        ..NriConfig::default()
    };
    let dims = NriDims {
        state_dims: 2,
        action_dims: 1,
        encoder_frames: 3,
    };
    let model = Nri::new(cfg, dims).unwrap();
    model.save(dir.path()).unwrap();
    let back = Nri::load(dir.path()).unwrap();
    assert_eq!(back.config, model.config);
}

#[test]
fn save_and_load_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = NriConfig {
        encoder_hidden: 8,
        decoder_hidden: 8,
        agg_norm: AggNorm::NMinus1,
        ..NriConfig::default()
    };
    let dims = NriDims {
        state_dims: 2,
        action_dims: 1,
        encoder_frames: 3,
    };
    let model = Nri::new(cfg, dims).unwrap();
    model.save(dir.path()).unwrap();
    let back = Nri::load(dir.path()).unwrap();
    let (inp, _) = input(2, 3, 2, 2, 2, 1, Some(3), 17);
    assert_eq!(model.predict(&inp).unwrap(), back.predict(&inp).unwrap());
    // A model description for other weights is refused.
    let other = Nri::new(
        NriConfig {
            encoder_hidden: 9,
            ..model.config.clone()
        },
        dims,
    )
    .unwrap();
    other.save(&dir.path().join("other")).unwrap();
    std::fs::copy(
        dir.path().join("other/weights.smgckpt"),
        dir.path().join("weights.smgckpt"),
    )
    .unwrap();
    assert!(Nri::load(dir.path()).is_err());
    std::fs::write(dir.path().join("model.json"), b"{ not json").unwrap();
    let e = Nri::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("model.json"), "{e}");
}

#[test]
fn wrong_inputs_are_errors() {
    let dims = NriDims {
        state_dims: 2,
        action_dims: 1,
        encoder_frames: 3,
    };
    let model = Nri::new(
        NriConfig {
            encoder_hidden: 4,
            decoder_hidden: 4,
            ..NriConfig::default()
        },
        dims,
    )
    .unwrap();
    let (inp, _) = input(1, 3, 2, 2, 3, 1, Some(3), 1);
    assert!(model.predict(&inp).is_err(), "state dims differ");
    let (inp, _) = input(1, 3, 2, 2, 2, 1, Some(4), 1);
    assert!(model.predict(&inp).is_err(), "encoder frames differ");
    let enc_only = Nri::new(
        NriConfig {
            supervision: Supervision::EncoderOnly,
            encoder_hidden: 4,
            ..NriConfig::default()
        },
        dims,
    )
    .unwrap();
    let (inp, _) = input(1, 3, 2, 2, 2, 1, Some(3), 1);
    assert!(enc_only.predict(&inp).is_err());
    assert!(enc_only.infer_graph(&inp).is_ok());
    assert_eq!(enc_only.decoder_params(), 0);
}

#[test]
fn springs_pipeline_runs_and_its_loss_falls() {
    // A small end-to-end run of the springs check: tiny model, few samples, two epochs. It
    // checks the pipeline (generation, normalisation, unsupervised training, the per-epoch
    // observer), not the published number — `smg check springs` does that at full size. (The
    // accuracies are relabelling-invariant, max(a, 1 − a), so any value in [0.5, 1] is
    // possible after two epochs; only their range is checked.)
    let c = smg_gnn::springs::SpringsCheck {
        train: 64,
        valid: 16,
        test: 32,
        epochs: 2,
        hidden: 16,
        decoder_hidden: None,
        batch_size: 16,
        ..Default::default()
    };
    let seen = std::sync::Mutex::new(Vec::new());
    let r = smg_gnn::springs::springs_check_with(&c, &|e| seen.lock().unwrap().push(*e)).unwrap();
    assert_eq!(r.training.epochs_done, 2);
    let seen = seen.into_inner().unwrap();
    assert_eq!(seen.iter().map(|e| e.epoch).collect::<Vec<_>>(), [1, 2]);
    assert_eq!(r.valid_accuracy.len(), 2);
    for (e, &a) in seen.iter().zip(&r.valid_accuracy) {
        assert_eq!(e.valid_accuracy, a);
        assert!((0.0..=1.0).contains(&a), "{a}");
    }
    assert_eq!(seen[1].train_loss, r.training.train_losses[1]);
    assert!(
        r.training.train_losses[1] < r.training.train_losses[0],
        "{:?}",
        r.training
    );
    assert!(
        (0.0..=1.0).contains(&r.edge_accuracy),
        "{}",
        r.edge_accuracy
    );
}

#[test]
fn springs_check_resumes_from_its_checkpoint_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    let base = smg_gnn::springs::SpringsCheck {
        train: 32,
        valid: 8,
        test: 16,
        epochs: 2,
        hidden: 8,
        decoder_hidden: None,
        batch_size: 16,
        lr_decay_every: 1,
        ..Default::default()
    };
    let whole = smg_gnn::springs::springs_check(&base).unwrap();
    let ck = smg_gnn::springs::SpringsCheck {
        checkpoint: Some(dir.path().join("springs.ckpt")),
        ..base.clone()
    };
    // "Interrupted" after one epoch, then rerun with the full budget.
    let first = smg_gnn::springs::springs_check(&smg_gnn::springs::SpringsCheck {
        epochs: 1,
        ..ck.clone()
    })
    .unwrap();
    assert_eq!(first.training.epochs_done, 1);
    let resumed = smg_gnn::springs::springs_check(&ck).unwrap();
    assert_eq!(resumed.training.resumed_from, Some(1));
    assert_eq!(resumed.valid_accuracy.len(), 1, "only this call's epochs");
    assert_eq!(resumed.training.train_losses, whole.training.train_losses);
    assert_eq!(resumed.training.valid_losses, whole.training.valid_losses);
    assert_eq!(resumed.edge_accuracy, whole.edge_accuracy);
    assert_eq!(resumed.valid_accuracy[0], whole.valid_accuracy[1]);
    // Resuming with settings that change the data or the training is refused, naming them.
    let other = smg_gnn::springs::springs_check(&smg_gnn::springs::SpringsCheck {
        train: 40,
        ..ck.clone()
    })
    .unwrap_err()
    .to_string();
    assert!(
        other.contains("springs.ckpt") && other.contains("train"),
        "{other}"
    );
    // The learning-rate decay is part of the run: without it the second epoch differs.
    let flat = smg_gnn::springs::springs_check(&smg_gnn::springs::SpringsCheck {
        lr_decay_every: 0,
        ..base
    })
    .unwrap();
    assert_eq!(
        flat.training.train_losses[0],
        whole.training.train_losses[0]
    );
    assert_ne!(
        flat.training.train_losses[1],
        whole.training.train_losses[1]
    );
}

#[test]
fn springs_decoder_hidden_sets_only_the_decoder() {
    use smg_gnn::springs::{SpringsCheck, springs_train_config};
    let same = springs_train_config(&SpringsCheck {
        hidden: 32,
        decoder_hidden: None,
        ..Default::default()
    });
    assert_eq!(
        (same.model.encoder_hidden, same.model.decoder_hidden),
        (32, 32)
    );
    let small = springs_train_config(&SpringsCheck {
        hidden: 32,
        decoder_hidden: Some(8),
        ..Default::default()
    });
    assert_eq!(
        (small.model.encoder_hidden, small.model.decoder_hidden),
        (32, 8)
    );
    // A settings file written before the field existed means "decoder as wide as encoder".
    let mut old = serde_json::to_value(SpringsCheck::default()).unwrap();
    old.as_object_mut().unwrap().remove("decoder_hidden");
    let back: SpringsCheck = serde_json::from_value(old).unwrap();
    assert_eq!(back.decoder_hidden, None);
}

#[test]
fn empty_batches_are_fine() {
    let dims = NriDims {
        state_dims: 2,
        action_dims: 1,
        encoder_frames: 3,
    };
    let model = Nri::new(
        NriConfig {
            encoder_hidden: 4,
            decoder_hidden: 4,
            ..NriConfig::default()
        },
        dims,
    )
    .unwrap();
    let (inp, _) = input(0, 3, 2, 2, 2, 1, Some(3), 1);
    let p = model.predict(&inp).unwrap();
    assert!(p.data.is_empty());
    assert!(model.infer_graph(&inp).unwrap().probs.is_empty());
}

/// The RNN decoder's first step from the zero hidden state (`hid = None`, messages computed
/// once) equals the general step on an explicit zero matrix — values and every parameter
/// gradient — with and without absent nodes.
#[test]
fn rnn_step_from_the_zero_state_equals_the_general_step() {
    use faer::Mat;
    use smg_autodiff::Gradients;
    use smg_gnn::{EdgeIndex, RnnDecoder};
    use smg_nn::{ParamStore, Session};
    let (batch, nodes, d_in, ds, hidden, k) = (2, 4, 3, 2, 5, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut store = ParamStore::<f64>::new();
    let dec = RnnDecoder::new(&mut store, "dec", d_in, ds, hidden, k, 0.0, &mut rng).unwrap();
    for mask in [
        None,
        Some(vec![true, true, false, true, true, true, true, false]),
    ] {
        let g = EdgeIndex::new(batch, nodes, mask.as_deref());
        let x = Mat::<f64>::from_fn(d_in, g.node_cols(), |_, _| f64::from(u(&mut rng)) * 0.5);
        let z: Vec<Mat<f64>> = (0..k)
            .map(|_| {
                Mat::from_fn(1, g.edge_cols(), |_, e| {
                    if g.edge_mask[e] {
                        f64::from(u(&mut rng)).abs()
                    } else {
                        0.0
                    }
                })
            })
            .collect();
        let run = |zero_state: bool| {
            let mut s = Session::<f64>::new();
            s.begin_recording(Mode::Train, 0);
            let xv = s.tape.constant_from(&x);
            let st = s.tape.slice_rows(xv, 0, ds);
            let zv: Vec<_> = z.iter().map(|m| s.tape.constant_from(m)).collect();
            let hid = (!zero_state).then(|| s.tape.full(hidden, g.node_cols(), 0.0));
            let (next, h) = dec.step(&mut s, &store, xv, st, hid, &zv, 0..k, k, d_in, &g);
            let (a, b) = (s.tape.sum(next), s.tape.sum(h));
            let loss = s.tape.add(a, b);
            let out = (s.tape.value(next).clone(), s.tape.value(h).clone());
            let mut grads = Gradients::new();
            s.tape.backward(loss, &mut grads);
            (out, grads)
        };
        let ((n0, h0), g0) = run(true);
        let ((n1, h1), g1) = run(false);
        let close = |a: &Mat<f64>, b: &Mat<f64>| {
            (0..a.nrows()).all(|i| (0..a.ncols()).all(|j| (a[(i, j)] - b[(i, j)]).abs() < 1e-12))
        };
        assert!(close(&n0, &n1) && close(&h0, &h1));
        // The first message layer's weights see only zeros: the general step gives them an
        // exactly zero gradient, the shortcut none (in a model they are used again later).
        let zero = |a: &Mat<f64>| (0..a.nrows()).all(|i| (0..a.ncols()).all(|j| a[(i, j)] == 0.0));
        for id in store.ids() {
            match (g0.get(id), g1.get(id)) {
                (Some(a), Some(b)) => assert!(close(a, b), "{}", store.name(id)),
                (None, Some(b)) => assert!(zero(b), "{}", store.name(id)),
                (a, b) => assert_eq!(a.is_some(), b.is_some(), "{}", store.name(id)),
            }
        }
    }
}

/// Copies the encoder frames of batch item `from` onto item `to` (their contexts differ).
fn share_encoder(inp: &mut ForecastInput, from: usize, to: usize) {
    let e = inp.encoder.as_mut().unwrap();
    let (frames, nodes, dims) = (
        e.state.shape.frames,
        e.state.shape.nodes,
        e.state.shape.dims,
    );
    let per = frames * nodes * dims;
    let src: Vec<f32> = e.state.data[from * per..(from + 1) * per].to_vec();
    e.state.data[to * per..(to + 1) * per].copy_from_slice(&src);
    let fa = e.actions.shape.frames * e.actions.shape.dims;
    let src: Vec<f32> = e.actions.data[from * fa..(from + 1) * fa].to_vec();
    e.actions.data[to * fa..(to + 1) * fa].copy_from_slice(&src);
}

/// Loss and gradients (f64, training mode, fixed Gumbel seed) of a prepared batch.
fn loss_and_grads(
    model: &Nri,
    p: &smg_nn::ParamStore<f64>,
    batch: &smg_gnn::testing::PreparedBatch,
) -> (f64, Vec<Vec<f64>>) {
    let mut s = smg_nn::Session::<f64>::new();
    s.begin_recording(Mode::Train, 11);
    let l = smg_gnn::testing::loss(model, &mut s, p, batch);
    let mut g = smg_autodiff::Gradients::new();
    s.tape.backward(l, &mut g);
    let grads = p
        .param_ids()
        .map(|id| {
            g.get(id)
                .map(|m| {
                    (0..m.ncols())
                        .flat_map(|c| (0..m.nrows()).map(move |r| m[(r, c)]))
                        .collect()
                })
                .unwrap_or_default()
        })
        .collect();
    (s.tape.scalar(l), grads)
}

/// A tiny unsupervised model without dropout (with dropout, every item keeps its own
/// encoding and masks in training).
fn unsupervised_without_dropout(dec: DecoderKind) -> Nri {
    let cfg = NriConfig {
        dropout: 0.0,
        ..tiny(dec, Supervision::Unsupervised, 2, false)
    };
    let dims = NriDims {
        state_dims: 2,
        action_dims: 1,
        encoder_frames: 3,
    };
    Nri::new(cfg, dims).unwrap()
}

#[test]
fn windows_sharing_encoder_frames_are_encoded_once_with_the_same_loss_and_gradients() {
    for dec in [DecoderKind::Mlp, DecoderKind::Rnn] {
        let model = unsupervised_without_dropout(dec);
        let p = model.store.cast::<f64>();
        // Items 0, 1 share one encoder input and 2, 3 another (each occurs twice).
        let (mut inp, target) = input(4, 3, 2, 2, 2, 1, Some(3), 9);
        share_encoder(&mut inp, 0, 1);
        share_encoder(&mut inp, 2, 3);
        let grouped = smg_gnn::testing::prepare(&model, &inp, &target);
        assert_eq!(smg_gnn::testing::encoder_groups(&grouped), Some((2, true)));
        let mut each = smg_gnn::testing::prepare(&model, &inp, &target);
        smg_gnn::testing::drop_encoder_groups(&mut each);
        let (la, ga) = loss_and_grads(&model, &p, &grouped);
        let (lb, gb) = loss_and_grads(&model, &p, &each);
        assert!(
            (la - lb).abs() <= 1e-12 * lb.abs().max(1.0),
            "{dec:?}: loss {la} vs {lb}"
        );
        for (i, (a, b)) in ga.iter().zip(&gb).enumerate() {
            assert_eq!(a.len(), b.len(), "{dec:?}: parameter {i}");
            for (x, y) in a.iter().zip(b) {
                assert!(
                    (x - y).abs() <= 1e-9 * y.abs().max(1e-3),
                    "{dec:?}: parameter {i}: {x} vs {y}"
                );
            }
        }
        // The inferred graph (evaluation) is the same for every item sharing the input.
        let probs = model.infer_graph(&inp).unwrap();
        let e = num_edges(3) * 2;
        assert_eq!(probs.probs[..e], probs.probs[e..2 * e]);
        assert_ne!(probs.probs[..e], probs.probs[2 * e..3 * e]);
    }
}

#[test]
fn unequal_sharing_is_grouped_for_evaluation_only() {
    let model = unsupervised_without_dropout(DecoderKind::Mlp);
    let (mut inp, target) = input(3, 3, 2, 2, 2, 1, Some(3), 4);
    share_encoder(&mut inp, 0, 1);
    let grouped = smg_gnn::testing::prepare(&model, &inp, &target);
    assert_eq!(smg_gnn::testing::encoder_groups(&grouped), Some((2, false)));
    // Training encodes every item (the batch statistics would change otherwise): bit-identical.
    let p = model.store.cast::<f64>();
    let mut each = smg_gnn::testing::prepare(&model, &inp, &target);
    smg_gnn::testing::drop_encoder_groups(&mut each);
    assert_eq!(
        loss_and_grads(&model, &p, &grouped),
        loss_and_grads(&model, &p, &each)
    );
    // Evaluation: the first two items get one graph; each item's graph is what it gets alone.
    let probs = model.infer_graph(&inp).unwrap();
    let e = num_edges(3) * 2;
    let (alone, _) = input(3, 3, 2, 2, 2, 1, Some(3), 4);
    let single = model.infer_graph(&alone).unwrap();
    assert_eq!(probs.probs[..e], probs.probs[e..2 * e]);
    // Item 0 keeps its own encoder frames (item 1 got a copy of them), item 2 is untouched:
    // both infer what they infer without the sharing.
    for range in [0..e, 2 * e..3 * e] {
        for (x, y) in probs.probs[range.clone()].iter().zip(&single.probs[range]) {
            assert!((x - y).abs() < 1e-6, "{x} vs {y}");
        }
    }
    // No two items alike: no groups.
    let distinct = smg_gnn::testing::prepare(&model, &alone, &target);
    assert_eq!(smg_gnn::testing::encoder_groups(&distinct), None);
}

#[test]
fn springs_windows_per_trajectory_matches_the_window_spec() {
    let c = smg_gnn::springs::SpringsCheck::default();
    let cfg = smg_gnn::springs::springs_train_config(&c);
    let set = smg_data::generate_springs(
        &smg_data::SpringsConfig::default(),
        smg_data::SpringsSplit::Train,
        1,
        5000, // simulation steps: 49 recorded frames, as the check
        1,
        None,
    )
    .unwrap();
    let windows = cfg.window_spec().windows(&set).unwrap();
    assert_eq!(windows.len(), smg_gnn::springs::WINDOWS_PER_TRAJECTORY);
}

#[test]
fn encoder_dropout_regularises_only_the_encoder_of_the_supervised_model() {
    // Supervised: the decoder runs on the ground-truth graph, so dropout in the encoder alone
    // changes the encoder's (cross-entropy) gradients and leaves every decoder gradient as it
    // is without it.
    let dims = NriDims {
        state_dims: 2,
        action_dims: 1,
        encoder_frames: 3,
    };
    for dec in [DecoderKind::Mlp, DecoderKind::Rnn] {
        let base = NriConfig {
            dropout: 0.0,
            ..tiny(dec, Supervision::Supervised, 2, false)
        };
        let with = NriConfig {
            encoder_dropout: Some(0.5),
            ..base.clone()
        };
        assert_eq!(with.encoder_dropout_p(), 0.5);
        assert_eq!(base.encoder_dropout_p(), 0.0);
        let a = Nri::new(base, dims).unwrap();
        let b = Nri::new(with, dims).unwrap();
        let (inp, target) = input(3, 3, 2, 2, 2, 1, Some(3), 6);
        let pa = a.store.cast::<f64>();
        let pb = b.store.cast::<f64>();
        let (_, ga) = loss_and_grads(&a, &pa, &smg_gnn::testing::prepare(&a, &inp, &target));
        let (_, gb) = loss_and_grads(&b, &pb, &smg_gnn::testing::prepare(&b, &inp, &target));
        let (mut enc_differs, mut dec_checked) = (false, 0);
        for (i, id) in a.store.param_ids().enumerate() {
            let name = a.store.name(id);
            if name.starts_with("encoder") {
                enc_differs |= ga[i] != gb[i];
            } else {
                assert_eq!(ga[i], gb[i], "{dec:?}: {name}");
                dec_checked += 1;
            }
        }
        assert!(
            enc_differs,
            "{dec:?}: encoder dropout changed no encoder gradient"
        );
        assert!(dec_checked > 0);
        // Evaluation ignores dropout: the same inferred graph.
        assert_eq!(
            a.infer_graph(&inp).unwrap().probs,
            b.infer_graph(&inp).unwrap().probs
        );
    }
    // Unset, the field is not serialised: the configuration (and so the architecture hash of
    // every model saved before the field existed) is unchanged.
    let json = serde_json::to_string(&NriConfig::default()).unwrap();
    assert!(!json.contains("encoder_dropout"), "{json}");
    let set = NriConfig {
        encoder_dropout: Some(0.5),
        ..NriConfig::default()
    };
    let back: NriConfig = serde_json::from_str(&serde_json::to_string(&set).unwrap()).unwrap();
    assert_eq!(back, set);
    let old: NriConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(old.encoder_dropout, None);
    let bad = NriConfig {
        encoder_dropout: Some(1.0),
        ..NriConfig::default()
    };
    let e = bad.validate().unwrap_err().to_string();
    assert!(e.contains("encoder_dropout"), "{e}");
}

/// One epoch of a tiny unsupervised NRI-mlp with `k` edge types on springs windows.
fn one_epoch_springs_config(k: usize) -> smg_gnn::NriTrainConfig {
    smg_gnn::NriTrainConfig {
        model: tiny(DecoderKind::Mlp, Supervision::Unsupervised, k, false),
        encoder_frames: 10,
        context: 1,
        prediction_steps: 2,
        train: smg_nn::TrainConfig {
            epochs: 1,
            batch_size: 1,
            ..smg_nn::TrainConfig::default()
        },
        ..Default::default()
    }
}

/// A sample with fewer than two present nodes (an all-zero sample of an imported `.npy` file
/// is all absent) is a clear error naming the sample, not a BatchNorm panic in the first batch.
#[test]
fn training_refuses_samples_without_a_graph() {
    let springs = smg_data::springs::SpringsConfig::default();
    let make =
        |split| smg_data::springs::generate_springs(&springs, split, 3, 2100, 7, None).unwrap();
    let valid = make(smg_data::springs::SpringsSplit::Valid);
    let cfg = one_epoch_springs_config(2);
    for present in [0, 1] {
        let mut parts = make(smg_data::springs::SpringsSplit::Train).into_parts();
        let n = parts.dims.nodes;
        let mut mask = vec![true; parts.dims.samples * n];
        for node in present..n {
            mask[n + node] = false; // sample 1
        }
        if let Some(edges) = parts.edges.as_mut() {
            for i in 0..n {
                for j in 0..n {
                    if !(mask[n + i] && mask[n + j]) {
                        edges[n * n + i * n + j] = 0;
                    }
                }
            }
        }
        // Absent nodes hold zeros.
        let (frames, dims) = (parts.dims.frames, parts.dims.state_dims);
        for t in 0..frames {
            for node in present..n {
                let at = ((frames + t) * n + node) * dims;
                parts.state[at..at + dims].fill(0.0);
            }
        }
        parts.mask = Some(mask);
        let train = smg_data::Dataset::from_parts(parts).unwrap();
        let err = smg_gnn::fit(&train, &valid, &cfg).map(|_| ()).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains(&format!(
                "sample 1 of the training set has {present} present node(s) of {n}"
            )),
            "{text}"
        );
        // The same set is a valid validation set for nothing either.
        let err = smg_gnn::fit(&valid, &train, &cfg).map(|_| ()).unwrap_err();
        assert!(err.to_string().contains("of the validation set"), "{err}");
    }
    // Without the absent sample the same configuration trains.
    let train = make(smg_data::springs::SpringsSplit::Train);
    assert!(smg_gnn::fit(&train, &valid, &cfg).is_ok());
}

/// The units of the training data travel with the model: a validation set in other units was
/// scored (and the best epoch chosen) in those; inputs in original units to a model of
/// normalised data were predicted as if normalised. An unsupervised model ignores the types
/// of ground-truth edges (the contract); a K = 3 one refused types ≥ 3.
#[test]
fn units_are_kept_and_checked_and_unsupervised_models_ignore_edges() {
    let springs = smg_data::springs::SpringsConfig::default();
    let make =
        |split| smg_data::springs::generate_springs(&springs, split, 3, 2100, 7, None).unwrap();
    let mut train = make(smg_data::springs::SpringsSplit::Train);
    train.fit_normalisation().unwrap();
    let norm = train.normalisation().cloned();
    let train = train.to_normalised().unwrap();
    let mut valid = make(smg_data::springs::SpringsSplit::Valid);
    valid.set_normalisation(norm).unwrap();
    let cfg = one_epoch_springs_config(3);
    let e = smg_gnn::fit(&train, &valid, &cfg).map(|_| ()).unwrap_err();
    assert!(e.to_string().contains("validation set in original"), "{e}");
    let valid = valid.to_normalised().unwrap();
    let (model, _) = smg_gnn::fit(&train, &valid, &cfg).unwrap();
    assert_eq!(model.units, Some(smg_data::Units::Normalised));
    let spec = smg_data::WindowSpec {
        encoder: Some(smg_data::FrameRange::new(0, 10)),
        ..smg_data::WindowSpec::new(1, 2)
    };
    let batch = valid
        .forecast_batch(&spec, &spec.windows(&valid).unwrap()[..1])
        .unwrap();
    model.predict(&batch.input).unwrap();
    let mut original = batch.input.clone();
    original.units = smg_data::Units::Original;
    let e = model.predict(&original).unwrap_err().to_string();
    assert!(e.contains("units"), "{e}");
    assert!(model.infer_graph(&original).is_err());
    // kept by save and load
    let dir = tempfile::tempdir().unwrap();
    model.save(dir.path()).unwrap();
    let loaded = smg_gnn::Nri::load(dir.path()).unwrap();
    assert_eq!(loaded.units, model.units);
    // edge types beyond K in the input: ignored by the unsupervised model
    let mut typed = batch.input.clone();
    if let Some(e) = typed.edges.as_mut() {
        e.iter_mut().filter(|x| **x != 0).for_each(|x| *x = 5);
    }
    assert!(typed.edges.is_some());
    model.predict(&typed).unwrap();
}

/// Positive but subnormal temperatures and variances have infinite reciprocals in f32.
#[test]
fn temperatures_and_variances_must_be_invertible_in_f32() {
    for (tau, variance, field) in [(1e-320, 5e-5, "tau"), (0.5, 1e-320, "variance")] {
        let cfg = NriConfig {
            tau,
            variance,
            ..NriConfig::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    }
    NriConfig {
        tau: 1e-30,
        ..NriConfig::default()
    }
    .validate()
    .unwrap();
}

/// A checkpoint holds its training's windows too: resuming it with another prediction step or
/// encoder start (the same number of examples, one window per sample) is refused, where it
/// continued silently.
#[test]
fn a_checkpoint_is_not_resumed_with_other_windows() {
    let springs = smg_data::springs::SpringsConfig::default();
    let make =
        |split| smg_data::springs::generate_springs(&springs, split, 3, 2100, 7, None).unwrap();
    let (train, valid) = (
        make(smg_data::springs::SpringsSplit::Train),
        make(smg_data::springs::SpringsSplit::Valid),
    );
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = one_epoch_springs_config(2);
    cfg.stride = 0;
    cfg.train.epochs = 3;
    cfg.train.max_epochs_this_run = Some(1);
    cfg.train.checkpoint = Some(dir.path().join("nri.ckpt"));
    let (_, first) = smg_gnn::fit(&train, &valid, &cfg).unwrap();
    assert_eq!(first.epochs_done, 1);
    for other in [
        smg_gnn::NriTrainConfig {
            prediction_steps: 3,
            ..cfg.clone()
        },
        smg_gnn::NriTrainConfig {
            encoder_start: 1,
            ..cfg.clone()
        },
    ] {
        let e = smg_gnn::fit(&train, &valid, &other)
            .map(|_| ())
            .unwrap_err();
        assert!(e.to_string().contains("nri.ckpt"), "{e}");
    }
    // The same training resumes.
    let (_, second) = smg_gnn::fit(&train, &valid, &cfg).unwrap();
    assert_eq!(second.epochs_done, 2);
}

/// An input with more nodes than the machine could hold the edge activations of is an error
/// naming the size, not an aborted allocation (40,000 nodes: 1.6·10⁹ edges).
#[test]
fn an_input_too_large_for_memory_is_an_error() {
    let cfg = NriConfig {
        encoder_hidden: 8,
        decoder_hidden: 8,
        ..NriConfig::default()
    };
    let dims = NriDims {
        state_dims: 1,
        action_dims: 1,
        encoder_frames: 1,
    };
    let model = Nri::new(cfg, dims).unwrap();
    let n = 40_000;
    let state = StateTensor::new(
        StateShape {
            batch: 1,
            frames: 1,
            nodes: n,
            dims: 1,
        },
        vec![0.0; n],
    )
    .unwrap();
    let actions = || {
        let shape = ActionShape {
            batch: 1,
            frames: 1,
            dims: 1,
        };
        ActionTensor::new(shape, vec![0.0]).unwrap()
    };
    let inp = ForecastInput {
        context: FrameBlock {
            state,
            actions: actions(),
        },
        step_actions: actions(),
        mask: vec![true; n],
        encoder: None,
        edges: None,
        units: Units::Normalised,
    };
    if smg_data::memory::total_mib().is_some() {
        let e = model.predict(&inp).unwrap_err().to_string();
        assert!(e.contains("MiB of activations"), "{e}");
        assert!(model.infer_graph(&inp).is_err());
    }
}

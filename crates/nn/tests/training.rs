//! Optimisers, checkpoints and the training loop.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use smg_autodiff::{Gradients, Var};
use smg_nn::{
    Activation, Adam, Checkpoint, Mlp, MlpBlock, Mode, NnError, Optimizer, OptimizerConfig,
    ParamStore, Session, StepLr, Task, TrainConfig, architecture_hash, clip_grad_norm, epoch_order,
    train,
};

/// A fresh directory, removed when the returned guard drops (tests leave nothing behind).
fn tmpdir(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("smg-nn-test-{name}-"))
        .tempdir()
        .unwrap()
}

#[test]
fn adam_matches_closed_form_on_a_quadratic() {
    // f(p) = ½·a·(p − c)², gradient a·(p − c).
    let (a, c, p0, lr) = (3.0f32, 0.5f32, 2.0f32, 0.1f64);
    let mut store = ParamStore::<f32>::new();
    let id = store.add_param("p", Mat::from_fn(1, 1, |_, _| p0)).unwrap();
    let mut opt = Optimizer::Adam(Adam::new(lr));
    // Closed-form recursion in f64.
    let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8f64);
    let (mut m, mut v, mut p) = (0.0f64, 0.0f64, p0 as f64);
    for t in 1..=3 {
        let pv = store.value(id)[(0, 0)];
        let mut g = Gradients::new();
        g.accumulate(id, &Mat::from_fn(1, 1, |_, _| a * (pv - c)));
        opt.step(&mut store, &g).unwrap();
        let gr = a as f64 * (p - c as f64);
        m = b1 * m + (1.0 - b1) * gr;
        v = b2 * v + (1.0 - b2) * gr * gr;
        let mhat = m / (1.0 - b1.powi(t));
        let vhat = v / (1.0 - b2.powi(t));
        p -= lr * mhat / (vhat.sqrt() + eps);
        let got = store.value(id)[(0, 0)] as f64;
        // f32 arithmetic against an f64 recursion: a few ulps of 2.0 (ε ≈ 1.2e-7).
        assert!((got - p).abs() < 1e-5, "step {t}: {got} vs closed form {p}");
        if t == 1 {
            // The first Adam step has magnitude lr whatever the gradient's scale.
            assert!((p0 as f64 - got - lr).abs() < 1e-5);
        }
    }
}

#[test]
fn sgd_step_lr_and_clipping() {
    let mut store = ParamStore::<f32>::new();
    let id = store
        .add_param("p", Mat::from_fn(2, 1, |i, _| i as f32))
        .unwrap();
    let buf = store
        .add_buffer("b", Mat::from_fn(1, 1, |_, _| 5.0))
        .unwrap();
    let mut g = Gradients::new();
    g.accumulate(id, &Mat::from_fn(2, 1, |_, _| 3.0));
    g.accumulate(buf, &Mat::from_fn(1, 1, |_, _| 1.0));
    let mut sgd = Optimizer::Sgd(smg_nn::Sgd::new(0.5));
    sgd.step(&mut store, &g).unwrap();
    assert_eq!(store.value(id)[(0, 0)], -1.5);
    assert_eq!(store.value(id)[(1, 0)], -0.5);
    assert_eq!(store.value(buf)[(0, 0)], 5.0, "buffers are never optimised");
    let s = StepLr::new(100, 0.5).unwrap();
    assert_eq!(s.lr_at(5e-4, 0), 5e-4);
    assert_eq!(s.lr_at(5e-4, 99), 5e-4);
    assert_eq!(s.lr_at(5e-4, 100), 2.5e-4);
    assert_eq!(s.lr_at(5e-4, 250), 1.25e-4);
    assert!(StepLr::new(0, 0.5).is_err());
    // Clipping: norm of (3, 3, 1) is √19.
    let n = clip_grad_norm(&mut g, 1.0).unwrap();
    assert!((n - 19f64.sqrt()).abs() < 1e-6);
    assert!((g.global_norm() - 1.0).abs() < 1e-5);
    let n2 = clip_grad_norm(&mut g, 10.0).unwrap();
    assert!(
        (n2 - g.global_norm()).abs() < 1e-12,
        "no change below the limit"
    );
    // A negative limit flipped every gradient's sign; NaN clipped nothing.
    for bad in [-1.0, 0.0, f64::NAN] {
        assert!(clip_grad_norm(&mut g, bad).is_err(), "{bad}");
    }
    // Gradients that do not fit their parameters: refused before anything changes (they
    // were truncated, skipped, or panicked in faer).
    let before = store.value(id).clone();
    for wrong in [
        Mat::from_fn(1, 1, |_, _| 1.0),
        Mat::from_fn(2, 2, |_, _| 1.0),
    ] {
        let mut g = Gradients::new();
        g.accumulate(id, &wrong);
        let e = sgd.step(&mut store, &g).unwrap_err().to_string();
        assert!(
            e.contains("gradient of parameter") && e.contains("2×1 parameter"),
            "{e}"
        );
    }
    let mut g = Gradients::new();
    g.accumulate(smg_autodiff::ParamId(7), &Mat::from_fn(1, 1, |_, _| 1.0));
    assert!(
        sgd.step(&mut store, &g)
            .unwrap_err()
            .to_string()
            .contains("#7")
    );
    assert_eq!(store.value(id), &before);
    // Hyperparameters set field by field are checked at the step too.
    let mut g = Gradients::new();
    g.accumulate(id, &Mat::from_fn(2, 1, |_, _| 1.0));
    let mut nan = Optimizer::Adam(smg_nn::Adam::new(f64::NAN));
    assert!(nan.step(&mut store, &g).is_err());
    let mut a = smg_nn::Adam::new(1e-3);
    a.beta1 = 1.0;
    let e = Optimizer::Adam(a)
        .step(&mut store, &g)
        .unwrap_err()
        .to_string();
    assert!(e.contains("optimizer.beta1"), "{e}");
    assert_eq!(store.value(id), &before);
}

/// A small regression task: y = tanh(x₁ − x₂) + 0.3·x₃ through an MLP block and an MLP.
/// `(epoch, train loss, valid loss, improved, stopping)`.
type EpochLog = (usize, f64, f64, bool, bool);

struct Regression {
    x: Mat<f32>,
    y: Mat<f32>,
    valid_x: Mat<f32>,
    valid_y: Mat<f32>,
    block: MlpBlock,
    head: Mlp,
    /// Make the loss NaN from this many calls on (for the NaN test).
    poison_after: Option<usize>,
    /// Keep the loss finite but make its gradients NaN from this many calls on.
    poison_grads_after: Option<usize>,
    /// Return the per-item squared errors (1 × batch) instead of their mean.
    row_loss: bool,
    calls: std::cell::Cell<usize>,
    /// Every `on_epoch_end`.
    ends: std::cell::RefCell<Vec<EpochLog>>,
}

fn data(n: usize, seed: u64) -> (Mat<f32>, Mat<f32>) {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    let x = smg_autodiff::random_mat(3, n, -1.0, 1.0, &mut r);
    let y = Mat::from_fn(1, n, |_, j| {
        ((x[(0, j)] - x[(1, j)]).tanh() + 0.3 * x[(2, j)]) as f32
    });
    (Mat::from_fn(3, n, |i, j| x[(i, j)] as f32), y)
}

impl Regression {
    fn new(store: &mut ParamStore<f32>, seed: u64) -> Self {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        let block = MlpBlock::new(store, "block", 3, 16, 16, 0.1, &mut r).unwrap();
        let head = Mlp::new(store, "head", &[16, 16, 1], Activation::Relu, false, &mut r).unwrap();
        let (x, y) = data(96, 1);
        let (valid_x, valid_y) = data(32, 2);
        Self {
            x,
            y,
            valid_x,
            valid_y,
            block,
            head,
            poison_after: None,
            poison_grads_after: None,
            row_loss: false,
            calls: std::cell::Cell::new(0),
            ends: std::cell::RefCell::new(Vec::new()),
        }
    }

    /// The same task with `n` training examples.
    fn with_examples(self, n: usize) -> Self {
        let (x, y) = data(n, 1);
        Self { x, y, ..self }
    }

    fn loss(&self, s: &mut Session<f32>, p: &ParamStore<f32>, x: Var, y: Var) -> Var {
        let h = self.block.forward(s, p, x, None);
        let o = self.head.forward(s, p, h);
        let e = s.tape.sub(o, y);
        let e = s.tape.square(e);
        s.tape.mean(e)
    }
}

impl Task for Regression {
    fn num_train(&self) -> usize {
        self.x.ncols()
    }

    fn train_loss(
        &self,
        s: &mut Session<f32>,
        p: &ParamStore<f32>,
        batch: &[usize],
    ) -> Result<Var, NnError> {
        self.calls.set(self.calls.get() + 1);
        let x = s
            .tape
            .constant_fn(3, batch.len(), |i, j| self.x[(i, batch[j])]);
        let poison = self.poison_after.is_some_and(|k| self.calls.get() > k);
        let y = s.tape.constant_fn(1, batch.len(), |_, j| {
            if poison {
                f32::NAN
            } else {
                self.y[(0, batch[j])]
            }
        });
        if self.row_loss {
            let h = self.block.forward(s, p, x, None);
            let o = self.head.forward(s, p, h);
            let e = s.tape.sub(o, y);
            return Ok(s.tape.square(e));
        }
        let l = self.loss(s, p, x, y);
        if self
            .poison_grads_after
            .is_some_and(|k| self.calls.get() > k)
        {
            // + sqrt((l − l)²): 0 in the forward pass, NaN in the backward (√ at 0)
            let z = s.tape.sub(l, l);
            let z = s.tape.square(z);
            let z = s.tape.sqrt(z);
            return Ok(s.tape.add(l, z));
        }
        Ok(l)
    }

    fn valid_loss(&self, s: &mut Session<f32>, p: &ParamStore<f32>) -> Result<f64, NnError> {
        s.begin(Mode::Eval, 0);
        let x = s.tape.constant_from(&self.valid_x);
        let y = s.tape.constant_from(&self.valid_y);
        let l = self.loss(s, p, x, y);
        Ok(s.tape.scalar(l) as f64)
    }

    fn on_epoch_end(&self, end: &smg_nn::EpochEnd<'_>) {
        assert!(end.params.num_params() > 0);
        self.ends.borrow_mut().push((
            end.epoch,
            end.train_loss,
            end.valid_loss,
            end.improved,
            end.stopping,
        ));
    }
}

fn config(epochs: usize, ckpt: Option<PathBuf>) -> TrainConfig {
    TrainConfig {
        epochs,
        batch_size: 16,
        seed: 11,
        patience: None,
        optimizer: OptimizerConfig::Adam {
            lr: 5e-3,
            weight_decay: 0.0,
        },
        step_lr: Some(StepLr::new(3, 0.5).unwrap()),
        clip_norm: Some(5.0),
        checkpoint: ckpt,
        max_epochs_this_run: None,
        progress: false,
    }
}

fn tensors(store: &ParamStore<f32>) -> Vec<Vec<f32>> {
    smg_nn::checkpoint::snapshot(store)
        .into_iter()
        .map(|t| t.data)
        .collect()
}

#[test]
fn training_reduces_loss_and_selects_best_model() {
    let mut store = ParamStore::new();
    let task = Regression::new(&mut store, 3);
    let rep = train(&task, &mut store, &config(12, None), 0).unwrap();
    assert_eq!(rep.epochs_done, 12);
    assert!(rep.finished && !rep.stopped_early);
    let first = rep.train_losses[0];
    let last = *rep.train_losses.last().unwrap();
    assert!(last < 0.5 * first, "training loss {first} -> {last}");
    let best = rep.best_epoch.unwrap();
    assert_eq!(rep.best_valid, rep.valid_losses[best]);
    assert!(rep.valid_losses.iter().all(|&v| v >= rep.best_valid));
    // The store holds the best epoch's parameters: re-evaluating gives the best loss.
    let mut s = Session::new();
    let v = task.valid_loss(&mut s, &store).unwrap();
    assert_eq!(v, rep.best_valid);
    // The per-epoch hook saw every epoch, with the report's losses.
    let ends = task.ends.borrow();
    assert_eq!(ends.len(), 12);
    for (k, &(e, tl, vl, improved, stopping)) in ends.iter().enumerate() {
        assert_eq!(e, k);
        assert_eq!((tl, vl), (rep.train_losses[k], rep.valid_losses[k]));
        let best_before = rep.valid_losses[..k]
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        assert_eq!(improved, vl < best_before);
        assert!(!stopping);
    }
}

#[test]
fn early_stopping_with_patience() {
    let mut store = ParamStore::new();
    let task = Regression::new(&mut store, 3);
    let mut cfg = config(200, None);
    // A negligible learning rate: validation soon stops improving.
    cfg.optimizer = OptimizerConfig::Sgd { lr: 1e-9 };
    cfg.step_lr = None;
    cfg.patience = Some(2);
    let rep = train(&task, &mut store, &cfg, 0).unwrap();
    assert!(rep.stopped_early, "{rep:?}");
    assert!(rep.epochs_done < 200);
    let b = rep.best_epoch.unwrap();
    assert_eq!(
        rep.epochs_done,
        b + 1 + 2,
        "stops `patience` epochs after the best one"
    );
    let ends = task.ends.borrow();
    assert_eq!(ends.len(), rep.epochs_done);
    assert!(ends.last().unwrap().4, "the last epoch announces the stop");
    assert!(ends[..ends.len() - 1].iter().all(|e| !e.4));
}

#[test]
fn resume_equals_uninterrupted() {
    let dir = tmpdir("resume");
    let mut s1 = ParamStore::new();
    let task = Regression::new(&mut s1, 5);
    let full = train(&task, &mut s1, &config(7, None), 0).unwrap();

    let path = dir.path().join("ck.smgckpt");
    let mut s2 = ParamStore::new();
    let task2 = Regression::new(&mut s2, 5);
    let arch = architecture_hash("regression-test", &s2);
    let mut cfg = config(7, Some(path.clone()));
    cfg.max_epochs_this_run = Some(3);
    let part = train(&task2, &mut s2, &cfg, arch).unwrap();
    assert!(!part.finished && part.epochs_done == 3);
    // A fresh process: new store with a different init, resumed from disk.
    let mut s3 = ParamStore::new();
    let task3 = Regression::new(&mut s3, 99);
    cfg.max_epochs_this_run = Some(2);
    let part2 = train(&task3, &mut s3, &cfg, arch).unwrap();
    assert_eq!(part2.resumed_from, Some(3));
    cfg.max_epochs_this_run = None;
    let rest = train(&task3, &mut s3, &cfg, arch).unwrap();
    assert_eq!(rest.resumed_from, Some(5));
    assert!(rest.finished);
    assert_eq!(
        rest.train_losses, full.train_losses,
        "loss history bit-identical"
    );
    assert_eq!(rest.valid_losses, full.valid_losses);
    assert_eq!(tensors(&s3), tensors(&s1), "weights bit-identical");
    // Resuming a finished run changes nothing.
    let again = train(&task3, &mut s3, &cfg, arch).unwrap();
    assert_eq!(again.epochs_done, 7);
    assert_eq!(tensors(&s3), tensors(&s1));
}

/// A checkpoint resumed with other training settings continued another training from its
/// Adam moments and schedule, silently: refused, naming the setting, with the store untouched.
/// The epoch budget may change; a checkpoint of format 2 (no settings recorded) resumes.
#[test]
fn resuming_with_other_settings_is_refused() {
    let dir = tmpdir("resume-settings");
    let path = dir.path().join("ck.smgckpt");
    let mut store = ParamStore::new();
    let task = Regression::new(&mut store, 5);
    let arch = architecture_hash("regression-test", &store);
    let mut cfg = config(7, Some(path.clone()));
    cfg.max_epochs_this_run = Some(2);
    train(&task, &mut store, &cfg, arch).unwrap();
    let before = tensors(&store);
    let on_disk = std::fs::read(&path).unwrap();
    let refused = |changed: TrainConfig, field: &str| {
        let mut s = ParamStore::new();
        let t = Regression::new(&mut s, 5);
        let start = tensors(&s);
        let e = train(&t, &mut s, &changed, arch).unwrap_err();
        match &e {
            NnError::ResumeMismatch { field: f, .. } => assert_eq!(*f, field, "{e}"),
            other => panic!("{field}: {other}"),
        }
        assert!(e.to_string().contains("ck.smgckpt"), "{e}");
        assert_eq!(tensors(&s), start, "{field}: the store is untouched");
        assert_eq!(
            std::fs::read(&path).unwrap(),
            on_disk,
            "{field}: the file too"
        );
    };
    refused(
        TrainConfig {
            optimizer: OptimizerConfig::Adam {
                lr: 1e-3,
                weight_decay: 0.0,
            },
            ..cfg.clone()
        },
        "optimizer",
    );
    refused(
        TrainConfig {
            batch_size: 8,
            ..cfg.clone()
        },
        "batch_size",
    );
    refused(
        TrainConfig {
            seed: 12,
            ..cfg.clone()
        },
        "seed",
    );
    refused(
        TrainConfig {
            step_lr: None,
            ..cfg.clone()
        },
        "step_lr",
    );
    refused(
        TrainConfig {
            clip_norm: Some(4.0),
            ..cfg.clone()
        },
        "clip_norm",
    );
    // (the shard count: in tests/threads.rs, whose task can be shared by threads)
    let mut fewer = ParamStore::new();
    let fewer_task = Regression::new(&mut fewer, 5).with_examples(40);
    let e = train(&fewer_task, &mut fewer, &cfg, arch).unwrap_err();
    assert!(
        matches!(
            e,
            NnError::ResumeMismatch {
                field: "train_examples",
                ..
            }
        ),
        "{e}"
    );
    // A longer budget and another patience are fine.
    let longer = TrainConfig {
        epochs: 9,
        patience: Some(4),
        max_epochs_this_run: Some(1),
        ..cfg.clone()
    };
    let mut s = ParamStore::new();
    let t = Regression::new(&mut s, 5);
    let rep = train(&t, &mut s, &longer, arch).unwrap();
    assert_eq!((rep.resumed_from, rep.epochs_done), (Some(2), 3));
    assert_ne!(tensors(&s), before);
    // The same file as format 2 wrote it (no settings): it resumes under any settings, and
    // records the ones it resumed with.
    let mut ck = smg_nn::Checkpoint::load(&path, arch).unwrap();
    assert!(ck.train.as_ref().unwrap().settings.is_some());
    ck.train.as_mut().unwrap().settings = None;
    let v3 = ck.to_bytes(arch, &path).unwrap();
    let payload = &v3[36..v3.len() - 1]; // `settings: None` is the payload's last byte
    assert_eq!(v3[v3.len() - 1], 0);
    let mut v2 = v3[..36].to_vec();
    v2[8..12].copy_from_slice(&2u32.to_le_bytes());
    v2[20..28].copy_from_slice(&(payload.len() as u64).to_le_bytes());
    v2[28..36].copy_from_slice(&smg_nn::checkpoint::Fnv::hash(payload).to_le_bytes());
    v2.extend_from_slice(payload);
    std::fs::write(&path, &v2).unwrap();
    let other_lr = TrainConfig {
        optimizer: OptimizerConfig::Adam {
            lr: 1e-3,
            weight_decay: 0.0,
        },
        max_epochs_this_run: Some(1),
        ..cfg.clone()
    };
    let mut s = ParamStore::new();
    let t = Regression::new(&mut s, 5);
    let rep = train(&t, &mut s, &other_lr, arch).unwrap();
    assert_eq!(rep.resumed_from, Some(3)); // after the longer run's epoch
    let now = smg_nn::Checkpoint::load(&path, arch).unwrap();
    assert_eq!(
        now.train.unwrap().settings,
        Some(smg_nn::ResumeSettings::of(&other_lr, 1, t.num_train()))
    );
}

/// A finite loss whose gradients are NaN: stepping them wrote NaN into the parameters and the
/// epoch's checkpoint (the NaN validation loss only counted as "no improvement"), so every
/// resume failed again.
#[test]
fn non_finite_gradients_stop_before_the_step_and_keep_the_last_good_checkpoint() {
    let dir = tmpdir("nan-grad");
    let path = dir.path().join("ck.smgckpt");
    let mut store = ParamStore::new();
    let mut task = Regression::new(&mut store, 3);
    task.poison_grads_after = Some(6 * 2 + 3); // 6 batches per epoch: epoch 2, batch 3
    let arch = architecture_hash("nan-grad", &store);
    let err = train(&task, &mut store, &config(5, Some(path.clone())), arch).unwrap_err();
    match &err {
        NnError::NonFiniteGradient {
            epoch,
            batch,
            norm,
            last_good_epoch,
        } => {
            assert_eq!((*epoch, *batch, *last_good_epoch), (2, 3, Some(1)));
            assert!(!norm.is_finite());
        }
        e => panic!("unexpected error {e}"),
    }
    assert!(err.to_string().contains("non-finite gradients"), "{err}");
    // The parameters and the checkpoint are those after epoch 2 (counted from 1), all finite.
    let finite = |s: &ParamStore<f32>| {
        (0..s.len()).all(|i| {
            let m = s.value(smg_autodiff::ParamId(i as u32));
            (0..m.ncols()).all(|j| m.col_as_slice(j).iter().all(|x| x.is_finite()))
        })
    };
    assert!(finite(&store));
    let ck = Checkpoint::load(&path, arch).unwrap();
    assert_eq!(ck.epoch, 2);
    // Resuming without the poison goes on from there.
    task.poison_grads_after = None;
    let report = train(&task, &mut store, &config(5, Some(path)), arch).unwrap();
    assert_eq!(report.epochs_done, 5);
    assert!(finite(&store));
}

/// A task whose loss is not a scalar: an error naming the shape (a panic in the tape before;
/// the sharded loop reads its losses through the same check).
#[test]
fn a_training_loss_that_is_not_a_scalar_is_an_error() {
    let mut store = ParamStore::new();
    let mut task = Regression::new(&mut store, 3);
    task.row_loss = true;
    let arch = architecture_hash("row", &store);
    let e = train(&task, &mut store, &config(2, None), arch).unwrap_err();
    assert!(
        matches!(&e, NnError::Task(m) if m.contains("1 x 16") && m.contains("scalar")),
        "{e}"
    );
}

#[test]
fn non_finite_loss_stops_with_a_clear_error_and_keeps_the_last_good_checkpoint() {
    let dir = tmpdir("nan");
    let path = dir.path().join("ck.smgckpt");
    let mut store = ParamStore::new();
    let mut task = Regression::new(&mut store, 3);
    task.poison_after = Some(6 * 2 + 3); // 6 batches per epoch: NaN in epoch 2, batch 3
    let arch = architecture_hash("nan", &store);
    let err = train(&task, &mut store, &config(5, Some(path.clone())), arch).unwrap_err();
    match &err {
        NnError::NonFiniteLoss {
            epoch,
            batch,
            last_good_epoch,
            ..
        } => {
            assert_eq!((*epoch, *batch, *last_good_epoch), (2, 3, Some(1)));
        }
        e => panic!("unexpected error {e}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("non-finite training loss"), "{msg}");
    assert!(
        msg.contains("in epoch 3 (batch 4") && msg.contains("end of epoch 2"),
        "{msg}"
    );
    let ck = Checkpoint::load(&path, arch).unwrap();
    assert_eq!(ck.epoch, 2, "the checkpoint of the last good epoch is kept");
    // The store was rolled back to the start of the failing epoch = the checkpoint.
    let restored: Vec<Vec<f32>> = ck.tensors.iter().map(|t| t.data.clone()).collect();
    assert_eq!(tensors(&store), restored);
}

#[test]
fn checkpoint_errors_are_clear() {
    let dir = tmpdir("ckerr");
    let mut store = ParamStore::new();
    let _task = Regression::new(&mut store, 3);
    let arch = architecture_hash("a", &store);
    let path = dir.path().join("model.smgckpt");
    let ck = Checkpoint::of_store(&store, 4, Some(Optimizer::Adam(Adam::new(1e-3))));
    ck.save(&path, arch).unwrap();
    let back = Checkpoint::load(&path, arch).unwrap();
    assert_eq!(back, ck, "round trip");
    let bytes = std::fs::read(&path).unwrap();
    let name = path.display().to_string();

    // Another architecture.
    let e = Checkpoint::load(&path, arch ^ 1).unwrap_err();
    assert!(
        matches!(e, NnError::Architecture { .. }) && e.to_string().contains(&name),
        "{e}"
    );
    // Truncated.
    let p2 = dir.path().join("trunc.smgckpt");
    std::fs::write(&p2, &bytes[..bytes.len() - 10]).unwrap();
    let e = Checkpoint::load(&p2, arch).unwrap_err();
    assert!(
        matches!(e, NnError::Truncated { .. }) && e.to_string().contains("trunc.smgckpt"),
        "{e}"
    );
    std::fs::write(&p2, &bytes[..20]).unwrap();
    assert!(matches!(
        Checkpoint::load(&p2, arch).unwrap_err(),
        NnError::Truncated { .. }
    ));
    // Corrupted payload byte.
    let mut bad = bytes.clone();
    let k = bad.len() - 100;
    bad[k] ^= 0x55;
    std::fs::write(&p2, &bad).unwrap();
    assert!(matches!(
        Checkpoint::load(&p2, arch).unwrap_err(),
        NnError::Checksum { .. }
    ));
    // Wrong version.
    let mut bad = bytes.clone();
    bad[8] = 99;
    std::fs::write(&p2, &bad).unwrap();
    let e = Checkpoint::load(&p2, arch).unwrap_err();
    assert!(matches!(e, NnError::Version { found: 99, .. }), "{e}");
    // Not a checkpoint at all.
    std::fs::write(&p2, b"hello world, not a checkpoint").unwrap();
    assert!(matches!(
        Checkpoint::load(&p2, arch).unwrap_err(),
        NnError::BadMagic { .. }
    ));
    std::fs::write(&p2, b"").unwrap();
    assert!(matches!(
        Checkpoint::load(&p2, arch).unwrap_err(),
        NnError::BadMagic { .. }
    ));
    // Missing file.
    assert!(matches!(
        Checkpoint::load(&dir.path().join("none"), arch).unwrap_err(),
        NnError::Io { .. }
    ));
    // Right hash but tensors of another model (hash deliberately reused).
    let mut other = ParamStore::<f32>::new();
    other.add_param("x", Mat::zeros(1, 1)).unwrap();
    let e = smg_nn::checkpoint::restore(&mut other, &back.tensors, &path).unwrap_err();
    assert!(matches!(e, NnError::ParamMismatch { .. }), "{e}");
    // Resuming training from a checkpoint of another architecture is refused.
    let mut s2 = ParamStore::new();
    let task2 = Regression::new(&mut s2, 3);
    let mut cfg = config(2, Some(path.clone()));
    cfg.max_epochs_this_run = None;
    let e = train(&task2, &mut s2, &cfg, arch ^ 7).unwrap_err();
    assert!(matches!(e, NnError::Architecture { .. }));
    // No temporary files are left behind.
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty());
}

#[test]
fn config_errors() {
    let mut store = ParamStore::new();
    let task = Regression::new(&mut store, 3);
    let mut cfg = config(1, None);
    cfg.batch_size = 0;
    assert!(matches!(
        train(&task, &mut store, &cfg, 0),
        Err(NnError::Config {
            field: "batch_size",
            ..
        })
    ));
    let mut cfg = config(1, None);
    cfg.optimizer = OptimizerConfig::Adam {
        lr: f64::NAN,
        weight_decay: 0.0,
    };
    assert!(train(&task, &mut store, &cfg, 0).is_err());
    // 0 epochs wrote the untrained model as the result; a negative decay was accepted
    let mut cfg = config(1, None);
    cfg.epochs = 0;
    assert!(matches!(
        train(&task, &mut store, &cfg, 0),
        Err(NnError::Config {
            field: "epochs",
            ..
        })
    ));
    for wd in [-1e-4, f64::NAN, f64::INFINITY] {
        let mut cfg = config(1, None);
        cfg.optimizer = OptimizerConfig::Adam {
            lr: 1e-3,
            weight_decay: wd,
        };
        assert!(
            matches!(
                train(&task, &mut store, &cfg, 0),
                Err(NnError::Config {
                    field: "optimizer.weight_decay",
                    ..
                })
            ),
            "{wd}"
        );
    }
    let mut cfg = config(1, None);
    cfg.patience = Some(0);
    assert!(matches!(
        train(&task, &mut store, &cfg, 0),
        Err(NnError::Config {
            field: "patience",
            ..
        })
    ));
    // A schedule built field by field (as a config file's is) has not been through
    // `StepLr::new`; step size 0 used to divide by zero in the first epoch.
    for (step_lr, field) in [
        (
            smg_nn::StepLr {
                step_size: 0,
                gamma: 0.5,
            },
            "step_lr.step_size",
        ),
        (
            smg_nn::StepLr {
                step_size: 10,
                gamma: -1.0,
            },
            "step_lr.gamma",
        ),
    ] {
        let mut cfg = config(1, None);
        cfg.step_lr = Some(step_lr);
        match train(&task, &mut store, &cfg, 0) {
            Err(NnError::Config { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{step_lr:?}: {:?}", other.map(|_| ())),
        }
    }
}

#[test]
fn epoch_order_is_a_seeded_permutation() {
    let a = epoch_order(50, 1, 0);
    let mut sorted = a.clone();
    sorted.sort_unstable();
    assert_eq!(sorted, (0..50).collect::<Vec<_>>());
    assert_eq!(a, epoch_order(50, 1, 0));
    assert_ne!(a, epoch_order(50, 1, 1));
    assert_ne!(a, epoch_order(50, 2, 0));
}

/// A checkpoint written by the format-1 code itself (`d170518`: the regression task of
/// `resume_equals_uninterrupted`, 3 of 7 epochs) still loads, counts its epochs as 0 s, and
/// resumes to the result of an uninterrupted training (to rounding: see below).
#[test]
fn a_format_1_checkpoint_loads_and_resumes() {
    let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/format1-regression-3-of-7.smgckpt");
    let bytes = std::fs::read(&fixture).unwrap();
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 1);
    let mut s1 = ParamStore::new();
    let task = Regression::new(&mut s1, 5);
    let full = train(&task, &mut s1, &config(7, None), 0).unwrap();

    let dir = tmpdir("format1");
    let path = dir.path().join("ck.smgckpt");
    std::fs::write(&path, &bytes).unwrap();
    let mut s2 = ParamStore::new();
    let task2 = Regression::new(&mut s2, 99);
    let arch = architecture_hash("regression-test", &s2);
    let ck = smg_nn::Checkpoint::load(&path, arch).unwrap();
    let state = ck.train.unwrap();
    assert_eq!((ck.epoch, state.epochs_done, state.seconds), (3, 3, 0.0));
    // The fixture's numbers come from the code of d170518, whose batch normalisation was
    // composed op by op; the fused one of today rounds differently in the last bits, so the
    // resumed training is compared to an uninterrupted one to rounding (bit-identical
    // resumption at one code version is `resume_equals_uninterrupted`'s).
    let near = |a: &[f64], b: &[f64]| {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| (x - y).abs() <= 1e-5 * y.abs())
    };
    assert!(near(&state.train_losses, &full.train_losses[..3]));
    let rest = train(&task2, &mut s2, &config(7, Some(path.clone())), arch).unwrap();
    assert_eq!(rest.resumed_from, Some(3));
    assert!(
        near(&rest.train_losses, &full.train_losses),
        "{rest:?} vs {full:?}"
    );
    assert!(near(&rest.valid_losses, &full.valid_losses));
    for (a, b) in tensors(&s2).iter().zip(&tensors(&s1)) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= 1e-4 * y.abs().max(1e-2), "{x} vs {y}");
        }
    }
    // Saved again, it is a file of the current format.
    let again = std::fs::read(&path).unwrap();
    assert_eq!(
        u32::from_le_bytes(again[8..12].try_into().unwrap()),
        smg_nn::checkpoint::FORMAT_VERSION
    );
}

/// The wall time of a training is summed over the runs that trained it.
#[test]
fn training_time_accumulates_across_resumptions() {
    let dir = tmpdir("seconds");
    let path = dir.path().join("ck.smgckpt");
    let mut s = ParamStore::new();
    let task = Regression::new(&mut s, 5);
    let arch = architecture_hash("regression-test", &s);
    let mut cfg = config(6, Some(path.clone()));
    cfg.max_epochs_this_run = Some(3);
    let first = train(&task, &mut s, &cfg, arch).unwrap();
    assert!(first.seconds > 0.0);
    let ck = smg_nn::Checkpoint::load(&path, arch).unwrap();
    assert_eq!(ck.train.as_ref().unwrap().seconds, first.seconds);
    cfg.max_epochs_this_run = None;
    let rest = train(&task, &mut s, &cfg, arch).unwrap();
    assert!(rest.finished);
    assert!(
        rest.seconds > first.seconds,
        "{} ≤ {}",
        rest.seconds,
        first.seconds
    );
    // Resuming a finished training adds nothing.
    let again = train(&task, &mut s, &cfg, arch).unwrap();
    assert_eq!(again.seconds, rest.seconds);
    assert_eq!(again.resumed_from, Some(6));
    assert_eq!(
        again.without_time(),
        smg_nn::TrainReport {
            resumed_from: Some(6),
            ..rest.without_time()
        }
    );
}

#[path = "../../data/tests/common/mutate.rs"]
mod mutate;
use mutate::mutate;

#[test]
fn resuming_from_mutated_checkpoints_trains_or_fails_cleanly() {
    use rand::RngExt;
    use std::panic::{AssertUnwindSafe, catch_unwind};
    const HEADER: usize = 36;
    let dir = tmpdir("mutants");
    let path = dir.path().join("ck.smgckpt");
    let mut store = ParamStore::new();
    let task = Regression::new(&mut store, 5);
    let arch = architecture_hash("mutants", &store);
    let mut cfg = config(5, Some(path.clone()));
    cfg.patience = Some(3);
    cfg.max_epochs_this_run = Some(3);
    train(&task, &mut store, &cfg, arch).unwrap();
    let original = std::fs::read(&path).unwrap();
    // Where the training state starts in the payload: the length of the same checkpoint
    // without it, less its `None` tag.
    let ck = Checkpoint::from_bytes(&original, arch, &path).unwrap();
    let without = Checkpoint { train: None, ..ck };
    let state_at = without.to_bytes(arch, &path).unwrap().len() - HEADER - 1;
    cfg.max_epochs_this_run = None;
    let mut rng = ChaCha8Rng::seed_from_u64(0xc0ffee);
    let (mut resumed, mut refused) = (0, 0);
    for case in 0..3000 {
        // Payloads re-sealed (length and checksum) so that the mutants reach the decoder, the
        // restore and the training loop.
        let mut payload = original[HEADER..].to_vec();
        for _ in 0..rng.random_range(1..4) {
            if rng.random_bool(0.5) {
                // The training state's counters and losses (most of a payload is tensors).
                let end = (state_at + 120).min(payload.len());
                let mut part = payload[state_at..end].to_vec();
                mutate(&mut part, &mut rng);
                payload.splice(state_at..end, part);
            } else {
                mutate(&mut payload, &mut rng);
            }
        }
        let mut file = original[..HEADER].to_vec();
        file[20..28].copy_from_slice(&(payload.len() as u64).to_le_bytes());
        file[28..36].copy_from_slice(&smg_nn::checkpoint::Fnv::hash(&payload).to_le_bytes());
        file.extend_from_slice(&payload);
        std::fs::write(&path, &file).unwrap();
        let mut s = ParamStore::new();
        let t = Regression::new(&mut s, 5);
        match catch_unwind(AssertUnwindSafe(|| train(&t, &mut s, &cfg, arch))) {
            Err(_) => panic!("case {case}: training resumed from a mutated checkpoint panicked"),
            Ok(Ok(rep)) => {
                // Whatever was resumed, the report is one its readers can index.
                assert_eq!(rep.train_losses.len(), rep.epochs_done, "case {case}");
                assert_eq!(rep.valid_losses.len(), rep.epochs_done, "case {case}");
                if let Some(b) = rep.best_epoch {
                    assert_eq!(rep.valid_losses[b], rep.best_valid, "case {case}");
                }
                resumed += 1;
            }
            // Damaged weights may make the loss overflow: the loop's own error for that.
            Ok(Err(NnError::NonFiniteLoss { .. })) => resumed += 1,
            Ok(Err(e)) => {
                assert!(e.to_string().contains("ck.smgckpt"), "case {case}: {e}");
                refused += 1;
            }
        }
    }
    assert!(
        resumed > 0 && refused > 0,
        "{resumed} resumed, {refused} refused"
    );
}

/// A checkpoint whose weights fit but whose best-epoch snapshot does not is refused before
/// anything is restored: the store keeps its own values (it held the checkpoint's weights
/// already when the refusal came).
#[test]
fn a_refused_checkpoint_leaves_the_store_as_it_was() {
    let dir = tmpdir("refused");
    let path = dir.path().join("ck.smgckpt");
    let mut store = ParamStore::new();
    let task = Regression::new(&mut store, 5);
    let arch = architecture_hash("refused", &store);
    let mut cfg = config(5, Some(path.clone()));
    cfg.max_epochs_this_run = Some(2);
    train(&task, &mut store, &cfg, arch).unwrap();
    let mut ck = Checkpoint::load(&path, arch).unwrap();
    if let Some(t) = ck.train.as_mut() {
        t.best.pop();
    }
    ck.save(&path, arch).unwrap();
    let mut fresh = ParamStore::new();
    let t = Regression::new(&mut fresh, 5);
    let before: Vec<_> = fresh.ids().map(|id| fresh.value(id).clone()).collect();
    let e = train(&t, &mut fresh, &cfg, arch).unwrap_err();
    assert!(e.to_string().contains("ck.smgckpt"), "{e}");
    let after: Vec<_> = fresh.ids().map(|id| fresh.value(id).clone()).collect();
    assert_eq!(before, after);
}

//! Determinism across thread counts. Its own test binary: the parallelism setting is
//! process-wide.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::num::NonZeroUsize;

use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use smg_autodiff::{Parallelism, Var, set_parallelism};
use smg_nn::{
    Activation, Mlp, MlpBlock, Mode, NnError, OptimizerConfig, ParamStore, Session, Task,
    TrainConfig, train_sharded,
};

struct Fit {
    x: Mat<f32>,
    y: Mat<f32>,
    block: MlpBlock,
    head: Mlp,
}

impl Fit {
    fn loss(&self, s: &mut Session<f32>, p: &ParamStore<f32>, cols: &[usize]) -> Var {
        let x = s
            .tape
            .constant_fn(self.x.nrows(), cols.len(), |i, j| self.x[(i, cols[j])]);
        let y = s
            .tape
            .constant_fn(2, cols.len(), |i, j| self.y[(i, cols[j])]);
        let h = self.block.forward(s, p, x, None);
        let o = self.head.forward(s, p, h);
        let e = s.tape.sub(o, y);
        let e = s.tape.square(e);
        s.tape.mean(e)
    }
}

impl Task for Fit {
    fn num_train(&self) -> usize {
        self.x.ncols()
    }
    fn train_loss(
        &self,
        s: &mut Session<f32>,
        p: &ParamStore<f32>,
        b: &[usize],
    ) -> Result<Var, NnError> {
        Ok(self.loss(s, p, b))
    }
    fn valid_loss(&self, s: &mut Session<f32>, p: &ParamStore<f32>) -> Result<f64, NnError> {
        s.begin(Mode::Eval, 0);
        let all: Vec<usize> = (0..self.x.ncols()).collect();
        let l = self.loss(s, p, &all);
        Ok(s.tape.scalar(l) as f64)
    }
}

fn run(threads: usize, shards: usize) -> (Vec<f64>, Vec<f64>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        set_parallelism(match NonZeroUsize::new(threads) {
            Some(n) if threads > 1 => Parallelism::Rayon(n),
            _ => Parallelism::Sequential,
        });
        let mut r = ChaCha8Rng::seed_from_u64(4);
        let mut store = ParamStore::new();
        // Products of 256 × 256 × 128: large enough for faer to consider splitting them.
        let block = MlpBlock::new(&mut store, "b", 64, 256, 256, 0.2, &mut r).unwrap();
        let head = Mlp::new(
            &mut store,
            "h",
            &[256, 256, 2],
            Activation::Elu,
            false,
            &mut r,
        )
        .unwrap();
        let x = Mat::from_fn(64, 512, |i, j| ((i * 31 + j * 17) % 23) as f32 / 23.0 - 0.5);
        let y = Mat::from_fn(2, 512, |i, j| ((i + j) % 5) as f32 / 5.0);
        let task = Fit { x, y, block, head };
        let cfg = TrainConfig {
            epochs: 3,
            batch_size: 128,
            seed: 9,
            optimizer: OptimizerConfig::Adam {
                lr: 1e-3,
                weight_decay: 1e-4,
            },
            ..TrainConfig::default()
        };
        let rep = train_sharded(&task, &mut store, &cfg, 0, shards).unwrap();
        set_parallelism(Parallelism::Sequential);
        (rep.train_losses, rep.valid_losses)
    })
}

#[test]
fn same_seed_same_losses_with_one_and_two_threads() {
    let one = run(1, 1);
    let two = run(2, 1);
    assert_eq!(one, two, "loss sequences differ between 1 and 2 threads");
    assert_eq!(one, run(1, 1), "and between two runs");
    // Batch shards computed in parallel: the result depends on the shard count only.
    let s1 = run(1, 2);
    let s2 = run(2, 2);
    assert_eq!(s1, s2, "sharded training differs between 1 and 2 threads");
    assert_ne!(s1, one, "2 shards use per-shard BatchNorm statistics");
    let rel = (s1.0[0] - one.0[0]).abs() / one.0[0];
    assert!(
        rel < 0.05,
        "sharded and unsharded first-epoch losses {} vs {}",
        s1.0[0],
        one.0[0]
    );
}

/// A checkpoint of a sharded training resumed with another shard count would continue with
/// other batch statistics: refused, naming the setting.
#[test]
fn resuming_with_another_shard_count_is_refused() {
    let dir = tempfile::Builder::new()
        .prefix("smg-nn-test-shards-")
        .tempdir()
        .unwrap();
    let path = dir.path().join("ck.smgckpt");
    let build = || {
        let mut r = ChaCha8Rng::seed_from_u64(4);
        let mut store = ParamStore::new();
        let block = MlpBlock::new(&mut store, "b", 4, 8, 8, 0.0, &mut r).unwrap();
        let head = Mlp::new(&mut store, "h", &[8, 2], Activation::Elu, false, &mut r).unwrap();
        let x = Mat::from_fn(4, 32, |i, j| ((i * 31 + j * 17) % 23) as f32 / 23.0 - 0.5);
        let y = Mat::from_fn(2, 32, |i, j| ((i + j) % 5) as f32 / 5.0);
        (store, Fit { x, y, block, head })
    };
    let cfg = TrainConfig {
        epochs: 3,
        batch_size: 8,
        checkpoint: Some(path.clone()),
        max_epochs_this_run: Some(1),
        ..TrainConfig::default()
    };
    let (mut store, task) = build();
    train_sharded(&task, &mut store, &cfg, 0, 2).unwrap();
    let (mut store, task) = build();
    let e = train_sharded(&task, &mut store, &cfg, 0, 1).unwrap_err();
    assert!(
        matches!(e, NnError::ResumeMismatch { field: "shards", ref checkpoint, ref now, .. }
            if checkpoint == "2" && now == "1"),
        "{e}"
    );
    let rep = train_sharded(&task, &mut store, &cfg, 0, 2).unwrap();
    assert_eq!(rep.resumed_from, Some(1));
}

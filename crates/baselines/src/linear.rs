//! LINEAR: `s_{t+1} = W·x_t + b` over the flat input, fitted in closed form by ridge least
//! squares (Cholesky of the normal equations in f64), the ridge chosen on the validation set,
//! optionally refined by gradient training through the roll-out.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::{Accum, Conj, Mat, Par};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use smg_data::{Dataset, ForecastInput, ForwardModel, ModelError, StateTensor, Units};
use smg_nn::{Activation, Mlp, ParamStore, Session, architecture_hash, mix_seed};

use crate::common::{
    FitOptions, FitReport, ModelDims, RidgeCandidate, RidgeReport, TrainSettings, Trained, Windows,
    check_common, check_sets, config, load_meta, load_weights, predict_chunked, rollout_mse,
    save_model, train_rollout,
};
use crate::error::{BaselineError, Result};
use crate::flat::{FlatInput, FlatNet};

/// Configuration of LINEAR (defaults: the thesis' input; ridge searched over
/// `0, 1e−8 … 1`, chosen by the validation MSE of 10-step roll-outs; no refinement).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LinearConfig {
    /// Input and output definition.
    pub input: FlatInput,
    /// Candidate ridges λ of `min (1/n)·Σ‖y − W·x − b‖² + λ‖W‖²` (the bias is not penalised;
    /// features are in the data set's units, normally normalised to [−1, 1]).
    pub ridges: Vec<f64>,
    /// Validation windows on which the ridge is chosen (roll-out MSE over their horizon).
    pub selection: Windows,
    /// Optional refinement of the closed-form solution by training through the roll-out
    /// (initialised at the closed-form solution; kept only if its best validation roll-out MSE
    /// beats the closed-form solution's on the same windows).
    pub refine: Option<TrainSettings>,
}

impl Default for LinearConfig {
    fn default() -> Self {
        Self {
            input: FlatInput::default(),
            ridges: vec![0.0, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0],
            selection: Windows::default(),
            refine: None,
        }
    }
}

impl LinearConfig {
    fn validate(&self) -> Result<()> {
        self.input.validate()?;
        if self.ridges.is_empty() || self.ridges.iter().any(|r| !(r.is_finite() && *r >= 0.0)) {
            return Err(config(
                "linear.ridges",
                format!("{:?}", self.ridges),
                "a non-empty list of finite ridges ≥ 0",
            ));
        }
        if self.selection.horizon == 0 {
            return Err(config("linear.selection.horizon", 0, "at least 1"));
        }
        if let Some(r) = &self.refine {
            r.validate("linear.refine")?;
        }
        Ok(())
    }
}

/// The LINEAR baseline (a [`ForwardModel`] named `linear`).
#[derive(Clone, Debug)]
pub struct LinearModel {
    config: LinearConfig,
    dims: ModelDims,
    units: Units,
    net: FlatNet,
    store: ParamStore<f32>,
}

/// Kind tag of saved LINEAR models.
const KIND: &str = "linear";
const CHUNK: usize = 512;

impl LinearModel {
    /// A model with PyTorch-initialised weights for data of `dims` in `units`.
    pub fn new(config: &LinearConfig, dims: ModelDims, units: Units, seed: u64) -> Result<Self> {
        config.validate()?;
        dims.validate()?;
        let mut store = ParamStore::new();
        let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed, &[0x11]));
        let sizes = [
            config.input.in_features(dims),
            config.input.out_features(dims),
        ];
        let mlp = Mlp::new(
            &mut store,
            "linear",
            &sizes,
            Activation::Relu,
            false,
            &mut rng,
        )?;
        Ok(Self {
            config: config.clone(),
            dims,
            units,
            net: FlatNet {
                name: "linear",
                input: config.input,
                dims,
                mlp,
            },
            store,
        })
    }

    /// Fits LINEAR on `train` in closed form, choosing the ridge on `valid`, then (if
    /// configured) refines it through the roll-out. Both sets must have the same N, Ds, F and
    /// units (normally normalised); absent nodes are zero in the input and excluded from the
    /// least squares (each output node is then fitted on the samples where it is present).
    pub fn fit(
        train: &Dataset,
        valid: &Dataset,
        config: &LinearConfig,
        opts: &FitOptions,
    ) -> Result<Trained<Self>> {
        let start = Instant::now();
        let dims = check_sets(train, valid)?;
        let seed = config.refine.as_ref().map_or(0, |r| r.seed);
        let mut model = Self::new(config, dims, train.units(), seed)?;
        let normal = NormalEquations::build(train, &config.input, dims)?;
        let spec = config.selection.spec(config.input.context_needed(dims));
        let windows = spec.windows(valid)?;
        let mut session = Session::new();
        let mut candidates = Vec::with_capacity(config.ridges.len());
        let mut best: Option<(f64, f64, Mat<f64>)> = None;
        let mut last_reason = String::from("no candidate");
        for &ridge in &config.ridges {
            let score = match normal.solve(ridge) {
                Ok(w) => {
                    model.set_solution(&w);
                    match rollout_mse(
                        &model.net,
                        &model.store,
                        &mut session,
                        valid,
                        &spec,
                        &windows,
                        CHUNK,
                    ) {
                        Ok(m) if m.is_finite() => {
                            if best.as_ref().is_none_or(|(_, b, _)| m < *b) {
                                best = Some((ridge, m, w));
                            }
                            Some(m)
                        }
                        Ok(m) => {
                            last_reason = format!("validation MSE {m} with ridge {ridge}");
                            None
                        }
                        Err(e) => return Err(e),
                    }
                }
                Err(reason) => {
                    last_reason = reason;
                    None
                }
            };
            candidates.push(RidgeCandidate {
                ridge,
                valid_mse: score,
            });
        }
        let Some((chosen, chosen_mse, w)) = best else {
            return Err(BaselineError::Ridge {
                ridges: config.ridges.clone(),
                reason: last_reason,
            });
        };
        model.set_solution(&w);
        let ridge = RidgeReport {
            rows: normal.rows,
            candidates,
            chosen,
            chosen_valid_mse: chosen_mse,
        };
        let mut refinement_kept = None;
        let (train_report, train_windows, valid_windows) = match &config.refine {
            Some(settings) => {
                // The closed-form solution's error on the refinement's validation windows:
                // refinement is kept only if it beats it.
                let rspec = settings.windows.spec(config.input.context_needed(dims));
                let rwindows = rspec.windows(valid)?;
                let closed = rollout_mse(
                    &model.net,
                    &model.store,
                    &mut session,
                    valid,
                    &rspec,
                    &rwindows,
                    CHUNK,
                )?;
                let hash = model.arch_hash();
                let (r, tw, vw) = train_rollout(
                    &model.net,
                    &mut model.store,
                    train,
                    valid,
                    settings,
                    false,
                    opts,
                    hash,
                    CHUNK,
                )?;
                let kept = r.best_valid < closed;
                if !kept && r.finished {
                    model.set_solution(&w);
                }
                // Decided only when the refinement finished (an interrupted one — a
                // `max_epochs_this_run` stop — holds its last epoch's parameters: neither
                // kept nor restored yet).
                refinement_kept = r.finished.then_some(kept);
                (Some(r), tw, vw)
            }
            None => (None, normal.rows, windows.len()),
        };
        let report = FitReport {
            ridge: Some(ridge),
            train: train_report,
            refinement_kept,
            train_windows,
            valid_windows,
            num_params: model.num_params(),
            seconds: start.elapsed().as_secs_f64(),
        };
        Ok(Trained { model, report })
    }

    /// Writes a solution `[W | b]ᵀ` (`(in+1) × out`, f64) into the layer.
    fn set_solution(&mut self, w: &Mat<f64>) {
        let layer = &self.net.mlp.layers[0];
        let (wid, bid) = (layer.weight, layer.bias);
        let n_in = layer.in_features;
        let wm = self.store.value_mut(wid);
        for o in 0..wm.nrows() {
            for i in 0..n_in {
                wm[(o, i)] = w[(i, o)] as f32;
            }
        }
        if let Some(bid) = bid {
            let bm = self.store.value_mut(bid);
            for o in 0..bm.nrows() {
                bm[(o, 0)] = w[(n_in, o)] as f32;
            }
        }
    }

    /// The weight `W` (`N·Ds × in`, columns in the order of [`FlatInput`]).
    pub fn weight(&self) -> &Mat<f32> {
        self.store.value(self.net.mlp.layers[0].weight)
    }

    /// The bias `b` (`N·Ds`).
    pub fn bias(&self) -> Vec<f32> {
        match self.net.mlp.layers[0].bias {
            Some(id) => {
                let m = self.store.value(id);
                (0..m.nrows()).map(|i| m[(i, 0)]).collect()
            }
            None => Vec::new(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &LinearConfig {
        &self.config
    }
    /// The data dimensions it was built for.
    pub fn dims(&self) -> ModelDims {
        self.dims
    }
    /// The parameters.
    pub fn store(&self) -> &ParamStore<f32> {
        &self.store
    }

    fn arch_hash(&self) -> u64 {
        architecture_hash(
            &format!("{KIND}|{:?}|{:?}", self.config.input, self.dims),
            &self.store,
        )
    }

    /// Saves to `dir` (`model.json` + `weights.ckpt`).
    pub fn save(&self, dir: &Path) -> Result<()> {
        save_model(
            dir,
            KIND,
            &self.config,
            self.dims,
            self.units,
            &self.store,
            self.arch_hash(),
        )
    }

    /// Loads a model saved by [`LinearModel::save`].
    pub fn load(dir: &Path) -> Result<Self> {
        let (config, dims, units): (LinearConfig, _, _) = load_meta(dir, KIND)?;
        let mut m = Self::new(&config, dims, units, 0)?;
        let hash = m.arch_hash();
        load_weights(dir, &mut m.store, hash)?;
        Ok(m)
    }
}

impl ForwardModel for LinearModel {
    fn name(&self) -> &str {
        "linear"
    }
    fn num_params(&self) -> usize {
        self.store.num_params()
    }
    fn predict(&self, input: &ForecastInput) -> Result<StateTensor, ModelError> {
        check_common("linear", self.dims, self.units, input)?;
        self.net.check_input(input)?;
        predict_chunked(&self.net, &self.store, input, CHUNK)
    }
}

/// The normal equations of one group of output rows.
struct Group {
    /// Output rows (in `N·Ds` order).
    outs: Vec<usize>,
    /// `G = Σ x̃x̃ᵀ / n` with `x̃ = [x; 1]`.
    g: Mat<f64>,
    /// `R = Σ x̃yᵀ / n`.
    r: Mat<f64>,
}

/// Normal equations of the one-step regression, per group of output rows.
struct NormalEquations {
    groups: Vec<Group>,
    n_in: usize,
    n_out: usize,
    rows: usize,
}

impl NormalEquations {
    /// Accumulates `[x; 1]·[x; 1]ᵀ` and `[x; 1]·yᵀ` over every one-step transition of `ds`,
    /// per node-mask pattern, then combines the patterns per output node.
    fn build(ds: &Dataset, input: &FlatInput, dims: ModelDims) -> Result<Self> {
        let d = ds.dims();
        let need = input.context_needed(dims);
        if d.frames < need + 1 {
            return Err(config(
                "training set frames",
                d.frames,
                format!("at least {} (context {need} + 1)", need + 1),
            ));
        }
        let n_in = input.in_features(dims);
        let n_out = input.out_features(dims);
        // The normal equations' (n_in + 1)² Gram matrix, per mask pattern, in f64.
        if (n_in + 1)
            .checked_mul(n_in + 1)
            .is_none_or(|g| g > smg_nn::MAX_STORE_ELEMENTS / 2)
        {
            return Err(config(
                "input features",
                n_in,
                "few enough for LINEAR's (features + 1)² normal equations to fit in 2^30 f64 values",
            ));
        }
        // One Gram matrix and one cross-product matrix per distinct node-mask pattern (the
        // thesis' data have hundreds of finger configurations): all of them together must fit,
        // or the allocation aborted the process (only one matrix was bounded).
        let n_patterns = (0..d.samples)
            .map(|i| ds.sample_mask(i))
            .collect::<std::collections::BTreeSet<_>>()
            .len();
        let per_pattern = (n_in + 1)
            .checked_mul(n_in + 1 + n_out)
            .and_then(|e| e.checked_mul(std::mem::size_of::<f64>()));
        let mib = per_pattern
            .and_then(|b| b.checked_mul(n_patterns))
            .map_or(u64::MAX, |b| (b >> 20) as u64);
        if let Some(have) = smg_data::memory::total_mib()
            && mib > have / 2
        {
            return Err(config(
                "input features",
                n_in,
                format!(
                    "few enough for LINEAR's normal equations of the training set's \
                     {n_patterns} node-mask patterns ({mib} MiB of f64 matrices) to fit in half \
                     of this machine's {have} MiB: fewer input frames"
                ),
            ));
        }
        let (c, a) = (input.state_frames, input.used_action_frames(dims));
        let (nn, ds_) = (dims.nodes, dims.state_dims);
        // Per mask pattern: G, R, count (BTreeMap: a fixed summation order).
        let mut patterns: BTreeMap<Vec<bool>, (Mat<f64>, Mat<f64>, usize)> = BTreeMap::new();
        const BLOCK: usize = 2048;
        let mut xb = Mat::<f64>::zeros(n_in + 1, BLOCK);
        let mut yb = Mat::<f64>::zeros(n_out, BLOCK);
        for sample in 0..d.samples {
            let mask = ds.sample_mask(sample).to_vec();
            let entry = patterns.entry(mask.clone()).or_insert_with(|| {
                (
                    Mat::zeros(n_in + 1, n_in + 1),
                    Mat::zeros(n_in + 1, n_out),
                    0,
                )
            });
            let ts: Vec<usize> = (need - 1..d.frames - 1).collect();
            for chunk in ts.chunks(BLOCK) {
                let k = chunk.len();
                for (col, &t) in chunk.iter().enumerate() {
                    let mut row = 0;
                    for f in t + 1 - c..=t {
                        for (n, &present) in mask.iter().enumerate() {
                            for &x in ds.state_at(sample, f, n) {
                                xb[(row, col)] = if present { f64::from(x) } else { 0.0 };
                                row += 1;
                            }
                        }
                    }
                    for f in (t + 1 - a)..=t {
                        for &x in ds.action_at(sample, f) {
                            xb[(row, col)] = f64::from(x);
                            row += 1;
                        }
                    }
                    xb[(row, col)] = 1.0;
                    for (n, &present) in mask.iter().enumerate() {
                        let next = ds.state_at(sample, t + 1, n);
                        let cur = ds.state_at(sample, t, n);
                        for dd in 0..ds_ {
                            let y = if !present {
                                0.0
                            } else if input.residual {
                                f64::from(next[dd]) - f64::from(cur[dd])
                            } else {
                                f64::from(next[dd])
                            };
                            yb[(n * ds_ + dd, col)] = y;
                        }
                    }
                }
                let x = xb.as_ref().subcols(0, k);
                let y = yb.as_ref().subcols(0, k);
                faer::linalg::matmul::matmul(
                    entry.0.as_mut(),
                    Accum::Add,
                    x,
                    x.transpose(),
                    1.0,
                    Par::Seq,
                );
                faer::linalg::matmul::matmul(
                    entry.1.as_mut(),
                    Accum::Add,
                    x,
                    y.transpose(),
                    1.0,
                    Par::Seq,
                );
                entry.2 += k;
            }
        }
        let rows: usize = patterns.values().map(|p| p.2).sum();
        if rows == 0 {
            // the closed form of nothing is W = 0: refused as the other families refuse an
            // empty training set
            return Err(config(
                "training transitions",
                0,
                "at least one one-step transition with a present node (the training set has \
                 no sample long enough for the input frames, or no present node)",
            ));
        }
        let all_full = patterns.keys().all(|m| m.iter().all(|&p| p));
        let mut groups = Vec::new();
        if all_full {
            for (g, r, cnt) in patterns.into_values() {
                let inv = 1.0 / cnt.max(1) as f64;
                let g = Mat::from_fn(g.nrows(), g.ncols(), |i, j| g[(i, j)] * inv);
                let r = Mat::from_fn(r.nrows(), r.ncols(), |i, j| r[(i, j)] * inv);
                groups.push(Group {
                    outs: (0..n_out).collect(),
                    g,
                    r,
                });
            }
        } else {
            for n in 0..nn {
                let mut g = Mat::<f64>::zeros(n_in + 1, n_in + 1);
                let mut r = Mat::<f64>::zeros(n_in + 1, ds_);
                let mut cnt = 0;
                for (mask, (gp, rp, cp)) in &patterns {
                    if mask[n] {
                        g += gp;
                        r += rp.as_ref().subcols(n * ds_, ds_);
                        cnt += cp;
                    }
                }
                if cnt == 0 {
                    continue; // never present: its weights stay zero
                }
                let inv = 1.0 / cnt as f64;
                g *= faer::Scale(inv);
                r *= faer::Scale(inv);
                groups.push(Group {
                    outs: (n * ds_..(n + 1) * ds_).collect(),
                    g,
                    r,
                });
            }
        }
        if groups.is_empty() {
            return Err(config(
                "training transitions",
                rows,
                "at least one present node (every node of the training set is absent)",
            ));
        }
        Ok(Self {
            groups,
            n_in,
            n_out,
            rows,
        })
    }

    /// `[W | b]ᵀ` (`(in+1) × out`) for ridge λ, or why the system could not be solved.
    fn solve(&self, ridge: f64) -> std::result::Result<Mat<f64>, String> {
        let mut w = Mat::<f64>::zeros(self.n_in + 1, self.n_out);
        for Group { outs, g, r } in &self.groups {
            let mut a = g.clone();
            for i in 0..self.n_in {
                a[(i, i)] += ridge;
            }
            let sol = cholesky_solve_seq(&a, r).map_err(|e| {
                format!("ridge {ridge}: normal equations not positive definite ({e:?})")
            })?;
            for (k, &o) in outs.iter().enumerate() {
                for i in 0..=self.n_in {
                    let v = sol[(i, k)];
                    if !v.is_finite() {
                        return Err(format!("ridge {ridge}: non-finite solution"));
                    }
                    w[(i, o)] = v;
                }
            }
        }
        Ok(w)
    }
}

/// Solves `a · x = r` for symmetric positive definite `a` (its lower triangle is read) by
/// Cholesky on one thread: the same algorithm as `Mat::llt(Side::Lower).solve`, but with
/// `Par::Seq` passed explicitly instead of faer's global parallelism, so the solution never
/// depends on how many threads someone configured.
fn cholesky_solve_seq(
    a: &Mat<f64>,
    r: &Mat<f64>,
) -> std::result::Result<Mat<f64>, llt::factor::LltError> {
    let n = a.nrows();
    let mut l = Mat::<f64>::zeros(n, n);
    l.copy_from_triangular_lower(a.as_ref());
    let mut mem = MemBuffer::new(llt::factor::cholesky_in_place_scratch::<f64>(
        n,
        Par::Seq,
        Default::default(),
    ));
    llt::factor::cholesky_in_place(
        l.as_mut(),
        Default::default(),
        Par::Seq,
        MemStack::new(&mut mem),
        Default::default(),
    )?;
    let mut x = r.clone();
    let mut mem = MemBuffer::new(llt::solve::solve_in_place_scratch::<f64>(
        n,
        x.ncols(),
        Par::Seq,
    ));
    llt::solve::solve_in_place_with_conj(
        l.as_ref(),
        Conj::No,
        x.as_mut(),
        Par::Seq,
        MemStack::new(&mut mem),
    );
    Ok(x)
}

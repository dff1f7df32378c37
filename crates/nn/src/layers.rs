//! Feed-forward layers: Linear, Dropout, BatchNorm1d, NRI's MLP block, a plain MLP.
//!
//! Layers hold parameter ids and sizes, never values: values live in a [`ParamStore`], so one
//! layer definition serves `f32` training and `f64` gradient checks. Inputs are
//! *features × items* values on the session's tape.

use faer::Mat;
use rand::Rng;
use smg_autodiff::{ParamId, Scalar, Var};

use crate::error::NnError;
use crate::init::{self, Init};
use crate::session::Session;
use crate::store::ParamStore;

/// A fully connected layer `y = W·x + b` with `W` of shape `out × in`.
#[derive(Clone, Debug)]
pub struct Linear {
    /// Weight id (`{name}.weight`, `out × in`).
    pub weight: ParamId,
    /// Bias id (`{name}.bias`, `out × 1`), if any.
    pub bias: Option<ParamId>,
    /// Input features.
    pub in_features: usize,
    /// Output features.
    pub out_features: usize,
}

impl Linear {
    /// Registers `{name}.weight` (and `{name}.bias` when `bias`) initialised by `init`.
    pub fn new<T: Scalar>(
        store: &mut ParamStore<T>,
        name: &str,
        in_features: usize,
        out_features: usize,
        bias: bool,
        init: Init,
        rng: &mut impl Rng,
    ) -> Result<Self, NnError> {
        store.check_room(
            &format!("{name}.weight"),
            out_features,
            in_features.saturating_add(usize::from(bias)),
            1,
        )?;
        let fan_in = in_features.max(1) as f64;
        let (w, b) = match init {
            Init::PyTorch => {
                let bound = 1.0 / fan_in.sqrt();
                let w = init::uniform(out_features, in_features, bound, rng);
                let b = init::uniform(out_features, 1, bound, rng);
                (w, b)
            }
            Init::XavierNormal { bias } => {
                let std = (2.0 / (in_features + out_features).max(1) as f64).sqrt();
                let w = init::normal(out_features, in_features, std, rng);
                let b = Mat::from_fn(out_features, 1, |_, _| T::from_f64(bias));
                (w, b)
            }
        };
        let weight = store.add_param(&format!("{name}.weight"), w)?;
        let bias = if bias {
            Some(store.add_param(&format!("{name}.bias"), b)?)
        } else {
            None
        };
        Ok(Self {
            weight,
            bias,
            in_features,
            out_features,
        })
    }

    /// Trainable scalars of this layer.
    pub fn num_params(&self) -> usize {
        self.out_features * self.in_features + self.bias.map_or(0, |_| self.out_features)
    }

    /// `W·x + b` (one fused tape node).
    pub fn forward<T: Scalar>(&self, s: &mut Session<T>, p: &ParamStore<T>, x: Var) -> Var {
        let w = s.param(p, self.weight);
        let b = self.bias.map(|b| s.param(p, b));
        s.tape.linear(w, x, b)
    }

    fn add_bias<T: Scalar>(&self, s: &mut Session<T>, p: &ParamStore<T>, y: Var) -> Var {
        match self.bias {
            Some(b) => {
                let b = s.param(p, b);
                s.tape.add_col(y, b)
            }
            None => y,
        }
    }

    /// The layer applied to `concat_rows(parts)` without forming the concatenation:
    /// `Σ_k W[:, cols_k]·part_k + b`. Message passing uses it to apply an edge MLP's first
    /// layer per node (`W_s·X` and `W_r·X` over N columns) before gathering onto E edges.
    ///
    /// # Panics
    /// If the parts' row counts do not add up to `in_features`.
    pub fn forward_concat<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        parts: &[Var],
    ) -> Var {
        let total: usize = parts.iter().map(|&v| s.tape.shape(v).0).sum();
        assert!(
            total == self.in_features && !parts.is_empty(),
            "smg-nn Linear::forward_concat: parts have {total} rows in all, layer takes {}",
            self.in_features
        );
        let y = self.partial_products(s, p, parts);
        self.add_bias(s, p, y)
    }

    /// `Σ_k W[:, cols_k]·part_k` without the bias, for callers that combine products computed
    /// on different item sets (e.g. per node, then gathered per edge).
    pub fn partial_products<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        parts: &[Var],
    ) -> Var {
        let w = s.param(p, self.weight);
        let mut acc: Option<Var> = None;
        let mut off = 0;
        for &x in parts {
            let r = s.tape.shape(x).0;
            let wk = if off == 0 && r == self.in_features {
                w
            } else {
                s.tape.slice_cols(w, off, r)
            };
            let y = s.tape.matmul(wk, x);
            acc = Some(match acc {
                None => y,
                Some(a) => s.tape.add(a, y),
            });
            off += r;
        }
        acc.unwrap_or_else(|| panic!("smg-nn Linear::partial_products: no parts"))
    }

    /// The weight block acting on input rows `off..off+len` as a tape value, for callers that
    /// apply parts of the layer to different item sets.
    pub fn weight_cols<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        off: usize,
        len: usize,
    ) -> Var {
        let w = s.param(p, self.weight);
        s.tape.slice_cols(w, off, len)
    }

    /// Adds this layer's bias (if any) to `y`.
    pub fn bias_add<T: Scalar>(&self, s: &mut Session<T>, p: &ParamStore<T>, y: Var) -> Var {
        self.add_bias(s, p, y)
    }
}

/// Inverted dropout: in training, zeroes each element with probability `p` and scales the rest
/// by `1/(1−p)`; the identity in evaluation mode or when `p = 0`.
#[derive(Clone, Copy, Debug)]
pub struct Dropout {
    /// Drop probability in `[0, 1)`.
    pub p: f64,
}

impl Dropout {
    /// A dropout layer.
    ///
    /// # Errors
    /// If `p` is not in `[0, 1)`.
    pub fn new(p: f64) -> Result<Self, NnError> {
        if !(0.0..1.0).contains(&p) {
            return Err(NnError::Config {
                field: "dropout",
                value: p.to_string(),
                expected: "a probability in [0, 1)",
            });
        }
        Ok(Self { p })
    }

    /// Applies dropout with a mask drawn from the session's stream.
    pub fn forward<T: Scalar>(&self, s: &mut Session<T>, x: Var) -> Var {
        if !s.training() || self.p == 0.0 {
            return x;
        }
        let (r, c) = s.tape.shape(x);
        let m = s.dropout_mask(r, c, self.p);
        s.tape.mul(x, m)
    }
}

/// Batch normalisation over items (PyTorch `BatchNorm1d` on `items × features` rows): per
/// feature, `y = γ·(x − μ)/√(σ² + ε) + β` with batch statistics in training (biased variance)
/// and running statistics in evaluation. Running statistics move by `momentum` towards the
/// batch mean and the *unbiased* batch variance, as in PyTorch.
#[derive(Clone, Debug)]
pub struct BatchNorm1d {
    /// `γ` (`{name}.weight`, `features × 1`, initialised to 1).
    pub weight: ParamId,
    /// `β` (`{name}.bias`, initialised to 0).
    pub bias: ParamId,
    /// Running mean buffer (`{name}.running_mean`).
    pub running_mean: ParamId,
    /// Running variance buffer (`{name}.running_var`).
    pub running_var: ParamId,
    /// Number of features.
    pub features: usize,
    /// Running-statistics momentum (0.1).
    pub momentum: f64,
    /// Variance offset (1e-5).
    pub eps: f64,
}

impl BatchNorm1d {
    /// Registers the parameters and buffers of a BatchNorm over `features`.
    pub fn new<T: Scalar>(
        store: &mut ParamStore<T>,
        name: &str,
        features: usize,
    ) -> Result<Self, NnError> {
        store.check_room(name, features, 1, 4)?;
        let ones = || Mat::from_fn(features, 1, |_, _| T::ONE);
        let zeros = || Mat::from_fn(features, 1, |_, _| T::ZERO);
        Ok(Self {
            weight: store.add_param(&format!("{name}.weight"), ones())?,
            bias: store.add_param(&format!("{name}.bias"), zeros())?,
            running_mean: store.add_buffer(&format!("{name}.running_mean"), zeros())?,
            running_var: store.add_buffer(&format!("{name}.running_var"), ones())?,
            features,
            momentum: 0.1,
            eps: 1e-5,
        })
    }

    /// Trainable scalars (γ and β).
    pub fn num_params(&self) -> usize {
        2 * self.features
    }

    /// Normalises `x` (`features × items`). `mask` (one entry per item, `true` = present)
    /// excludes absent items from the batch statistics; their outputs are still computed. If
    /// no item is present, training mode normalises with the running statistics (as
    /// evaluation does) and queues them unchanged as its update.
    ///
    /// # Panics
    /// If the mask length differs from the item count.
    pub fn forward<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        x: Var,
        mask: Option<&[bool]>,
    ) -> Var {
        let (r, c) = s.tape.shape(x);
        assert!(
            r == self.features,
            "smg-nn BatchNorm1d: input has {r} features, layer has {}",
            self.features
        );
        let eps = T::from_f64(self.eps);
        if let Some(m) = mask {
            assert!(
                m.len() == c,
                "smg-nn BatchNorm1d: mask has {} entries for {c} items",
                m.len()
            );
        }
        // With every item masked out there are no batch statistics: the (absent) items are
        // normalised with the running statistics, which stay as they are.
        let all_masked = mask.is_some_and(|m| !m.contains(&true));
        let g = s.param(p, self.weight);
        let b = s.param(p, self.bias);
        if s.training() && !all_masked && c > 0 {
            let out = s.tape.batch_norm(x, g, b, mask, eps);
            let count = mask.map_or(c, |m| m.iter().filter(|&&v| v).count());
            // Running statistics (unbiased variance, as PyTorch).
            let mom = self.momentum;
            let unbias = if count > 1 {
                count as f64 / (count - 1) as f64
            } else {
                1.0
            };
            let (rm, rv) = (p.value(self.running_mean), p.value(self.running_var));
            let new_mean = Mat::from_fn(r, 1, |i, _| {
                T::from_f64((1.0 - mom) * rm[(i, 0)].to_f64() + mom * out.mean[(i, 0)].to_f64())
            });
            let new_var = Mat::from_fn(r, 1, |i, _| {
                T::from_f64(
                    (1.0 - mom) * rv[(i, 0)].to_f64() + mom * unbias * out.var[(i, 0)].to_f64(),
                )
            });
            s.queue_update(self.running_mean, new_mean);
            s.queue_update(self.running_var, new_var);
            return out.y;
        }
        if s.training() {
            // No batch statistics (every item masked out, or no items: a shard's input with
            // no edges): unchanged statistics, queued all the same — sharded training merges
            // the shards' updates by position, so every shard must queue the same updates.
            let (rm, rv) = (
                p.value(self.running_mean).clone(),
                p.value(self.running_var).clone(),
            );
            s.queue_update(self.running_mean, rm);
            s.queue_update(self.running_var, rv);
        }
        let rm = p.value(self.running_mean);
        let rv = p.value(self.running_var);
        let nm = s.tape.constant_fn(r, 1, |i, _| -rm[(i, 0)]);
        let inv = s
            .tape
            .constant_fn(r, 1, |i, _| T::ONE / (rv[(i, 0)] + eps).sqrt());
        let xc = s.tape.add_col(x, nm);
        let xn = s.tape.mul_col(xc, inv);
        let y = s.tape.mul_col(xn, g);
        s.tape.add_col(y, b)
    }
}

/// An activation function.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Activation {
    /// `max(x, 0)`.
    Relu,
    /// ELU with `alpha = 1`.
    Elu,
    /// `tanh`.
    Tanh,
}

impl Activation {
    /// Applies the activation.
    pub fn apply<T: Scalar>(self, s: &mut Session<T>, x: Var) -> Var {
        match self {
            Activation::Relu => s.tape.relu(x),
            Activation::Elu => s.tape.elu(x, T::ONE),
            Activation::Tanh => s.tape.tanh(x),
        }
    }
}

/// NRI's MLP block: `fc1 → ELU → dropout → fc2 → ELU → BatchNorm1d`, Xavier-normal weights
/// and bias 0.1.
#[derive(Clone, Debug)]
pub struct MlpBlock {
    /// First layer (`{name}.fc1`).
    pub fc1: Linear,
    /// Second layer (`{name}.fc2`).
    pub fc2: Linear,
    /// Dropout between them.
    pub dropout: Dropout,
    /// Output normalisation (`{name}.bn`).
    pub bn: BatchNorm1d,
}

impl MlpBlock {
    /// Registers `{name}.fc1`, `{name}.fc2` and `{name}.bn`.
    pub fn new<T: Scalar>(
        store: &mut ParamStore<T>,
        name: &str,
        n_in: usize,
        n_hid: usize,
        n_out: usize,
        dropout: f64,
        rng: &mut impl Rng,
    ) -> Result<Self, NnError> {
        let init = Init::XavierNormal { bias: 0.1 };
        Ok(Self {
            fc1: Linear::new(store, &format!("{name}.fc1"), n_in, n_hid, true, init, rng)?,
            fc2: Linear::new(store, &format!("{name}.fc2"), n_hid, n_out, true, init, rng)?,
            dropout: Dropout::new(dropout)?,
            bn: BatchNorm1d::new(store, &format!("{name}.bn"), n_out)?,
        })
    }

    /// Trainable scalars.
    pub fn num_params(&self) -> usize {
        self.fc1.num_params() + self.fc2.num_params() + self.bn.num_params()
    }

    /// Applies the block; `mask` excludes absent items from the BatchNorm statistics.
    pub fn forward<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        x: Var,
        mask: Option<&[bool]>,
    ) -> Var {
        let h = self.fc1.forward(s, p, x);
        self.after_fc1(s, p, h, mask)
    }

    /// The block after its first linear layer (for callers that computed `fc1` themselves,
    /// e.g. with [`Linear::partial_products`] per node and a gather per edge).
    pub fn after_fc1<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        h: Var,
        mask: Option<&[bool]>,
    ) -> Var {
        let h = s.tape.elu(h, T::ONE);
        let h = self.dropout.forward(s, h);
        let h = self.fc2.forward(s, p, h);
        let h = s.tape.elu(h, T::ONE);
        self.bn.forward(s, p, h, mask)
    }
}

/// A multi-layer perceptron: linear layers of the given sizes with an activation after every
/// hidden layer (and after the last one if `final_activation`).
#[derive(Clone, Debug)]
pub struct Mlp {
    /// The layers (`{name}.0`, `{name}.1`, …).
    pub layers: Vec<Linear>,
    /// Activation between layers.
    pub activation: Activation,
    /// Whether the output is activated too.
    pub final_activation: bool,
}

impl Mlp {
    /// Registers an MLP with sizes `[in, h1, …, out]` (at least two), PyTorch-default init.
    ///
    /// # Errors
    /// If fewer than two sizes are given, or a name is taken.
    pub fn new<T: Scalar>(
        store: &mut ParamStore<T>,
        name: &str,
        sizes: &[usize],
        activation: Activation,
        final_activation: bool,
        rng: &mut impl Rng,
    ) -> Result<Self, NnError> {
        if sizes.len() < 2 {
            return Err(NnError::Config {
                field: "mlp sizes",
                value: format!("{sizes:?}"),
                expected: "at least an input and an output size",
            });
        }
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(k, w)| {
                Linear::new(
                    store,
                    &format!("{name}.{k}"),
                    w[0],
                    w[1],
                    true,
                    Init::PyTorch,
                    rng,
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            layers,
            activation,
            final_activation,
        })
    }

    /// Trainable scalars.
    pub fn num_params(&self) -> usize {
        self.layers.iter().map(Linear::num_params).sum()
    }

    /// Applies the MLP.
    pub fn forward<T: Scalar>(&self, s: &mut Session<T>, p: &ParamStore<T>, x: Var) -> Var {
        let mut h = x;
        let n = self.layers.len();
        for (k, l) in self.layers.iter().enumerate() {
            h = l.forward(s, p, h);
            if k + 1 < n || self.final_activation {
                h = self.activation.apply(s, h);
            }
        }
        h
    }
}

//! The NRI model: construction, the forward pass with its losses, inference, files.

use std::path::Path;

use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use smg_autodiff::{Scalar, Var};
use smg_data::{ForecastInput, ForwardModel, ModelError, StateShape, StateTensor, Units};
use smg_nn::{Checkpoint, Linear, Mode, ParamStore, Session, architecture_hash, checkpoint};

use crate::config::{AggNorm, DecoderKind, NriConfig, Supervision};
use crate::error::GnnError;
use crate::graph::{EdgeIndex, num_edges};
use crate::layers::{MlpDecoder, MlpEncoder, RnnDecoder};

/// The data dimensions a model is built for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NriDims {
    /// Predicted state dimensions per node (3 for the soft hand, 4 for springs).
    pub state_dims: usize,
    /// Actions per frame (4 cable commands for the soft hand, 0 for springs); attached to
    /// every node's input.
    pub action_dims: usize,
    /// Frames the encoder sees.
    pub encoder_frames: usize,
}

impl NriDims {
    /// Node input features `D = Ds + F` (saturating: dims that overflow match no layer, so
    /// [`Nri::predict`] on a model whose public dims were set so refuses them, not panics).
    pub fn node_input(&self) -> usize {
        self.state_dims.saturating_add(self.action_dims)
    }
}

/// The decoder of a model.
#[derive(Clone, Debug)]
pub enum Decoder {
    /// Markovian MLP decoder.
    Mlp(MlpDecoder),
    /// GRU decoder.
    Rnn(RnnDecoder),
}

/// An NRI model (the Sensorimotor Graph): its configuration, parameters and layers.
///
/// The fields are public to be read. Changing `config` or `dims` of a built model does not
/// rebuild its layers: [`ForwardModel::predict`] and [`Nri::infer_graph`] then refuse it
/// ([`ModelError::Unsupported`], "changed after it was built") — build a new model with
/// [`Nri::new`] instead.
///
/// A supervised model ([`Supervision::Supervised`]) decodes on the ground-truth graph
/// whenever the input carries one (`ForecastInput::edges`, set from data sets with edges),
/// as it was trained; [`Nri::infer_graph`] always returns the encoder's graph.
#[derive(Clone, Debug)]
pub struct Nri {
    /// Configuration.
    pub config: NriConfig,
    /// Data dimensions.
    pub dims: NriDims,
    /// Parameters (`encoder.*`, `decoder.*`).
    pub store: ParamStore<f32>,
    /// The encoder.
    pub encoder: MlpEncoder,
    /// The decoder (`None` for [`Supervision::EncoderOnly`]).
    pub decoder: Option<Decoder>,
    /// The units of the data it was trained on (set by [`crate::fit`]): inputs in other
    /// units are refused. `None` (a model built by [`Nri::new`], or saved before the units
    /// were kept): not checked.
    pub units: Option<Units>,
}

/// Edge-type probabilities inferred for a batch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EdgeProbs {
    /// Batch items.
    pub batch: usize,
    /// Nodes per item.
    pub nodes: usize,
    /// Edge types K.
    pub types: usize,
    /// `[B, E, K]` row-major, edges in NRI order (edge `(i, j)`: receiver i, sender j);
    /// all zeros for an edge from or to an absent node. (Data sets hold ground-truth edges as
    /// `[B, N, N]` matrices: `smg_metrics::matrix_to_edges` converts them to this order.)
    pub probs: Vec<f32>,
}

impl EdgeProbs {
    /// The most probable type of every edge, `[B, E]` (empty if `types` is 0).
    pub fn argmax(&self) -> Vec<usize> {
        if self.types == 0 {
            return Vec::new();
        }
        self.probs
            .chunks(self.types)
            .map(|p| {
                let mut best = 0;
                for k in 1..p.len() {
                    if p[k] > p[best] {
                        best = k;
                    }
                }
                best
            })
            .collect()
    }
}

/// The batch in tape-ready form (features × node columns), shared by training and inference.
pub(crate) struct Prepared<T: Scalar> {
    pub graph: EdgeIndex,
    /// Encoder input `T_enc·D × B·N` (frame-major, then state dims, then actions).
    pub enc_x: Mat<T>,
    /// Context frames, each `D × B·N` (state and that frame's action).
    pub ctx: Vec<Mat<T>>,
    /// Step actions, each `F × B·N`.
    pub step_actions: Vec<Mat<T>>,
    /// Targets of the predicted frames, each `Ds × B·N` (training only).
    pub targets: Vec<Mat<T>>,
    /// Ground-truth edge types per edge column (when given).
    pub labels: Option<Vec<usize>>,
    /// Batch items that share their encoder input (e.g. several decoder windows of one
    /// sample): the encoder then runs once per distinct input (see [`EncoderGroups`]).
    pub enc_groups: Option<EncoderGroups<T>>,
}

/// The distinct encoder inputs of a batch in which some items repeat another's exactly (the
/// same frames and node mask): several decoder windows of one sample share the sample's
/// encoder frames. [`Nri::logits`] encodes each distinct input once and copies its edge
/// logits to every item that has it, instead of encoding every item.
///
/// In evaluation (BatchNorm with running statistics) this is the same computation. In
/// training BatchNorm normalises with the batch's statistics, which are unchanged only when
/// every distinct input occurs equally often (`uniform`): the mean and variance over `m`
/// copies of each input equal those over one copy. Training uses the groups only then (and
/// without dropout, whose masks would otherwise be shared by the copies), so the loss and its
/// gradient are the same function of the parameters either way, up to rounding. One
/// difference remains: the unbiasing factor `n/(n−1)` of BatchNorm's running variance counts
/// the distinct edge columns — as in the reference NRI, which encodes each trajectory once.
pub(crate) struct EncoderGroups<T: Scalar> {
    /// Encoder input of the distinct items, `T_enc·D × U·N`.
    enc_x: Mat<T>,
    /// Graph of the distinct items.
    graph: EdgeIndex,
    /// For every edge column of the batch (`B·E`), its edge column among the distinct items.
    edge_cols: Vec<usize>,
    /// Whether every distinct input occurs equally often.
    pub(crate) uniform: bool,
}

impl<T: Scalar> EncoderGroups<T> {
    /// Number of distinct encoder inputs.
    pub(crate) fn distinct(&self) -> usize {
        self.graph.batch
    }
}

/// Groups the batch items (`n` columns each of `enc_x`) with bit-identical encoder input and
/// node mask; `None` if every item is distinct.
fn encoder_groups<T: Scalar>(
    enc_x: &Mat<T>,
    mask: &[bool],
    b: usize,
    n: usize,
) -> Option<EncoderGroups<T>> {
    let same = |i: usize, j: usize| {
        mask[i * n..(i + 1) * n] == mask[j * n..(j + 1) * n]
            && (0..n).all(|c| {
                enc_x
                    .col_as_slice(i * n + c)
                    .iter()
                    .zip(enc_x.col_as_slice(j * n + c))
                    .all(|(x, y)| x.to_f64().to_bits() == y.to_f64().to_bits())
            })
    };
    // First-occurrence order: `reps` are the items that start a group.
    let mut reps: Vec<usize> = Vec::new();
    let mut group = Vec::with_capacity(b);
    for i in 0..b {
        // Windows of one sample are usually adjacent: try the latest group first.
        match reps.iter().rev().position(|&r| same(r, i)) {
            Some(back) => group.push(reps.len() - 1 - back),
            None => {
                group.push(reps.len());
                reps.push(i);
            }
        }
    }
    if reps.len() == b {
        return None;
    }
    let mut counts = vec![0usize; reps.len()];
    for &g in &group {
        counts[g] += 1;
    }
    let uniform = counts.iter().all(|&c| c == counts[0]);
    let u = reps.len();
    let mut x = Mat::<T>::zeros(enc_x.nrows(), u * n);
    let mut umask = Vec::with_capacity(u * n);
    for (k, &r) in reps.iter().enumerate() {
        for c in 0..n {
            x.col_as_slice_mut(k * n + c)
                .copy_from_slice(enc_x.col_as_slice(r * n + c));
        }
        umask.extend_from_slice(&mask[r * n..(r + 1) * n]);
    }
    let ne = num_edges(n);
    let edge_cols = group
        .iter()
        .flat_map(|&g| (0..ne).map(move |e| g * ne + e))
        .collect();
    Some(EncoderGroups {
        enc_x: x,
        graph: EdgeIndex::new(u, n, Some(&umask)),
        edge_cols,
        uniform,
    })
}

impl Nri {
    /// The layers agree with `config` and `dims`. The fields are public (to be read); a
    /// `config` or `dims` changed after [`Nri::new`] describes another model than the layers
    /// built, and used to end in an index or shape panic inside a forward pass instead of
    /// this error. Cheap: sizes only, no parameter values.
    fn check_layers(&self) -> Result<(), ModelError> {
        let name = self.config.name();
        let mismatch = |what: String| {
            unsupported(
                name,
                format!(
                    "{what}: the model's config or dims were changed after it was built; \
                     build it again with Nri::new (or load it)"
                ),
            )
        };
        self.config
            .validate()
            .map_err(|e| mismatch(format!("invalid configuration ({e})")))?;
        let (d, k) = (self.dims.node_input(), self.config.edge_types);
        let enc_in = self.dims.encoder_frames.checked_mul(d);
        let e = &self.encoder;
        if Some(e.mlp1.fc1.in_features) != enc_in {
            return Err(mismatch(format!(
                "the encoder takes {} inputs per node, dims give encoder_frames {} x {d}",
                e.mlp1.fc1.in_features, self.dims.encoder_frames
            )));
        }
        if e.fc_out.out_features != k
            || e.factor != self.config.factor
            || e.mlp1.fc1.out_features != self.config.encoder_hidden
        {
            return Err(mismatch(format!(
                "the encoder has {} edge types (factor graph: {}, width {}), config {k} ({}, {})",
                e.fc_out.out_features,
                e.factor,
                e.mlp1.fc1.out_features,
                self.config.factor,
                self.config.encoder_hidden
            )));
        }
        let ds = self.dims.state_dims;
        let h = self.config.decoder_hidden;
        let fits = |msg: &[Linear], msg_in: usize, out: &Linear| {
            msg.len() == k
                && msg
                    .iter()
                    .all(|l| l.in_features == msg_in && l.out_features == h)
                && out.out_features == ds
        };
        let ok = match (&self.decoder, self.config.supervision, self.config.decoder) {
            (None, Supervision::EncoderOnly, _) => true,
            (Some(Decoder::Mlp(m)), s, DecoderKind::Mlp) if s != Supervision::EncoderOnly => {
                fits(&m.msg_fc1, d.saturating_mul(2), &m.out_fc3)
            }
            (Some(Decoder::Rnn(r)), s, DecoderKind::Rnn) if s != Supervision::EncoderOnly => {
                fits(&r.msg_fc1, h.saturating_mul(2), &r.out_fc3) && r.input_r.in_features == d
            }
            _ => false,
        };
        if !ok {
            return Err(mismatch(format!(
                "the decoder does not fit config.decoder {:?}, config.supervision {:?}, \
                 {k} edge types and dims {:?}",
                self.config.decoder, self.config.supervision, self.dims
            )));
        }
        Ok(())
    }
}

fn unsupported(model: &str, reason: String) -> ModelError {
    ModelError::Unsupported {
        model: model.to_string(),
        reason,
    }
}

impl Nri {
    /// Builds a model with freshly initialised parameters (seeded by `config.init_seed`).
    ///
    /// # Errors
    /// [`GnnError::Config`] for an invalid configuration ([`NriConfig::validate`]) or
    /// dimensions (no state dimension or encoder frame, sizes beyond `smg_nn::MAX_DIM`), and
    /// the parameter store's refusal of layers beyond its size limit or the machine's memory.
    pub fn new(config: NriConfig, dims: NriDims) -> Result<Self, GnnError> {
        config.validate()?;
        if dims.state_dims == 0 || dims.encoder_frames == 0 {
            return Err(GnnError::Config {
                field: "dims",
                value: format!("{dims:?}"),
                expected: "at least one state dimension and one encoder frame",
            });
        }
        if [dims.state_dims, dims.action_dims, dims.encoder_frames]
            .iter()
            .any(|&v| v > smg_nn::MAX_DIM)
        {
            return Err(GnnError::Config {
                field: "dims",
                value: format!("{dims:?}"),
                expected: "sizes of at most 2^20 (smg_nn::MAX_DIM)",
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(config.init_seed);
        let mut store = ParamStore::new();
        let d = dims.node_input();
        let encoder = MlpEncoder::new(
            &mut store,
            "encoder",
            dims.encoder_frames * d,
            config.encoder_hidden,
            config.edge_types,
            config.encoder_dropout_p(),
            config.factor,
            &mut rng,
        )?;
        let decoder = match (config.supervision, config.decoder) {
            (Supervision::EncoderOnly, _) => None,
            (_, DecoderKind::Mlp) => Some(Decoder::Mlp(MlpDecoder::new(
                &mut store,
                "decoder",
                d,
                dims.state_dims,
                config.decoder_hidden,
                config.edge_types,
                config.dropout,
                &mut rng,
            )?)),
            (_, DecoderKind::Rnn) => Some(Decoder::Rnn(RnnDecoder::new(
                &mut store,
                "decoder",
                d,
                dims.state_dims,
                config.decoder_hidden,
                config.edge_types,
                config.dropout,
                &mut rng,
            )?)),
        };
        Ok(Self {
            config,
            dims,
            store,
            encoder,
            decoder,
            units: None,
        })
    }

    /// Trainable scalars of the encoder.
    pub fn encoder_params(&self) -> usize {
        self.store.num_params_with_prefix("encoder.")
    }

    /// Trainable scalars of the decoder.
    pub fn decoder_params(&self) -> usize {
        self.store.num_params_with_prefix("decoder.")
    }

    /// The architecture hash used in checkpoint headers.
    pub fn arch_hash(&self) -> u64 {
        let desc = serde_json::to_string(&(&self.config, &self.dims)).unwrap_or_default();
        architecture_hash(&desc, &self.store)
    }

    /// Checks that `input` fits this model (dimensions and encoder frames).
    pub(crate) fn check_input(&self, input: &ForecastInput) -> Result<(), ModelError> {
        input.validate()?;
        self.check_layers()?;
        let name = self.config.name();
        if input.state_dims() != self.dims.state_dims {
            return Err(unsupported(
                name,
                format!(
                    "state has {} dims, model {}",
                    input.state_dims(),
                    self.dims.state_dims
                ),
            ));
        }
        if input.action_dims() != self.dims.action_dims {
            return Err(unsupported(
                name,
                format!(
                    "{} action dims, model {}",
                    input.action_dims(),
                    self.dims.action_dims
                ),
            ));
        }
        if let Some(u) = self.units
            && input.units != u
        {
            // a model of normalised data predicted on original units as if normalised
            return Err(unsupported(
                name,
                format!(
                    "units: trained in {} units, input in {}",
                    u.as_str(),
                    input.units.as_str()
                ),
            ));
        }
        if input.nodes() < 2 {
            return Err(unsupported(name, "a graph needs at least 2 nodes".into()));
        }
        // The encoder and decoder hold a few `width × B·N·(N−1)` matrices at once: an input
        // of 40,000 nodes (160 KB) asked for terabytes and aborted the process in an
        // allocation instead of returning an error.
        let (b, n) = (input.batch() as u64, input.nodes() as u64);
        let width = self.config.encoder_hidden.max(self.config.decoder_hidden) as u64;
        let mib = [b, n, n - 1, width, 4 * 4]
            .iter()
            .try_fold(1u64, |acc, &x| acc.checked_mul(x))
            .map_or(u64::MAX, |bytes| bytes >> 20);
        if let Some(have) = smg_data::memory::total_mib()
            && mib > have
        {
            return Err(unsupported(
                name,
                format!(
                    "a batch of {b} × {} edges at width {width} needs about {mib} MiB of \
                     activations, more than this machine's {have} MiB (a smaller batch, or \
                     fewer nodes)",
                    n.saturating_mul(n - 1)
                ),
            ));
        }
        let enc_frames = input
            .encoder
            .as_ref()
            .map_or(input.context_len(), |e| e.state.shape.frames);
        if enc_frames != self.dims.encoder_frames {
            return Err(unsupported(
                name,
                format!(
                    "the encoder window has {enc_frames} frames, the model was built for {}",
                    self.dims.encoder_frames
                ),
            ));
        }
        Ok(())
    }

    /// Converts a forecast input (and targets, for training) to tape-ready matrices.
    pub(crate) fn prepare<T: Scalar>(
        &self,
        input: &ForecastInput,
        target: Option<&StateTensor>,
    ) -> Result<Prepared<T>, ModelError> {
        self.check_input(input)?;
        let (b, n) = (input.batch(), input.nodes());
        let (ds, f) = (self.dims.state_dims, self.dims.action_dims);
        let d = ds + f;
        let graph = EdgeIndex::new(b, n, Some(&input.mask));
        let cols = b * n;
        let enc = input.encoder.as_ref().unwrap_or(&input.context);
        let te = enc.state.shape.frames;
        let present = |col: usize| input.mask[col];
        let mut enc_x = Mat::<T>::zeros(te * d, cols);
        for col in 0..cols {
            if !present(col) {
                continue;
            }
            let (bi, ni) = (col / n, col % n);
            let c = enc_x.col_as_slice_mut(col);
            for t in 0..te {
                let st = enc.state.at(bi, t, ni);
                let ac = enc.actions.at(bi, t);
                for k in 0..ds {
                    c[t * d + k] = T::from_f64(st[k] as f64);
                }
                for k in 0..f {
                    c[t * d + ds + k] = T::from_f64(ac[k] as f64);
                }
            }
        }
        let frame = |block: &smg_data::FrameBlock, t: usize| {
            let mut m = Mat::<T>::zeros(d, cols);
            for col in 0..cols {
                if !present(col) {
                    continue;
                }
                let (bi, ni) = (col / n, col % n);
                let st = block.state.at(bi, t, ni);
                let ac = block.actions.at(bi, t);
                let c = m.col_as_slice_mut(col);
                for k in 0..ds {
                    c[k] = T::from_f64(st[k] as f64);
                }
                for k in 0..f {
                    c[ds + k] = T::from_f64(ac[k] as f64);
                }
            }
            m
        };
        let ctx: Vec<Mat<T>> = (0..input.context_len())
            .map(|t| frame(&input.context, t))
            .collect();
        let step_actions: Vec<Mat<T>> = (0..input.horizon())
            .map(|h| {
                Mat::from_fn(f, cols, |k, col| {
                    if present(col) {
                        T::from_f64(input.step_actions.at(col / n, h)[k] as f64)
                    } else {
                        T::ZERO
                    }
                })
            })
            .collect();
        let targets = match target {
            None => Vec::new(),
            Some(tg) => {
                let expect = input.prediction_shape();
                if tg.shape != expect {
                    return Err(ModelError::Shape {
                        field: "target",
                        expected: format!("{expect:?}"),
                        found: format!("{:?}", tg.shape),
                    });
                }
                (0..input.horizon())
                    .map(|h| {
                        Mat::from_fn(ds, cols, |k, col| {
                            if present(col) {
                                T::from_f64(tg.at(col / n, h, col % n)[k] as f64)
                            } else {
                                T::ZERO
                            }
                        })
                    })
                    .collect()
            }
        };
        // Ground-truth edges are read by the supervised variants only: an unsupervised model
        // ignores them (the contract), whatever types they hold.
        let edges = match self.config.supervision {
            Supervision::Unsupervised => None,
            Supervision::Supervised | Supervision::EncoderOnly => input.edges.as_ref(),
        };
        let labels = match edges {
            None => None,
            Some(e) => {
                let ne = num_edges(n);
                let mut l = Vec::with_capacity(b * ne);
                for bi in 0..b {
                    for k in 0..ne {
                        let (i, j) = crate::graph::endpoints(n, k);
                        let t = e[bi * n * n + i * n + j] as usize;
                        let t = if self.config.edge_types == 2 {
                            (t != 0) as usize
                        } else {
                            t
                        };
                        if t >= self.config.edge_types {
                            return Err(unsupported(
                                self.config.name(),
                                format!(
                                    "ground-truth edge ({i}, {j}) of batch item {bi} has type {t}, the model has {} types",
                                    self.config.edge_types
                                ),
                            ));
                        }
                        l.push(t);
                    }
                }
                Some(l)
            }
        };
        let enc_groups = encoder_groups(&enc_x, &input.mask, b, n);
        Ok(Prepared {
            graph,
            enc_x,
            ctx,
            step_actions,
            targets,
            labels,
            enc_groups,
        })
    }
}

/// Losses of one forward pass (values for logging; `total` is on the tape).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Losses {
    pub total: Var,
    pub nll: f64,
    pub ce: f64,
}

/// A `1 × cols` row constant from a mask.
fn mask_row<T: Scalar>(s: &mut Session<T>, m: &[bool]) -> Var {
    s.tape
        .constant_fn(1, m.len(), |_, j| if m[j] { T::ONE } else { T::ZERO })
}

/// One-hot `K × E` constant of labels.
fn one_hot<T: Scalar>(s: &mut Session<T>, labels: &[usize], k: usize) -> Var {
    s.tape.constant_fn(k, labels.len(), |i, j| {
        if labels[j] == i { T::ONE } else { T::ZERO }
    })
}

impl Nri {
    /// Encoder logits `K × B·E`: once per distinct encoder input when items share one (see
    /// [`EncoderGroups`]).
    pub(crate) fn logits<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        b: &Prepared<T>,
    ) -> Var {
        if let Some(g) = &b.enc_groups
            && (!s.training() || (g.uniform && self.config.encoder_dropout_p() == 0.0))
        {
            let x = s.tape.constant_from(&g.enc_x);
            let lg = self.encoder.forward(s, p, x, &g.graph);
            return s.tape.gather_cols(lg, &g.edge_cols);
        }
        let x = s.tape.constant_from(&b.enc_x);
        self.encoder.forward(s, p, x, &b.graph)
    }

    /// Gumbel-softmax sample of the edge types (training), `K × B·E`.
    fn gumbel<T: Scalar>(&self, s: &mut Session<T>, logits: Var) -> Var {
        let (k, e) = s.tape.shape(logits);
        let eps = 1e-10f64;
        let g = s.random_constant(k, e, |u| T::from_f64(-(eps - (u + eps).ln()).ln()));
        let y = s.tape.add(logits, g);
        let y = s.tape.scale(y, T::from_f64(1.0 / self.config.tau));
        let soft = s.tape.softmax(y);
        if self.config.hard {
            let h = argmax_one_hot(s, soft);
            s.tape.straight_through(h, soft)
        } else {
            soft
        }
    }

    /// Per-type edge weights for the decoder (`1 × B·E` each), zero on absent edges.
    fn edge_weights<T: Scalar>(&self, s: &mut Session<T>, z: Var, g: &EdgeIndex) -> Vec<Var> {
        let m = if g.all_present {
            None
        } else {
            Some(mask_row(s, &g.edge_mask))
        };
        (0..self.config.edge_types)
            .map(|k| {
                let zk = s.tape.slice_rows(z, k, 1);
                match m {
                    Some(m) => s.tape.mul(zk, m),
                    None => zk,
                }
            })
            .collect()
    }

    /// The decoder's graph: in training a Gumbel sample (unsupervised) or the ground truth
    /// (supervised); in evaluation the ground truth if given and supervised, otherwise the
    /// one-hot argmax of the logits.
    fn decoder_graph<T: Scalar>(
        &self,
        s: &mut Session<T>,
        logits: Option<Var>,
        b: &Prepared<T>,
    ) -> Result<Var, ModelError> {
        let k = self.config.edge_types;
        if self.config.supervision == Supervision::Supervised
            && let Some(l) = &b.labels
        {
            return Ok(one_hot(s, l, k));
        }
        let logits = logits.ok_or_else(|| {
            unsupported(self.config.name(), "no logits for the decoder graph".into())
        })?;
        if s.training() && self.config.supervision == Supervision::Unsupervised {
            Ok(self.gumbel(s, logits))
        } else {
            Ok(argmax_one_hot(s, logits))
        }
    }

    /// Runs the decoder: burn-in over the context, then `H` roll-out steps. Returns the
    /// teacher-forced burn-in predictions (frames 1..C of the context) and the roll-out.
    fn decode<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        b: &Prepared<T>,
        z: Var,
    ) -> (Vec<Var>, Vec<Var>) {
        let Some(dec) = &self.decoder else {
            return (Vec::new(), Vec::new());
        };
        let ds = self.dims.state_dims;
        let f = self.dims.action_dims;
        let zs = self.edge_weights(s, z, &b.graph);
        let types = self.config.message_types();
        let attach = |s: &mut Session<T>, state: Var, h: usize| -> Var {
            if f == 0 {
                state
            } else {
                let a = s.tape.constant_from(&b.step_actions[h]);
                s.tape.concat_rows(&[state, a])
            }
        };
        let c = b.ctx.len();
        let horizon = b.step_actions.len();
        let mut burn = Vec::new();
        let mut roll = Vec::with_capacity(horizon);
        match dec {
            Decoder::Mlp(m) => {
                // Markovian: only the last context frame's state matters; every step, the
                // first too, takes its action from step_actions (the ForwardModel contract:
                // step h is driven by step_actions[h], the first of which repeats the last
                // context action — read from step_actions all the same, as the baselines do,
                // so that a caller's step_actions[0] is never silently replaced).
                let x0 = s.tape.constant_from(&b.ctx[c - 1]);
                let mut state = s.tape.slice_rows(x0, 0, ds);
                for h in 0..horizon {
                    let x = attach(s, state, h);
                    state = m.step(s, p, x, state, &zs, types.clone(), &b.graph);
                    roll.push(state);
                }
            }
            Decoder::Rnn(r) => {
                let norm_types = types.len();
                let agg_div = match self.config.agg_norm {
                    AggNorm::FeatureDim => self.dims.node_input(),
                    AggNorm::NMinus1 => b.graph.nodes - 1,
                };
                // The initial hidden state is zero (`None`: its messages are the same on
                // every edge and computed once).
                let mut hid: Option<Var> = None;
                let mut state = None;
                for t in 0..c + horizon - 1 {
                    let (x, st) = if t + 1 < c {
                        // Ground truth of context frame t with its own action (burn-in).
                        let x = s.tape.constant_from(&b.ctx[t]);
                        (x, s.tape.slice_rows(x, 0, ds))
                    } else if t + 1 == c {
                        // The last context frame steps to the first prediction: its state
                        // with step_actions[0] (as in the MLP decoder above).
                        let x = s.tape.constant_from(&b.ctx[t]);
                        let st = s.tape.slice_rows(x, 0, ds);
                        (attach(s, st, 0), st)
                    } else {
                        let st = state.unwrap_or_else(|| unreachable!("state set after burn-in"));
                        (attach(s, st, t + 1 - c), st)
                    };
                    let (next, h2) = r.step(
                        s,
                        p,
                        x,
                        st,
                        hid,
                        &zs,
                        types.clone(),
                        norm_types,
                        agg_div,
                        &b.graph,
                    );
                    hid = Some(h2);
                    state = Some(next);
                    if t + 1 < c {
                        burn.push(next);
                    } else {
                        roll.push(next);
                    }
                }
            }
        }
        (burn, roll)
    }

    /// The training/validation loss of a prepared batch.
    pub(crate) fn loss<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        b: &Prepared<T>,
    ) -> Result<Losses, ModelError> {
        let g = &b.graph;
        let n_nodes = g.present_nodes().max(1);
        // Every variant trains the encoder (KL or cross-entropy), so the logits are needed.
        let logits = Some(self.logits(s, p, b));
        let mut terms: Vec<Var> = Vec::new();
        let (mut nll_v, mut ce_v) = (0.0, 0.0);

        // Encoder term.
        match self.config.supervision {
            Supervision::Unsupervised => {
                if let Some(lg) = logits {
                    let kl = self.kl(s, lg, g, n_nodes);
                    terms.push(kl);
                }
            }
            Supervision::Supervised | Supervision::EncoderOnly => {
                let labels = b.labels.as_ref().ok_or_else(|| {
                    unsupported(
                        self.config.name(),
                        "supervised training needs ground-truth edges in the input".into(),
                    )
                })?;
                if let Some(lg) = logits {
                    let ce = self.cross_entropy(s, lg, labels, g);
                    ce_v = s.tape.scalar(ce).to_f64();
                    terms.push(ce);
                }
            }
        }

        // Decoder term.
        if self.decoder.is_some() {
            let z = self.decoder_graph(s, logits, b)?;
            let (burn, roll) = self.decode(s, p, b, z);
            let row = if g.all_present {
                None
            } else {
                Some(mask_row(s, &g.node_mask))
            };
            let mut sq: Option<Var> = None;
            let mut add_err = |s: &mut Session<T>, pred: Var, target: Var| {
                let d = s.tape.sub(pred, target);
                let d = match row {
                    Some(r) => s.tape.mul_row(d, r),
                    None => d,
                };
                let d2 = s.tape.square(d);
                let e = s.tape.sum(d2);
                sq = Some(match sq {
                    None => e,
                    Some(a) => s.tape.add(a, e),
                });
            };
            let ds = self.dims.state_dims;
            for (t, &pred) in burn.iter().enumerate() {
                let x = s.tape.constant_from(&b.ctx[t + 1]);
                let target = s.tape.slice_rows(x, 0, ds);
                add_err(s, pred, target);
            }
            for (h, &pred) in roll.iter().enumerate() {
                let target = s.tape.constant_from(&b.targets[h]);
                add_err(s, pred, target);
            }
            if let Some(e) = sq {
                let nll = s.tape.scale(
                    e,
                    T::from_f64(1.0 / (2.0 * self.config.variance * n_nodes as f64)),
                );
                nll_v = s.tape.scalar(nll).to_f64();
                terms.push(nll);
            }
        }
        let mut total = terms
            .first()
            .copied()
            .ok_or_else(|| unsupported(self.config.name(), "nothing to train".into()))?;
        for &t in &terms[1..] {
            total = s.tape.add(total, t);
        }
        Ok(Losses {
            total,
            nll: nll_v,
            ce: ce_v,
        })
    }

    /// `Σ p·(log(p + 1e−16) − log prior) / (present nodes)` over present edges.
    fn kl<T: Scalar>(&self, s: &mut Session<T>, logits: Var, g: &EdgeIndex, n: usize) -> Var {
        let k = self.config.edge_types;
        let probs = s.tape.softmax(logits);
        let pe = s.tape.shift(probs, T::from_f64(1e-16));
        let lp = s.tape.log(pe);
        let lp = match &self.config.prior {
            Some(prior) => {
                let lpr = s.tape.constant_fn(k, 1, |i, _| T::from_f64(-prior[i].ln()));
                s.tape.add_col(lp, lpr)
            }
            None => lp,
        };
        let t = s.tape.mul(probs, lp);
        let t = if g.all_present {
            t
        } else {
            let m = mask_row(s, &g.edge_mask);
            s.tape.mul_row(t, m)
        };
        let sum = s.tape.sum(t);
        s.tape.scale(sum, T::ONE / T::from_usize(n))
    }

    /// Mean cross-entropy of the logits against ground-truth types over present edges.
    fn cross_entropy<T: Scalar>(
        &self,
        s: &mut Session<T>,
        logits: Var,
        labels: &[usize],
        g: &EdgeIndex,
    ) -> Var {
        let k = self.config.edge_types;
        let ls = s.tape.log_softmax(logits);
        let em = &g.edge_mask;
        let sel = s.tape.constant_fn(k, labels.len(), |i, j| {
            if em[j] && labels[j] == i {
                T::ONE
            } else {
                T::ZERO
            }
        });
        let t = s.tape.mul(ls, sel);
        let sum = s.tape.sum(t);
        let count = g.present_edges.len().max(1);
        s.tape.scale(sum, -T::ONE / T::from_usize(count))
    }

    /// Edge-type probabilities (softmax of the encoder logits) for every edge of the batch,
    /// `[B, E, K]` in NRI edge order; an edge from or to an absent node (`input.mask`) has
    /// probability 0 for every type (it does not exist; its softmax would look like a real
    /// edge's), so [`EdgeProbs::argmax`] gives it type 0.
    ///
    /// The encoder reads `input.encoder` when it is set, else the context; either must have
    /// exactly `dims.encoder_frames` frames (the window it was trained on: 50 frames for the
    /// thesis' models, not the decoder's short context).
    ///
    /// # Errors
    /// [`ModelError::Unsupported`] for an input of other state or action dimensions, units,
    /// encoder frames, or fewer than 2 nodes, and for a model whose `config` or `dims` were
    /// changed after it was built; the input's own checks (`ForecastInput::validate`).
    pub fn infer_graph(&self, input: &ForecastInput) -> Result<EdgeProbs, ModelError> {
        let b = self.prepare::<f32>(input, None)?;
        let mut s = Session::<f32>::new();
        s.begin(Mode::Eval, 0);
        let lg = self.logits(&mut s, &self.store, &b);
        let pr = s.tape.softmax(lg);
        let m = s.tape.value(pr);
        let (k, e) = (m.nrows(), m.ncols());
        let mut probs = Vec::with_capacity(k * e);
        for j in 0..e {
            if b.graph.edge_mask.get(j).copied().unwrap_or(true) {
                probs.extend_from_slice(m.col_as_slice(j));
            } else {
                probs.extend(std::iter::repeat_n(0.0, k));
            }
        }
        Ok(EdgeProbs {
            batch: input.batch(),
            nodes: input.nodes(),
            types: k,
            probs,
        })
    }

    /// Saves the model to a directory: `model.json` (configuration and dimensions) and
    /// `weights.smgckpt` (a checkpoint), both written atomically.
    ///
    /// # Errors
    /// [`GnnError`] naming the file that could not be created or written.
    pub fn save(&self, dir: &Path) -> Result<(), GnnError> {
        std::fs::create_dir_all(dir).map_err(|e| GnnError::File {
            path: dir.to_path_buf(),
            message: e.to_string(),
        })?;
        let meta = ModelFile {
            format: MODEL_FORMAT.to_string(),
            config: self.config.clone(),
            dims: self.dims,
            units: self.units,
        };
        let json = serde_json::to_vec_pretty(&meta).map_err(|e| GnnError::File {
            path: dir.join("model.json"),
            message: e.to_string(),
        })?;
        smg_nn::write_atomic(&dir.join("model.json"), &json)?;
        Checkpoint::of_store(&self.store, 0, None)
            .save(&dir.join("weights.smgckpt"), self.arch_hash())?;
        Ok(())
    }

    /// Loads a model saved by [`Nri::save`], checking that the weights fit its configuration.
    ///
    /// # Errors
    /// [`GnnError`] naming the file: missing or unreadable, not JSON of a model description
    /// (or one with invalid sizes), or a checkpoint that is damaged or of another
    /// architecture.
    pub fn load(dir: &Path) -> Result<Self, GnnError> {
        let path = dir.join("model.json");
        let bytes = std::fs::read(&path).map_err(|e| GnnError::File {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let meta: ModelFile = serde_json::from_slice(&bytes).map_err(|e| GnnError::File {
            path: path.clone(),
            message: format!("not an smg-gnn model description: {e}"),
        })?;
        if meta.format != MODEL_FORMAT {
            return Err(GnnError::File {
                path,
                message: format!("format `{}`, expected `{MODEL_FORMAT}`", meta.format),
            });
        }
        let mut model = Nri::new(meta.config, meta.dims)?;
        model.units = meta.units;
        let wpath = dir.join("weights.smgckpt");
        let ck = Checkpoint::load(&wpath, model.arch_hash())?;
        checkpoint::restore(&mut model.store, &ck.tensors, &wpath)?;
        Ok(model)
    }

    /// Predicts with the model's own parameters (see [`ForwardModel::predict`]).
    fn predict_impl(&self, input: &ForecastInput) -> Result<StateTensor, ModelError> {
        let name = self.config.name();
        if self.decoder.is_none() {
            return Err(unsupported(
                name,
                "an encoder-only model does not predict".into(),
            ));
        }
        if input.batch() == 0 {
            self.check_input(input)?;
            return Ok(StateTensor::zeros(input.prediction_shape()));
        }
        let b = self.prepare::<f32>(input, None)?;
        let mut s = Session::<f32>::new();
        s.begin(Mode::Eval, 0);
        let logits = if self.config.supervision == Supervision::Supervised && b.labels.is_some() {
            None
        } else {
            Some(self.logits(&mut s, &self.store, &b))
        };
        let z = self.decoder_graph(&mut s, logits, &b)?;
        let (_, roll) = self.decode(&mut s, &self.store, &b, z);
        let shape: StateShape = input.prediction_shape();
        let mut out = StateTensor::zeros(shape);
        let n = input.nodes();
        for (h, &v) in roll.iter().enumerate() {
            let m = s.tape.value(v);
            for col in 0..m.ncols() {
                let (bi, ni) = (col / n, col % n);
                let src = m.col_as_slice(col);
                let dst = out.at_mut(bi, h, ni);
                for (d, &x) in dst.iter_mut().zip(src) {
                    *d = if input.mask[col] { x } else { 0.0 };
                }
                if input.mask[col] && src.iter().any(|x| !x.is_finite()) {
                    return Err(ModelError::NonFinite {
                        model: name.to_string(),
                        batch_item: bi,
                        step: h,
                        node: ni,
                    });
                }
            }
        }
        Ok(out)
    }
}

const MODEL_FORMAT: &str = "smg-gnn/nri/1";

#[derive(Serialize, Deserialize)]
struct ModelFile {
    format: String,
    config: NriConfig,
    dims: NriDims,
    /// Absent in files written before the units were kept.
    #[serde(default)]
    units: Option<Units>,
}

/// One-hot constant of the column-wise argmax of `v`.
fn argmax_one_hot<T: Scalar>(s: &mut Session<T>, v: Var) -> Var {
    let m = s.tape.value(v);
    let k = m.nrows();
    let best: Vec<usize> = (0..m.ncols())
        .map(|j| {
            let c = m.col_as_slice(j);
            let mut b = 0;
            for i in 1..k {
                if c[i] > c[b] {
                    b = i;
                }
            }
            b
        })
        .collect();
    s.tape.constant_fn(
        k,
        best.len(),
        |i, j| if best[j] == i { T::ONE } else { T::ZERO },
    )
}

impl ForwardModel for Nri {
    fn name(&self) -> &str {
        self.config.name()
    }

    fn num_params(&self) -> usize {
        self.store.num_params()
    }

    fn predict(&self, input: &ForecastInput) -> Result<StateTensor, ModelError> {
        self.predict_impl(input)
    }
}

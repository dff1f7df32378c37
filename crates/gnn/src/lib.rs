//! # smg-gnn — the Sensorimotor Graph
//!
//! A faithful, action-conditioned implementation of Neural Relational Inference (Kipf et al.,
//! 2018) as adapted by the SMG thesis: an MLP encoder infers a distribution over edge types for
//! every directed pair of nodes, Gumbel-softmax samples (or the ground truth) give the graph,
//! and an MLP (Markovian) or GRU decoder passes messages along it to predict every node's next
//! state from its current state and the known actions.
//!
//! * Graph bookkeeping follows NRI and PyG: edge `(i, j)`, `i ≠ j`, in row-major order has
//!   receiver `i` and sender `j` ([`EdgeIndex`]); absent nodes (masks) send and receive
//!   nothing and are left out of BatchNorm statistics and the loss.
//! * Node inputs are the state plus the `F` actions of the frame (`D = Ds + F`); decoders
//!   predict the state only and re-attach the known action of the frame they step from.
//! * Variants: unsupervised (NLL + KL), supervised (decoder on the ground-truth graph, encoder
//!   trained with cross-entropy), encoder-only; `2 ≤ K ≤ 8` edge types ([`MAX_EDGE_TYPES`]);
//!   `skip_first`; factor graph or not; reference or dNRI message normalisation.
//! * [`Nri`] implements [`smg_data::ForwardModel`]; [`Nri::infer_graph`] returns edge-type
//!   probabilities; [`fit`] trains on data sets through smg-nn's resumable training loop.
//!
//! ## Example
//!
//! ```
//! use smg_gnn::{DecoderKind, Nri, NriConfig, NriDims};
//!
//! // The encoder of the NRI paper's springs model: 49 frames × 4 dims, hidden 256, K = 2.
//! // (Trained unsupervised on springs, NRI needs `skip_first: true` — type 0 as "no edge" —
//! // as `smg check springs` sets; the parameter count is the same either way.)
//! let cfg = NriConfig { decoder: DecoderKind::Mlp, ..NriConfig::default() };
//! let dims = NriDims { state_dims: 4, action_dims: 0, encoder_frames: 49 };
//! let model = Nri::new(cfg, dims)?;
//! assert_eq!(model.encoder_params(), 710_146);
//! # Ok::<(), smg_gnn::GnnError>(())
//! ```
//!
//! Inferring a graph and predicting with a (here untrained) action-conditioned model: one
//! sample of 3 nodes with 3 state dims and 1 action, a 4-frame encoder window, a 2-frame
//! context and 3 steps ahead. [`fit`] trains one on data sets; `examples/infer_graph.rs`
//! does so on simulated soft-hand data.
//!
//! ```
//! use smg_data::{
//!     ActionShape, ActionTensor, ForecastInput, ForwardModel, FrameBlock, StateShape,
//!     StateTensor, Units,
//! };
//! use smg_gnn::{Nri, NriConfig, NriDims};
//!
//! let (n, ds, f) = (3, 3, 1);
//! let dims = NriDims { state_dims: ds, action_dims: f, encoder_frames: 4 };
//! let cfg = NriConfig { encoder_hidden: 16, decoder_hidden: 16, ..NriConfig::default() };
//! let model = Nri::new(cfg, dims)?;
//! let block = |frames: usize| -> Result<FrameBlock, Box<dyn std::error::Error>> {
//!     let shape = StateShape { batch: 1, frames, nodes: n, dims: ds };
//!     let state = (0..shape.len()).map(|i| (i as f32 * 0.1).sin()).collect();
//!     let actions = ActionShape { batch: 1, frames, dims: f };
//!     Ok(FrameBlock {
//!         state: StateTensor::new(shape, state)?,
//!         actions: ActionTensor::new(actions, vec![0.5; frames * f])?,
//!     })
//! };
//! let input = ForecastInput {
//!     context: block(2)?,
//!     // the actions of the frames each step starts from: the last context frame's first
//!     step_actions: ActionTensor::new(ActionShape { batch: 1, frames: 3, dims: f }, vec![0.5; 3])?,
//!     mask: vec![true; n],
//!     encoder: Some(block(4)?),
//!     edges: None,
//!     units: Units::Normalised,
//! };
//! let graph = model.infer_graph(&input)?; // [B, E, K] edge-type probabilities
//! assert_eq!((graph.batch, graph.nodes, graph.types), (1, 3, 2));
//! assert_eq!(graph.argmax().len(), n * (n - 1));
//! let states = model.predict(&input)?; // [B, H, N, Ds]
//! assert_eq!(states.shape.frames, 3);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod bench;
mod config;
mod error;
mod graph;
mod layers;
mod model;
pub mod springs;
mod train;

pub use config::{AggNorm, DecoderKind, MAX_EDGE_TYPES, NriConfig, Supervision};
pub use error::GnnError;
pub use graph::{EdgeIndex, edge_endpoints, num_edges};
pub use layers::{MlpDecoder, MlpEncoder, RnnDecoder};
pub use model::{Decoder, EdgeProbs, Nri, NriDims};
pub use train::{EpochObserver, NriTrainConfig, fit, fit_with};

/// Turns undirected 0/1 ground-truth edges into the thesis' three edge types for `K = 3`:
/// `0` no edge, `1` edge toward the tip, `2` edge toward the base. An edge (receiver `i`,
/// sender `j`) points toward the tip when the receiver's coordinate `dim` at frame `frame` is
/// lower than the sender's — for the soft hand, whose fingers hang along −y, `dim = 1`.
///
/// # Errors
/// If the data set has no edges, `dim` or `frame` is out of range.
pub fn directed_edge_types(
    ds: &smg_data::Dataset,
    dim: usize,
    frame: usize,
) -> Result<smg_data::Dataset, GnnError> {
    let d = ds.dims();
    if dim >= d.state_dims || frame >= d.frames {
        return Err(GnnError::Data(format!(
            "directed_edge_types: dim {dim} / frame {frame} out of range ({} dims, {} frames)",
            d.state_dims, d.frames
        )));
    }
    let edges = ds
        .edges()
        .ok_or_else(|| GnnError::Data("directed_edge_types: the data set has no edges".into()))?;
    let n = d.nodes;
    let mut out = edges.to_vec();
    for s in 0..d.samples {
        for i in 0..n {
            for j in 0..n {
                let k = s * n * n + i * n + j;
                if edges[k] != 0 {
                    let yi = ds.state_at(s, frame, i)[dim];
                    let yj = ds.state_at(s, frame, j)[dim];
                    out[k] = if yi < yj { 1 } else { 2 };
                }
            }
        }
    }
    let mut parts = ds.clone().into_parts();
    parts.edges = Some(out);
    Ok(smg_data::Dataset::from_parts(parts)?)
}

/// Hooks for gradient checks of the whole model in `f64` (used by this crate's tests; stable
/// enough for downstream checks of modified models).
pub mod testing {
    use smg_autodiff::Var;
    use smg_data::{ForecastInput, StateTensor};
    use smg_nn::{ParamStore, Session};

    use crate::model::{Nri, Prepared};

    /// A batch converted to `f64` tape inputs.
    pub struct PreparedBatch(Prepared<f64>);

    /// Converts `input` and its `target` for [`loss`].
    ///
    /// # Panics
    /// If the input does not fit the model (tests construct valid inputs).
    pub fn prepare(model: &Nri, input: &ForecastInput, target: &StateTensor) -> PreparedBatch {
        match model.prepare::<f64>(input, Some(target)) {
            Ok(p) => PreparedBatch(p),
            Err(e) => panic!("smg-gnn testing::prepare: {e}"),
        }
    }

    /// The encoder groups of `batch` (items sharing their encoder input): the number of
    /// distinct inputs and whether each occurs equally often; `None` if all are distinct.
    pub fn encoder_groups(batch: &PreparedBatch) -> Option<(usize, bool)> {
        batch
            .0
            .enc_groups
            .as_ref()
            .map(|g| (g.distinct(), g.uniform))
    }

    /// Forgets the encoder groups of `batch`, so that every item is encoded on its own.
    pub fn drop_encoder_groups(batch: &mut PreparedBatch) {
        batch.0.enc_groups = None;
    }

    /// The model's training loss on `batch` with the parameters `p` (e.g. `model.store.cast()`).
    ///
    /// # Panics
    /// If the loss cannot be formed (e.g. supervised without edges).
    pub fn loss(
        model: &Nri,
        s: &mut Session<f64>,
        p: &ParamStore<f64>,
        batch: &PreparedBatch,
    ) -> Var {
        match model.loss(s, p, &batch.0) {
            Ok(l) => l.total,
            Err(e) => panic!("smg-gnn testing::loss: {e}"),
        }
    }
}

//! The [`ForwardModel`] contract and the tensors it exchanges.
//!
//! Every forward model (linear/MLP/LSTM baselines, NRI) implements [`ForwardModel`]; experiments
//! and metrics only see this trait. A model receives a [`ForecastInput`] — a batch of B context
//! windows plus the known actions of the steps to predict — and returns the predicted states
//! `[B, H, N, Ds]`.
//!
//! ## Frame and action alignment (exact)
//!
//! For a window starting at frame `s` with `C` context frames and horizon `H`:
//!
//! | tensor | shape | holds frames |
//! |---|---|---|
//! | `context.state` | `[B, C, N, Ds]` | `s, …, s+C−1` (ground truth) |
//! | `context.actions` | `[B, C, F]` | actions of frames `s, …, s+C−1` |
//! | `step_actions` | `[B, H, F]` | actions of frames `s+C−1, …, s+C+H−2` |
//! | prediction / target | `[B, H, N, Ds]` | frames `s+C, …, s+C+H−1` |
//!
//! The action of frame t drives the step t → t+1. So prediction step `h` (frame `s+C+h`) is
//! computed from the state of the previous frame (the last context frame for `h = 0`, the
//! model's own prediction `h−1` otherwise) and **`step_actions[h]`**, the action of frame
//! `s+C+h−1`. `step_actions[0]` equals the last context action; it is repeated so that a
//! roll-out loop never has to reach back into the context (the off-by-one of the original SMG
//! code, which paired the prediction of frame t+1 with the action of frame t−1, cannot occur).
//! Models must not use any other future information.

use crate::dataset::Units;
use crate::window::ForecastWindow;

/// Shape of a state tensor `[batch, frames, nodes, dims]` (row-major).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StateShape {
    /// B.
    pub batch: usize,
    /// Frames (C for a context, H for a prediction).
    pub frames: usize,
    /// N.
    pub nodes: usize,
    /// Ds.
    pub dims: usize,
}

impl StateShape {
    /// Number of values, `B·frames·N·Ds` (see [`StateShape::checked_len`] for a shape that
    /// came from a caller).
    pub fn len(&self) -> usize {
        self.batch * self.frames * self.nodes * self.dims
    }
    /// Number of values, `None` if the product overflows.
    pub fn checked_len(&self) -> Option<usize> {
        self.batch
            .checked_mul(self.frames)?
            .checked_mul(self.nodes)?
            .checked_mul(self.dims)
    }
    /// Whether the tensor holds no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Flat index of `[b, t, n, 0]`.
    pub fn offset(&self, b: usize, t: usize, n: usize) -> usize {
        ((b * self.frames + t) * self.nodes + n) * self.dims
    }
}

/// Shape of an action tensor `[batch, frames, dims]` (row-major).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ActionShape {
    /// B.
    pub batch: usize,
    /// Frames.
    pub frames: usize,
    /// F (0: no actions).
    pub dims: usize,
}

impl ActionShape {
    /// Number of values, `B·frames·F`.
    pub fn len(&self) -> usize {
        self.batch * self.frames * self.dims
    }
    /// Number of values, `None` if the product overflows.
    pub fn checked_len(&self) -> Option<usize> {
        self.batch.checked_mul(self.frames)?.checked_mul(self.dims)
    }
    /// Whether the tensor holds no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Flat index of `[b, t, 0]`.
    pub fn offset(&self, b: usize, t: usize) -> usize {
        (b * self.frames + t) * self.dims
    }
}

/// States `[B, T, N, Ds]` as a flat row-major `Vec<f32>`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StateTensor {
    /// The shape.
    pub shape: StateShape,
    /// The values, `shape.len()` of them.
    pub data: Vec<f32>,
}

impl StateTensor {
    /// A tensor; fails if `data.len()` is not the shape's number of values (or that
    /// overflows).
    pub fn new(shape: StateShape, data: Vec<f32>) -> Result<Self, ModelError> {
        // (checked: a shape whose product wraps matched a short buffer)
        if shape.checked_len() != Some(data.len()) {
            return Err(ModelError::Shape {
                field: "state tensor",
                expected: match shape.checked_len() {
                    Some(n) => format!("{shape:?} = {n} values"),
                    None => format!("{shape:?}, a shape whose number of values fits in 64 bits"),
                },
                found: format!("{} values", data.len()),
            });
        }
        Ok(Self { shape, data })
    }
    /// All zeros.
    pub fn zeros(shape: StateShape) -> Self {
        Self {
            shape,
            data: vec![0.0; shape.len()],
        }
    }
    /// The `Ds` values of node `n` at frame `t` of batch item `b`.
    pub fn at(&self, b: usize, t: usize, n: usize) -> &[f32] {
        let i = self.shape.offset(b, t, n);
        &self.data[i..i + self.shape.dims]
    }
    /// Mutable access to the `Ds` values of node `n` at frame `t` of batch item `b`.
    pub fn at_mut(&mut self, b: usize, t: usize, n: usize) -> &mut [f32] {
        let i = self.shape.offset(b, t, n);
        let d = self.shape.dims;
        &mut self.data[i..i + d]
    }
    /// All nodes of frame `t` of batch item `b`, `[N, Ds]`.
    pub fn frame(&self, b: usize, t: usize) -> &[f32] {
        let i = self.shape.offset(b, t, 0);
        &self.data[i..i + self.shape.nodes * self.shape.dims]
    }
}

/// Actions `[B, T, F]` as a flat row-major `Vec<f32>`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ActionTensor {
    /// The shape.
    pub shape: ActionShape,
    /// The values, `shape.len()` of them.
    pub data: Vec<f32>,
}

impl ActionTensor {
    /// A tensor; fails if `data.len()` is not the shape's number of values (or that
    /// overflows).
    pub fn new(shape: ActionShape, data: Vec<f32>) -> Result<Self, ModelError> {
        // (checked: a shape whose product wraps matched a short buffer)
        if shape.checked_len() != Some(data.len()) {
            return Err(ModelError::Shape {
                field: "action tensor",
                expected: match shape.checked_len() {
                    Some(n) => format!("{shape:?} = {n} values"),
                    None => format!("{shape:?}, a shape whose number of values fits in 64 bits"),
                },
                found: format!("{} values", data.len()),
            });
        }
        Ok(Self { shape, data })
    }
    /// The `F` values of frame `t` of batch item `b`.
    pub fn at(&self, b: usize, t: usize) -> &[f32] {
        let i = self.shape.offset(b, t);
        &self.data[i..i + self.shape.dims]
    }
}

/// A block of consecutive frames: states `[B, T, N, Ds]` and their actions `[B, T, F]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameBlock {
    /// States of the frames.
    pub state: StateTensor,
    /// Actions of the same frames (the action of frame t drives t → t+1).
    pub actions: ActionTensor,
}

/// What a [`ForwardModel`] sees: B context windows and the known actions of the steps to
/// predict. See the [module documentation](self) for the exact frame alignment.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ForecastInput {
    /// Ground-truth context frames `s … s+C−1`: states `[B, C, N, Ds]`, actions `[B, C, F]`.
    /// Models use as many trailing frames as they need (e.g. the MLP baseline the last 5, a
    /// decoder its burn-in); a graph-inferring model without an `encoder` block uses all of them.
    pub context: FrameBlock,
    /// `[B, H, F]`: `step_actions[h]` drives prediction step h, i.e. it is the action of frame
    /// `s+C+h−1` (so `step_actions[0]` repeats the last context action).
    pub step_actions: ActionTensor,
    /// Node mask `[B, N]`, `true` = present. Absent nodes hold zeros and must not influence
    /// present ones; their predictions are ignored by metrics.
    pub mask: Vec<bool>,
    /// Optional frames for graph inference (the NRI encoder window), `[B, E, N, Ds]` /
    /// `[B, E, F]`, when the evaluation protocol defines one separate from the context.
    pub encoder: Option<FrameBlock>,
    /// Ground-truth edges `[B, N, N]` (NRI convention, `edges[b][i][j]`: receiver i, sender j),
    /// for supervised variants that decode on the true graph; other models must ignore it.
    pub edges: Option<Vec<u8>>,
    /// Units of all values (models are trained in [`Units::Normalised`]).
    pub units: Units,
}

impl ForecastInput {
    /// B.
    pub fn batch(&self) -> usize {
        self.context.state.shape.batch
    }
    /// C, the number of context frames.
    pub fn context_len(&self) -> usize {
        self.context.state.shape.frames
    }
    /// H, the number of frames to predict.
    pub fn horizon(&self) -> usize {
        self.step_actions.shape.frames
    }
    /// N.
    pub fn nodes(&self) -> usize {
        self.context.state.shape.nodes
    }
    /// Ds.
    pub fn state_dims(&self) -> usize {
        self.context.state.shape.dims
    }
    /// F.
    pub fn action_dims(&self) -> usize {
        self.context.actions.shape.dims
    }
    /// The shape a prediction must have, `[B, H, N, Ds]`.
    pub fn prediction_shape(&self) -> StateShape {
        StateShape {
            batch: self.batch(),
            frames: self.horizon(),
            nodes: self.nodes(),
            dims: self.state_dims(),
        }
    }
    /// Whether node `n` of batch item `b` is present.
    pub fn is_present(&self, b: usize, n: usize) -> bool {
        self.mask[b * self.nodes() + n]
    }

    /// Checks that all parts have consistent shapes (models call this first).
    pub fn validate(&self) -> Result<(), ModelError> {
        let s = self.context.state.shape;
        let a = self.context.actions.shape;
        let p = self.step_actions.shape;
        let shape_err = |field: &'static str, expected: String, found: String| {
            Err(ModelError::Shape {
                field,
                expected,
                found,
            })
        };
        // Shapes are the caller's: their products must not wrap (a 2^62-frame context with
        // no values passed as consistent, then indexed out of range).
        let shapes = [
            ("context.state", s.checked_len()),
            ("context.actions", a.checked_len()),
            ("step_actions", p.checked_len()),
            (
                "prediction [B, H, N, Ds]",
                self.prediction_shape().checked_len(),
            ),
            (
                "encoder.state",
                self.encoder
                    .as_ref()
                    .map_or(Some(0), |e| e.state.shape.checked_len()),
            ),
            (
                "encoder.actions",
                self.encoder
                    .as_ref()
                    .map_or(Some(0), |e| e.actions.shape.checked_len()),
            ),
        ];
        for (field, len) in shapes {
            if len.is_none() {
                return shape_err(
                    field,
                    "a shape whose number of values fits in 64 bits".into(),
                    "an overflowing product".into(),
                );
            }
        }
        if self.context.state.data.len() != s.len() {
            return shape_err(
                "context.state",
                format!("{} values", s.len()),
                format!("{}", self.context.state.data.len()),
            );
        }
        if s.frames == 0 || s.nodes == 0 || s.dims == 0 {
            return shape_err(
                "context.state",
                "at least 1 frame, node and dim".into(),
                format!("{s:?}"),
            );
        }
        if a.batch != s.batch || a.frames != s.frames || self.context.actions.data.len() != a.len()
        {
            return shape_err(
                "context.actions",
                format!("[B={}, C={}, F] with B·C·F values", s.batch, s.frames),
                format!("{a:?} with {} values", self.context.actions.data.len()),
            );
        }
        if p.batch != s.batch || p.dims != a.dims || self.step_actions.data.len() != p.len() {
            return shape_err(
                "step_actions",
                format!("[B={}, H, F={}] with B·H·F values", s.batch, a.dims),
                format!("{p:?} with {} values", self.step_actions.data.len()),
            );
        }
        if p.frames == 0 {
            return shape_err("step_actions", "horizon H ≥ 1".into(), "H = 0".into());
        }
        // Without actions (F = 0) nothing backs the horizon with data: its prediction must
        // fit in memory before any model allocates it (2^36 steps aborted every model).
        let want = self.prediction_shape();
        // (saturating: 2^62 predicted values times 4 bytes wrapped to 0 MiB and passed)
        let need_mib = (want.len() as u64).saturating_mul(4) / (1 << 20);
        if let Some(have) = crate::memory::total_mib()
            && need_mib > have
        {
            return shape_err(
                "step_actions",
                format!("a horizon whose prediction fits in this machine's {have} MiB"),
                format!("H = {} ({need_mib} MiB of predictions)", want.frames),
            );
        }
        if self.mask.len() != s.batch * s.nodes {
            return shape_err(
                "mask",
                format!(
                    "[B={}, N={}] = {} values",
                    s.batch,
                    s.nodes,
                    s.batch * s.nodes
                ),
                format!("{}", self.mask.len()),
            );
        }
        if let Some(enc) = &self.encoder {
            let e = enc.state.shape;
            if e.batch != s.batch
                || e.nodes != s.nodes
                || e.dims != s.dims
                || enc.state.data.len() != e.len()
                || enc.actions.shape.batch != s.batch
                || enc.actions.shape.frames != e.frames
                || enc.actions.shape.dims != a.dims
                || enc.actions.data.len() != enc.actions.shape.len()
            {
                return shape_err(
                    "encoder",
                    format!(
                        "[B={}, E, N={}, Ds={}] and [B={}, E, F={}]",
                        s.batch, s.nodes, s.dims, s.batch, a.dims
                    ),
                    format!("{e:?} and {:?}", enc.actions.shape),
                );
            }
        }
        if let Some(edges) = &self.edges
            && edges.len() != s.batch * s.nodes * s.nodes
        {
            return shape_err(
                "edges",
                format!("[B={}, N={}, N={}]", s.batch, s.nodes, s.nodes),
                format!("{} values", edges.len()),
            );
        }
        self.check_finite()
    }

    /// Every input value a model reads is finite: states at present nodes, all actions (a NaN
    /// went through some models as a plausible-looking prediction).
    fn check_finite(&self) -> Result<(), ModelError> {
        let s = self.context.state.shape;
        let nan = |field: &'static str, at: String| {
            Err(ModelError::Shape {
                field,
                expected: "finite values (at present nodes)".into(),
                found: format!("a non-finite value at {at}"),
            })
        };
        let present_finite = |field: &'static str, t: &StateTensor| {
            let sh = t.shape;
            for b in 0..sh.batch {
                for f in 0..sh.frames {
                    for n in 0..sh.nodes {
                        if self.mask[b * s.nodes + n]
                            && t.at(b, f, n).iter().any(|x| !x.is_finite())
                        {
                            return nan(field, format!("batch item {b}, frame {f}, node {n}"));
                        }
                    }
                }
            }
            Ok(())
        };
        let all_finite = |field: &'static str, t: &ActionTensor| match t
            .data
            .iter()
            .position(|x| !x.is_finite())
        {
            Some(i) => {
                let per_item = (t.shape.frames * t.shape.dims).max(1);
                let dims = t.shape.dims.max(1);
                nan(
                    field,
                    format!(
                        "batch item {}, frame {}, dim {}",
                        i / per_item,
                        i % per_item / dims,
                        i % dims
                    ),
                )
            }
            None => Ok(()),
        };
        present_finite("context.state", &self.context.state)?;
        all_finite("context.actions", &self.context.actions)?;
        all_finite("step_actions", &self.step_actions)?;
        if let Some(enc) = &self.encoder {
            present_finite("encoder.state", &enc.state)?;
            all_finite("encoder.actions", &enc.actions)?;
        }
        Ok(())
    }

    /// Checks that `prediction` has the shape `[B, H, N, Ds]` and finite values at present nodes
    /// (experiments call this on every model output), after [`ForecastInput::validate`]
    /// (whose errors it returns).
    pub fn check_prediction(
        &self,
        model: &str,
        prediction: &StateTensor,
    ) -> Result<(), ModelError> {
        // The input's own shapes first (its mask is indexed below).
        self.validate()?;
        let want = self.prediction_shape();
        if prediction.shape != want || Some(prediction.data.len()) != want.checked_len() {
            return Err(ModelError::Shape {
                field: "prediction",
                expected: format!("{want:?}"),
                found: format!(
                    "{:?} with {} values",
                    prediction.shape,
                    prediction.data.len()
                ),
            });
        }
        for b in 0..want.batch {
            for t in 0..want.frames {
                for n in 0..want.nodes {
                    if self.is_present(b, n)
                        && prediction.at(b, t, n).iter().any(|v| !v.is_finite())
                    {
                        return Err(ModelError::NonFinite {
                            model: model.to_string(),
                            batch_item: b,
                            step: t,
                            node: n,
                        });
                    }
                }
            }
        }
        Ok(())
    }
}

/// A batch of forecast windows with their ground-truth targets (kept apart from the input so
/// that a model cannot see them).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ForecastBatch {
    /// What the model sees.
    pub input: ForecastInput,
    /// The true states of the predicted frames, `[B, H, N, Ds]`.
    pub target: StateTensor,
    /// Which sample and start frame each batch item comes from.
    pub windows: Vec<ForecastWindow>,
}

/// Errors of a [`ForwardModel`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// An input or output tensor has the wrong shape.
    #[error("{field}: expected {expected}, found {found}")]
    Shape {
        /// Which tensor.
        field: &'static str,
        /// Expected shape or length.
        expected: String,
        /// Found shape or length.
        found: String,
    },
    /// The model cannot handle this input (wrong N, Ds, F, too short a context, …).
    #[error("model `{model}` cannot handle this input: {reason}")]
    Unsupported {
        /// Model name.
        model: String,
        /// Why.
        reason: String,
    },
    /// The model produced NaN or infinity.
    #[error(
        "model `{model}` predicted a non-finite value for batch item {batch_item}, step {step}, node {node}"
    )]
    NonFinite {
        /// Model name.
        model: String,
        /// Batch item.
        batch_item: usize,
        /// Prediction step.
        step: usize,
        /// Node.
        node: usize,
    },
    /// Any other failure inside the model.
    #[error("model `{model}` failed: {message}")]
    Failed {
        /// Model name.
        model: String,
        /// What happened.
        message: String,
    },
}

/// An action-conditioned forward model: predicts future states from context windows and known
/// future actions. Object-safe: experiments hold `Box<dyn ForwardModel>`.
///
/// Implementations must
/// - call [`ForecastInput::validate`] (or check shapes themselves) and return
///   [`ModelError::Unsupported`] for inputs they cannot handle;
/// - return exactly `[B, H, N, Ds]` = [`ForecastInput::prediction_shape`] values, in the input's
///   units;
/// - use `step_actions[h]` for prediction step h (see the [module docs](self)) and nothing else
///   from the future;
/// - be deterministic (inference mode: no dropout, no sampling unless seeded by the model).
pub trait ForwardModel {
    /// A short, stable name (`linear`, `mlp`, `lstm`, `nri-rnn`, …) used in reports.
    fn name(&self) -> &str;
    /// Number of trainable scalar parameters.
    fn num_params(&self) -> usize;
    /// Predicts the states of the `H = input.horizon()` frames after each context window.
    fn predict(&self, input: &ForecastInput) -> Result<StateTensor, ModelError>;
}

impl<M: ForwardModel + ?Sized> ForwardModel for Box<M> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn num_params(&self) -> usize {
        (**self).num_params()
    }
    fn predict(&self, input: &ForecastInput) -> Result<StateTensor, ModelError> {
        (**self).predict(input)
    }
}

impl<M: ForwardModel + ?Sized> ForwardModel for &M {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn num_params(&self) -> usize {
        (**self).num_params()
    }
    fn predict(&self, input: &ForecastInput) -> Result<StateTensor, ModelError> {
        (**self).predict(input)
    }
}

/// The persistence baseline: every predicted frame repeats the last context frame. Zero
/// parameters; the floor any learned model must beat, and the reference implementation of
/// [`ForwardModel`].
#[derive(Debug, Clone, Copy, Default)]
pub struct HoldLast;

impl ForwardModel for HoldLast {
    fn name(&self) -> &str {
        "hold-last"
    }
    fn num_params(&self) -> usize {
        0
    }
    fn predict(&self, input: &ForecastInput) -> Result<StateTensor, ModelError> {
        input.validate()?;
        let shape = input.prediction_shape();
        let mut out = StateTensor::zeros(shape);
        let last = input.context_len() - 1;
        for b in 0..shape.batch {
            let frame = input.context.state.frame(b, last);
            for h in 0..shape.frames {
                let i = shape.offset(b, h, 0);
                out.data[i..i + frame.len()].copy_from_slice(frame);
            }
        }
        Ok(out)
    }
}

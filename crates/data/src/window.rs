//! Windows over trajectories, defined once and shared by every model.
//!
//! A [`WindowSpec`] cuts each sample into forecast windows of `context` ground-truth frames
//! (the burn-in) followed by `horizon` predicted frames, optionally with a separate `encoder`
//! frame range for graph inference (NRI's encoder window, e.g. frames 0–49).
//!
//! For a window starting at frame `s` (see [`crate::model`] for the full table):
//! context frames `s … s+C−1`, predicted frames `s+C … s+C+H−1`, step actions = actions of
//! frames `s+C−1 … s+C+H−2` (the action of frame t drives t → t+1).

use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;
use crate::error::{DataError, Result};
use crate::model::{
    ActionShape, ActionTensor, ForecastBatch, ForecastInput, FrameBlock, StateShape, StateTensor,
};

/// A range of frames `start .. start + len`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameRange {
    /// First frame.
    pub start: usize,
    /// Number of frames.
    pub len: usize,
}

impl FrameRange {
    /// `start .. start + len`.
    pub fn new(start: usize, len: usize) -> Self {
        Self { start, len }
    }
    /// One past the last frame (`usize::MAX` if that overflows, which no data set has, so an
    /// overflowing range never fits).
    pub fn end(&self) -> usize {
        self.start.saturating_add(self.len)
    }
    /// As a `Range`.
    pub fn range(&self) -> std::ops::Range<usize> {
        self.start..self.end()
    }
}

/// How forecast windows are cut from each sample.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WindowSpec {
    /// C ≥ 1: ground-truth context frames (burn-in) given to the model.
    pub context: usize,
    /// H ≥ 1: frames to predict after the context.
    pub horizon: usize,
    /// Start frame of the first window of each sample.
    pub first_start: usize,
    /// Distance between window starts; 0 = one window per sample (at `first_start`).
    pub stride: usize,
    /// At most this many windows per sample (`None` = as many as fit): the first ones, from
    /// `first_start` on in steps of `stride` (not spread over the sample). At least 1.
    pub max_per_sample: Option<usize>,
    /// Frames given to graph-inferring models as [`ForecastInput::encoder`] (absolute frames of
    /// the sample, the same for every window of it); `None` = no separate encoder window.
    pub encoder: Option<FrameRange>,
}

impl WindowSpec {
    /// One window per sample at frame 0: `context` frames then `horizon` predictions.
    pub fn new(context: usize, horizon: usize) -> Self {
        Self {
            context,
            horizon,
            first_start: 0,
            stride: 0,
            max_per_sample: None,
            encoder: None,
        }
    }

    /// Frames one window spans, `C + H` (saturating: an overflowing span fits no data set).
    pub fn span(&self) -> usize {
        self.context.saturating_add(self.horizon)
    }

    /// Checks the spec against a data set with `frames` frames.
    pub fn validate(&self, frames: usize) -> Result<()> {
        if self.context == 0 || self.horizon == 0 {
            return Err(DataError::InvalidWindow {
                reason: format!(
                    "context and horizon must be at least 1 (context {}, horizon {})",
                    self.context, self.horizon
                ),
            });
        }
        if self.first_start.saturating_add(self.span()) > frames {
            return Err(DataError::InvalidWindow {
                reason: format!(
                    "a window starting at frame {} needs {} frames (context {} + horizon {}), the samples have {frames}",
                    self.first_start,
                    self.first_start.saturating_add(self.span()),
                    self.context,
                    self.horizon
                ),
            });
        }
        if self.max_per_sample == Some(0) {
            // (it gave no windows at all, silently)
            return Err(DataError::InvalidWindow {
                reason: "max_per_sample must be at least 1 (or none for every window)".into(),
            });
        }
        if let Some(e) = self.encoder
            && (e.len == 0 || e.end() > frames)
        {
            return Err(DataError::InvalidWindow {
                reason: format!(
                    "encoder window {}..{} does not fit in {frames} frames (or is empty)",
                    e.start,
                    e.end()
                ),
            });
        }
        Ok(())
    }

    /// The start frames of the windows of one sample with `frames` frames.
    pub fn starts(&self, frames: usize) -> Result<Vec<usize>> {
        self.validate(frames)?;
        let last = frames - self.span();
        let mut out = Vec::new();
        let mut s = self.first_start;
        while s <= last && self.max_per_sample.is_none_or(|m| out.len() < m) {
            out.push(s);
            if self.stride == 0 {
                break;
            }
            match s.checked_add(self.stride) {
                Some(next) => s = next,
                None => break,
            }
        }
        Ok(out)
    }

    /// All windows of a data set, sample-major then by start frame.
    pub fn windows(&self, ds: &Dataset) -> Result<Vec<ForecastWindow>> {
        let starts = self.starts(ds.dims().frames)?;
        Ok((0..ds.samples())
            .flat_map(|sample| {
                starts
                    .iter()
                    .map(move |&start| ForecastWindow { sample, start })
            })
            .collect())
    }

    /// Whether the encoder window of a window starting at `start` overlaps its predicted
    /// frames (allowed when training an autoencoder, a leak when evaluating forecasts).
    pub fn encoder_sees_targets(&self, start: usize) -> bool {
        self.encoder.is_some_and(|e| {
            let (p0, p1) = (
                start.saturating_add(self.context),
                start.saturating_add(self.span()),
            );
            e.start < p1 && p0 < e.end()
        })
    }
}

/// One forecast window: a sample and the frame its context starts at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ForecastWindow {
    /// Sample index.
    pub sample: usize,
    /// First context frame, `s`.
    pub start: usize,
}

impl ForecastWindow {
    /// Context frames `s … s+C−1`.
    pub fn context_frames(&self, spec: &WindowSpec) -> FrameRange {
        FrameRange::new(self.start, spec.context)
    }
    /// Predicted frames `s+C … s+C+H−1`.
    pub fn predicted_frames(&self, spec: &WindowSpec) -> FrameRange {
        FrameRange::new(self.start.saturating_add(spec.context), spec.horizon)
    }
    /// Frames whose actions are the step actions, `s+C−1 … s+C+H−2`.
    pub fn step_action_frames(&self, spec: &WindowSpec) -> FrameRange {
        FrameRange::new(
            self.start.saturating_add(spec.context).saturating_sub(1),
            spec.horizon,
        )
    }
}

impl Dataset {
    /// States and actions of the frames `range` of each sample in `samples`:
    /// `[B, len, N, Ds]` and `[B, len, F]` (B = `samples.len()`), in the data set's units.
    pub fn frame_block(&self, samples: &[usize], range: FrameRange) -> Result<FrameBlock> {
        let d = self.dims();
        if range.end() > d.frames {
            return Err(DataError::InvalidWindow {
                reason: format!(
                    "frames {}..{} do not fit in {} frames",
                    range.start,
                    range.end(),
                    d.frames
                ),
            });
        }
        let state_shape = StateShape {
            batch: samples.len(),
            frames: range.len,
            nodes: d.nodes,
            dims: d.state_dims,
        };
        let action_shape = ActionShape {
            batch: samples.len(),
            frames: range.len,
            dims: d.action_dims,
        };
        let mut state = Vec::with_capacity(state_shape.len());
        let mut actions = Vec::with_capacity(action_shape.len());
        let per_frame = d.state_per_frame();
        for &s in samples {
            if s >= d.samples {
                return Err(DataError::IndexOutOfRange {
                    field: "sample",
                    index: s,
                    len: d.samples,
                });
            }
            let st = self.sample_state(s);
            state.extend_from_slice(&st[range.start * per_frame..range.end() * per_frame]);
            let ac = self.sample_actions(s);
            actions
                .extend_from_slice(&ac[range.start * d.action_dims..range.end() * d.action_dims]);
        }
        Ok(FrameBlock {
            state: StateTensor {
                shape: state_shape,
                data: state,
            },
            actions: ActionTensor {
                shape: action_shape,
                data: actions,
            },
        })
    }

    /// Builds the model input and targets for `windows` (one batch item each), in the data
    /// set's units (normalise the data set first with [`Dataset::to_normalised`] for training).
    pub fn forecast_batch(
        &self,
        spec: &WindowSpec,
        windows: &[ForecastWindow],
    ) -> Result<ForecastBatch> {
        let d = self.dims();
        spec.validate(d.frames)?;
        let b = windows.len();
        let mut context_state = Vec::with_capacity(b * spec.context * d.state_per_frame());
        let mut context_actions = Vec::with_capacity(b * spec.context * d.action_dims);
        let mut step_actions = Vec::with_capacity(b * spec.horizon * d.action_dims);
        let mut target = Vec::with_capacity(b * spec.horizon * d.state_per_frame());
        let mut mask = Vec::with_capacity(b * d.nodes);
        let mut edges = self
            .edges()
            .map(|_| Vec::with_capacity(b * d.nodes * d.nodes));
        let per_frame = d.state_per_frame();
        let fa = d.action_dims;
        for w in windows {
            if w.sample >= d.samples {
                return Err(DataError::IndexOutOfRange {
                    field: "sample",
                    index: w.sample,
                    len: d.samples,
                });
            }
            let p = w.predicted_frames(spec);
            if p.end() > d.frames {
                return Err(DataError::InvalidWindow {
                    reason: format!(
                        "window of sample {} starting at frame {} needs frames up to {}, samples have {}",
                        w.sample,
                        w.start,
                        p.end(),
                        d.frames
                    ),
                });
            }
            let c = w.context_frames(spec);
            let a = w.step_action_frames(spec);
            let st = self.sample_state(w.sample);
            let ac = self.sample_actions(w.sample);
            context_state.extend_from_slice(&st[c.start * per_frame..c.end() * per_frame]);
            context_actions.extend_from_slice(&ac[c.start * fa..c.end() * fa]);
            step_actions.extend_from_slice(&ac[a.start * fa..a.end() * fa]);
            target.extend_from_slice(&st[p.start * per_frame..p.end() * per_frame]);
            mask.extend_from_slice(self.sample_mask(w.sample));
            if let (Some(dst), Some(src)) = (edges.as_mut(), self.sample_edges(w.sample)) {
                dst.extend_from_slice(src);
            }
        }
        let samples: Vec<usize> = windows.iter().map(|w| w.sample).collect();
        let encoder = match spec.encoder {
            Some(range) => Some(self.frame_block(&samples, range)?),
            None => None,
        };
        let state_shape = |frames| StateShape {
            batch: b,
            frames,
            nodes: d.nodes,
            dims: d.state_dims,
        };
        let action_shape = |frames| ActionShape {
            batch: b,
            frames,
            dims: fa,
        };
        Ok(ForecastBatch {
            input: ForecastInput {
                context: FrameBlock {
                    state: StateTensor {
                        shape: state_shape(spec.context),
                        data: context_state,
                    },
                    actions: ActionTensor {
                        shape: action_shape(spec.context),
                        data: context_actions,
                    },
                },
                step_actions: ActionTensor {
                    shape: action_shape(spec.horizon),
                    data: step_actions,
                },
                mask,
                encoder,
                edges,
                units: self.units(),
            },
            target: StateTensor {
                shape: state_shape(spec.horizon),
                data: target,
            },
            windows: windows.to_vec(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{DatasetParts, Dims};
    use crate::model::{ForwardModel, HoldLast, ModelError};

    /// Hand-made dynamics: one node, 1-D state, x_{t+1} = x_t + a_t, with a_t = 10·(t+1) + s.
    fn integrator(samples: usize, frames: usize) -> Dataset {
        let dims = Dims {
            samples,
            frames,
            nodes: 1,
            state_dims: 1,
            action_dims: 1,
        };
        let mut state = Vec::new();
        let mut actions = Vec::new();
        for s in 0..samples {
            let mut x = s as f32 * 1000.0;
            for t in 0..frames {
                let a = 10.0 * (t as f32 + 1.0) + s as f32;
                state.push(x);
                actions.push(a);
                x += a;
            }
        }
        Dataset::from_parts(DatasetParts {
            dims,
            state,
            actions,
            ..DatasetParts::default()
        })
        .unwrap()
    }

    /// A model that knows the true dynamics: it can only be exact if the alignment is right.
    struct Integrator;
    impl ForwardModel for Integrator {
        fn name(&self) -> &str {
            "integrator"
        }
        fn num_params(&self) -> usize {
            0
        }
        fn predict(&self, input: &ForecastInput) -> Result<StateTensor, ModelError> {
            input.validate()?;
            let shape = input.prediction_shape();
            let mut out = StateTensor::zeros(shape);
            for b in 0..shape.batch {
                let mut x = input.context.state.at(b, input.context_len() - 1, 0)[0];
                for h in 0..shape.frames {
                    x += input.step_actions.at(b, h)[0];
                    out.at_mut(b, h, 0)[0] = x;
                }
            }
            Ok(out)
        }
    }

    #[test]
    fn window_alignment_on_a_hand_made_example() {
        let ds = integrator(2, 8);
        let spec = WindowSpec {
            context: 3,
            horizon: 2,
            first_start: 1,
            stride: 2,
            max_per_sample: None,
            encoder: Some(FrameRange::new(0, 4)),
        };
        // starts 1 and 3 fit (3 + 5 = 8), 5 does not.
        assert_eq!(spec.starts(8).unwrap(), vec![1, 3]);
        let windows = spec.windows(&ds).unwrap();
        assert_eq!(windows.len(), 4);
        let w = ForecastWindow {
            sample: 1,
            start: 3,
        };
        assert_eq!(windows[3], w);
        let batch = ds.forecast_batch(&spec, &[w]).unwrap();
        let x = |t: usize| ds.state_at(1, t, 0)[0];
        let a = |t: usize| ds.action_at(1, t)[0];
        // context frames 3, 4, 5
        assert_eq!(batch.input.context.state.data, vec![x(3), x(4), x(5)]);
        assert_eq!(batch.input.context.actions.data, vec![a(3), a(4), a(5)]);
        // step actions: frames 5 (drives 5 → 6) and 6 (drives 6 → 7)
        assert_eq!(batch.input.step_actions.data, vec![a(5), a(6)]);
        assert_eq!(batch.input.step_actions.data[0], a(5));
        // targets: frames 6 and 7
        assert_eq!(batch.target.data, vec![x(6), x(7)]);
        assert_eq!(x(6), x(5) + a(5));
        // encoder window: absolute frames 0..4 of the sample
        let enc = batch.input.encoder.as_ref().unwrap();
        assert_eq!(enc.state.data, vec![x(0), x(1), x(2), x(3)]);
        assert!(spec.encoder_sees_targets(0)); // predicted 3..5 overlaps 0..4
        assert!(!spec.encoder_sees_targets(1)); // predicted 4..6 does not
    }

    #[test]
    fn exact_model_reproduces_targets_only_with_correct_alignment() {
        let ds = integrator(3, 12);
        let spec = WindowSpec {
            stride: 1,
            ..WindowSpec::new(4, 5)
        };
        let windows = spec.windows(&ds).unwrap();
        let batch = ds.forecast_batch(&spec, &windows).unwrap();
        let pred = Integrator.predict(&batch.input).unwrap();
        batch.input.check_prediction("integrator", &pred).unwrap();
        assert_eq!(pred.data, batch.target.data);
        // The persistence baseline is valid but not exact.
        let boxed: Vec<Box<dyn ForwardModel>> = vec![Box::new(HoldLast), Box::new(Integrator)];
        assert_eq!(
            boxed[1].predict(&batch.input).unwrap().data,
            batch.target.data
        );
        assert_eq!(boxed[0].name(), "hold-last");
        let hold = HoldLast.predict(&batch.input).unwrap();
        batch.input.check_prediction("hold-last", &hold).unwrap();
        assert_ne!(hold.data, batch.target.data);
        assert_eq!(hold.at(0, 4, 0), batch.input.context.state.at(0, 3, 0));
        // The step actions one frame late (each step driven by the next frame's action, as an
        // off-by-one would give): the integrator is no longer exact.
        let mut late = batch.input.clone();
        let (h, f) = (spec.horizon, ds.dims().action_dims);
        for (w, win) in windows.iter().enumerate() {
            for k in 0..h {
                let frame = (win.start + spec.context + k).min(ds.dims().frames - 1);
                late.step_actions.data[(w * h + k) * f..(w * h + k + 1) * f]
                    .copy_from_slice(ds.action_at(win.sample, frame));
            }
        }
        assert_ne!(late.step_actions.data, batch.input.step_actions.data);
        assert_ne!(Integrator.predict(&late).unwrap().data, batch.target.data);
    }

    #[test]
    fn windows_that_do_not_fit_are_rejected() {
        let ds = integrator(1, 5);
        assert!(matches!(
            WindowSpec::new(3, 3).windows(&ds),
            Err(DataError::InvalidWindow { .. })
        ));
        assert!(WindowSpec::new(0, 3).validate(10).is_err());
        let spec = WindowSpec::new(2, 2);
        assert!(matches!(
            ds.forecast_batch(
                &spec,
                &[ForecastWindow {
                    sample: 0,
                    start: 2
                }]
            ),
            Err(DataError::InvalidWindow { .. })
        ));
        assert!(matches!(
            ds.forecast_batch(
                &spec,
                &[ForecastWindow {
                    sample: 4,
                    start: 0
                }]
            ),
            Err(DataError::IndexOutOfRange { .. })
        ));
        let capped = WindowSpec {
            stride: 1,
            max_per_sample: Some(2),
            ..WindowSpec::new(1, 1)
        };
        assert_eq!(capped.starts(10).unwrap(), vec![0, 1]);
        let none = WindowSpec {
            max_per_sample: Some(0),
            ..capped
        };
        assert!(matches!(
            none.starts(10),
            Err(DataError::InvalidWindow { reason }) if reason.contains("max_per_sample")
        ));
    }

    /// Sizes near `usize::MAX` (from a config file or the command line) are errors or stop
    /// cleanly; they used to wrap around (a huge encoder start passed the check and then
    /// sliced out of range, a huge stride walked the windows backwards).
    #[test]
    fn huge_sizes_neither_wrap_nor_panic() {
        let ds = integrator(2, 60);
        let big = usize::MAX;
        let enc = WindowSpec {
            encoder: Some(FrameRange::new(big, 50)),
            ..WindowSpec::new(2, 2)
        };
        assert!(matches!(
            enc.validate(60),
            Err(DataError::InvalidWindow { .. })
        ));
        assert!(matches!(
            ds.frame_block(&[0], FrameRange::new(big, 50)),
            Err(DataError::InvalidWindow { .. })
        ));
        let stride = WindowSpec {
            first_start: 45,
            stride: big,
            ..WindowSpec::new(5, 10)
        };
        assert_eq!(stride.starts(60).unwrap(), vec![45]);
        for spec in [
            WindowSpec::new(big, 1),
            WindowSpec::new(1, big),
            WindowSpec {
                first_start: big,
                ..WindowSpec::new(1, 1)
            },
        ] {
            assert!(spec.validate(60).is_err(), "{spec:?}");
        }
        let w = ForecastWindow {
            sample: 0,
            start: big,
        };
        assert!(ds.forecast_batch(&WindowSpec::new(2, 2), &[w]).is_err());
        assert!(!enc.encoder_sees_targets(big));
    }

    #[test]
    fn malformed_inputs_and_predictions_are_reported() {
        let ds = integrator(2, 6);
        let spec = WindowSpec::new(2, 3);
        let batch = ds
            .forecast_batch(&spec, &spec.windows(&ds).unwrap())
            .unwrap();
        let mut bad = batch.input.clone();
        bad.mask.pop();
        assert!(matches!(
            HoldLast.predict(&bad),
            Err(ModelError::Shape { field: "mask", .. })
        ));
        let mut bad = batch.input.clone();
        bad.step_actions.data.pop();
        assert!(matches!(
            bad.validate(),
            Err(ModelError::Shape {
                field: "step_actions",
                ..
            })
        ));
        let mut pred = HoldLast.predict(&batch.input).unwrap();
        pred.data[3] = f32::NAN;
        assert!(matches!(
            batch.input.check_prediction("hold-last", &pred),
            Err(ModelError::NonFinite {
                batch_item: 1,
                step: 0,
                ..
            })
        ));
        let short = StateTensor::zeros(StateShape {
            batch: 2,
            frames: 2,
            nodes: 1,
            dims: 1,
        });
        assert!(matches!(
            batch.input.check_prediction("x", &short),
            Err(ModelError::Shape { .. })
        ));
    }
}

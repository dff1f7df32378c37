//! The flat (all nodes concatenated) input of LINEAR and MLP, and their shared roll-out.

use faer::Mat;
use serde::{Deserialize, Serialize};
use smg_autodiff::Var;
use smg_data::{ForecastInput, ModelError};
use smg_nn::{Mlp, ParamStore, Session};

use crate::common::{Layout, ModelDims, Rollout, RolloutNet, action_at, config};
use crate::error::Result;

/// The input and output of LINEAR and MLP (thesis: the last 5 frames of all nodes plus 6
/// action frames, `12·5·3 + 6·4 = 204` inputs, 36 outputs).
///
/// To predict frame t+1 the model reads
/// `x = [s_{t−c+1}, …, s_t, a_{t−A+1}, …, a_t]`, oldest first, each frame flattened in node
/// order (`n·Ds + d`), where `a_t` (the action of frame t) is the one that drives t → t+1 —
/// during a roll-out, `a_t` of predicted step h is `step_actions[h]`. The output is the next
/// state of all nodes `s_{t+1}` (`residual = false`, the thesis) or its change
/// `s_{t+1} − s_t` (`residual = true`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct FlatInput {
    /// c, state frames in the input.
    pub state_frames: usize,
    /// A, action frames in the input (the driving action and A−1 before it); ignored when the
    /// data have no actions.
    pub action_frames: usize,
    /// Predict the change of state instead of the state.
    pub residual: bool,
}

impl Default for FlatInput {
    fn default() -> Self {
        Self {
            state_frames: 5,
            action_frames: 6,
            residual: false,
        }
    }
}

impl FlatInput {
    pub(crate) fn validate(&self) -> Result<()> {
        if self.state_frames == 0 {
            return Err(config("input.state_frames", 0, "at least 1"));
        }
        crate::common::check_sizes(&[
            ("input.state_frames", self.state_frames),
            ("input.action_frames", self.action_frames),
        ])
    }
    /// Action frames actually used (0 without actions).
    pub fn used_action_frames(&self, dims: ModelDims) -> usize {
        if dims.action_dims == 0 {
            0
        } else {
            self.action_frames
        }
    }
    /// Input features: `c·N·Ds + A·F`.
    pub fn in_features(&self, dims: ModelDims) -> usize {
        self.state_frames * dims.nodes * dims.state_dims
            + self.used_action_frames(dims) * dims.action_dims
    }
    /// Output features: `N·Ds`.
    pub fn out_features(&self, dims: ModelDims) -> usize {
        dims.nodes * dims.state_dims
    }
    /// Context frames needed: `max(c, A)` (the oldest input action is that of frame t−A+1).
    pub fn context_needed(&self, dims: ModelDims) -> usize {
        self.state_frames.max(self.used_action_frames(dims))
    }
}

/// A feed-forward net over the flat input (LINEAR: no hidden layer; MLP: ReLU hidden layers).
#[derive(Clone, Debug)]
pub(crate) struct FlatNet {
    pub name: &'static str,
    pub input: FlatInput,
    pub dims: ModelDims,
    pub mlp: Mlp,
}

impl FlatNet {
    /// Checks N and the context length (the rest is checked by `check_common`).
    pub fn check_input(&self, input: &ForecastInput) -> Result<(), ModelError> {
        let unsupported = |reason: String| ModelError::Unsupported {
            model: self.name.to_string(),
            reason,
        };
        if input.nodes() != self.dims.nodes {
            return Err(unsupported(format!(
                "nodes: the flat input is built for N = {}, input has {} (pad with absent nodes)",
                self.dims.nodes,
                input.nodes()
            )));
        }
        let need = self.input.context_needed(self.dims);
        if input.context_len() < need {
            return Err(unsupported(format!(
                "context: needs at least {need} frames ({} state, {} action frames), input has {}",
                self.input.state_frames,
                self.input.used_action_frames(self.dims),
                input.context_len()
            )));
        }
        Ok(())
    }
}

impl RolloutNet for FlatNet {
    fn name(&self) -> &str {
        self.name
    }
    fn layout(&self) -> Layout {
        Layout::Flat
    }
    fn train_context(&self) -> usize {
        self.input.context_needed(self.dims)
    }

    fn rollout(&self, s: &mut Session<f32>, p: &ParamStore<f32>, input: &ForecastInput) -> Rollout {
        let c_len = input.context_len();
        let (b, n, ds) = (input.batch(), input.nodes(), input.state_dims());
        let c = self.input.state_frames;
        let a = self.input.used_action_frames(self.dims);
        let mask = Layout::Flat.mask(b, n, ds, &input.mask);
        // The state history: the last c context frames (ground truth, absent nodes zero).
        let mut hist: Vec<Var> = (c_len - c..c_len)
            .map(|t| {
                let m = Layout::Flat.frame(&input.context.state, t, &input.mask);
                s.tape.constant(m)
            })
            .collect();
        // Actions a(j) of the combined sequence (context, then step actions), made once each.
        let horizon = input.horizon();
        let mut acts: Vec<Option<Var>> = vec![None; c_len + horizon];
        let mut steps = Vec::with_capacity(horizon);
        for h in 0..horizon {
            let j = c_len - 1 + h; // index of the driving action
            let mut parts: Vec<Var> = hist[hist.len() - c..].to_vec();
            for (jj, slot) in acts.iter_mut().enumerate().take(j + 1).skip(j + 1 - a) {
                let v = match *slot {
                    Some(v) => v,
                    None => {
                        let m: Mat<f32> = action_at(input, jj);
                        let v = s.tape.constant(m);
                        *slot = Some(v);
                        v
                    }
                };
                parts.push(v);
            }
            let x = if parts.len() == 1 {
                parts[0]
            } else {
                s.tape.concat_rows(&parts)
            };
            let mut y = self.mlp.forward(s, p, x);
            if self.input.residual {
                let last = hist[hist.len() - 1];
                y = s.tape.add(y, last);
            }
            let y = s.tape.mul_mask(y, &mask);
            hist.push(y);
            steps.push(y);
        }
        Rollout {
            steps,
            burn_in: Vec::new(),
        }
    }
}

//! Recurrent cells with PyTorch's equations and parameter layout.

use rand::Rng;
use smg_autodiff::{ParamId, Scalar, Var};

use crate::error::NnError;
use crate::init;
use crate::session::Session;
use crate::store::ParamStore;

fn rnn_param<T: Scalar>(
    store: &mut ParamStore<T>,
    name: &str,
    rows: usize,
    cols: usize,
    bound: f64,
    rng: &mut impl Rng,
) -> Result<ParamId, NnError> {
    store.check_room(name, rows, cols, 1)?;
    store.add_param(name, init::uniform(rows, cols, bound, rng))
}

/// `k · h`, or [`NnError::TooLarge`] for `name` if it overflows (the gate rows of a cell).
fn gate_rows<T: Scalar>(
    store: &ParamStore<T>,
    name: &str,
    k: usize,
    h: usize,
) -> Result<usize, NnError> {
    match k.checked_mul(h) {
        Some(r) => Ok(r),
        // Not representable, hence far over the limit: let check_room say so.
        None => store
            .check_room(name, usize::MAX, 2, 1)
            .map(|()| usize::MAX),
    }
}

/// A GRU cell exactly as PyTorch's `nn.GRUCell` (gate order r, z, n):
///
/// ```text
/// r  = σ(W_ir x + b_ir + W_hr h + b_hr)
/// z  = σ(W_iz x + b_iz + W_hz h + b_hz)
/// n  = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))
/// h' = (1 − z) ⊙ n + z ⊙ h
/// ```
///
/// Parameters `{name}.weight_ih` (`3H × in`), `{name}.weight_hh` (`3H × H`),
/// `{name}.bias_ih`, `{name}.bias_hh` (`3H × 1`), all uniform in `±1/√H`.
#[derive(Clone, Debug)]
pub struct GruCell {
    /// `W_ih` stacked `[W_ir; W_iz; W_in]`.
    pub weight_ih: ParamId,
    /// `W_hh` stacked `[W_hr; W_hz; W_hn]`.
    pub weight_hh: ParamId,
    /// `b_ih`.
    pub bias_ih: ParamId,
    /// `b_hh`.
    pub bias_hh: ParamId,
    /// Input features.
    pub input: usize,
    /// Hidden size `H`.
    pub hidden: usize,
}

impl GruCell {
    /// Registers the cell's parameters.
    pub fn new<T: Scalar>(
        store: &mut ParamStore<T>,
        name: &str,
        input: usize,
        hidden: usize,
        rng: &mut impl Rng,
    ) -> Result<Self, NnError> {
        let b = 1.0 / (hidden.max(1) as f64).sqrt();
        let g3 = gate_rows(store, &format!("{name}.weight_ih"), 3, hidden)?;
        Ok(Self {
            weight_ih: rnn_param(store, &format!("{name}.weight_ih"), g3, input, b, rng)?,
            weight_hh: rnn_param(store, &format!("{name}.weight_hh"), g3, hidden, b, rng)?,
            bias_ih: rnn_param(store, &format!("{name}.bias_ih"), g3, 1, b, rng)?,
            bias_hh: rnn_param(store, &format!("{name}.bias_hh"), g3, 1, b, rng)?,
            input,
            hidden,
        })
    }

    /// Trainable scalars.
    pub fn num_params(&self) -> usize {
        3 * self.hidden * (self.input + self.hidden + 2)
    }

    /// One step: `x` is `in × items`, `h` is `H × items`; returns `h'`.
    pub fn forward<T: Scalar>(&self, s: &mut Session<T>, p: &ParamStore<T>, x: Var, h: Var) -> Var {
        let hd = self.hidden;
        let (wih, whh) = (s.param(p, self.weight_ih), s.param(p, self.weight_hh));
        let (bih, bhh) = (s.param(p, self.bias_ih), s.param(p, self.bias_hh));
        let gi = s.tape.matmul(wih, x);
        let gi = s.tape.add_col(gi, bih);
        let gh = s.tape.matmul(whh, h);
        let gh = s.tape.add_col(gh, bhh);
        let gi_rz = s.tape.slice_rows(gi, 0, 2 * hd);
        let gh_rz = s.tape.slice_rows(gh, 0, 2 * hd);
        let rz = s.tape.add(gi_rz, gh_rz);
        let rz = s.tape.sigmoid(rz);
        let r = s.tape.slice_rows(rz, 0, hd);
        let z = s.tape.slice_rows(rz, hd, hd);
        let gi_n = s.tape.slice_rows(gi, 2 * hd, hd);
        let gh_n = s.tape.slice_rows(gh, 2 * hd, hd);
        let rn = s.tape.mul(r, gh_n);
        let n = s.tape.add(gi_n, rn);
        let n = s.tape.tanh(n);
        // h' = n + z ⊙ (h − n)
        let d = s.tape.sub(h, n);
        let zd = s.tape.mul(z, d);
        s.tape.add(n, zd)
    }
}

/// The recurrent state of a stacked LSTM: one `(h, c)` pair per layer, each `H × items`.
#[derive(Clone, Debug)]
pub struct LstmState {
    /// Hidden states, bottom layer first.
    pub h: Vec<Var>,
    /// Cell states, bottom layer first.
    pub c: Vec<Var>,
}

/// A stacked LSTM with PyTorch's equations and gate order (i, f, g, o):
///
/// ```text
/// i = σ(W_ii x + b_ii + W_hi h + b_hi)     f = σ(W_if x + b_if + W_hf h + b_hf)
/// g = tanh(W_ig x + b_ig + W_hg h + b_hg)  o = σ(W_io x + b_io + W_ho h + b_ho)
/// c' = f ⊙ c + i ⊙ g                       h' = o ⊙ tanh(c')
/// ```
///
/// Layer `k` has `{name}.weight_ih_l{k}` (`4H × in_k`), `{name}.weight_hh_l{k}` (`4H × H`),
/// `{name}.bias_ih_l{k}`, `{name}.bias_hh_l{k}`, uniform in `±1/√H`; layer `k > 0` reads the
/// hidden state of layer `k − 1`.
#[derive(Clone, Debug)]
pub struct Lstm {
    /// Per layer: `(weight_ih, weight_hh, bias_ih, bias_hh)`.
    pub layers: Vec<[ParamId; 4]>,
    /// Input features of the bottom layer.
    pub input: usize,
    /// Hidden size `H`.
    pub hidden: usize,
}

impl Lstm {
    /// Registers a stack of `num_layers` LSTM layers.
    ///
    /// # Errors
    /// If `num_layers` is zero or a name is taken.
    pub fn new<T: Scalar>(
        store: &mut ParamStore<T>,
        name: &str,
        input: usize,
        hidden: usize,
        num_layers: usize,
        rng: &mut impl Rng,
    ) -> Result<Self, NnError> {
        if num_layers == 0 {
            return Err(NnError::Config {
                field: "lstm layers",
                value: "0".into(),
                expected: "at least one layer",
            });
        }
        let b = 1.0 / (hidden.max(1) as f64).sqrt();
        let g4 = gate_rows(store, &format!("{name}.weight_ih_l0"), 4, hidden)?;
        // The whole stack's size first: a layer count from a damaged file must not reserve or
        // build millions of layers before the limit is reached.
        let per_layer = |n_in: usize| {
            n_in.checked_add(hidden)
                .and_then(|c| c.checked_add(2))
                .and_then(|c| c.checked_mul(g4))
        };
        let stack = per_layer(input).and_then(|first| {
            per_layer(hidden)?
                .checked_mul(num_layers - 1)?
                .checked_add(first)
        });
        store.check_room(name, stack.unwrap_or(usize::MAX), 1, 1)?;
        let mut layers = Vec::with_capacity(num_layers);
        for k in 0..num_layers {
            let n_in = if k == 0 { input } else { hidden };
            layers.push([
                rnn_param(store, &format!("{name}.weight_ih_l{k}"), g4, n_in, b, rng)?,
                rnn_param(store, &format!("{name}.weight_hh_l{k}"), g4, hidden, b, rng)?,
                rnn_param(store, &format!("{name}.bias_ih_l{k}"), g4, 1, b, rng)?,
                rnn_param(store, &format!("{name}.bias_hh_l{k}"), g4, 1, b, rng)?,
            ]);
        }
        Ok(Self {
            layers,
            input,
            hidden,
        })
    }

    /// Trainable scalars.
    pub fn num_params(&self) -> usize {
        let h = self.hidden;
        (0..self.layers.len())
            .map(|k| {
                let n_in = if k == 0 { self.input } else { h };
                4 * h * (n_in + h + 2)
            })
            .sum()
    }

    /// The zero state for `items` sequences.
    pub fn zero_state<T: Scalar>(&self, s: &mut Session<T>, items: usize) -> LstmState {
        let n = self.layers.len();
        let mut h = Vec::with_capacity(n);
        let mut c = Vec::with_capacity(n);
        for _ in 0..n {
            h.push(s.tape.full(self.hidden, items, T::ZERO));
            c.push(s.tape.full(self.hidden, items, T::ZERO));
        }
        LstmState { h, c }
    }

    /// One time step through every layer: returns the top layer's hidden state and updates
    /// `state` in place.
    pub fn step<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        x: Var,
        state: &mut LstmState,
    ) -> Var {
        let mut input = x;
        for (k, ids) in self.layers.iter().enumerate() {
            let [wih, whh, bih, bhh] = ids.map(|id| s.param(p, id));
            let gi = s.tape.matmul(wih, input);
            let gh = s.tape.matmul(whh, state.h[k]);
            let (h, c) = s.tape.lstm_cell(gi, gh, bih, bhh, state.c[k]);
            state.h[k] = h;
            state.c[k] = c;
            input = h;
        }
        input
    }
}

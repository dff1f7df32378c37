//! The NRI encoder and decoders as layers on smg-nn.
//!
//! Message passing uses the algebraic shortcut: the first layer of an edge MLP applied to
//! `concat(x_sender, x_receiver)` equals `W_s·x_sender + W_r·x_receiver + b`, so the products
//! are computed once per node (N columns) and gathered onto the E = N(N−1) edges.

#![allow(clippy::too_many_arguments)]

use rand::Rng;
use smg_autodiff::{MessageAct, Scalar, Var};
use smg_nn::{Dropout, Init, Linear, MlpBlock, NnError, ParamStore, Session};

use crate::graph::EdgeIndex;

/// `fc1(concat(x[src], x[dst], extra…)) ` computed as `W_s·x` and `W_r·x` per node, gathered
/// onto edges, plus `W_e·extra` on the edges, plus the bias.
pub(crate) fn edge_first_layer<T: Scalar>(
    s: &mut Session<T>,
    p: &ParamStore<T>,
    fc: &Linear,
    x: Var,
    g: &EdgeIndex,
    extra: Option<Var>,
) -> Var {
    let d = s.tape.shape(x).0;
    let ws = fc.weight_cols(s, p, 0, d);
    let wr = fc.weight_cols(s, p, d, d);
    let a = s.tape.matmul(ws, x);
    let b = s.tape.matmul(wr, x);
    let mut y = s.tape.gather_add_cols(a, &g.src, b, &g.dst);
    if let Some(e) = extra {
        let de = s.tape.shape(e).0;
        let we = fc.weight_cols(s, p, 2 * d, de);
        let pe = s.tape.matmul(we, e);
        y = s.tape.add(y, pe);
    }
    fc.bias_add(s, p, y)
}

/// Sum of the incoming edge features of every node (absent edges excluded).
pub(crate) fn edge_to_node<T: Scalar>(s: &mut Session<T>, e: Var, g: &EdgeIndex) -> Var {
    if g.all_present {
        s.tape.scatter_add_cols(e, &g.dst, g.node_cols())
    } else {
        let pe = s.tape.gather_cols(e, &g.present_edges);
        s.tape.scatter_add_cols(pe, &g.present_dst, g.node_cols())
    }
}

fn mask(g: &EdgeIndex, edges: bool) -> Option<&[bool]> {
    if g.all_present {
        None
    } else if edges {
        Some(&g.edge_mask)
    } else {
        Some(&g.node_mask)
    }
}

/// NRI's MLP encoder (with or without the factor-graph path).
///
/// ```text
/// h = mlp1(x)                             MLP(T·D, H, H)   on nodes
/// e = mlp2(node2edge(h))                  MLP(2H, H, H)    on edges, e_skip = e
/// factor:    v = mlp3(edge2node(e)/N)     MLP(H, H, H)     on nodes
///            e = mlp4(concat(node2edge(v), e_skip))  MLP(3H, H, H)
/// no factor: e = mlp4(concat(mlp3(e), e_skip))        MLP(2H, H, H)
/// logits = fc_out(e)                      Linear(H, K)
/// ```
#[derive(Clone, Debug)]
pub struct MlpEncoder {
    /// Node MLP on the flattened trajectories.
    pub mlp1: MlpBlock,
    /// First edge MLP.
    pub mlp2: MlpBlock,
    /// Node MLP (factor graph) or second edge MLP.
    pub mlp3: MlpBlock,
    /// Final edge MLP.
    pub mlp4: MlpBlock,
    /// Edge-type logits.
    pub fc_out: Linear,
    /// Factor-graph path.
    pub factor: bool,
}

impl MlpEncoder {
    /// Registers the encoder under `name` (`encoder.mlp1.fc1.weight`, …).
    pub fn new<T: Scalar>(
        store: &mut ParamStore<T>,
        name: &str,
        n_in: usize,
        hidden: usize,
        edge_types: usize,
        dropout: f64,
        factor: bool,
        rng: &mut impl Rng,
    ) -> Result<Self, NnError> {
        let h = hidden;
        let mlp1 = MlpBlock::new(store, &format!("{name}.mlp1"), n_in, h, h, dropout, rng)?;
        let mlp2 = MlpBlock::new(store, &format!("{name}.mlp2"), 2 * h, h, h, dropout, rng)?;
        let mlp3 = MlpBlock::new(store, &format!("{name}.mlp3"), h, h, h, dropout, rng)?;
        let n4 = if factor { 3 * h } else { 2 * h };
        let mlp4 = MlpBlock::new(store, &format!("{name}.mlp4"), n4, h, h, dropout, rng)?;
        let fc_out = Linear::new(
            store,
            &format!("{name}.fc_out"),
            h,
            edge_types,
            true,
            Init::XavierNormal { bias: 0.1 },
            rng,
        )?;
        Ok(Self {
            mlp1,
            mlp2,
            mlp3,
            mlp4,
            fc_out,
            factor,
        })
    }

    /// Trainable scalars.
    pub fn num_params(&self) -> usize {
        self.mlp1.num_params()
            + self.mlp2.num_params()
            + self.mlp3.num_params()
            + self.mlp4.num_params()
            + self.fc_out.num_params()
    }

    /// Edge-type logits `K × (B·E)` from node trajectories `x` (`T·D × B·N`).
    ///
    /// # Panics
    /// If `x`'s shape does not fit the layer or `graph` (a building block: [`crate::Nri`]
    /// checks its inputs and returns errors instead).
    pub fn forward<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        x: Var,
        g: &EdgeIndex,
    ) -> Var {
        let h = self.mlp1.forward(s, p, x, mask(g, false));
        let e = edge_first_layer(s, p, &self.mlp2.fc1, h, g, None);
        let e = self.mlp2.after_fc1(s, p, e, mask(g, true));
        let skip = e;
        let e = if self.factor {
            let agg = edge_to_node(s, e, g);
            let agg = s.tape.scale(agg, T::ONE / T::from_usize(g.nodes));
            let v = self.mlp3.forward(s, p, agg, mask(g, false));
            let e = edge_first_layer(s, p, &self.mlp4.fc1, v, g, Some(skip));
            self.mlp4.after_fc1(s, p, e, mask(g, true))
        } else {
            let e3 = self.mlp3.forward(s, p, e, mask(g, true));
            let e = self.mlp4.fc1.forward_concat(s, p, &[e3, skip]);
            self.mlp4.after_fc1(s, p, e, mask(g, true))
        };
        self.fc_out.forward(s, p, e)
    }
}

fn linears<T: Scalar>(
    store: &mut ParamStore<T>,
    name: &str,
    count: usize,
    n_in: usize,
    n_out: usize,
    rng: &mut impl Rng,
) -> Result<Vec<Linear>, NnError> {
    (0..count)
        .map(|k| {
            Linear::new(
                store,
                &format!("{name}.{k}"),
                n_in,
                n_out,
                true,
                Init::PyTorch,
                rng,
            )
        })
        .collect()
}

/// Σ over message types of `act(fc2_k(dropout(act(fc1_k(concat(x_s, x_r)))))) · z_k`, summed
/// over the incoming edges of every node (`H × B·N`).
///
/// Without active dropout this is one fused [`smg_autodiff::Tape::edge_messages`] per type,
/// which never materialises the edge-level intermediates; with dropout between the two
/// layers it is written out op by op.
///
/// `x = None` stands for all-zero node features (the RNN decoder's initial hidden state).
/// Every edge then carries the same message `m = act(fc2(act(b1)))`, so without active
/// dropout it is computed once and spread as `m · Σ_{incoming} z_k` — the same function at a
/// fraction of the cost; with dropout (a different mask per edge) the zeros are materialised.
fn messages<T: Scalar>(
    s: &mut Session<T>,
    p: &ParamStore<T>,
    fc1: &[Linear],
    fc2: &[Linear],
    types: std::ops::Range<usize>,
    x: Option<Var>,
    z: &[Var],
    g: &EdgeIndex,
    dropout: Dropout,
    tanh: bool,
) -> Option<Var> {
    let fused = dropout.p == 0.0 || !s.training();
    let act = |s: &mut Session<T>, v: Var| if tanh { s.tape.tanh(v) } else { s.tape.relu(v) };
    let x = match x {
        Some(x) => x,
        None if fused => {
            let mut acc: Option<Var> = None;
            for k in types {
                let h1 = match fc1[k].bias {
                    Some(b) => {
                        let b = s.param(p, b);
                        act(s, b)
                    }
                    None => s.tape.full(fc1[k].out_features, 1, T::ZERO),
                };
                let m = fc2[k].forward(s, p, h1);
                let m = act(s, m);
                let wsum = s.tape.scatter_add_cols(z[k], &g.dst, g.node_cols());
                let agg = s.tape.matmul(m, wsum);
                acc = Some(match acc {
                    None => agg,
                    Some(a) => s.tape.add(a, agg),
                });
            }
            return acc;
        }
        None => s.tape.full(fc1[0].in_features / 2, g.node_cols(), T::ZERO),
    };
    let mut acc: Option<Var> = None;
    for k in types {
        let agg = if fused {
            let d = s.tape.shape(x).0;
            let ws = fc1[k].weight_cols(s, p, 0, d);
            let wr = fc1[k].weight_cols(s, p, d, d);
            let ps = s.tape.matmul(ws, x);
            let pr = s.tape.matmul(wr, x);
            let b1 = fc1[k].bias.map(|b| s.param(p, b));
            let w2 = s.param(p, fc2[k].weight);
            let b2 = fc2[k].bias.map(|b| s.param(p, b));
            let act = if tanh {
                MessageAct::Tanh
            } else {
                MessageAct::Relu
            };
            s.tape
                .edge_messages(ps, pr, b1, w2, b2, z[k], &g.src, &g.dst, g.node_cols(), act)
        } else {
            let m = edge_first_layer(s, p, &fc1[k], x, g, None);
            let m = act(s, m);
            let m = dropout.forward(s, m);
            let m = fc2[k].forward(s, p, m);
            let m = act(s, m);
            let m = s.tape.mul_row(m, z[k]);
            s.tape.scatter_add_cols(m, &g.dst, g.node_cols())
        };
        acc = Some(match acc {
            None => agg,
            Some(a) => s.tape.add(a, agg),
        });
    }
    acc
}

/// The decoders' output MLP after its first layer `o`, and the residual:
/// `state + fc3(dropout(ReLU(fc2(dropout(ReLU(o))))))`.
fn output_head<T: Scalar>(
    s: &mut Session<T>,
    p: &ParamStore<T>,
    o: Var,
    fc2: &Linear,
    fc3: &Linear,
    dropout: Dropout,
    state: Var,
) -> Var {
    let o = s.tape.relu(o);
    let o = dropout.forward(s, o);
    let o = fc2.forward(s, p, o);
    let o = s.tape.relu(o);
    let o = dropout.forward(s, o);
    let delta = fc3.forward(s, p, o);
    s.tape.add(state, delta)
}

/// NRI's Markovian MLP decoder with per-edge-type message MLPs and residual prediction.
///
/// ```text
/// msgs = Σ_k ReLU(msg_fc2[k](dropout(ReLU(msg_fc1[k](concat(x_s, x_r)))))) · z_k
/// agg  = Σ over incoming edges
/// x'   = x_state + out_fc3(dropout(ReLU(out_fc2(dropout(ReLU(out_fc1(concat(x, agg))))))))
/// ```
#[derive(Clone, Debug)]
pub struct MlpDecoder {
    /// First message layers, one per edge type (`2D → H`).
    pub msg_fc1: Vec<Linear>,
    /// Second message layers (`H → H`).
    pub msg_fc2: Vec<Linear>,
    /// Output MLP (`D + H → H`).
    pub out_fc1: Linear,
    /// `H → H`.
    pub out_fc2: Linear,
    /// `H → Ds` (the state only; actions are re-attached, never predicted).
    pub out_fc3: Linear,
    /// Dropout.
    pub dropout: Dropout,
}

impl MlpDecoder {
    /// Registers the decoder: node inputs of `d_in = Ds + F` features, predicting `ds`.
    pub fn new<T: Scalar>(
        store: &mut ParamStore<T>,
        name: &str,
        d_in: usize,
        ds: usize,
        hidden: usize,
        edge_types: usize,
        dropout: f64,
        rng: &mut impl Rng,
    ) -> Result<Self, NnError> {
        let h = hidden;
        Ok(Self {
            msg_fc1: linears(
                store,
                &format!("{name}.msg_fc1"),
                edge_types,
                2 * d_in,
                h,
                rng,
            )?,
            msg_fc2: linears(store, &format!("{name}.msg_fc2"), edge_types, h, h, rng)?,
            out_fc1: Linear::new(
                store,
                &format!("{name}.out_fc1"),
                d_in + h,
                h,
                true,
                Init::PyTorch,
                rng,
            )?,
            out_fc2: Linear::new(
                store,
                &format!("{name}.out_fc2"),
                h,
                h,
                true,
                Init::PyTorch,
                rng,
            )?,
            out_fc3: Linear::new(
                store,
                &format!("{name}.out_fc3"),
                h,
                ds,
                true,
                Init::PyTorch,
                rng,
            )?,
            dropout: Dropout::new(dropout)?,
        })
    }

    /// Trainable scalars.
    pub fn num_params(&self) -> usize {
        self.msg_fc1
            .iter()
            .chain(&self.msg_fc2)
            .map(Linear::num_params)
            .sum::<usize>()
            + self.out_fc1.num_params()
            + self.out_fc2.num_params()
            + self.out_fc3.num_params()
    }

    /// One step: `x` (`D × B·N`, state then actions), `state` (`Ds × B·N`, the state part of
    /// `x`), `z[k]` (`1 × B·E` edge weights of type k, zero on absent edges). Returns the next
    /// state.
    ///
    /// # Panics
    /// If the shapes of `x`, `state` or `z` do not fit the layer or `graph`, or `types` names
    /// an edge type the layer does not have (a building block: [`crate::Nri`] checks its
    /// inputs and returns errors instead).
    pub fn step<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        x: Var,
        state: Var,
        z: &[Var],
        types: std::ops::Range<usize>,
        g: &EdgeIndex,
    ) -> Var {
        let msgs = messages(
            s,
            p,
            &self.msg_fc1,
            &self.msg_fc2,
            types,
            Some(x),
            z,
            g,
            self.dropout,
            false,
        );
        let h = self.out_fc1.out_features;
        let agg = match msgs {
            Some(m) => m,
            None => s.tape.full(h, g.node_cols(), T::ZERO),
        };
        let o = self.out_fc1.forward_concat(s, p, &[x, agg]);
        output_head(s, p, o, &self.out_fc2, &self.out_fc3, self.dropout, state)
    }
}

/// NRI's GRU decoder, exactly as the reference writes it: messages from the hidden states,
/// and gates that read the aggregated messages.
///
/// ```text
/// msgs = Σ_k tanh(msg_fc2[k](dropout(tanh(msg_fc1[k](concat(h_s, h_r)))))) · z_k / K'
/// agg  = Σ over incoming edges / norm            (norm = D as the reference, or N − 1)
/// r = σ(input_r(x) + hidden_r(agg));  i = σ(input_i(x) + hidden_i(agg))
/// n = tanh(input_n(x) + r ⊙ hidden_h(agg));  h' = (1 − i) ⊙ n + i ⊙ h
/// x' = x_state + out_fc3(dropout(ReLU(out_fc2(dropout(ReLU(out_fc1(h')))))))
/// ```
#[derive(Clone, Debug)]
pub struct RnnDecoder {
    /// First message layers (`2H → H`), one per edge type.
    pub msg_fc1: Vec<Linear>,
    /// Second message layers (`H → H`).
    pub msg_fc2: Vec<Linear>,
    /// `H → H`, no bias.
    pub hidden_r: Linear,
    /// `H → H`, no bias.
    pub hidden_i: Linear,
    /// `H → H`, no bias.
    pub hidden_h: Linear,
    /// `D → H`.
    pub input_r: Linear,
    /// `D → H`.
    pub input_i: Linear,
    /// `D → H`.
    pub input_n: Linear,
    /// `H → H`.
    pub out_fc1: Linear,
    /// `H → H`.
    pub out_fc2: Linear,
    /// `H → Ds`.
    pub out_fc3: Linear,
    /// Dropout.
    pub dropout: Dropout,
    /// Hidden size.
    pub hidden: usize,
}

impl RnnDecoder {
    /// Registers the decoder: node inputs of `d_in = Ds + F` features, predicting `ds`.
    pub fn new<T: Scalar>(
        store: &mut ParamStore<T>,
        name: &str,
        d_in: usize,
        ds: usize,
        hidden: usize,
        edge_types: usize,
        dropout: f64,
        rng: &mut impl Rng,
    ) -> Result<Self, NnError> {
        let h = hidden;
        let lin = |store: &mut ParamStore<T>, n: &str, i, o, bias, rng: &mut _| {
            Linear::new(
                store,
                &format!("{name}.{n}"),
                i,
                o,
                bias,
                Init::PyTorch,
                rng,
            )
        };
        Ok(Self {
            msg_fc1: linears(store, &format!("{name}.msg_fc1"), edge_types, 2 * h, h, rng)?,
            msg_fc2: linears(store, &format!("{name}.msg_fc2"), edge_types, h, h, rng)?,
            hidden_r: lin(store, "hidden_r", h, h, false, rng)?,
            hidden_i: lin(store, "hidden_i", h, h, false, rng)?,
            hidden_h: lin(store, "hidden_h", h, h, false, rng)?,
            input_r: lin(store, "input_r", d_in, h, true, rng)?,
            input_i: lin(store, "input_i", d_in, h, true, rng)?,
            input_n: lin(store, "input_n", d_in, h, true, rng)?,
            out_fc1: lin(store, "out_fc1", h, h, true, rng)?,
            out_fc2: lin(store, "out_fc2", h, h, true, rng)?,
            out_fc3: lin(store, "out_fc3", h, ds, true, rng)?,
            dropout: Dropout::new(dropout)?,
            hidden: h,
        })
    }

    /// Trainable scalars.
    pub fn num_params(&self) -> usize {
        self.msg_fc1
            .iter()
            .chain(&self.msg_fc2)
            .map(Linear::num_params)
            .sum::<usize>()
            + [
                &self.hidden_r,
                &self.hidden_i,
                &self.hidden_h,
                &self.input_r,
                &self.input_i,
                &self.input_n,
                &self.out_fc1,
                &self.out_fc2,
                &self.out_fc3,
            ]
            .iter()
            .map(|l| l.num_params())
            .sum::<usize>()
    }

    /// One step: node inputs `x` (`D × B·N`), their state part `state`, the hidden state
    /// `hid` (`H × B·N`; `None` for the all-zero initial state, whose messages are computed
    /// once instead of per edge), edge weights `z`. Returns `(next state, next hidden)`.
    ///
    /// # Panics
    /// As [`MlpDecoder::step`], for these inputs and `hid`.
    pub fn step<T: Scalar>(
        &self,
        s: &mut Session<T>,
        p: &ParamStore<T>,
        x: Var,
        state: Var,
        hid: Option<Var>,
        z: &[Var],
        types: std::ops::Range<usize>,
        norm_types: usize,
        agg_div: usize,
        g: &EdgeIndex,
    ) -> (Var, Var) {
        let msgs = messages(
            s,
            p,
            &self.msg_fc1,
            &self.msg_fc2,
            types,
            hid,
            z,
            g,
            self.dropout,
            true,
        );
        let agg = match msgs {
            Some(a) => {
                let d = T::ONE / (T::from_usize(norm_types.max(1)) * T::from_usize(agg_div.max(1)));
                s.tape.scale(a, d)
            }
            None => s.tape.full(self.hidden, g.node_cols(), T::ZERO),
        };
        let ir = self.input_r.forward(s, p, x);
        let hr = self.hidden_r.forward(s, p, agg);
        let r = s.tape.add(ir, hr);
        let r = s.tape.sigmoid(r);
        let ii = self.input_i.forward(s, p, x);
        let hi = self.hidden_i.forward(s, p, agg);
        let i = s.tape.add(ii, hi);
        let i = s.tape.sigmoid(i);
        let inn = self.input_n.forward(s, p, x);
        let hh = self.hidden_h.forward(s, p, agg);
        let rh = s.tape.mul(r, hh);
        let n = s.tape.add(inn, rh);
        let n = s.tape.tanh(n);
        // h' = n + i ⊙ (h − n)
        let h_new = match hid {
            Some(hid) => {
                let dh = s.tape.sub(hid, n);
                let idh = s.tape.mul(i, dh);
                s.tape.add(n, idh)
            }
            None => {
                let idh = s.tape.mul(i, n);
                s.tape.sub(n, idh)
            }
        };
        let o = self.out_fc1.forward(s, p, h_new);
        let next = output_head(s, p, o, &self.out_fc2, &self.out_fc3, self.dropout, state);
        (next, h_new)
    }
}

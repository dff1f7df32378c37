//! The fused edge-message layer: the whole two-layer message MLP of NRI-style message passing,
//! weighted per edge and summed onto receivers, in one operation that streams over blocks of
//! edges.
//!
//! Written as separate tape operations, every edge-level intermediate (`H × E` each: the
//! gathered first layer, its activation, the second layer, its activation, the weighted
//! messages) is written to memory in the forward pass and read back — together with as many
//! gradient buffers — in the backward pass. At NRI sizes (E = 4224 edge columns per batch) each
//! of them is 4 MiB, so a training step moves gigabytes and the two cores of a small machine
//! saturate their memory bandwidth long before their arithmetic units. The fused operation
//! works on [`BLOCK`] edge columns at a time, keeps them in cache from gather to scatter, and
//! stores one `H × E` matrix (the second activation) for the backward pass, which recomputes
//! the cheap first layer instead of storing it.

use faer::{Accum, Mat};

use crate::kernels;
use crate::scalar::Scalar;
use crate::tape::{Node, Op, Pool, Tape, Var};

/// Edge columns processed together: small enough that the block's buffers (`H × BLOCK` each)
/// stay in a core's L2 cache, large enough that the block products run at full speed.
pub(crate) const BLOCK: usize = 256;

/// The activation of both layers of a fused message MLP ([`Tape::edge_messages`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MessageAct {
    /// `max(x, 0)` (NRI's MLP decoder).
    Relu,
    /// `tanh(x)` (NRI's RNN decoder).
    Tanh,
}

impl MessageAct {
    #[inline]
    fn apply<T: Scalar>(self, x: T) -> T {
        match self {
            // NaN passes through (as PyTorch's ReLU); identical to `max(x, 0)` otherwise
            MessageAct::Relu => {
                if x <= T::ZERO {
                    T::ZERO
                } else {
                    x
                }
            }
            MessageAct::Tanh => x.tanh(),
        }
    }

    /// Derivative expressed through the activation's output `y`.
    #[inline]
    fn deriv_from_output<T: Scalar>(self, y: T) -> T {
        match self {
            MessageAct::Relu => {
                if y > T::ZERO {
                    T::ONE
                } else {
                    T::ZERO
                }
            }
            MessageAct::Tanh => T::ONE - y * y,
        }
    }
}

/// Operand indices of a recorded [`Op::EdgeMessages`] (`u32::MAX` for an absent bias).
#[derive(Clone, Copy, Debug)]
pub(crate) struct EdgeMessagesOp {
    pub(crate) ps: u32,
    pub(crate) pr: u32,
    pub(crate) b1: u32,
    pub(crate) w2: u32,
    pub(crate) b2: u32,
    pub(crate) weight: u32,
    /// The stored second activation (`H₂ × E`), a constant node recorded just before.
    pub(crate) aux: u32,
    /// `src` then `dst` in the tape's index arena.
    pub(crate) start: u32,
    pub(crate) len: u32,
    pub(crate) act: MessageAct,
}

/// `h1[:, j] = act(ps[:, src[j]] + pr[:, dst[j]] + b1)` for the `n` edges of a block.
#[inline(always)]
fn first_layer<T: Scalar>(
    h1: &mut Mat<T>,
    ps: &Mat<T>,
    pr: &Mat<T>,
    b1: Option<&Mat<T>>,
    src: &[usize],
    dst: &[usize],
    f: impl Fn(T) -> T + Copy,
) {
    for (j, (&s, &d)) in src.iter().zip(dst).enumerate() {
        let out = h1.col_as_slice_mut(j);
        let (a, b) = (ps.col_as_slice(s), pr.col_as_slice(d));
        match b1 {
            Some(bias) => {
                let c = bias.col_as_slice(0);
                for (((o, &x), &y), &z) in out.iter_mut().zip(a).zip(b).zip(c) {
                    *o = f(x + y + z);
                }
            }
            None => {
                for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
                    *o = f(x + y);
                }
            }
        }
    }
}

fn check_shape<T: Scalar>(what: &str, m: &Mat<T>, r: usize, c: usize) {
    assert!(
        m.nrows() == r && m.ncols() == c,
        "smg-autodiff edge_messages: {what} is {}x{}, expected {r}x{c}",
        m.nrows(),
        m.ncols()
    );
}

/// The operands of one forward pass of [`Tape::edge_messages`].
struct Forward<'a, T> {
    ps: &'a Mat<T>,
    pr: &'a Mat<T>,
    b1: Option<&'a Mat<T>>,
    w2: &'a Mat<T>,
    b2: Option<&'a Mat<T>>,
    weight: &'a Mat<T>,
    src: &'a [usize],
    dst: &'a [usize],
    /// Whether `aux` holds all `E` columns (recorded for backward) or one block (scratch).
    store: bool,
    par: faer::Par,
}

impl<T: Scalar> Forward<'_, T> {
    /// Block by block: first layer into `h1`, second layer into `aux`, activation, weight and
    /// receiver sum into `out`. Monomorphised per activation `f` so the loops vectorise.
    #[inline(always)]
    fn run(&self, h1: &mut Mat<T>, aux: &mut Mat<T>, out: &mut Mat<T>, f: impl Fn(T) -> T + Copy) {
        let e = self.src.len();
        let bs = h1.ncols();
        for c0 in (0..e).step_by(bs) {
            let n = bs.min(e - c0);
            let (bsrc, bdst) = (&self.src[c0..c0 + n], &self.dst[c0..c0 + n]);
            first_layer(h1, self.ps, self.pr, self.b1, bsrc, bdst, f);
            let a0 = if self.store { c0 } else { 0 };
            crate::kernels::matmul(
                aux.as_mut().subcols_mut(a0, n),
                Accum::Replace,
                self.w2.as_ref(),
                h1.as_ref().subcols(0, n),
                T::ONE,
                self.par,
            );
            for (j, &d) in bdst.iter().enumerate() {
                let w = self.weight[(0, c0 + j)];
                let col = aux.col_as_slice_mut(a0 + j);
                let o = out.col_as_slice_mut(d);
                match self.b2 {
                    Some(b) => {
                        for ((y, o), &bv) in col.iter_mut().zip(o).zip(b.col_as_slice(0)) {
                            *y = f(*y + bv);
                            *o += *y * w;
                        }
                    }
                    None => {
                        for (y, o) in col.iter_mut().zip(o) {
                            *y = f(*y);
                            *o += *y * w;
                        }
                    }
                }
            }
        }
    }
}

impl<T: Scalar> Tape<T> {
    /// The fused two-layer message MLP of message passing, weighted per edge and summed onto
    /// the receivers:
    ///
    /// ```text
    /// h1_e  = act(ps[:, src[e]] + pr[:, dst[e]] + b1)      (H₁ per edge)
    /// m_e   = act(w2 · h1_e + b2) · weight[e]              (H₂ per edge)
    /// out[:, n] = Σ_{e : dst[e] = n} m_e                    (H₂ × n_out)
    /// ```
    ///
    /// `ps` and `pr` are the first layer's products computed per node (`W_s·X`, `W_r·X`: the
    /// first layer of an edge MLP on `concat(x_src, x_dst)` splits this way), `weight` is
    /// `1 × E` (an edge type's probability, zero on absent edges). The result equals the
    /// composition of [`Tape::gather_add_cols`], bias, activation, [`Tape::linear`],
    /// activation, [`Tape::mul_row`] and [`Tape::scatter_add_cols`] — up to rounding — but
    /// runs block by block over the edges and keeps a single `H₂ × E` matrix for the backward
    /// pass instead of about ten (see the module documentation). Sums run in edge order, so
    /// results are deterministic.
    ///
    /// # Panics
    /// On inconsistent shapes or out-of-range indices (programmer errors).
    #[allow(clippy::too_many_arguments)]
    pub fn edge_messages(
        &mut self,
        ps: Var,
        pr: Var,
        b1: Option<Var>,
        w2: Var,
        b2: Option<Var>,
        weight: Var,
        src: &[usize],
        dst: &[usize],
        n_out: usize,
        act: MessageAct,
    ) -> Var {
        let (ips, ipr, iw2, iwt) = (self.id(ps), self.id(pr), self.id(w2), self.id(weight));
        let ib1 = b1.map(|v| self.id(v));
        let ib2 = b2.map(|v| self.id(v));
        let e = src.len();
        assert!(
            dst.len() == e,
            "smg-autodiff edge_messages: {} senders but {} receivers",
            e,
            dst.len()
        );
        let h1n = self.val(ips).nrows();
        let (ns, nr) = (self.val(ips).ncols(), self.val(ipr).ncols());
        check_shape("pr", self.val(ipr), h1n, nr);
        let h2n = self.val(iw2).nrows();
        check_shape("w2", self.val(iw2), h2n, h1n);
        check_shape("weight", self.val(iwt), 1, e);
        if let Some(i) = ib1 {
            check_shape("b1", self.val(i), h1n, 1);
        }
        if let Some(i) = ib2 {
            check_shape("b2", self.val(i), h2n, 1);
        }
        if let Some(&bad) = src.iter().find(|&&k| k >= ns) {
            panic!("smg-autodiff edge_messages: sender {bad} out of range for {ns} columns");
        }
        if let Some(&bad) = dst.iter().find(|&&k| k >= nr || k >= n_out) {
            panic!(
                "smg-autodiff edge_messages: receiver {bad} out of range for {nr} columns / {n_out} outputs"
            );
        }
        let rg = [Some(ips), Some(ipr), ib1, Some(iw2), ib2, Some(iwt)]
            .into_iter()
            .flatten()
            .any(|i| self.rg(i));
        let store = rg && self.is_recording();

        let bs = BLOCK.min(e.max(1));
        let mut h1 = self.pool.take(h1n, bs);
        let mut aux = if store {
            self.pool.take(h2n, e)
        } else {
            self.pool.take(h2n, bs)
        };
        let mut out = self.pool.take_zeroed(h2n, n_out);
        let par = crate::par();
        {
            let (psm, prm, w2m, wtm) = (self.val(ips), self.val(ipr), self.val(iw2), self.val(iwt));
            let b1m = ib1.map(|i| self.val(i));
            let b2m = ib2.map(|i| self.val(i));
            let bufs = Forward {
                ps: psm,
                pr: prm,
                b1: b1m,
                w2: w2m,
                b2: b2m,
                weight: wtm,
                src,
                dst,
                store,
                par,
            };
            match act {
                MessageAct::Relu => bufs.run(&mut h1, &mut aux, &mut out, |x| act.apply(x)),
                MessageAct::Tanh => bufs.run(&mut h1, &mut aux, &mut out, |x: T| x.tanh()),
            }
        }
        self.pool.give(h1);
        let aux_idx = if store {
            self.push(Op::Constant, aux, false).idx
        } else {
            self.pool.give(aux);
            u32::MAX
        };
        let start = self.indices.len() as u32;
        self.indices.extend_from_slice(src);
        self.indices.extend_from_slice(dst);
        self.push(
            Op::EdgeMessages(EdgeMessagesOp {
                ps: ips,
                pr: ipr,
                b1: ib1.unwrap_or(u32::MAX),
                w2: iw2,
                b2: ib2.unwrap_or(u32::MAX),
                weight: iwt,
                aux: aux_idx,
                start,
                len: e as u32,
                act,
            }),
            out,
            rg,
        )
    }
}

/// Adds `local` into node `j`'s gradient slot (moving it in when the slot is empty).
fn deposit<T: Scalar>(
    slots: &mut [Option<Mat<T>>],
    pool: &mut Pool<T>,
    nodes: &[Node<T>],
    j: u32,
    local: Mat<T>,
) {
    let j = j as usize;
    if !nodes[j].requires_grad {
        pool.give(local);
        return;
    }
    match &mut slots[j] {
        Some(d) => {
            for c in 0..d.ncols() {
                for (d, &x) in d.col_as_slice_mut(c).iter_mut().zip(local.col_as_slice(c)) {
                    *d += x;
                }
            }
            pool.give(local);
        }
        s @ None => *s = Some(local),
    }
}

/// The backward pass of [`Tape::edge_messages`]: recomputes each block's first layer, and
/// deposits the gradients of every operand that takes one.
#[allow(clippy::too_many_arguments)]
pub(crate) fn backward<T: Scalar>(
    op: EdgeMessagesOp,
    g: &Mat<T>,
    values: &[Mat<T>],
    nodes: &[Node<T>],
    slots: &mut [Option<Mat<T>>],
    indices: &[usize],
    pool: &mut Pool<T>,
    par: faer::Par,
) {
    let relu = MessageAct::Relu;
    match op.act {
        MessageAct::Relu => backward_impl(
            op,
            (g, values, nodes, slots, indices, pool, par),
            |x| relu.apply(x),
            |y| relu.deriv_from_output(y),
        ),
        MessageAct::Tanh => backward_impl(
            op,
            (g, values, nodes, slots, indices, pool, par),
            |x: T| x.tanh(),
            |y: T| T::ONE - y * y,
        ),
    }
}

type BackwardArgs<'a, T> = (
    &'a Mat<T>,
    &'a [Mat<T>],
    &'a [Node<T>],
    &'a mut [Option<Mat<T>>],
    &'a [usize],
    &'a mut Pool<T>,
    faer::Par,
);

/// [`backward`] monomorphised per activation `f` and its derivative through the output `d`.
#[inline(always)]
fn backward_impl<T: Scalar>(
    op: EdgeMessagesOp,
    args: BackwardArgs<'_, T>,
    f: impl Fn(T) -> T + Copy,
    deriv: impl Fn(T) -> T + Copy,
) {
    let (g, values, nodes, slots, indices, pool, par) = args;
    let rg = |j: u32| j != u32::MAX && nodes[j as usize].requires_grad;
    let (e, s0) = (op.len as usize, op.start as usize);
    let (src, dst) = (&indices[s0..s0 + e], &indices[s0 + e..s0 + 2 * e]);
    let (psm, prm, w2m, wtm) = (
        &values[op.ps as usize],
        &values[op.pr as usize],
        &values[op.w2 as usize],
        &values[op.weight as usize],
    );
    let b1m = (op.b1 != u32::MAX).then(|| &values[op.b1 as usize]);
    let h2 = &values[op.aux as usize];
    let (h1n, h2n) = (psm.nrows(), w2m.nrows());

    let zeroed =
        |pool: &mut Pool<T>, r: usize, c: usize, on: bool| on.then(|| pool.take_zeroed(r, c));
    let mut dps = zeroed(pool, h1n, psm.ncols(), rg(op.ps));
    let mut dpr = zeroed(pool, h1n, prm.ncols(), rg(op.pr));
    let mut db1 = zeroed(pool, h1n, 1, rg(op.b1));
    let mut dw2 = zeroed(pool, h2n, h1n, rg(op.w2));
    let mut db2 = zeroed(pool, h2n, 1, rg(op.b2));
    let mut dwt = zeroed(pool, 1, e, rg(op.weight));
    let need_h1 = dps.is_some() || dpr.is_some() || db1.is_some();

    let bs = BLOCK.min(e.max(1));
    let mut h1 = pool.take(h1n, bs);
    let mut gz = pool.take(h2n, bs);
    let mut gh = pool.take(h1n, bs);
    for c0 in (0..e).step_by(bs) {
        let n = bs.min(e - c0);
        let (bsrc, bdst) = (&src[c0..c0 + n], &dst[c0..c0 + n]);
        // Gradient at the second layer's pre-activation, and at the edge weights.
        for (j, &r) in bdst.iter().enumerate() {
            let ed = c0 + j;
            let gm = g.col_as_slice(r);
            let y = h2.col_as_slice(ed);
            let w = wtm[(0, ed)];
            if let Some(d) = &mut dwt {
                d[(0, ed)] = kernels::dot(gm, y);
            }
            let gzc = gz.col_as_slice_mut(j);
            // One pass: the pre-activation gradient and (in edge order) the second bias.
            match &mut db2 {
                Some(d) => {
                    let d = d.col_as_slice_mut(0);
                    for (((o, &gmv), &yv), acc) in gzc.iter_mut().zip(gm).zip(y).zip(d) {
                        *o = gmv * w * deriv(yv);
                        *acc += *o;
                    }
                }
                None => {
                    for ((o, &gmv), &yv) in gzc.iter_mut().zip(gm).zip(y) {
                        *o = gmv * w * deriv(yv);
                    }
                }
            }
        }
        if dw2.is_some() || need_h1 {
            first_layer(&mut h1, psm, prm, b1m, bsrc, bdst, f);
        }
        if let Some(d) = &mut dw2 {
            crate::kernels::matmul(
                d.as_mut(),
                Accum::Add,
                gz.as_ref().subcols(0, n),
                h1.as_ref().subcols(0, n).transpose(),
                T::ONE,
                par,
            );
        }
        if need_h1 {
            crate::kernels::matmul(
                gh.as_mut().subcols_mut(0, n),
                Accum::Replace,
                w2m.transpose(),
                gz.as_ref().subcols(0, n),
                T::ONE,
                par,
            );
            // One pass per edge: the first activation's derivative, the first bias, and the
            // scatter onto senders and receivers (each sum in edge order).
            for j in 0..n {
                let gc = gh.col_as_slice_mut(j);
                let hc = h1.col_as_slice(j);
                match (&mut db1, &mut dps, &mut dpr) {
                    (Some(b), Some(s), Some(r)) => {
                        let b = b.col_as_slice_mut(0);
                        let (sc, rc) = (s.col_as_slice_mut(bsrc[j]), r.col_as_slice_mut(bdst[j]));
                        for ((((g, &y), bo), so), ro) in
                            gc.iter_mut().zip(hc).zip(b).zip(sc).zip(rc)
                        {
                            let x = *g * deriv(y);
                            *bo += x;
                            *so += x;
                            *ro += x;
                        }
                    }
                    (db1, dps, dpr) => {
                        for (o, &y) in gc.iter_mut().zip(hc) {
                            *o *= deriv(y);
                        }
                        let gc = gh.col_as_slice(j);
                        if let Some(d) = db1 {
                            for (o, &x) in d.col_as_slice_mut(0).iter_mut().zip(gc) {
                                *o += x;
                            }
                        }
                        if let Some(d) = dps {
                            for (o, &x) in d.col_as_slice_mut(bsrc[j]).iter_mut().zip(gc) {
                                *o += x;
                            }
                        }
                        if let Some(d) = dpr {
                            for (o, &x) in d.col_as_slice_mut(bdst[j]).iter_mut().zip(gc) {
                                *o += x;
                            }
                        }
                    }
                }
            }
        }
    }
    pool.give(h1);
    pool.give(gz);
    pool.give(gh);
    for (j, local) in [
        (op.ps, dps),
        (op.pr, dpr),
        (op.b1, db1),
        (op.w2, dw2),
        (op.b2, db2),
        (op.weight, dwt),
    ] {
        if let Some(m) = local {
            deposit(slots, pool, nodes, j, m);
        }
    }
}

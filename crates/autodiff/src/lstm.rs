//! The fused LSTM cell ([`Tape::lstm_cell`]).
//!
//! Written as separate tape operations, one LSTM cell update is about sixteen of them (the
//! two gate products' sum, two bias broadcasts, four slices, three activations, three
//! products and a sum), each storing a `H × B` or `4H × B` matrix and sweeping it again in
//! backward. The fused cell records three nodes — the gate activations (`4H × B`), `c` and
//! `h` — computes each in one pass, and in backward evaluates exactly the expressions of the
//! unfused composition in the same order (including the additions to zero-filled gradient
//! buffers that the slices perform), so its values and gradients are bit-identical to it
//! (`tests/lstm_cell.rs`).

use faer::Mat;

use crate::backward::{slot, slot_zeroed};
use crate::kernels::{self, acc1};
use crate::scalar::Scalar;
use crate::tape::{Node, Op, Pool, Tape, Var};

impl<T: Scalar> Tape<T> {
    /// One LSTM cell update with PyTorch's equations and gate order (i, f, g, o):
    ///
    /// ```text
    /// [i; f; g; o] = [σ; σ; tanh; σ](gi + gh + b_ih + b_hh)
    /// c = f ⊙ c_prev + i ⊙ g
    /// h = o ⊙ tanh(c)
    /// ```
    ///
    /// `gi = W_ih·x` and `gh = W_hh·h_prev` are the two gate products (`4H × B`), `b_ih` and
    /// `b_hh` the biases (`4H × 1`), `c_prev` the previous cell state (`H × B`). Returns
    /// `(h, c)`. The same values and gradients as composing the operations one by one, bit for
    /// bit, with a third of the stored matrices.
    ///
    /// # Panics
    /// On inconsistent shapes (programmer errors).
    pub fn lstm_cell(&mut self, gi: Var, gh: Var, bih: Var, bhh: Var, c_prev: Var) -> (Var, Var) {
        let (igi, igh, ibi, ibh, icp) = (
            self.id(gi),
            self.id(gh),
            self.id(bih),
            self.id(bhh),
            self.id(c_prev),
        );
        let (r, b) = (self.val(igi).nrows(), self.val(igi).ncols());
        let hd = r / 4;
        let shape = |m: &Mat<T>| (m.nrows(), m.ncols());
        assert!(
            r % 4 == 0
                && shape(self.val(igh)) == (r, b)
                && shape(self.val(ibi)) == (r, 1)
                && shape(self.val(ibh)) == (r, 1)
                && shape(self.val(icp)) == (hd, b),
            "smg-autodiff lstm_cell: expected gi, gh 4H×B, b_ih, b_hh 4H×1 and c_prev H×B; got \
             gi {:?}, gh {:?}, b_ih {:?}, b_hh {:?}, c_prev {:?}",
            shape(self.val(igi)),
            shape(self.val(igh)),
            shape(self.val(ibi)),
            shape(self.val(ibh)),
            shape(self.val(icp)),
        );
        let mut acts = self.pool.take(r, b);
        {
            let (bi, bh) = (self.val(ibi).col_as_slice(0), self.val(ibh).col_as_slice(0));
            for j in 0..b {
                let (x, y) = (self.val(igi).col_as_slice(j), self.val(igh).col_as_slice(j));
                let a = acts.col_as_slice_mut(j);
                // Row segments with one activation each (branch-free inner loops).
                for (rows, tanh) in [
                    (0..2 * hd, false),
                    (2 * hd..3 * hd, true),
                    (3 * hd..r, false),
                ] {
                    let pre = x[rows.clone()]
                        .iter()
                        .zip(&y[rows.clone()])
                        .zip(&bi[rows.clone()])
                        .zip(&bh[rows.clone()]);
                    let out = a[rows.clone()].iter_mut().zip(pre);
                    if tanh {
                        for (a, (((&x, &y), &bi), &bh)) in out {
                            *a = (((x + y) + bi) + bh).tanh();
                        }
                    } else {
                        for (a, (((&x, &y), &bi), &bh)) in out {
                            *a = kernels::sigmoid(((x + y) + bi) + bh);
                        }
                    }
                }
            }
        }
        let rg = self.rg(igi) || self.rg(igh) || self.rg(ibi) || self.rg(ibh);
        let av = self.push(
            Op::LstmGates {
                gi: igi,
                gh: igh,
                bih: ibi,
                bhh: ibh,
            },
            acts,
            rg,
        );
        let ia = av.idx;
        let mut c = self.pool.take(hd, b);
        for j in 0..b {
            let a = self.val(ia).col_as_slice(j);
            let cp = self.val(icp).col_as_slice(j);
            for (k, c) in c.col_as_slice_mut(j).iter_mut().enumerate() {
                *c = a[hd + k] * cp[k] + a[k] * a[2 * hd + k];
            }
        }
        let rg_c = rg || self.rg(icp);
        let cv = self.push(
            Op::LstmC {
                acts: ia,
                c_prev: icp,
            },
            c,
            rg_c,
        );
        let ic = cv.idx;
        let mut h = self.pool.take(hd, b);
        for j in 0..b {
            let a = self.val(ia).col_as_slice(j);
            let c = self.val(ic).col_as_slice(j);
            for (k, h) in h.col_as_slice_mut(j).iter_mut().enumerate() {
                *h = a[3 * hd + k] * c[k].tanh();
            }
        }
        let hv = self.push(Op::LstmH { acts: ia, c: ic }, h, rg_c);
        (hv, cv)
    }
}

/// Backward of [`Op::LstmH`] (`h = o ⊙ tanh(c)`, gradient `g`): `tanh`'s gradient into `c`,
/// as the unfused `mul` and `tanh` would, and the output gate's *pre-activation* gradient
/// (through its sigmoid) into the activations' rows `3H..4H`. Doing the sigmoid step here
/// rather than in [`backward_gates`] keeps those rows exactly zero when `h` takes no gradient,
/// as in the unfused graph (where the output gate's sigmoid then never runs backward).
pub(crate) fn backward_h<T: Scalar>(
    (ia, ic): (u32, u32),
    g: &Mat<T>,
    vals: &[Mat<T>],
    nodes: &[Node<T>],
    slots: &mut [Option<Mat<T>>],
    pool: &mut Pool<T>,
) {
    let (acts, c) = (&vals[ia as usize], &vals[ic as usize]);
    let hd = c.nrows();
    let mut tc = pool.take(hd, c.ncols());
    for j in 0..c.ncols() {
        for (t, &x) in tc.col_as_slice_mut(j).iter_mut().zip(c.col_as_slice(j)) {
            *t = x.tanh();
        }
    }
    let one = T::ONE;
    if let Some(da) = slot_zeroed(slots, pool, nodes, vals, ia) {
        for j in 0..g.ncols() {
            let (gj, tj) = (g.col_as_slice(j), tc.col_as_slice(j));
            let oj = &acts.col_as_slice(j)[3 * hd..];
            let d = &mut da.col_as_slice_mut(j)[3 * hd..];
            for (((d, &g), &t), &y) in d.iter_mut().zip(gj).zip(tj).zip(oj) {
                *d += g * t * y * (one - y);
            }
        }
    }
    if let Some((dc, fresh)) = slot(slots, pool, nodes, vals, ic) {
        for j in 0..g.ncols() {
            let (gj, tj) = (g.col_as_slice(j), tc.col_as_slice(j));
            let oj = &acts.col_as_slice(j)[3 * hd..];
            let d = dc.col_as_slice_mut(j);
            for (((d, &g), &t), &o) in d.iter_mut().zip(gj).zip(tj).zip(oj) {
                let v = (g * o) * (one - t * t);
                if fresh {
                    *d = v;
                } else {
                    *d += v;
                }
            }
        }
    }
    pool.give(tc);
}

/// Backward of [`Op::LstmC`] (`c = f ⊙ c_prev + i ⊙ g`, gradient `g`).
pub(crate) fn backward_c<T: Scalar>(
    (ia, icp): (u32, u32),
    g: &Mat<T>,
    vals: &[Mat<T>],
    nodes: &[Node<T>],
    slots: &mut [Option<Mat<T>>],
    pool: &mut Pool<T>,
) {
    let (acts, cp) = (&vals[ia as usize], &vals[icp as usize]);
    let hd = cp.nrows();
    if let Some(da) = slot_zeroed(slots, pool, nodes, vals, ia) {
        for j in 0..g.ncols() {
            let (gj, a, cpj) = (g.col_as_slice(j), acts.col_as_slice(j), cp.col_as_slice(j));
            let d = da.col_as_slice_mut(j);
            for k in 0..hd {
                let gk = gj[k];
                d[k] += gk * a[2 * hd + k];
                d[2 * hd + k] += gk * a[k];
                d[hd + k] += gk * cpj[k];
            }
        }
    }
    if let Some((dcp, fresh)) = slot(slots, pool, nodes, vals, icp) {
        for j in 0..g.ncols() {
            let (gj, f) = (g.col_as_slice(j), &acts.col_as_slice(j)[hd..2 * hd]);
            let d = dcp.col_as_slice_mut(j);
            for ((d, &g), &f) in d.iter_mut().zip(gj).zip(f) {
                if fresh {
                    *d = g * f;
                } else {
                    *d += g * f;
                }
            }
        }
    }
}

/// Backward of [`Op::LstmGates`] (node `i`, gradient `g` of the activations, whose output-gate
/// rows [`backward_h`] already took through the sigmoid): the pre-activation gradient, then
/// the biases (`b_hh` first) and the two products.
#[allow(clippy::too_many_arguments)]
pub(crate) fn backward_gates<T: Scalar>(
    i: usize,
    (igi, igh, ibi, ibh): (u32, u32, u32, u32),
    g: &Mat<T>,
    vals: &[Mat<T>],
    nodes: &[Node<T>],
    slots: &mut [Option<Mat<T>>],
    pool: &mut Pool<T>,
) {
    let acts = &vals[i];
    let (r, b) = (acts.nrows(), acts.ncols());
    let hd = r / 4;
    let (zero, one) = (T::ZERO, T::ONE);
    let mut dg = pool.take(r, b);
    for j in 0..b {
        let (gj, y) = (g.col_as_slice(j), acts.col_as_slice(j));
        let d = dg.col_as_slice_mut(j);
        // `zero +`: the unfused slices add into zero-filled buffers (turning −0 into +0).
        let seg = |rows: std::ops::Range<usize>| (rows.clone(), rows);
        let (sig, sig2) = seg(0..2 * hd);
        for ((d, &g), &y) in d[sig].iter_mut().zip(&gj[sig2.clone()]).zip(&y[sig2]) {
            *d = zero + g * y * (one - y);
        }
        let (tanh, tanh2) = seg(2 * hd..3 * hd);
        for ((d, &g), &y) in d[tanh].iter_mut().zip(&gj[tanh2.clone()]).zip(&y[tanh2]) {
            *d = zero + g * (one - y * y);
        }
        for (d, &g) in d[3 * hd..].iter_mut().zip(&gj[3 * hd..]) {
            *d = zero + g;
        }
    }
    for bias in [ibh, ibi] {
        if let Some(d) = slot_zeroed(slots, pool, nodes, vals, bias) {
            let d = d.col_as_slice_mut(0);
            for j in 0..b {
                for (d, &x) in d.iter_mut().zip(dg.col_as_slice(j)) {
                    *d += x;
                }
            }
        }
    }
    for prod in [igi, igh] {
        if let Some((d, fresh)) = slot(slots, pool, nodes, vals, prod) {
            acc1(d, fresh, &dg, |x| x);
        }
    }
    pool.give(dg);
}

//! The fused batch normalisation of training mode ([`Tape::batch_norm`]).
//!
//! Written as separate tape operations, a (masked) batch normalisation is about a dozen of
//! them — the mean, the centred values, their squares, the variance, `1/√(var + ε)`, the
//! normalised values, the scale and the shift — each storing a `features × items` matrix and
//! sweeping it again in backward. On the NRI encoder's edge features (256 × 4224 per batch)
//! those passes stream from L3 rather than L2. The fused op computes the statistics in two
//! passes and the output in a third, stores only the normalised values, and in backward uses
//! the closed form `dx = s·(dx̂ − m·(Σ dx̂ + x̂·Σ dx̂·x̂)/n)` (`s = 1/√(var + ε)`, `m` the item
//! mask, `n` the present items), two passes.

use faer::Mat;

use crate::backward::{slot, slot_zeroed};
use crate::scalar::Scalar;
use crate::tape::{Node, Op, Pool, Tape, Var};

/// Operand indices of a recorded [`Op::BatchNorm`].
#[derive(Clone, Copy, Debug)]
pub(crate) struct BatchNormOp {
    pub(crate) x: u32,
    pub(crate) gamma: u32,
    pub(crate) beta: u32,
    /// The normalised values `x̂` (`features × items`), a constant node recorded just before.
    pub(crate) xhat: u32,
    /// `1/√(var + ε)` per feature (`features × 1`), a constant node.
    pub(crate) inv_sd: u32,
    /// The item mask as a `1 × items` constant node of 0/1 (`u32::MAX`: every item present).
    pub(crate) mask: u32,
    /// Present items, `n` (≥ 1).
    pub(crate) count: u32,
}

/// What [`Tape::batch_norm`] returns: the output and the batch statistics (for running
/// averages; they take no gradient).
#[derive(Debug)]
pub struct BatchNormOut<T> {
    /// `γ ⊙ x̂ + β` (`features × items`).
    pub y: Var,
    /// Mean of the present items per feature (`features × 1`).
    pub mean: Mat<T>,
    /// Biased variance of the present items per feature (`features × 1`).
    pub var: Mat<T>,
}

impl<T: Scalar> Tape<T> {
    /// Batch normalisation with batch statistics (training mode), fused:
    ///
    /// ```text
    /// μ = Σ_{j present} x_j / n,  var = Σ_{j present} (x_j − μ)² / n,
    /// y_j = γ ⊙ (x_j − μ) / √(var + ε) + β   for every item j (absent ones too)
    /// ```
    ///
    /// `x` is `features × items`, `gamma` and `beta` `features × 1`; `mask` (one entry per
    /// item, `true` = present) excludes absent items from the statistics. Gradients reach
    /// `x`, `gamma` and `beta` (the same function as composing the operations one by one, to
    /// rounding).
    ///
    /// # Panics
    /// On inconsistent shapes, a mask of the wrong length or one without a present item
    /// (programmer errors; callers handle an empty batch themselves).
    pub fn batch_norm(
        &mut self,
        x: Var,
        gamma: Var,
        beta: Var,
        mask: Option<&[bool]>,
        eps: T,
    ) -> BatchNormOut<T> {
        let (ix, ig, ib) = (self.id(x), self.id(gamma), self.id(beta));
        let (r, c) = (self.val(ix).nrows(), self.val(ix).ncols());
        let shape = |m: &Mat<T>| (m.nrows(), m.ncols());
        assert!(
            shape(self.val(ig)) == (r, 1) && shape(self.val(ib)) == (r, 1),
            "smg-autodiff batch_norm: x {r}×{c} needs gamma and beta {r}×1; got {:?}, {:?}",
            shape(self.val(ig)),
            shape(self.val(ib)),
        );
        if let Some(m) = mask {
            assert!(
                m.len() == c,
                "smg-autodiff batch_norm: mask has {} entries for {c} items",
                m.len()
            );
        }
        let present = |j: usize| mask.is_none_or(|m| m[j]);
        let count = (0..c).filter(|&j| present(j)).count();
        assert!(count > 0, "smg-autodiff batch_norm: no item is present");
        let inv_n = T::ONE / T::from_usize(count);

        let mut mean = Mat::<T>::zeros(r, 1);
        {
            let mu = mean.col_as_slice_mut(0);
            for j in (0..c).filter(|&j| present(j)) {
                for (a, &v) in mu.iter_mut().zip(self.val(ix).col_as_slice(j)) {
                    *a += v;
                }
            }
            for a in mu.iter_mut() {
                *a *= inv_n;
            }
        }
        let mut var = Mat::<T>::zeros(r, 1);
        {
            let (mu, va) = (mean.col_as_slice(0), var.col_as_slice_mut(0));
            for j in (0..c).filter(|&j| present(j)) {
                for ((a, &v), &m) in va.iter_mut().zip(self.val(ix).col_as_slice(j)).zip(mu) {
                    let d = v - m;
                    *a += d * d;
                }
            }
            for a in va.iter_mut() {
                *a *= inv_n;
            }
        }
        let mut inv_sd = self.pool.take(r, 1);
        for (s, &v) in inv_sd
            .col_as_slice_mut(0)
            .iter_mut()
            .zip(var.col_as_slice(0))
        {
            *s = T::ONE / (v + eps).sqrt();
        }
        let mut xhat = self.pool.take(r, c);
        let mut y = self.pool.take(r, c);
        {
            let (mu, s) = (mean.col_as_slice(0), inv_sd.col_as_slice(0));
            let (gv, bv) = (self.val(ig).col_as_slice(0), self.val(ib).col_as_slice(0));
            for j in 0..c {
                let xj = self.val(ix).col_as_slice(j);
                let hj = xhat.col_as_slice_mut(j);
                for (((h, &v), &m), &s) in hj.iter_mut().zip(xj).zip(mu).zip(s) {
                    *h = (v - m) * s;
                }
                let yj = y.col_as_slice_mut(j);
                for (((o, &h), &g), &b) in yj.iter_mut().zip(xhat.col_as_slice(j)).zip(gv).zip(bv) {
                    *o = h * g + b;
                }
            }
        }
        let rg = self.rg(ix) || self.rg(ig) || self.rg(ib);
        let (xhat, inv_sd, mask) = if rg && self.is_recording() {
            let mask_idx = match mask {
                Some(m) => {
                    let mv = Mat::from_fn(1, c, |_, j| if m[j] { T::ONE } else { T::ZERO });
                    self.push(Op::Constant, mv, false).idx
                }
                None => u32::MAX,
            };
            (
                self.push(Op::Constant, xhat, false).idx,
                self.push(Op::Constant, inv_sd, false).idx,
                mask_idx,
            )
        } else {
            self.pool.give(xhat);
            self.pool.give(inv_sd);
            (u32::MAX, u32::MAX, u32::MAX)
        };
        let y = self.push(
            Op::BatchNorm(BatchNormOp {
                x: ix,
                gamma: ig,
                beta: ib,
                xhat,
                inv_sd,
                mask,
                count: u32::try_from(count).unwrap_or(u32::MAX),
            }),
            y,
            rg,
        );
        BatchNormOut { y, mean, var }
    }
}

/// Backward of [`Op::BatchNorm`] (gradient `g` of the output).
pub(crate) fn backward<T: Scalar>(
    op: BatchNormOp,
    g: &Mat<T>,
    vals: &[Mat<T>],
    nodes: &[Node<T>],
    slots: &mut [Option<Mat<T>>],
    pool: &mut Pool<T>,
) {
    let (xhat, s, gamma) = (
        &vals[op.xhat as usize],
        vals[op.inv_sd as usize].col_as_slice(0),
        vals[op.gamma as usize].col_as_slice(0),
    );
    let (r, c) = (g.nrows(), g.ncols());
    // Σ_j g_j and Σ_j g_j ⊙ x̂_j over every item: the shift's and the scale's gradients.
    let mut sum_g = vec![T::ZERO; r];
    let mut sum_gx = vec![T::ZERO; r];
    for j in 0..c {
        let (gj, hj) = (g.col_as_slice(j), xhat.col_as_slice(j));
        for (((a, b), &gv), &h) in sum_g.iter_mut().zip(sum_gx.iter_mut()).zip(gj).zip(hj) {
            *a += gv;
            *b += gv * h;
        }
    }
    if let Some(d) = slot_zeroed(slots, pool, nodes, vals, op.beta) {
        for (d, &v) in d.col_as_slice_mut(0).iter_mut().zip(&sum_g) {
            *d += v;
        }
    }
    if let Some(d) = slot_zeroed(slots, pool, nodes, vals, op.gamma) {
        for (d, &v) in d.col_as_slice_mut(0).iter_mut().zip(&sum_gx) {
            *d += v;
        }
    }
    if let Some((dx, fresh)) = slot(slots, pool, nodes, vals, op.x) {
        // dx̂ = γ ⊙ g, so Σ dx̂ = γ ⊙ Σ g and Σ dx̂ ⊙ x̂ = γ ⊙ Σ g ⊙ x̂.
        let inv_n = T::ONE / T::from_usize(op.count as usize);
        let a: Vec<T> = sum_g
            .iter()
            .zip(gamma)
            .map(|(&v, &g)| v * g * inv_n)
            .collect();
        let b: Vec<T> = sum_gx
            .iter()
            .zip(gamma)
            .map(|(&v, &g)| v * g * inv_n)
            .collect();
        let mask = (op.mask != u32::MAX).then(|| &vals[op.mask as usize]);
        for j in 0..c {
            let present = mask.is_none_or(|m| m[(0, j)] != T::ZERO);
            let (gj, hj) = (g.col_as_slice(j), xhat.col_as_slice(j));
            let d = dx.col_as_slice_mut(j);
            let rows = d
                .iter_mut()
                .zip(gj)
                .zip(hj)
                .zip(gamma)
                .zip(s)
                .zip(a.iter().zip(&b));
            for (((((d, &gv), &h), &gm), &sv), (&av, &bv)) in rows {
                let dxh = gv * gm;
                let v = if present {
                    sv * (dxh - (av + h * bv))
                } else {
                    sv * dxh
                };
                if fresh {
                    *d = v;
                } else {
                    *d += v;
                }
            }
        }
    }
}

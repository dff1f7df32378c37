//! Column-wise elementwise kernels. faer pads columns, so every kernel walks column slices
//! (contiguous, auto-vectorised) and never treats a whole matrix as one slice.

use faer::reborrow::ReborrowMut;
use faer::{Accum, Mat, MatMut, MatRef, Par};

use crate::scalar::Scalar;

#[inline]
pub(crate) fn fill<T: Scalar>(m: &mut Mat<T>, x: T) {
    for j in 0..m.ncols() {
        m.col_as_slice_mut(j).fill(x);
    }
}

#[inline]
pub(crate) fn copy<T: Scalar>(dst: &mut Mat<T>, src: &Mat<T>) {
    for j in 0..src.ncols() {
        dst.col_as_slice_mut(j).copy_from_slice(src.col_as_slice(j));
    }
}

/// Sum of a slice in a fixed (sequential) order.
#[inline]
pub(crate) fn sum<T: Scalar>(x: &[T]) -> T {
    let mut s = T::ZERO;
    for &v in x {
        s += v;
    }
    s
}

/// Dot product in a fixed order: 16 interleaved partial sums (vectorisable), combined
/// pairwise, then the tail. The order depends only on the length, never on threads.
#[inline]
pub(crate) fn dot<T: Scalar>(a: &[T], b: &[T]) -> T {
    const L: usize = 16;
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [T::ZERO; L];
    // Fixed-size chunks (`&[T; L]`) let the compiler keep the partial sums in full-width
    // vector registers (with `chunks_exact` slices it used 2-wide pieces).
    let ((ac, ar), (bc, br)) = (a.as_chunks::<L>(), b.as_chunks::<L>());
    for (x, y) in ac.iter().zip(bc) {
        for l in 0..L {
            acc[l] += x[l] * y[l];
        }
    }
    combine_pairwise(&mut acc);
    let mut s = acc[0];
    for (&x, &y) in ar.iter().zip(br) {
        s += x * y;
    }
    s
}

/// `acc[0] = ((a₀+a₈) + (a₄+a₁₂)) + …`: the partial sums combined pairwise. Kept out of line
/// on purpose: inlined, it steers the compiler into vectorising the accumulation loop above in
/// 2-wide pieces instead of full-width registers (measured: 3× slower `dot`).
#[inline(never)]
fn combine_pairwise<T: Scalar, const L: usize>(acc: &mut [T; L]) {
    let mut width = L;
    while width > 1 {
        width /= 2;
        for l in 0..width {
            acc[l] += acc[l + width];
        }
    }
}

#[inline]
pub(crate) fn map<T: Scalar>(out: &mut Mat<T>, a: &Mat<T>, f: impl Fn(T) -> T) {
    for j in 0..a.ncols() {
        for (o, &x) in out.col_as_slice_mut(j).iter_mut().zip(a.col_as_slice(j)) {
            *o = f(x);
        }
    }
}

#[inline]
pub(crate) fn zip2<T: Scalar>(out: &mut Mat<T>, a: &Mat<T>, b: &Mat<T>, f: impl Fn(T, T) -> T) {
    for j in 0..a.ncols() {
        let (x, y) = (a.col_as_slice(j), b.col_as_slice(j));
        for ((o, &x), &y) in out.col_as_slice_mut(j).iter_mut().zip(x).zip(y) {
            *o = f(x, y);
        }
    }
}

/// `out[:, j] = f(a[:, j], v)` for a column vector `v`.
#[inline]
pub(crate) fn col_broadcast<T: Scalar>(
    out: &mut Mat<T>,
    a: &Mat<T>,
    v: &Mat<T>,
    f: impl Fn(T, T) -> T,
) {
    let v = v.col_as_slice(0);
    for j in 0..a.ncols() {
        for ((o, &x), &y) in out
            .col_as_slice_mut(j)
            .iter_mut()
            .zip(a.col_as_slice(j))
            .zip(v)
        {
            *o = f(x, y);
        }
    }
}

/// `out[i, j] = f(a[i, j], v[j])` for a row vector `v`.
#[inline]
pub(crate) fn row_broadcast<T: Scalar>(
    out: &mut Mat<T>,
    a: &Mat<T>,
    v: &Mat<T>,
    f: impl Fn(T, T) -> T,
) {
    for j in 0..a.ncols() {
        let y = v[(0, j)];
        for (o, &x) in out.col_as_slice_mut(j).iter_mut().zip(a.col_as_slice(j)) {
            *o = f(x, y);
        }
    }
}

/// `1/(1 + e^−x)` without overflow: with `e = e^−|x|`, `1/(1 + e)` for `x ≥ 0` and
/// `e/(1 + e)` otherwise; both are computed and one selected, so loops vectorise.
#[inline(always)]
pub(crate) fn sigmoid<T: Scalar>(x: T) -> T {
    let e = (-x.abs()).exp();
    let inv = T::ONE / (T::ONE + e);
    if x >= T::ZERO { inv } else { e * inv }
}

/// Column-wise softmax (or log-softmax), subtracting the column maximum first.
pub(crate) fn softmax_cols<T: Scalar>(out: &mut Mat<T>, a: &Mat<T>, log: bool) {
    for j in 0..a.ncols() {
        let x = a.col_as_slice(j);
        let o = out.col_as_slice_mut(j);
        let mut m = T::NEG_INFINITY;
        for &v in x {
            m = m.max(v);
        }
        if !m.is_finite() {
            // All −∞ (or a NaN/∞ input): let the arithmetic propagate it.
            m = T::ZERO;
        }
        let mut s = T::ZERO;
        for (o, &v) in o.iter_mut().zip(x) {
            let e = (v - m).exp();
            *o = e;
            s += e;
        }
        if log {
            let lse = m + s.ln();
            for (o, &v) in o.iter_mut().zip(x) {
                *o = v - lse;
            }
        } else {
            let inv = T::ONE / s;
            o.iter_mut().for_each(|v| *v *= inv);
        }
    }
}

/// Writes (`fresh`) or adds `f(a, b)` into `dst`, column by column.
#[inline]
pub(crate) fn acc2<T: Scalar>(
    dst: &mut Mat<T>,
    fresh: bool,
    a: &Mat<T>,
    b: &Mat<T>,
    f: impl Fn(T, T) -> T,
) {
    for j in 0..a.ncols() {
        let (x, y) = (a.col_as_slice(j), b.col_as_slice(j));
        let d = dst.col_as_slice_mut(j);
        if fresh {
            for ((d, &x), &y) in d.iter_mut().zip(x).zip(y) {
                *d = f(x, y);
            }
        } else {
            for ((d, &x), &y) in d.iter_mut().zip(x).zip(y) {
                *d += f(x, y);
            }
        }
    }
}

/// Writes (`fresh`) or adds `f(a, b, c)` into `dst`, column by column.
#[inline]
pub(crate) fn acc3<T: Scalar>(
    dst: &mut Mat<T>,
    fresh: bool,
    a: &Mat<T>,
    b: &Mat<T>,
    c: &Mat<T>,
    f: impl Fn(T, T, T) -> T,
) {
    for j in 0..a.ncols() {
        let (x, y, z) = (a.col_as_slice(j), b.col_as_slice(j), c.col_as_slice(j));
        let d = dst.col_as_slice_mut(j);
        if fresh {
            for (((d, &x), &y), &z) in d.iter_mut().zip(x).zip(y).zip(z) {
                *d = f(x, y, z);
            }
        } else {
            for (((d, &x), &y), &z) in d.iter_mut().zip(x).zip(y).zip(z) {
                *d += f(x, y, z);
            }
        }
    }
}

/// Writes (`fresh`) or adds `f(a)` into `dst`.
#[inline]
pub(crate) fn acc1<T: Scalar>(dst: &mut Mat<T>, fresh: bool, a: &Mat<T>, f: impl Fn(T) -> T) {
    for j in 0..a.ncols() {
        let x = a.col_as_slice(j);
        let d = dst.col_as_slice_mut(j);
        if fresh {
            for (d, &x) in d.iter_mut().zip(x) {
                *d = f(x);
            }
        } else {
            for (d, &x) in d.iter_mut().zip(x) {
                *d += f(x);
            }
        }
    }
}

/// `dst = α·a·b` ([`Accum::Replace`]) or `dst += α·a·b` ([`Accum::Add`]): every matrix
/// product of the tape goes through here.
///
/// faer's blocked kernels are built for products that are large in all three dimensions; on
/// products with very few output rows they are far from the machine's rate (measured at NRI
/// sizes, one core: the encoder's `2 × 256 · 256 × 4224` edge-type logits took 59 ms per call
/// inside a training step, 0.65 ms alone — 0.1 and 7 GFLOP/s). Products with **few output
/// rows** (`M ≤ 4`) therefore take direct loops in a fixed summation order (deterministic):
/// every element is one [`dot`] of a row of `a` (copied to contiguous memory) with a column of
/// `b`, or — when `b` is a transposed view — the rows of the result are accumulated from the
/// rows of `b` (`Σ_k a[i, k]·b[k, :]`, in order of k). Everything else is faer's product
/// (a short inner dimension, e.g. `256 × 7 · 7 × 384`, runs well in faer).
pub(crate) fn matmul<T: Scalar>(
    dst: MatMut<'_, T>,
    accum: Accum,
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    alpha: T,
    par: Par,
) {
    let (m, n, k) = (dst.nrows(), dst.ncols(), a.ncols());
    debug_assert!(a.nrows() == m && b.nrows() == k && b.ncols() == n);
    if m == 0 || n == 0 {
        return;
    }
    if m <= THIN_ROWS && k > 0 {
        if let Some(bc) = b.try_as_col_major() {
            return rows_by_dots(dst, accum, a, bc, alpha);
        }
        if b.col_stride() == 1 {
            // bᵀ has contiguous columns: (a·b)ᵀ = bᵀ·aᵀ by columns.
            return by_columns(
                dst.transpose_mut(),
                accum,
                b.transpose(),
                a.transpose(),
                alpha,
            );
        }
    }
    // faer splits the inner dimension of a matrix–vector product over threads, which makes
    // its rounding depend on the thread count; vectors are cheap, so they stay on one thread
    // (`tests/threads.rs`).
    let par = if m == 1 || n == 1 { Par::Seq } else { par };
    faer::linalg::matmul::matmul(dst, accum, a, b, alpha, par);
}

/// At most this many output rows take the direct loops.
const THIN_ROWS: usize = 4;

/// `dst[i, j] (+)= α·dot(a[i, :], b[:, j])` with the rows of `a` copied to contiguous memory.
fn rows_by_dots<T: Scalar>(
    mut dst: MatMut<'_, T>,
    accum: Accum,
    a: MatRef<'_, T>,
    b: MatRef<'_, T, usize, usize, faer::ContiguousFwd>,
    alpha: T,
) {
    let (m, k) = (a.nrows(), a.ncols());
    let rows: Vec<T> = (0..m)
        .flat_map(|i| (0..k).map(move |l| a[(i, l)]))
        .collect();
    for j in 0..dst.ncols() {
        let col = b.col(j).as_slice();
        for i in 0..m {
            let v = alpha * dot(&rows[i * k..(i + 1) * k], col);
            let d = dst.rb_mut().get_mut(i, j);
            *d = match accum {
                Accum::Replace => v,
                Accum::Add => *d + v,
            };
        }
    }
}

/// `dst[:, j] (+)= α·Σ_k a[:, k]·b[k, j]`, the sum over k in order, into a contiguous
/// column buffer; the columns of `a` are used in place when contiguous, copied otherwise.
fn by_columns<T: Scalar>(
    mut dst: MatMut<'_, T>,
    accum: Accum,
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    alpha: T,
) {
    let (m, k) = (a.nrows(), a.ncols());
    let copied: Option<Vec<T>> = a.try_as_col_major().is_none().then(|| {
        (0..k)
            .flat_map(|l| (0..m).map(move |i| a[(i, l)]))
            .collect()
    });
    let acol = |l: usize| -> &[T] {
        match &copied {
            Some(v) => &v[l * m..(l + 1) * m],
            None => a
                .try_as_col_major()
                .map(|c| c.col(l).as_slice())
                .unwrap_or_default(),
        }
    };
    let mut buf = vec![T::ZERO; m];
    for j in 0..dst.ncols() {
        buf.fill(T::ZERO);
        for l in 0..k {
            let s = b[(l, j)];
            for (o, &x) in buf.iter_mut().zip(acol(l)) {
                *o += x * s;
            }
        }
        match dst.rb_mut().col_mut(j).try_as_col_major_mut() {
            Some(c) => {
                let c = c.as_slice_mut();
                match accum {
                    Accum::Replace => c.iter_mut().zip(&buf).for_each(|(o, &v)| *o = alpha * v),
                    Accum::Add => c.iter_mut().zip(&buf).for_each(|(o, &v)| *o += alpha * v),
                }
            }
            None => {
                for (i, &v) in buf.iter().enumerate() {
                    let d = dst.rb_mut().get_mut(i, j);
                    *d = match accum {
                        Accum::Replace => alpha * v,
                        Accum::Add => *d + alpha * v,
                    };
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn filled(r: usize, c: usize, seed: usize) -> Mat<f64> {
        Mat::from_fn(r, c, |i, j| {
            (((i * 31 + j * 17 + seed * 7) % 23) as f64 - 11.0) / 7.0
        })
    }

    /// The thin-shape paths agree with faer's product for every layout the tape passes
    /// (plain and transposed operands, `Replace` and `Add`, α ≠ 1), including the shapes at
    /// and just past the thresholds.
    #[test]
    fn thin_products_match_faer() {
        let shapes = [
            (1, 9, 5),
            (2, 40, 33),
            (3, 17, 64),
            (4, 5, 300),
            (5, 6, 20),
            (30, 21, 1),
            (33, 7, 7),
            (16, 12, 8),
            (17, 12, 9),
            (2, 3, 0),
        ];
        for &(m, n, k) in &shapes {
            for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
                let a_own = if ta { filled(k, m, 1) } else { filled(m, k, 1) };
                let b_own = if tb { filled(n, k, 2) } else { filled(k, n, 2) };
                let a = if ta {
                    a_own.transpose()
                } else {
                    a_own.as_ref()
                };
                let b = if tb {
                    b_own.transpose()
                } else {
                    b_own.as_ref()
                };
                for accum in [Accum::Replace, Accum::Add] {
                    let mut want = filled(m, n, 3);
                    let mut got = want.clone();
                    faer::linalg::matmul::matmul(want.as_mut(), accum, a, b, 0.75, Par::Seq);
                    matmul(got.as_mut(), accum, a, b, 0.75, Par::Seq);
                    // Also into a transposed destination.
                    let mut got_t = filled(m, n, 3).transpose().to_owned();
                    matmul(got_t.as_mut().transpose_mut(), accum, a, b, 0.75, Par::Seq);
                    for i in 0..m {
                        for j in 0..n {
                            let w = want[(i, j)];
                            for g in [got[(i, j)], got_t[(j, i)]] {
                                assert!(
                                    (g - w).abs() <= 1e-12 * (1.0 + w.abs()),
                                    "{m}x{n}x{k} ta={ta} tb={tb} {accum:?} at ({i},{j}): {g} vs {w}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}

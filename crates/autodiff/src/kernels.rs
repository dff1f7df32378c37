//! Column-wise elementwise kernels. faer pads columns, so every kernel walks column slices
//! (contiguous, auto-vectorised) and never treats a whole matrix as one slice.

use faer::Mat;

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

//! The reverse sweep.

use faer::{Accum, Mat};

use crate::grads::Gradients;
use crate::kernels::{self, acc1, acc2, acc3};
use crate::scalar::Scalar;
use crate::tape::{Node, Op, Pool, Tape};

/// The gradient buffer of node `j`, created from the pool on first use. Returns `None` when `j`
/// takes no gradient. `fresh` means the buffer holds garbage and must be fully overwritten.
pub(crate) fn slot<'s, T: Scalar>(
    slots: &'s mut [Option<Mat<T>>],
    pool: &mut Pool<T>,
    nodes: &[Node<T>],
    values: &[Mat<T>],
    j: u32,
) -> Option<(&'s mut Mat<T>, bool)> {
    let j = j as usize;
    if !nodes[j].requires_grad {
        return None;
    }
    let s = &mut slots[j];
    let fresh = s.is_none();
    let m = s.get_or_insert_with(|| pool.take(values[j].nrows(), values[j].ncols()));
    Some((m, fresh))
}

/// Like [`slot`] but zero-filled when fresh, for ops that write only part of the gradient.
pub(crate) fn slot_zeroed<'s, T: Scalar>(
    slots: &'s mut [Option<Mat<T>>],
    pool: &mut Pool<T>,
    nodes: &[Node<T>],
    values: &[Mat<T>],
    j: u32,
) -> Option<&'s mut Mat<T>> {
    let (m, fresh) = slot(slots, pool, nodes, values, j)?;
    if fresh {
        kernels::fill(m, T::ZERO);
    }
    Some(m)
}

fn accum(fresh: bool) -> Accum {
    if fresh { Accum::Replace } else { Accum::Add }
}

pub(crate) fn run<T: Scalar>(tape: &mut Tape<T>, loss: u32, store: &mut Gradients<T>) {
    let Tape {
        nodes,
        values,
        grads: slots,
        lists,
        indices,
        pool,
        ..
    } = tape;
    for g in slots.drain(..).flatten() {
        pool.give(g);
    }
    slots.resize_with(nodes.len(), || None);
    if !nodes[loss as usize].requires_grad {
        return;
    }
    let mut seed = pool.take(1, 1);
    seed[(0, 0)] = T::ONE;
    slots[loss as usize] = Some(seed);
    let par = crate::par();
    let one = T::ONE;

    for i in (0..=loss as usize).rev() {
        if !nodes[i].requires_grad {
            continue;
        }
        let Some(g) = slots[i].take() else { continue };
        let vals: &[Mat<T>] = values;
        let nodes: &[Node<T>] = nodes;
        macro_rules! slot {
            ($j:expr) => {
                slot(slots, pool, nodes, vals, $j)
            };
        }
        macro_rules! slot_zeroed {
            ($j:expr) => {
                slot_zeroed(slots, pool, nodes, vals, $j)
            };
        }
        let v = |j: u32| &vals[j as usize];
        match nodes[i].op {
            Op::Leaf { param } => {
                match param {
                    Some(id) => {
                        store.accumulate(id, &g);
                        pool.give(g);
                    }
                    // Keep the gradient of user leaves for `Tape::grad`.
                    None => slots[i] = Some(g),
                }
                continue;
            }
            Op::Constant => {}
            Op::MatMul { a, b, ta, tb } => {
                let (am, bm) = (v(a), v(b));
                if let Some((da, fresh)) = slot!(a) {
                    if !ta {
                        // dA = G · op(B)ᵀ
                        let bt = if tb { bm.as_ref() } else { bm.transpose() };
                        crate::kernels::matmul(da.as_mut(), accum(fresh), g.as_ref(), bt, one, par);
                    } else {
                        // A is stored k×m: dA = op(B) · Gᵀ
                        let bo = if tb { bm.transpose() } else { bm.as_ref() };
                        crate::kernels::matmul(
                            da.as_mut(),
                            accum(fresh),
                            bo,
                            g.transpose(),
                            one,
                            par,
                        );
                    }
                }
                if let Some((db, fresh)) = slot!(b) {
                    if !tb {
                        // dB = op(A)ᵀ · G
                        let at = if ta { am.as_ref() } else { am.transpose() };
                        crate::kernels::matmul(db.as_mut(), accum(fresh), at, g.as_ref(), one, par);
                    } else {
                        // B is stored n×k: dB = Gᵀ · op(A)
                        let ao = if ta { am.transpose() } else { am.as_ref() };
                        crate::kernels::matmul(
                            db.as_mut(),
                            accum(fresh),
                            g.transpose(),
                            ao,
                            one,
                            par,
                        );
                    }
                }
            }
            Op::Add(a, b) => {
                if let Some((d, f)) = slot!(a) {
                    acc1(d, f, &g, |x| x);
                }
                if let Some((d, f)) = slot!(b) {
                    acc1(d, f, &g, |x| x);
                }
            }
            Op::Sub(a, b) => {
                if let Some((d, f)) = slot!(a) {
                    acc1(d, f, &g, |x| x);
                }
                if let Some((d, f)) = slot!(b) {
                    acc1(d, f, &g, |x| -x);
                }
            }
            Op::Mul(a, b) => {
                if let Some((d, f)) = slot!(a) {
                    acc2(d, f, &g, v(b), |g, y| g * y);
                }
                if let Some((d, f)) = slot!(b) {
                    acc2(d, f, &g, v(a), |g, x| g * x);
                }
            }
            Op::Div(a, b) => {
                if let Some((d, f)) = slot!(a) {
                    acc2(d, f, &g, v(b), |g, y| g / y);
                }
                if let Some((d, f)) = slot!(b) {
                    acc3(d, f, &g, v(a), v(b), |g, x, y| -(g * x) / (y * y));
                }
            }
            Op::Neg(a) => {
                if let Some((d, f)) = slot!(a) {
                    acc1(d, f, &g, |x| -x);
                }
            }
            Op::Scale(a, s) => {
                if let Some((d, f)) = slot!(a) {
                    acc1(d, f, &g, |x| x * s);
                }
            }
            Op::Shift(a) => {
                if let Some((d, f)) = slot!(a) {
                    acc1(d, f, &g, |x| x);
                }
            }
            Op::AddCol(a, c) => {
                if let Some((d, f)) = slot!(a) {
                    acc1(d, f, &g, |x| x);
                }
                if let Some(d) = slot_zeroed!(c) {
                    let d = d.col_as_slice_mut(0);
                    for j in 0..g.ncols() {
                        for (d, &x) in d.iter_mut().zip(g.col_as_slice(j)) {
                            *d += x;
                        }
                    }
                }
            }
            Op::MulCol(a, c) => {
                let (am, cm) = (v(a), v(c));
                if let Some((d, f)) = slot!(a) {
                    let cv = cm.col_as_slice(0);
                    for j in 0..g.ncols() {
                        let dj = d.col_as_slice_mut(j);
                        let gj = g.col_as_slice(j);
                        if f {
                            for ((d, &g), &c) in dj.iter_mut().zip(gj).zip(cv) {
                                *d = g * c;
                            }
                        } else {
                            for ((d, &g), &c) in dj.iter_mut().zip(gj).zip(cv) {
                                *d += g * c;
                            }
                        }
                    }
                }
                if let Some(d) = slot_zeroed!(c) {
                    let d = d.col_as_slice_mut(0);
                    for j in 0..g.ncols() {
                        for ((d, &g), &x) in
                            d.iter_mut().zip(g.col_as_slice(j)).zip(am.col_as_slice(j))
                        {
                            *d += g * x;
                        }
                    }
                }
            }
            Op::AddRow(a, r) => {
                if let Some((d, f)) = slot!(a) {
                    acc1(d, f, &g, |x| x);
                }
                if let Some(d) = slot_zeroed!(r) {
                    for j in 0..g.ncols() {
                        d[(0, j)] += kernels::sum(g.col_as_slice(j));
                    }
                }
            }
            Op::MulRow(a, r) => {
                let (am, rm) = (v(a), v(r));
                if let Some((d, f)) = slot!(a) {
                    for j in 0..g.ncols() {
                        let s = rm[(0, j)];
                        let dj = d.col_as_slice_mut(j);
                        let gj = g.col_as_slice(j);
                        if f {
                            for (d, &g) in dj.iter_mut().zip(gj) {
                                *d = g * s;
                            }
                        } else {
                            for (d, &g) in dj.iter_mut().zip(gj) {
                                *d += g * s;
                            }
                        }
                    }
                }
                if let Some(d) = slot_zeroed!(r) {
                    for j in 0..g.ncols() {
                        let mut s = T::ZERO;
                        for (&g, &x) in g.col_as_slice(j).iter().zip(am.col_as_slice(j)) {
                            s += g * x;
                        }
                        d[(0, j)] += s;
                    }
                }
            }
            Op::Relu(a) => {
                if let Some((d, f)) = slot!(a) {
                    acc2(d, f, &g, v(a), |g, x| if x > T::ZERO { g } else { T::ZERO });
                }
            }
            Op::Elu(a, alpha) => {
                if let Some((d, f)) = slot!(a) {
                    acc3(d, f, &g, v(a), &vals[i], |g, x, y| {
                        if x > T::ZERO { g } else { g * (y + alpha) }
                    });
                }
            }
            Op::Tanh(a) => {
                if let Some((d, f)) = slot!(a) {
                    acc2(d, f, &g, &vals[i], |g, y| g * (one - y * y));
                }
            }
            Op::Sigmoid(a) => {
                if let Some((d, f)) = slot!(a) {
                    acc2(d, f, &g, &vals[i], |g, y| g * y * (one - y));
                }
            }
            Op::Exp(a) => {
                if let Some((d, f)) = slot!(a) {
                    acc2(d, f, &g, &vals[i], |g, y| g * y);
                }
            }
            Op::Log(a) => {
                if let Some((d, f)) = slot!(a) {
                    acc2(d, f, &g, v(a), |g, x| g / x);
                }
            }
            Op::Square(a) => {
                if let Some((d, f)) = slot!(a) {
                    let two = T::from_f64(2.0);
                    acc2(d, f, &g, v(a), |g, x| two * g * x);
                }
            }
            Op::Sqrt(a) => {
                if let Some((d, f)) = slot!(a) {
                    let half = T::from_f64(0.5);
                    acc2(d, f, &g, &vals[i], |g, y| half * g / y);
                }
            }
            Op::Softmax(a) => {
                if let Some((d, f)) = slot!(a) {
                    let y = &vals[i];
                    for j in 0..g.ncols() {
                        let (gj, yj) = (g.col_as_slice(j), y.col_as_slice(j));
                        let mut s = T::ZERO;
                        for (&g, &y) in gj.iter().zip(yj) {
                            s += g * y;
                        }
                        let dj = d.col_as_slice_mut(j);
                        for ((d, &g), &y) in dj.iter_mut().zip(gj).zip(yj) {
                            let v = y * (g - s);
                            if f { *d = v } else { *d += v }
                        }
                    }
                }
            }
            Op::LogSoftmax(a) => {
                if let Some((d, f)) = slot!(a) {
                    let y = &vals[i];
                    for j in 0..g.ncols() {
                        let (gj, yj) = (g.col_as_slice(j), y.col_as_slice(j));
                        let s = kernels::sum(gj);
                        let dj = d.col_as_slice_mut(j);
                        for ((d, &g), &y) in dj.iter_mut().zip(gj).zip(yj) {
                            let v = g - y.exp() * s;
                            if f { *d = v } else { *d += v }
                        }
                    }
                }
            }
            Op::SumAll(a) | Op::MeanAll(a) => {
                if let Some((d, f)) = slot!(a) {
                    let am = v(a);
                    let mut s = g[(0, 0)];
                    if matches!(nodes[i].op, Op::MeanAll(_)) && am.nrows() * am.ncols() > 0 {
                        s /= T::from_usize(am.nrows() * am.ncols());
                    }
                    acc1(d, f, am, |_| s);
                }
            }
            Op::SumFeatures(a) | Op::MeanFeatures(a) => {
                if let Some((d, f)) = slot!(a) {
                    let r = v(a).nrows();
                    let scale = if matches!(nodes[i].op, Op::MeanFeatures(_)) && r > 0 {
                        one / T::from_usize(r)
                    } else {
                        one
                    };
                    for j in 0..g.ncols() {
                        let s = g[(0, j)] * scale;
                        let dj = d.col_as_slice_mut(j);
                        if f {
                            dj.fill(s);
                        } else {
                            dj.iter_mut().for_each(|d| *d += s);
                        }
                    }
                }
            }
            Op::SumItems(a) | Op::MeanItems(a) => {
                if let Some((d, f)) = slot!(a) {
                    let c = v(a).ncols();
                    let scale = if matches!(nodes[i].op, Op::MeanItems(_)) && c > 0 {
                        one / T::from_usize(c)
                    } else {
                        one
                    };
                    let gc = g.col_as_slice(0);
                    for j in 0..c {
                        let dj = d.col_as_slice_mut(j);
                        if f {
                            for (d, &g) in dj.iter_mut().zip(gc) {
                                *d = g * scale;
                            }
                        } else {
                            for (d, &g) in dj.iter_mut().zip(gc) {
                                *d += g * scale;
                            }
                        }
                    }
                }
            }
            Op::ConcatRows { start, len } => {
                let mut off = 0;
                for k in 0..len {
                    let a = lists[(start + k) as usize];
                    let r = v(a).nrows();
                    if let Some((d, f)) = slot!(a) {
                        for j in 0..g.ncols() {
                            let src = &g.col_as_slice(j)[off..off + r];
                            let dj = d.col_as_slice_mut(j);
                            if f {
                                dj.copy_from_slice(src);
                            } else {
                                for (d, &x) in dj.iter_mut().zip(src) {
                                    *d += x;
                                }
                            }
                        }
                    }
                    off += r;
                }
            }
            Op::ConcatCols { start, len } => {
                let mut off = 0;
                for k in 0..len {
                    let a = lists[(start + k) as usize];
                    let c = v(a).ncols();
                    if let Some((d, f)) = slot!(a) {
                        for j in 0..c {
                            let src = g.col_as_slice(off + j);
                            let dj = d.col_as_slice_mut(j);
                            if f {
                                dj.copy_from_slice(src);
                            } else {
                                for (d, &x) in dj.iter_mut().zip(src) {
                                    *d += x;
                                }
                            }
                        }
                    }
                    off += c;
                }
            }
            Op::SliceRows { a, start } => {
                if let Some(d) = slot_zeroed!(a) {
                    let s = start as usize;
                    for j in 0..g.ncols() {
                        let gj = g.col_as_slice(j);
                        for (d, &x) in d.col_as_slice_mut(j)[s..s + gj.len()].iter_mut().zip(gj) {
                            *d += x;
                        }
                    }
                }
            }
            Op::SliceCols { a, start } => {
                if let Some(d) = slot_zeroed!(a) {
                    let s = start as usize;
                    for j in 0..g.ncols() {
                        for (d, &x) in d.col_as_slice_mut(s + j).iter_mut().zip(g.col_as_slice(j)) {
                            *d += x;
                        }
                    }
                }
            }
            Op::Gather { a, start, len } => {
                if let Some(d) = slot_zeroed!(a) {
                    let idx = &indices[start as usize..(start + len) as usize];
                    for (k, &src) in idx.iter().enumerate() {
                        for (d, &x) in d.col_as_slice_mut(src).iter_mut().zip(g.col_as_slice(k)) {
                            *d += x;
                        }
                    }
                }
            }
            Op::ScatterAdd { a, start, len } => {
                if let Some((d, f)) = slot!(a) {
                    let idx = &indices[start as usize..(start + len) as usize];
                    for (k, &dst) in idx.iter().enumerate() {
                        let src = g.col_as_slice(dst);
                        let dk = d.col_as_slice_mut(k);
                        if f {
                            dk.copy_from_slice(src);
                        } else {
                            for (d, &x) in dk.iter_mut().zip(src) {
                                *d += x;
                            }
                        }
                    }
                }
            }
            Op::GatherAdd { a, b, start, len } => {
                let (s0, l) = (start as usize, len as usize);
                for (var, idx) in [(a, &indices[s0..s0 + l]), (b, &indices[s0 + l..s0 + 2 * l])] {
                    if let Some(d) = slot_zeroed!(var) {
                        for (k, &src) in idx.iter().enumerate() {
                            for (d, &x) in d.col_as_slice_mut(src).iter_mut().zip(g.col_as_slice(k))
                            {
                                *d += x;
                            }
                        }
                    }
                }
            }
            Op::Linear { w, x, b } => {
                let (wm, xm) = (v(w), v(x));
                if let Some((dw, fresh)) = slot!(w) {
                    crate::kernels::matmul(
                        dw.as_mut(),
                        accum(fresh),
                        g.as_ref(),
                        xm.transpose(),
                        one,
                        par,
                    );
                }
                if let Some((dx, fresh)) = slot!(x) {
                    crate::kernels::matmul(
                        dx.as_mut(),
                        accum(fresh),
                        wm.transpose(),
                        g.as_ref(),
                        one,
                        par,
                    );
                }
                if b != u32::MAX
                    && let Some(d) = slot_zeroed!(b)
                {
                    let d = d.col_as_slice_mut(0);
                    for j in 0..g.ncols() {
                        for (d, &x) in d.iter_mut().zip(g.col_as_slice(j)) {
                            *d += x;
                        }
                    }
                }
            }
            Op::LstmGates { gi, gh, bih, bhh } => {
                crate::lstm::backward_gates(i, (gi, gh, bih, bhh), &g, vals, nodes, slots, pool);
            }
            Op::LstmC { acts, c_prev } => {
                crate::lstm::backward_c((acts, c_prev), &g, vals, nodes, slots, pool);
            }
            Op::LstmH { acts, c } => {
                crate::lstm::backward_h((acts, c), &g, vals, nodes, slots, pool);
            }
            Op::EdgeMessages(m) => {
                crate::message::backward(m, &g, vals, nodes, slots, indices, pool, par);
            }
            Op::BatchNorm(op) => {
                crate::norm::backward(op, &g, vals, nodes, slots, pool);
            }
            Op::StraightThrough { grad_to } => {
                if let Some((d, f)) = slot!(grad_to) {
                    acc1(d, f, &g, |x| x);
                }
            }
        }
        pool.give(g);
    }
}

//! The LSTM cell written with single tape operations: the reference the fused
//! `Tape::lstm_cell` must match bit for bit (shared by `tests/lstm_cell.rs` and
//! `examples/lstm_cell_bench.rs`).

use smg_autodiff::{Scalar, Tape, Var};

/// The cell written with single operations (as `smg_nn::Lstm` did before the fused op).
pub fn cell_unfused<T: Scalar>(
    t: &mut Tape<T>,
    gi: Var,
    gh: Var,
    bih: Var,
    bhh: Var,
    c_prev: Var,
) -> (Var, Var) {
    let hd = t.value(c_prev).nrows();
    let g = t.add(gi, gh);
    let g = t.add_col(g, bih);
    let g = t.add_col(g, bhh);
    let if_ = t.slice_rows(g, 0, 2 * hd);
    let if_ = t.sigmoid(if_);
    let i = t.slice_rows(if_, 0, hd);
    let f = t.slice_rows(if_, hd, hd);
    let gg = t.slice_rows(g, 2 * hd, hd);
    let gg = t.tanh(gg);
    let o = t.slice_rows(g, 3 * hd, hd);
    let o = t.sigmoid(o);
    let fc = t.mul(f, c_prev);
    let ig = t.mul(i, gg);
    let c = t.add(fc, ig);
    let tc = t.tanh(c);
    let h = t.mul(o, tc);
    (h, c)
}

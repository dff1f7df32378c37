//! The tape: an arena of recorded operations and their values, and the forward operations.

use std::collections::HashMap;

use faer::Mat;

use crate::grads::{Gradients, ParamId};
use crate::kernels;
use crate::scalar::Scalar;

/// A cheap handle to a value recorded on a [`Tape`].
///
/// `Var` is `Copy`; it is only meaningful for the tape (and the tape generation) that created
/// it. Using a `Var` after [`Tape::reset`] is a programmer error and panics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Var {
    pub(crate) idx: u32,
    pub(crate) generation: u32,
}

impl Var {
    /// Position of this value in the tape's arena (recording order).
    pub fn index(self) -> usize {
        self.idx as usize
    }
}

/// One recorded operation. Shapes of the result are those of the stored value.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Op<T> {
    /// A leaf that takes gradients (a user input or a parameter).
    Leaf {
        param: Option<ParamId>,
    },
    /// A value without gradient (data, masks, detached values).
    Constant,
    MatMul {
        a: u32,
        b: u32,
        ta: bool,
        tb: bool,
    },
    Add(u32, u32),
    Sub(u32, u32),
    Mul(u32, u32),
    Div(u32, u32),
    Neg(u32),
    Scale(u32, T),
    Shift(u32),
    AddCol(u32, u32),
    MulCol(u32, u32),
    AddRow(u32, u32),
    MulRow(u32, u32),
    Relu(u32),
    Elu(u32, T),
    Tanh(u32),
    Sigmoid(u32),
    Exp(u32),
    Log(u32),
    Square(u32),
    Sqrt(u32),
    Softmax(u32),
    LogSoftmax(u32),
    SumAll(u32),
    MeanAll(u32),
    SumFeatures(u32),
    MeanFeatures(u32),
    SumItems(u32),
    MeanItems(u32),
    ConcatRows {
        start: u32,
        len: u32,
    },
    ConcatCols {
        start: u32,
        len: u32,
    },
    SliceRows {
        a: u32,
        start: u32,
    },
    SliceCols {
        a: u32,
        start: u32,
    },
    Gather {
        a: u32,
        start: u32,
        len: u32,
    },
    ScatterAdd {
        a: u32,
        start: u32,
        len: u32,
    },
    GatherAdd {
        a: u32,
        b: u32,
        start: u32,
        len: u32,
    },
    StraightThrough {
        grad_to: u32,
    },
    /// The fused edge-message layer ([`Tape::edge_messages`]).
    EdgeMessages(crate::message::EdgeMessagesOp),
    /// The fused training-mode batch normalisation ([`Tape::batch_norm`]).
    BatchNorm(crate::norm::BatchNormOp),
    /// The gate activations of the fused LSTM cell ([`Tape::lstm_cell`]).
    LstmGates {
        gi: u32,
        gh: u32,
        bih: u32,
        bhh: u32,
    },
    /// The fused LSTM cell's `c = f ⊙ c_prev + i ⊙ g`.
    LstmC {
        acts: u32,
        c_prev: u32,
    },
    /// The fused LSTM cell's `h = o ⊙ tanh(c)`.
    LstmH {
        acts: u32,
        c: u32,
    },
    /// `w·x + b` (b optional: `u32::MAX`).
    Linear {
        w: u32,
        x: u32,
        b: u32,
    },
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct Node<T> {
    pub(crate) op: Op<T>,
    pub(crate) requires_grad: bool,
}

/// Reusable matrix buffers, bucketed by exact shape.
///
/// Training steps repeat the same shapes, so after the first step every request is served from
/// the pool and nothing is allocated.
#[derive(Debug, Default)]
pub(crate) struct Pool<T> {
    free: HashMap<(usize, usize), Vec<Mat<T>>>,
    allocated_elements: usize,
    allocated_buffers: usize,
}

impl<T: Scalar> Pool<T> {
    /// A buffer of shape `r × c` with unspecified contents.
    pub(crate) fn take(&mut self, r: usize, c: usize) -> Mat<T> {
        if let Some(m) = self.free.get_mut(&(r, c)).and_then(Vec::pop) {
            return m;
        }
        self.allocated_elements += r * c;
        self.allocated_buffers += 1;
        Mat::zeros(r, c)
    }

    /// A buffer of shape `r × c` filled with zeros.
    pub(crate) fn take_zeroed(&mut self, r: usize, c: usize) -> Mat<T> {
        let mut m = self.take(r, c);
        kernels::fill(&mut m, T::ZERO);
        m
    }

    pub(crate) fn give(&mut self, m: Mat<T>) {
        self.free.entry((m.nrows(), m.ncols())).or_default().push(m);
    }
}

/// Memory held by a tape, for checking that reuse does not grow it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TapeMemory {
    /// Capacity of the node arena (number of operations it can record without reallocating).
    pub node_capacity: usize,
    /// Capacity of the index arena used by gather/scatter.
    pub index_capacity: usize,
    /// Matrix buffers ever allocated by this tape (values and gradients).
    pub buffers: usize,
    /// Scalars in those buffers.
    pub elements: usize,
}

/// A reverse-mode autodiff tape over `faer::Mat<T>` values.
///
/// Values are matrices of shape *features × items*: each column is one item (one node or one
/// edge of one sample). Every operation appends a node to the arena and returns a [`Var`].
/// [`Tape::backward`] sweeps the arena once in reverse and accumulates the gradients of
/// parameter leaves into a [`Gradients`] store.
///
/// Shape mismatches are programmer errors: operations panic with the op name and the shapes
/// involved (like indexing out of bounds), they never return `Result`.
///
/// The tape is meant to be reused: [`Tape::reset`] forgets the recorded operations but keeps
/// every matrix buffer in a pool keyed by shape, so a training loop with fixed shapes allocates
/// only during its first step.
#[derive(Debug)]
pub struct Tape<T: Scalar = f32> {
    pub(crate) nodes: Vec<Node<T>>,
    pub(crate) values: Vec<Mat<T>>,
    /// Whether `values[i]` came from the pool (buffers handed in by the caller are dropped at
    /// reset, not pooled, so the pool cannot grow step after step).
    pooled: Vec<bool>,
    pub(crate) grads: Vec<Option<Mat<T>>>,
    pub(crate) lists: Vec<u32>,
    pub(crate) indices: Vec<usize>,
    pub(crate) pool: Pool<T>,
    generation: u32,
    recording: bool,
}

impl<T: Scalar> Default for Tape<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Scalar> Tape<T> {
    /// An empty tape with recording switched on.
    pub fn new() -> Self {
        Self {
            nodes: Vec::new(),
            values: Vec::new(),
            pooled: Vec::new(),
            grads: Vec::new(),
            lists: Vec::new(),
            indices: Vec::new(),
            pool: Pool {
                free: HashMap::new(),
                allocated_elements: 0,
                allocated_buffers: 0,
            },
            generation: 0,
            recording: true,
        }
    }

    /// Forgets every recorded operation, returning all value and gradient buffers to the pool.
    /// Every `Var` created before is invalid afterwards.
    pub fn reset(&mut self) {
        for (m, pooled) in self.values.drain(..).zip(self.pooled.drain(..)) {
            if pooled {
                self.pool.give(m);
            }
        }
        for m in self.grads.drain(..).flatten() {
            self.pool.give(m);
        }
        self.nodes.clear();
        self.lists.clear();
        self.indices.clear();
        self.generation = self.generation.wrapping_add(1);
    }

    /// Switches gradient recording on or off. With recording off every new value is a
    /// constant: the forward values are the same, [`Tape::backward`] has nothing to do, and no
    /// gradient buffers are ever created (inference mode).
    pub fn set_recording(&mut self, on: bool) {
        self.recording = on;
    }

    /// Whether gradients are being recorded.
    pub fn is_recording(&self) -> bool {
        self.recording
    }

    /// Number of values recorded since the last reset.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// `true` when nothing has been recorded since the last reset.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// Memory held by the tape (arena capacities and every buffer it ever allocated).
    pub fn memory(&self) -> TapeMemory {
        TapeMemory {
            node_capacity: self.nodes.capacity().max(self.values.capacity()),
            index_capacity: self.indices.capacity() + self.lists.capacity(),
            buffers: self.pool.allocated_buffers,
            elements: self.pool.allocated_elements,
        }
    }

    /// Floating-point operations of the matrix products recorded since the last reset:
    /// `(forward, backward)`, counting `2·m·n·k` per product and, for backward, one such
    /// product per operand that takes a gradient. Elementwise work is not counted.
    pub fn matmul_flops(&self) -> (u64, u64) {
        let (mut fwd, mut bwd) = (0u64, 0u64);
        for (i, node) in self.nodes.iter().enumerate() {
            let (a, b, ta) = match node.op {
                Op::MatMul { a, b, ta, .. } => (a, b, ta),
                Op::Linear { w, x, .. } => (w, x, false),
                Op::EdgeMessages(m) => {
                    let w2 = &self.values[m.w2 as usize];
                    let f = 2 * (w2.nrows() * w2.ncols() * m.len as usize) as u64;
                    fwd += f;
                    if node.requires_grad {
                        let first = [m.ps, m.pr, m.b1]
                            .iter()
                            .any(|&j| j != u32::MAX && self.nodes[j as usize].requires_grad);
                        bwd += f * (self.nodes[m.w2 as usize].requires_grad as u64 + first as u64);
                    }
                    continue;
                }
                _ => continue,
            };
            {
                let out = &self.values[i];
                let am = &self.values[a as usize];
                let k = if ta { am.nrows() } else { am.ncols() };
                let f = 2 * (out.nrows() * out.ncols() * k) as u64;
                fwd += f;
                if node.requires_grad {
                    bwd += f
                        * (self.nodes[a as usize].requires_grad as u64
                            + self.nodes[b as usize].requires_grad as u64);
                }
            }
        }
        (fwd, bwd)
    }

    // ----------------------------------------------------------------------------------------
    // Bookkeeping
    // ----------------------------------------------------------------------------------------

    #[inline]
    pub(crate) fn id(&self, v: Var) -> u32 {
        assert!(
            v.generation == self.generation && (v.idx as usize) < self.nodes.len(),
            "smg-autodiff: stale or foreign Var (index {}, generation {}; tape has {} values, generation {})",
            v.idx,
            v.generation,
            self.nodes.len(),
            self.generation
        );
        v.idx
    }

    #[inline]
    pub(crate) fn val(&self, i: u32) -> &Mat<T> {
        &self.values[i as usize]
    }

    pub(crate) fn rg(&self, i: u32) -> bool {
        self.nodes[i as usize].requires_grad
    }

    pub(crate) fn push(&mut self, op: Op<T>, value: Mat<T>, requires_grad: bool) -> Var {
        self.push_value(op, value, requires_grad, true)
    }

    fn push_value(&mut self, op: Op<T>, value: Mat<T>, requires_grad: bool, pooled: bool) -> Var {
        let idx = u32::try_from(self.nodes.len()).unwrap_or_else(|_| {
            panic!("smg-autodiff: tape holds more than u32::MAX values; call reset()")
        });
        self.nodes.push(Node {
            op,
            requires_grad: requires_grad && self.recording,
        });
        self.values.push(value);
        self.pooled.push(pooled);
        Var {
            idx,
            generation: self.generation,
        }
    }

    fn alloc(&mut self, r: usize, c: usize) -> Mat<T> {
        self.pool.take(r, c)
    }

    /// The value of `v`.
    pub fn value(&self, v: Var) -> &Mat<T> {
        let i = self.id(v);
        self.val(i)
    }

    /// Shape `(rows, cols)` of `v`.
    pub fn shape(&self, v: Var) -> (usize, usize) {
        let m = self.value(v);
        (m.nrows(), m.ncols())
    }

    /// The single element of a `1 × 1` value (a loss).
    ///
    /// # Panics
    /// If `v` is not `1 × 1`.
    pub fn scalar(&self, v: Var) -> T {
        let m = self.value(v);
        assert!(
            m.nrows() == 1 && m.ncols() == 1,
            "smg-autodiff scalar: expected a 1x1 value, got {}x{}",
            m.nrows(),
            m.ncols()
        );
        m[(0, 0)]
    }

    /// Whether gradients flow into `v`.
    pub fn requires_grad(&self, v: Var) -> bool {
        let i = self.id(v);
        self.rg(i)
    }

    /// The gradient of the last [`Tape::backward`] with respect to a leaf created with
    /// [`Tape::var`] (parameters' gradients go to the [`Gradients`] store instead). `None` if
    /// the leaf did not influence the loss or backward has not run.
    pub fn grad(&self, v: Var) -> Option<&Mat<T>> {
        let i = self.id(v) as usize;
        self.grads.get(i).and_then(Option::as_ref)
    }

    // ----------------------------------------------------------------------------------------
    // Leaves
    // ----------------------------------------------------------------------------------------

    /// A leaf that takes gradients (read them with [`Tape::grad`] after backward). The matrix
    /// is moved onto the tape and dropped at [`Tape::reset`]; in a loop prefer
    /// [`Tape::var_from`], which copies into a reused buffer.
    pub fn var(&mut self, value: Mat<T>) -> Var {
        self.push_value(Op::Leaf { param: None }, value, true, false)
    }

    /// A leaf that takes gradients, copied from `value` into a pooled buffer.
    pub fn var_from(&mut self, value: &Mat<T>) -> Var {
        let m = self.copy_of(value);
        self.push(Op::Leaf { param: None }, m, true)
    }

    /// A parameter leaf: its value is copied in; after [`Tape::backward`] its gradient is
    /// accumulated into the [`Gradients`] store under `id`.
    pub fn param(&mut self, id: ParamId, value: &Mat<T>) -> Var {
        let m = self.copy_of(value);
        self.push(Op::Leaf { param: Some(id) }, m, true)
    }

    /// A constant (no gradient): data, masks, targets. The matrix is moved onto the tape and
    /// dropped at [`Tape::reset`]; in a loop prefer [`Tape::constant_from`] or
    /// [`Tape::constant_fn`], which use reused buffers.
    pub fn constant(&mut self, value: Mat<T>) -> Var {
        self.push_value(Op::Constant, value, false, false)
    }

    /// A constant copied from `value` into a pooled buffer.
    pub fn constant_from(&mut self, value: &Mat<T>) -> Var {
        let m = self.copy_of(value);
        self.push(Op::Constant, m, false)
    }

    /// A constant filled from a closure `f(row, col)`.
    pub fn constant_fn(&mut self, r: usize, c: usize, f: impl FnMut(usize, usize) -> T) -> Var {
        let mut f = f;
        let mut m = self.alloc(r, c);
        for j in 0..c {
            for (i, x) in m.col_as_slice_mut(j).iter_mut().enumerate() {
                *x = f(i, j);
            }
        }
        self.push(Op::Constant, m, false)
    }

    /// A constant filled with `x`.
    pub fn full(&mut self, r: usize, c: usize, x: T) -> Var {
        let mut m = self.alloc(r, c);
        kernels::fill(&mut m, x);
        self.push(Op::Constant, m, false)
    }

    fn copy_of(&mut self, value: &Mat<T>) -> Mat<T> {
        let mut m = self.alloc(value.nrows(), value.ncols());
        kernels::copy(&mut m, value);
        m
    }

    // ----------------------------------------------------------------------------------------
    // Gradient plumbing
    // ----------------------------------------------------------------------------------------

    /// `a`'s value with gradients stopped: a constant copy.
    pub fn detach(&mut self, a: Var) -> Var {
        let i = self.id(a);
        let mut m = self.alloc(self.val(i).nrows(), self.val(i).ncols());
        kernels::copy(&mut m, self.val(i));
        self.push(Op::Constant, m, false)
    }

    /// Straight-through: the value of `forward`, the gradient of `grad_to`. Used for hard
    /// Gumbel-softmax samples: forward the one-hot argmax, backpropagate the soft sample.
    ///
    /// # Panics
    /// If the shapes differ.
    pub fn straight_through(&mut self, forward: Var, grad_to: Var) -> Var {
        let (f, g) = (self.id(forward), self.id(grad_to));
        self.same_shape("straight_through", f, g);
        let mut m = self.alloc(self.val(f).nrows(), self.val(f).ncols());
        kernels::copy(&mut m, self.val(f));
        let rg = self.rg(g);
        self.push(Op::StraightThrough { grad_to: g }, m, rg)
    }

    // ----------------------------------------------------------------------------------------
    // Matrix products
    // ----------------------------------------------------------------------------------------

    /// `a · b`.
    pub fn matmul(&mut self, a: Var, b: Var) -> Var {
        self.matmul_t(a, false, b, false)
    }

    /// `op(a) · op(b)` where `op` transposes when the flag is set (transposes are free views).
    ///
    /// # Panics
    /// If the inner dimensions differ.
    pub fn matmul_t(&mut self, a: Var, ta: bool, b: Var, tb: bool) -> Var {
        let (ia, ib) = (self.id(a), self.id(b));
        let (am, bm) = (self.val(ia), self.val(ib));
        let (m, k1) = if ta {
            (am.ncols(), am.nrows())
        } else {
            (am.nrows(), am.ncols())
        };
        let (k2, n) = if tb {
            (bm.ncols(), bm.nrows())
        } else {
            (bm.nrows(), bm.ncols())
        };
        assert!(
            k1 == k2,
            "smg-autodiff matmul: inner dimensions differ: a is {}x{}{}, b is {}x{}{}",
            am.nrows(),
            am.ncols(),
            if ta { " (transposed)" } else { "" },
            bm.nrows(),
            bm.ncols(),
            if tb { " (transposed)" } else { "" }
        );
        let mut out = self.pool.take(m, n);
        let (am, bm) = (self.val(ia), self.val(ib));
        let lhs = if ta { am.transpose() } else { am.as_ref() };
        let rhs = if tb { bm.transpose() } else { bm.as_ref() };
        crate::kernels::matmul(
            out.as_mut(),
            faer::Accum::Replace,
            lhs,
            rhs,
            T::ONE,
            crate::par(),
        );
        let rg = self.rg(ia) || self.rg(ib);
        self.push(
            Op::MatMul {
                a: ia,
                b: ib,
                ta,
                tb,
            },
            out,
            rg,
        )
    }

    // ----------------------------------------------------------------------------------------
    // Elementwise
    // ----------------------------------------------------------------------------------------

    fn same_shape(&self, op: &str, a: u32, b: u32) {
        let (x, y) = (self.val(a), self.val(b));
        assert!(
            x.nrows() == y.nrows() && x.ncols() == y.ncols(),
            "smg-autodiff {op}: shapes differ: {}x{} vs {}x{}",
            x.nrows(),
            x.ncols(),
            y.nrows(),
            y.ncols()
        );
    }

    fn binary(&mut self, name: &str, a: Var, b: Var, op: Op<T>, f: impl Fn(T, T) -> T) -> Var {
        let (ia, ib) = (self.id(a), self.id(b));
        self.same_shape(name, ia, ib);
        let (r, c) = (self.val(ia).nrows(), self.val(ia).ncols());
        let mut out = self.pool.take(r, c);
        kernels::zip2(&mut out, self.val(ia), self.val(ib), f);
        let rg = self.rg(ia) || self.rg(ib);
        self.push(op, out, rg)
    }

    fn unary(&mut self, a: Var, op: impl Fn(u32) -> Op<T>, f: impl Fn(T) -> T) -> Var {
        let ia = self.id(a);
        let (r, c) = (self.val(ia).nrows(), self.val(ia).ncols());
        let mut out = self.pool.take(r, c);
        kernels::map(&mut out, self.val(ia), f);
        let rg = self.rg(ia);
        self.push(op(ia), out, rg)
    }

    /// `a + b` (same shapes).
    pub fn add(&mut self, a: Var, b: Var) -> Var {
        let (ia, ib) = (self.id(a), self.id(b));
        self.binary("add", a, b, Op::Add(ia, ib), |x, y| x + y)
    }

    /// `a − b` (same shapes).
    pub fn sub(&mut self, a: Var, b: Var) -> Var {
        let (ia, ib) = (self.id(a), self.id(b));
        self.binary("sub", a, b, Op::Sub(ia, ib), |x, y| x - y)
    }

    /// `a ⊙ b` (same shapes).
    pub fn mul(&mut self, a: Var, b: Var) -> Var {
        let (ia, ib) = (self.id(a), self.id(b));
        self.binary("mul", a, b, Op::Mul(ia, ib), |x, y| x * y)
    }

    /// `a ⊘ b` elementwise (same shapes).
    pub fn div(&mut self, a: Var, b: Var) -> Var {
        let (ia, ib) = (self.id(a), self.id(b));
        self.binary("div", a, b, Op::Div(ia, ib), |x, y| x / y)
    }

    /// Multiplies by a constant mask (e.g. a dropout mask already scaled by 1/(1−p)). The mask
    /// is copied onto the tape as a constant.
    pub fn mul_mask(&mut self, a: Var, mask: &Mat<T>) -> Var {
        let m = self.constant_from(mask);
        self.mul(a, m)
    }

    /// `−a`.
    pub fn neg(&mut self, a: Var) -> Var {
        self.unary(a, Op::Neg, |x| -x)
    }

    /// `s · a` for a scalar `s`.
    pub fn scale(&mut self, a: Var, s: T) -> Var {
        let ia = self.id(a);
        self.unary(a, |_| Op::Scale(ia, s), move |x| x * s)
    }

    /// `a + s` for a scalar `s`.
    pub fn shift(&mut self, a: Var, s: T) -> Var {
        self.unary(a, Op::Shift, move |x| x + s)
    }

    /// `max(a, 0)`; NaN stays NaN (as PyTorch's ReLU: a NaN input used to become a
    /// plausible 0).
    pub fn relu(&mut self, a: Var) -> Var {
        self.unary(a, Op::Relu, |x| if x <= T::ZERO { T::ZERO } else { x })
    }

    /// ELU: `a` where positive, `alpha·(e^a − 1)` elsewhere (PyTorch's default `alpha = 1`).
    pub fn elu(&mut self, a: Var, alpha: T) -> Var {
        let ia = self.id(a);
        self.unary(
            a,
            |_| Op::Elu(ia, alpha),
            move |x| {
                if x > T::ZERO {
                    x
                } else {
                    alpha * (x.exp() - T::ONE)
                }
            },
        )
    }

    /// `tanh(a)`.
    pub fn tanh(&mut self, a: Var) -> Var {
        self.unary(a, Op::Tanh, |x| x.tanh())
    }

    /// The logistic sigmoid `1 / (1 + e^−a)`, computed without overflow for large `|a|`.
    pub fn sigmoid(&mut self, a: Var) -> Var {
        self.unary(a, Op::Sigmoid, kernels::sigmoid)
    }

    /// `e^a`.
    pub fn exp(&mut self, a: Var) -> Var {
        self.unary(a, Op::Exp, |x| x.exp())
    }

    /// Natural logarithm.
    pub fn log(&mut self, a: Var) -> Var {
        self.unary(a, Op::Log, |x| x.ln())
    }

    /// `a²`.
    pub fn square(&mut self, a: Var) -> Var {
        self.unary(a, Op::Square, |x| x * x)
    }

    /// `√a`.
    pub fn sqrt(&mut self, a: Var) -> Var {
        self.unary(a, Op::Sqrt, |x| x.sqrt())
    }

    // ----------------------------------------------------------------------------------------
    // Broadcasts
    // ----------------------------------------------------------------------------------------

    fn broadcast(&mut self, name: &str, a: Var, v: Var, col: bool) -> (u32, u32, Mat<T>) {
        let (ia, iv) = (self.id(a), self.id(v));
        let (am, vm) = (self.val(ia), self.val(iv));
        if col {
            assert!(
                vm.ncols() == 1 && vm.nrows() == am.nrows(),
                "smg-autodiff {name}: expected a {}x1 column vector for a {}x{} matrix, got {}x{}",
                am.nrows(),
                am.nrows(),
                am.ncols(),
                vm.nrows(),
                vm.ncols()
            );
        } else {
            assert!(
                vm.nrows() == 1 && vm.ncols() == am.ncols(),
                "smg-autodiff {name}: expected a 1x{} row vector for a {}x{} matrix, got {}x{}",
                am.ncols(),
                am.nrows(),
                am.ncols(),
                vm.nrows(),
                vm.ncols()
            );
        }
        let out = self.pool.take(am.nrows(), am.ncols());
        (ia, iv, out)
    }

    /// A fused linear layer `w·x + b` (`b`: an optional `rows × 1` bias): one node instead of
    /// a product and a broadcast, so neither pass nor gradient copy of the bias add is needed.
    ///
    /// # Panics
    /// If the shapes do not fit.
    pub fn linear(&mut self, w: Var, x: Var, b: Option<Var>) -> Var {
        let (iw, ix) = (self.id(w), self.id(x));
        let ib = b.map(|v| self.id(v));
        let (wm, xm) = (self.val(iw), self.val(ix));
        assert!(
            wm.ncols() == xm.nrows(),
            "smg-autodiff linear: weight is {}x{}, input {}x{}",
            wm.nrows(),
            wm.ncols(),
            xm.nrows(),
            xm.ncols()
        );
        let (m, n) = (wm.nrows(), xm.ncols());
        let mut out = self.pool.take(m, n);
        let accum = match ib {
            Some(i) => {
                let bm = self.val(i);
                assert!(
                    bm.nrows() == m && bm.ncols() == 1,
                    "smg-autodiff linear: bias is {}x{}, expected {m}x1",
                    bm.nrows(),
                    bm.ncols()
                );
                let bv = bm.col_as_slice(0);
                for j in 0..n {
                    out.col_as_slice_mut(j).copy_from_slice(bv);
                }
                faer::Accum::Add
            }
            None => faer::Accum::Replace,
        };
        let (wm, xm) = (self.val(iw), self.val(ix));
        crate::kernels::matmul(
            out.as_mut(),
            accum,
            wm.as_ref(),
            xm.as_ref(),
            T::ONE,
            crate::par(),
        );
        let rg = self.rg(iw) || self.rg(ix) || ib.is_some_and(|i| self.rg(i));
        self.push(
            Op::Linear {
                w: iw,
                x: ix,
                b: ib.unwrap_or(u32::MAX),
            },
            out,
            rg,
        )
    }

    /// `a + v` with the column vector `v` (`rows × 1`) added to every column: a bias.
    pub fn add_col(&mut self, a: Var, v: Var) -> Var {
        let (ia, iv, mut out) = self.broadcast("add_col", a, v, true);
        kernels::col_broadcast(&mut out, self.val(ia), self.val(iv), |x, y| x + y);
        let rg = self.rg(ia) || self.rg(iv);
        self.push(Op::AddCol(ia, iv), out, rg)
    }

    /// `a ⊙ v` with the column vector `v` (`rows × 1`) multiplied into every column.
    pub fn mul_col(&mut self, a: Var, v: Var) -> Var {
        let (ia, iv, mut out) = self.broadcast("mul_col", a, v, true);
        kernels::col_broadcast(&mut out, self.val(ia), self.val(iv), |x, y| x * y);
        let rg = self.rg(ia) || self.rg(iv);
        self.push(Op::MulCol(ia, iv), out, rg)
    }

    /// `a + v` with the row vector `v` (`1 × cols`) added to every row: one value per item.
    pub fn add_row(&mut self, a: Var, v: Var) -> Var {
        let (ia, iv, mut out) = self.broadcast("add_row", a, v, false);
        kernels::row_broadcast(&mut out, self.val(ia), self.val(iv), |x, y| x + y);
        let rg = self.rg(ia) || self.rg(iv);
        self.push(Op::AddRow(ia, iv), out, rg)
    }

    /// `a ⊙ v` with the row vector `v` (`1 × cols`): scales each item (column) by its own
    /// weight, e.g. a message by its edge-type probability.
    pub fn mul_row(&mut self, a: Var, v: Var) -> Var {
        let (ia, iv, mut out) = self.broadcast("mul_row", a, v, false);
        kernels::row_broadcast(&mut out, self.val(ia), self.val(iv), |x, y| x * y);
        let rg = self.rg(ia) || self.rg(iv);
        self.push(Op::MulRow(ia, iv), out, rg)
    }

    // ----------------------------------------------------------------------------------------
    // Softmax
    // ----------------------------------------------------------------------------------------

    /// Softmax over the feature axis (each column sums to 1), stable for large inputs.
    pub fn softmax(&mut self, a: Var) -> Var {
        let ia = self.id(a);
        let (r, c) = (self.val(ia).nrows(), self.val(ia).ncols());
        let mut out = self.pool.take(r, c);
        kernels::softmax_cols(&mut out, self.val(ia), false);
        let rg = self.rg(ia);
        self.push(Op::Softmax(ia), out, rg)
    }

    /// Log-softmax over the feature axis, stable for large inputs.
    pub fn log_softmax(&mut self, a: Var) -> Var {
        let ia = self.id(a);
        let (r, c) = (self.val(ia).nrows(), self.val(ia).ncols());
        let mut out = self.pool.take(r, c);
        kernels::softmax_cols(&mut out, self.val(ia), true);
        let rg = self.rg(ia);
        self.push(Op::LogSoftmax(ia), out, rg)
    }

    // ----------------------------------------------------------------------------------------
    // Reductions
    // ----------------------------------------------------------------------------------------

    fn reduce(&mut self, a: Var, kind: Reduce) -> Var {
        let ia = self.id(a);
        let (r, c) = (self.val(ia).nrows(), self.val(ia).ncols());
        let (or, oc) = match kind {
            Reduce::All | Reduce::MeanAll => (1, 1),
            Reduce::Features | Reduce::MeanFeatures => (1, c),
            Reduce::Items | Reduce::MeanItems => (r, 1),
        };
        let mut out = self.pool.take(or, oc);
        let am = self.val(ia);
        match kind {
            Reduce::All | Reduce::MeanAll => {
                let mut s = T::ZERO;
                for j in 0..c {
                    s += kernels::sum(am.col_as_slice(j));
                }
                if kind == Reduce::MeanAll && r * c > 0 {
                    s /= T::from_usize(r * c);
                }
                out[(0, 0)] = s;
            }
            Reduce::Features | Reduce::MeanFeatures => {
                let d = if kind == Reduce::MeanFeatures && r > 0 {
                    T::ONE / T::from_usize(r)
                } else {
                    T::ONE
                };
                for j in 0..c {
                    out[(0, j)] = kernels::sum(am.col_as_slice(j)) * d;
                }
            }
            Reduce::Items | Reduce::MeanItems => {
                let o = out.col_as_slice_mut(0);
                o.fill(T::ZERO);
                for j in 0..c {
                    for (o, x) in o.iter_mut().zip(am.col_as_slice(j)) {
                        *o += *x;
                    }
                }
                if kind == Reduce::MeanItems && c > 0 {
                    let d = T::ONE / T::from_usize(c);
                    o.iter_mut().for_each(|x| *x *= d);
                }
            }
        }
        let op = match kind {
            Reduce::All => Op::SumAll(ia),
            Reduce::MeanAll => Op::MeanAll(ia),
            Reduce::Features => Op::SumFeatures(ia),
            Reduce::MeanFeatures => Op::MeanFeatures(ia),
            Reduce::Items => Op::SumItems(ia),
            Reduce::MeanItems => Op::MeanItems(ia),
        };
        let rg = self.rg(ia);
        self.push(op, out, rg)
    }

    /// Sum of all elements (`1 × 1`).
    pub fn sum(&mut self, a: Var) -> Var {
        self.reduce(a, Reduce::All)
    }

    /// Mean of all elements (`1 × 1`; 0 for an empty matrix, where PyTorch gives NaN).
    pub fn mean(&mut self, a: Var) -> Var {
        self.reduce(a, Reduce::MeanAll)
    }

    /// Sum over the feature axis: one value per item (`1 × cols`).
    pub fn sum_features(&mut self, a: Var) -> Var {
        self.reduce(a, Reduce::Features)
    }

    /// Mean over the feature axis (`1 × cols`; 0 where there are no rows).
    pub fn mean_features(&mut self, a: Var) -> Var {
        self.reduce(a, Reduce::MeanFeatures)
    }

    /// Sum over the items: one value per feature (`rows × 1`).
    pub fn sum_items(&mut self, a: Var) -> Var {
        self.reduce(a, Reduce::Items)
    }

    /// Mean over the items (`rows × 1`), e.g. BatchNorm's batch mean (0 where there are no
    /// columns).
    pub fn mean_items(&mut self, a: Var) -> Var {
        self.reduce(a, Reduce::MeanItems)
    }

    // ----------------------------------------------------------------------------------------
    // Concatenation and slicing
    // ----------------------------------------------------------------------------------------

    fn list(&mut self, vars: &[Var]) -> (u32, u32) {
        let start = self.lists.len() as u32;
        for &v in vars {
            let i = self.id(v);
            self.lists.push(i);
        }
        (start, vars.len() as u32)
    }

    /// Stacks values on top of each other (along the feature axis); all must have the same
    /// number of columns. E.g. `concat(x_sender, x_receiver)` of an edge.
    ///
    /// # Panics
    /// If `vars` is empty or column counts differ.
    pub fn concat_rows(&mut self, vars: &[Var]) -> Var {
        assert!(!vars.is_empty(), "smg-autodiff concat_rows: no inputs");
        let (start, len) = self.list(vars);
        let ids = &self.lists[start as usize..(start + len) as usize];
        let c = self.values[ids[0] as usize].ncols();
        let mut r = 0;
        for &i in ids {
            let m = &self.values[i as usize];
            assert!(
                m.ncols() == c,
                "smg-autodiff concat_rows: column counts differ: {}x{} vs {} columns",
                m.nrows(),
                m.ncols(),
                c
            );
            r += m.nrows();
        }
        let mut out = self.pool.take(r, c);
        let mut rg = false;
        let mut off = 0;
        for k in 0..len as usize {
            let i = self.lists[start as usize + k] as usize;
            let m = &self.values[i];
            for j in 0..c {
                out.col_as_slice_mut(j)[off..off + m.nrows()].copy_from_slice(m.col_as_slice(j));
            }
            off += m.nrows();
            rg |= self.nodes[i].requires_grad;
        }
        self.push(Op::ConcatRows { start, len }, out, rg)
    }

    /// Places values side by side (along the item axis); all must have the same number of rows.
    ///
    /// # Panics
    /// If `vars` is empty or row counts differ.
    pub fn concat_cols(&mut self, vars: &[Var]) -> Var {
        assert!(!vars.is_empty(), "smg-autodiff concat_cols: no inputs");
        let (start, len) = self.list(vars);
        let ids = &self.lists[start as usize..(start + len) as usize];
        let r = self.values[ids[0] as usize].nrows();
        let mut c = 0;
        for &i in ids {
            let m = &self.values[i as usize];
            assert!(
                m.nrows() == r,
                "smg-autodiff concat_cols: row counts differ: {}x{} vs {} rows",
                m.nrows(),
                m.ncols(),
                r
            );
            c += m.ncols();
        }
        let mut out = self.pool.take(r, c);
        let mut rg = false;
        let mut off = 0;
        for k in 0..len as usize {
            let i = self.lists[start as usize + k] as usize;
            let m = &self.values[i];
            for j in 0..m.ncols() {
                out.col_as_slice_mut(off + j)
                    .copy_from_slice(m.col_as_slice(j));
            }
            off += m.ncols();
            rg |= self.nodes[i].requires_grad;
        }
        self.push(Op::ConcatCols { start, len }, out, rg)
    }

    /// Rows `start .. start + len` (a range of features).
    ///
    /// # Panics
    /// If the range exceeds the rows.
    pub fn slice_rows(&mut self, a: Var, start: usize, len: usize) -> Var {
        let ia = self.id(a);
        let am = self.val(ia);
        assert!(
            start + len <= am.nrows(),
            "smg-autodiff slice_rows: rows {start}..{} out of range for a {}x{} matrix",
            start + len,
            am.nrows(),
            am.ncols()
        );
        let c = am.ncols();
        let mut out = self.pool.take(len, c);
        let am = self.val(ia);
        for j in 0..c {
            out.col_as_slice_mut(j)
                .copy_from_slice(&am.col_as_slice(j)[start..start + len]);
        }
        let rg = self.rg(ia);
        self.push(
            Op::SliceRows {
                a: ia,
                start: start as u32,
            },
            out,
            rg,
        )
    }

    /// Columns `start .. start + len` (a range of items).
    ///
    /// # Panics
    /// If the range exceeds the columns.
    pub fn slice_cols(&mut self, a: Var, start: usize, len: usize) -> Var {
        let ia = self.id(a);
        let am = self.val(ia);
        assert!(
            start + len <= am.ncols(),
            "smg-autodiff slice_cols: columns {start}..{} out of range for a {}x{} matrix",
            start + len,
            am.nrows(),
            am.ncols()
        );
        let r = am.nrows();
        let mut out = self.pool.take(r, len);
        let am = self.val(ia);
        for j in 0..len {
            out.col_as_slice_mut(j)
                .copy_from_slice(am.col_as_slice(start + j));
        }
        let rg = self.rg(ia);
        self.push(
            Op::SliceCols {
                a: ia,
                start: start as u32,
            },
            out,
            rg,
        )
    }

    // ----------------------------------------------------------------------------------------
    // Gather / scatter (message passing)
    // ----------------------------------------------------------------------------------------

    /// Column `k` of the result is column `index[k]` of `a` (node → edge: `x_j = gather(x,
    /// src)`). Repeats are allowed.
    ///
    /// # Panics
    /// If an index is out of range.
    pub fn gather_cols(&mut self, a: Var, index: &[usize]) -> Var {
        let ia = self.id(a);
        let (r, c) = (self.val(ia).nrows(), self.val(ia).ncols());
        if let Some(&bad) = index.iter().find(|&&k| k >= c) {
            panic!("smg-autodiff gather_cols: index {bad} out of range for {r}x{c} matrix");
        }
        let start = self.indices.len() as u32;
        self.indices.extend_from_slice(index);
        let mut out = self.pool.take(r, index.len());
        let am = self.val(ia);
        for (k, &src) in index.iter().enumerate() {
            out.col_as_slice_mut(k)
                .copy_from_slice(am.col_as_slice(src));
        }
        let rg = self.rg(ia);
        self.push(
            Op::Gather {
                a: ia,
                start,
                len: index.len() as u32,
            },
            out,
            rg,
        )
    }

    /// `gather_cols(a, ia) + gather_cols(b, ib)` in one pass: column `k` of the result is
    /// `a[:, ia[k]] + b[:, ib[k]]`. Message passing uses it for an edge layer's first product,
    /// `W_s·x[src] + W_r·x[dst]`, without materialising the two gathers.
    ///
    /// # Panics
    /// If the row counts or index lengths differ, or an index is out of range.
    pub fn gather_add_cols(&mut self, a: Var, ia: &[usize], b: Var, ib: &[usize]) -> Var {
        let (xa, xb) = (self.id(a), self.id(b));
        let (r, ca) = (self.val(xa).nrows(), self.val(xa).ncols());
        let (rb, cb) = (self.val(xb).nrows(), self.val(xb).ncols());
        assert!(
            r == rb && ia.len() == ib.len(),
            "smg-autodiff gather_add_cols: {r}x{ca} and {rb}x{cb} with {} and {} indices",
            ia.len(),
            ib.len()
        );
        if let Some(&bad) = ia.iter().find(|&&k| k >= ca) {
            panic!("smg-autodiff gather_add_cols: index {bad} out of range for {r}x{ca} matrix");
        }
        if let Some(&bad) = ib.iter().find(|&&k| k >= cb) {
            panic!("smg-autodiff gather_add_cols: index {bad} out of range for {rb}x{cb} matrix");
        }
        let start = self.indices.len() as u32;
        self.indices.extend_from_slice(ia);
        self.indices.extend_from_slice(ib);
        let mut out = self.pool.take(r, ia.len());
        let (am, bm) = (self.val(xa), self.val(xb));
        for (k, (&i, &j)) in ia.iter().zip(ib).enumerate() {
            for ((o, &x), &y) in out
                .col_as_slice_mut(k)
                .iter_mut()
                .zip(am.col_as_slice(i))
                .zip(bm.col_as_slice(j))
            {
                *o = x + y;
            }
        }
        let rg = self.rg(xa) || self.rg(xb);
        self.push(
            Op::GatherAdd {
                a: xa,
                b: xb,
                start,
                len: ia.len() as u32,
            },
            out,
            rg,
        )
    }

    /// Scatter-add: column `index[k]` of the `rows × n_out` result accumulates column `k` of
    /// `a` (edge → node: `aggr = scatter_add(messages, dst, n_nodes)`). Columns no index names
    /// are zero. Accumulation runs in increasing `k`, so results are deterministic.
    ///
    /// # Panics
    /// If `index.len()` differs from the columns of `a` or an index is `≥ n_out`.
    pub fn scatter_add_cols(&mut self, a: Var, index: &[usize], n_out: usize) -> Var {
        let ia = self.id(a);
        let (r, c) = (self.val(ia).nrows(), self.val(ia).ncols());
        assert!(
            index.len() == c,
            "smg-autodiff scatter_add_cols: {} indices for a {r}x{c} matrix",
            index.len()
        );
        if let Some(&bad) = index.iter().find(|&&k| k >= n_out) {
            panic!("smg-autodiff scatter_add_cols: index {bad} out of range for {n_out} outputs");
        }
        let start = self.indices.len() as u32;
        self.indices.extend_from_slice(index);
        let mut out = self.pool.take_zeroed(r, n_out);
        let am = self.val(ia);
        for (k, &dst) in index.iter().enumerate() {
            for (o, x) in out.col_as_slice_mut(dst).iter_mut().zip(am.col_as_slice(k)) {
                *o += *x;
            }
        }
        let rg = self.rg(ia);
        self.push(
            Op::ScatterAdd {
                a: ia,
                start,
                len: index.len() as u32,
            },
            out,
            rg,
        )
    }

    // ----------------------------------------------------------------------------------------
    // Backward
    // ----------------------------------------------------------------------------------------

    /// Reverse sweep from the scalar `loss`: parameter gradients are **added** to `grads`
    /// (so they accumulate across calls until [`Gradients::zero`]); gradients of leaves made
    /// with [`Tape::var`] can be read with [`Tape::grad`].
    ///
    /// # Panics
    /// If `loss` is not `1 × 1`.
    pub fn backward(&mut self, loss: Var, grads: &mut Gradients<T>) {
        let il = self.id(loss);
        let lm = self.val(il);
        assert!(
            lm.nrows() == 1 && lm.ncols() == 1,
            "smg-autodiff backward: loss must be 1x1, got {}x{}",
            lm.nrows(),
            lm.ncols()
        );
        crate::backward::run(self, il, grads);
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Reduce {
    All,
    MeanAll,
    Features,
    MeanFeatures,
    Items,
    MeanItems,
}

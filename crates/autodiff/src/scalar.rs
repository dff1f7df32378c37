//! The scalar types a [`Tape`](crate::Tape) can hold.
//!
//! Models run in `f32`; gradient checks run the same code in `f64`, where central differences are
//! accurate to ~1e-8 and a tolerance of 1e-6 is meaningful. Both implement [`Scalar`].
//!
//! For `f32`, `exp` and `tanh` are branch-free polynomial implementations ([`exp_f32`],
//! [`tanh_f32`], accurate to about one ulp and 1e−7 absolute) instead of libm calls, so that
//! elementwise kernels vectorise; on NRI-sized models libm's scalar `expf`/`tanhf` otherwise
//! take more time than the matrix products. `f64` uses the standard library.

use std::fmt::{Debug, Display};

/// A real floating-point scalar usable as the element type of a tape: `f32` or `f64`.
///
/// The trait bundles what faer needs for its matrix products ([`faer::traits::RealField`]) with
/// the handful of elementary functions the operations use.
pub trait Scalar:
    faer::traits::RealField + Copy + Send + Sync + Debug + Display + Default + 'static
{
    /// Converts from `f64` (rounding to nearest for `f32`).
    fn from_f64(x: f64) -> Self;
    /// Converts to `f64` exactly.
    fn to_f64(self) -> f64;
    /// Converts from `usize` (rounded for large values).
    fn from_usize(n: usize) -> Self {
        Self::from_f64(n as f64)
    }
    /// `e^x`.
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Hyperbolic tangent.
    fn tanh(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// The larger of two values (NaN-ignoring as in `f32::max`).
    fn max(self, other: Self) -> Self;
    /// `true` unless the value is NaN or infinite.
    fn is_finite(self) -> bool;
    /// The additive identity.
    const ZERO: Self;
    /// The multiplicative identity.
    const ONE: Self;
    /// Negative infinity.
    const NEG_INFINITY: Self;
}

macro_rules! impl_scalar {
    ($t:ty, $exp:ident, $tanh:ident) => {
        impl Scalar for $t {
            #[inline(always)]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn exp(self) -> Self {
                $exp(self)
            }
            #[inline(always)]
            fn ln(self) -> Self {
                <$t>::ln(self)
            }
            #[inline(always)]
            fn tanh(self) -> Self {
                $tanh(self)
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline(always)]
            fn max(self, other: Self) -> Self {
                <$t>::max(self, other)
            }
            #[inline(always)]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const NEG_INFINITY: Self = <$t>::NEG_INFINITY;
        }
    };
}

impl_scalar!(f64, exp_std, tanh_std);
impl_scalar!(f32, exp_f32, tanh_f32);

#[inline(always)]
fn exp_std(x: f64) -> f64 {
    x.exp()
}

#[inline(always)]
fn tanh_std(x: f64) -> f64 {
    x.tanh()
}

/// `e^x` in `f32` without a libm call, so that loops over it vectorise: range reduction
/// `x = k·ln 2 + r`, `|r| ≤ ln 2 / 2`, a degree-6 Taylor polynomial for `e^r` (truncation
/// error `r⁷/7! ≤ 1.2e−7`, about one ulp), and `2^k` built from the exponent bits. Inputs are
/// clamped to `[−87.3, 88.3]` (outputs ≈ 1.2e−38 … 2.1e38, so no overflow to ∞ or denormals);
/// NaN propagates.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Round to nearest with the 1.5·2²³ trick: plain arithmetic, so it vectorises without
    // SSE4.1's `roundps` (a `floor` call would go to libm).
    const SHIFT: f32 = 12_582_912.0;
    let x = x.clamp(-87.3, 88.3);
    let t = x * LOG2E + SHIFT;
    let k = t - SHIFT;
    let r = x - k * LN2_HI - k * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // The integer k sits in the low mantissa bits of `t` (|k| ≤ 127 ≪ 2²²): reading it from
    // the bits instead of `k as i32` (a saturating conversion, which compiles to scalar
    // compare-and-move code) keeps the whole function in vector registers.
    let ki = (t.to_bits() as i32).wrapping_sub(SHIFT.to_bits() as i32);
    let bits = (ki.wrapping_add(127) as u32) << 23;
    p * f32::from_bits(bits)
}

/// `tanh x` in `f32` without a libm call: an odd Taylor polynomial for `|x| < 0.3` (error
/// `≤ 5e−8` relative) and `sign(x)·(1 − 2/(e^{2|x|} + 1))` with [`exp_f32`] elsewhere (absolute
/// error ≈ 1e−7). Both branches are computed and one is selected, so loops vectorise.
#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    let a = x.abs();
    let x2 = x * x;
    let small =
        x + x * x2 * (-1.0 / 3.0 + x2 * (2.0 / 15.0 + x2 * (-17.0 / 315.0 + x2 * (62.0 / 2835.0))));
    let e = exp_f32(2.0 * a);
    let large = (1.0 - 2.0 / (e + 1.0)).copysign(x);
    if a < 0.3 { small } else { large }
}

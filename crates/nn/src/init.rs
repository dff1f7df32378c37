//! Seeded weight initialisers.

use faer::Mat;
use rand::Rng;
use smg_autodiff::Scalar;

/// A uniform sample in `[0, 1)` with 53 random bits.
pub fn uniform01(rng: &mut impl Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

/// A standard normal sample (Box–Muller, one of the pair).
pub fn standard_normal(rng: &mut impl Rng) -> f64 {
    // 1 − u is in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - uniform01(rng);
    let u2 = uniform01(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// How a [`Linear`](crate::Linear) layer's weight and bias are initialised.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// PyTorch's default: weight and bias uniform in `±1/√fan_in`.
    PyTorch,
    /// Xavier (Glorot) normal weights, `std = √(2/(fan_in + fan_out))`, and a constant bias
    /// (NRI's MLP blocks use 0.1).
    XavierNormal {
        /// The bias value.
        bias: f64,
    },
}

/// A `rows × cols` matrix with entries uniform in `[-bound, bound)`.
pub fn uniform<T: Scalar>(rows: usize, cols: usize, bound: f64, rng: &mut impl Rng) -> Mat<T> {
    Mat::from_fn(rows, cols, |_, _| {
        T::from_f64((2.0 * uniform01(rng) - 1.0) * bound)
    })
}

/// A `rows × cols` matrix with normal entries of the given standard deviation.
pub fn normal<T: Scalar>(rows: usize, cols: usize, std: f64, rng: &mut impl Rng) -> Mat<T> {
    Mat::from_fn(rows, cols, |_, _| T::from_f64(std * standard_normal(rng)))
}

//! Finite-difference gradient checking.
//!
//! The tape is generic over the scalar, so checks run the very same op code in `f64`: central
//! differences with step `h = 1e-6` then have truncation error `O(h²) ≈ 1e-12` and rounding
//! error `≈ ε·|f|/h ≈ 1e-10·|f|`, far below the default tolerance `1e-6 + 1e-5·|g|`.

use std::fmt;

use faer::Mat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::grads::Gradients;
use crate::scalar::Scalar;
use crate::tape::{Tape, Var};

/// Settings of [`gradcheck`].
#[derive(Clone, Copy, Debug)]
pub struct GradcheckOptions {
    /// Central-difference step.
    pub step: f64,
    /// Absolute tolerance.
    pub atol: f64,
    /// Relative tolerance (relative to the larger of the two gradients' magnitudes).
    pub rtol: f64,
    /// Seed of the random projection that turns a non-scalar output into a scalar.
    pub seed: u64,
}

impl Default for GradcheckOptions {
    fn default() -> Self {
        Self {
            step: 1e-6,
            atol: 1e-6,
            rtol: 1e-5,
            seed: 0x5EED,
        }
    }
}

/// The worst element found by a successful [`gradcheck`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GradcheckReport {
    /// Largest `|analytic − numeric|` over all checked elements.
    pub max_abs_error: f64,
    /// Number of input elements checked.
    pub checked: usize,
}

/// A gradient that disagrees with its finite-difference estimate.
#[derive(Clone, Debug, PartialEq)]
pub struct GradcheckError {
    /// Which input (position in the `inputs` slice).
    pub input: usize,
    /// Row of the element.
    pub row: usize,
    /// Column of the element.
    pub col: usize,
    /// Gradient from the tape.
    pub analytic: f64,
    /// Central-difference estimate.
    pub numeric: f64,
}

impl fmt::Display for GradcheckError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "gradient mismatch at input {} element ({}, {}): analytic {:.9e}, numeric {:.9e}",
            self.input, self.row, self.col, self.analytic, self.numeric
        )
    }
}

impl std::error::Error for GradcheckError {}

/// Checks the gradients that `f` produces on a tape against central finite differences.
///
/// `f` receives a fresh `f64` tape and one leaf [`Var`] per input matrix (in order) and returns
/// an output of any shape. A non-scalar output `y` is reduced to `Σ y ⊙ R` with a fixed random
/// `R`, so every output element contributes. `f` must be deterministic (seed any randomness it
/// uses, e.g. dropout masks, from fixed values); it may create parameters with
/// [`Tape::param`], but only the `inputs` are perturbed.
///
/// Returns the largest error on success, or the first element whose analytic and numeric
/// gradients differ by more than `atol + rtol·max(|analytic|, |numeric|)`.
pub fn gradcheck<F>(
    inputs: &[Mat<f64>],
    opts: GradcheckOptions,
    f: F,
) -> Result<GradcheckReport, GradcheckError>
where
    F: Fn(&mut Tape<f64>, &[Var]) -> Var,
{
    let mut tape = Tape::<f64>::new();

    // Forward + backward once for the analytic gradients.
    let vars: Vec<Var> = inputs.iter().map(|m| tape.var_from(m)).collect();
    let out = f(&mut tape, &vars);
    let loss = project_to_scalar(&mut tape, out, opts.seed);
    let mut store = Gradients::new();
    tape.backward(loss, &mut store);
    let analytic: Vec<Mat<f64>> = vars
        .iter()
        .zip(inputs)
        .map(|(&v, m)| {
            tape.grad(v)
                .cloned()
                .unwrap_or_else(|| Mat::zeros(m.nrows(), m.ncols()))
        })
        .collect();

    let mut perturbed: Vec<Mat<f64>> = inputs.to_vec();
    let eval = |tape: &mut Tape<f64>, xs: &[Mat<f64>]| -> f64 {
        tape.reset();
        let vars: Vec<Var> = xs.iter().map(|m| tape.var_from(m)).collect();
        let out = f(tape, &vars);
        let loss = project_to_scalar(tape, out, opts.seed);
        tape.scalar(loss)
    };

    let mut report = GradcheckReport::default();
    for (k, input) in inputs.iter().enumerate() {
        for col in 0..input.ncols() {
            for row in 0..input.nrows() {
                let x0 = input[(row, col)];
                perturbed[k][(row, col)] = x0 + opts.step;
                let fp = eval(&mut tape, &perturbed);
                perturbed[k][(row, col)] = x0 - opts.step;
                let fm = eval(&mut tape, &perturbed);
                perturbed[k][(row, col)] = x0;
                let numeric = (fp - fm) / (2.0 * opts.step);
                let a = analytic[k][(row, col)];
                let err = (a - numeric).abs();
                let tol = opts.atol + opts.rtol * a.abs().max(numeric.abs());
                if err > tol || !err.is_finite() {
                    return Err(GradcheckError {
                        input: k,
                        row,
                        col,
                        analytic: a,
                        numeric,
                    });
                }
                report.max_abs_error = report.max_abs_error.max(err);
                report.checked += 1;
            }
        }
    }
    Ok(report)
}

/// Reduces `out` to the scalar `Σ out ⊙ R`, where `R` is a random matrix of `out`'s shape drawn
/// from `seed` (entries of magnitude 0.5–1.5 with random signs, so no element is ignored). The
/// same seed and shape always give the same `R`. A `1 × 1` output is projected too, so that
/// the upstream gradient its op receives is not exactly 1 (a backward pass that ignored its
/// upstream gradient — e.g. of `sum` or `mean` — would pass with 1).
pub fn project_to_scalar<T: Scalar>(tape: &mut Tape<T>, out: Var, seed: u64) -> Var {
    let (r, c) = tape.shape(out);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut p = Mat::<T>::zeros(r, c);
    for j in 0..c {
        for i in 0..r {
            let u: f64 = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            let s = if rng.next_u32() & 1 == 0 { 1.0 } else { -1.0 };
            p[(i, j)] = T::from_f64(s * (0.5 + u));
        }
    }
    let pv = tape.constant(p);
    let prod = tape.mul(out, pv);
    tape.sum(prod)
}

/// Random matrices for tests and examples: entries uniform in `[lo, hi)`, from a seeded stream.
pub fn random_mat(rows: usize, cols: usize, lo: f64, hi: f64, rng: &mut impl Rng) -> Mat<f64> {
    Mat::from_fn(rows, cols, |_, _| {
        let u = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    })
}

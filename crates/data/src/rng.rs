//! Reproducible random streams: one `ChaCha8Rng` per (seed, purpose, index).
//!
//! Every random operation in smg draws from a stream identified by three numbers: the user's
//! `seed`, a `purpose` (what the randomness is for, see [`purpose`]) and an `index` (sample
//! index, epoch, …). Streams for different triples are independent, so work split by index over
//! any number of threads gives bit-identical results.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Hashes a purpose tag into a 64-bit purpose id (FNV-1a, usable in `const` items).
///
/// ```
/// const MY_PURPOSE: u64 = smg_data::rng::purpose_id("my-crate/initial-weights");
/// assert_ne!(MY_PURPOSE, smg_data::rng::purpose_id("my-crate/dropout"));
/// ```
pub const fn purpose_id(tag: &str) -> u64 {
    let bytes = tag.as_bytes();
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    let mut i = 0;
    while i < bytes.len() {
        hash ^= bytes[i] as u64;
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
        i += 1;
    }
    hash
}

/// Purpose ids used by `smg-data`. Other crates define their own with [`purpose_id`].
pub mod purpose {
    use super::purpose_id;
    /// Springs benchmark, training split (index = sample).
    pub const SPRINGS_TRAIN: u64 = purpose_id("smg-data/springs/train");
    /// Springs benchmark, validation split (index = sample).
    pub const SPRINGS_VALID: u64 = purpose_id("smg-data/springs/valid");
    /// Springs benchmark, test split (index = sample).
    pub const SPRINGS_TEST: u64 = purpose_id("smg-data/springs/test");
    /// Node permutation (index = sample).
    pub const PERMUTE: u64 = purpose_id("smg-data/permute-nodes");
    /// Gaussian observation noise (index = sample).
    pub const NOISE: u64 = purpose_id("smg-data/observation-noise");
    /// Mini-batch shuffle (index = epoch).
    pub const SHUFFLE: u64 = purpose_id("smg-data/shuffle");
}

/// The random stream for `(seed, purpose, index)`.
///
/// The 32-byte ChaCha key is `seed ‖ purpose ‖ index ‖ "smg-rng1"` (little-endian), so distinct
/// triples give distinct, independent streams.
pub fn rng_for(seed: u64, purpose: u64, index: u64) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[0..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&purpose.to_le_bytes());
    key[16..24].copy_from_slice(&index.to_le_bytes());
    key[24..32].copy_from_slice(b"smg-rng1");
    ChaCha8Rng::from_seed(key)
}

/// Standard normal samples by the Box–Muller transform (both values of each pair are used).
///
/// Deterministic: the sequence depends only on the underlying stream.
#[derive(Debug, Clone)]
pub struct Gaussian {
    rng: ChaCha8Rng,
    spare: Option<f64>,
}

impl Gaussian {
    /// Wraps a random stream.
    pub fn new(rng: ChaCha8Rng) -> Self {
        Self { rng, spare: None }
    }

    /// The next `N(0, 1)` sample.
    pub fn sample(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        // u1 in (0, 1] so that ln(u1) is finite; u2 in [0, 1).
        let u1 = 1.0 - self.rng.random::<f64>();
        let u2 = self.rng.random::<f64>();
        let r = (-2.0 * u1.ln()).sqrt();
        let theta = std::f64::consts::TAU * u2;
        self.spare = Some(r * theta.sin());
        r * theta.cos()
    }

    /// A uniform sample in `[0, 1)` from the same stream.
    pub fn uniform(&mut self) -> f64 {
        self.rng.random::<f64>()
    }

    /// A uniform integer in `0..n` (`n ≥ 1`) from the same stream.
    pub fn below(&mut self, n: u64) -> u64 {
        self.rng.random_range(0..n.max(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let mut a = Gaussian::new(rng_for(1, purpose::NOISE, 3));
        let mut b = Gaussian::new(rng_for(1, purpose::NOISE, 3));
        let mut c = Gaussian::new(rng_for(1, purpose::NOISE, 4));
        let xa: Vec<f64> = (0..5).map(|_| a.sample()).collect();
        let xb: Vec<f64> = (0..5).map(|_| b.sample()).collect();
        let xc: Vec<f64> = (0..5).map(|_| c.sample()).collect();
        assert_eq!(xa, xb);
        assert_ne!(xa, xc);
    }

    #[test]
    fn gaussian_moments() {
        let mut g = Gaussian::new(rng_for(7, purpose::NOISE, 0));
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| g.sample()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
    }
}

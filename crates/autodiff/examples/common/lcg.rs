//! Deterministic benchmark inputs shared by the examples.

use faer::Mat;

/// An `r × c` matrix of values in `[−0.1, 0.1)` from a linear congruential sequence.
pub fn lcg(r: usize, c: usize, seed: u64) -> Mat<f32> {
    let mut s = seed;
    Mat::from_fn(r, c, |_, _| {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.2
    })
}

//! A seeded byte mutator shared by the mutation tests of smg-data (`.smg`, `.npy`) and smg-nn
//! (checkpoints), included by `#[path]` (the two crates do not depend on each other).

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// One random change of `bytes`: flip, overwrite with a telling value, insert, delete or
/// duplicate a few bytes, or write a 9-byte varint (bincode's u64 form) with a large value.
pub fn mutate(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    if bytes.is_empty() {
        bytes.push(rng.random());
        return;
    }
    let at = rng.random_range(0..bytes.len());
    match rng.random_range(0..6) {
        0 => bytes[at] ^= 1 << rng.random_range(0..8),
        1 => bytes[at] = [0x00, 0x01, 0x7f, 0x80, 0xfb, 0xfc, 0xfd, 0xff][rng.random_range(0..8)],
        2 => {
            let n = rng.random_range(1..9);
            for _ in 0..n {
                bytes.insert(at, rng.random());
            }
        }
        3 => {
            let n = rng.random_range(1..9).min(bytes.len() - at);
            bytes.drain(at..at + n);
        }
        4 => {
            let n = rng.random_range(1..17).min(bytes.len() - at);
            let copy = bytes[at..at + n].to_vec();
            bytes.splice(at..at, copy);
        }
        _ => {
            let v: u64 = match rng.random_range(0..3) {
                0 => 1 << rng.random_range(20..63),
                1 => u64::MAX - rng.random_range(0..4),
                _ => rng.random(),
            };
            let mut w = vec![0xfd];
            w.extend_from_slice(&v.to_le_bytes());
            let end = (at + 1).min(bytes.len());
            bytes.splice(at..end, w);
        }
    }
}

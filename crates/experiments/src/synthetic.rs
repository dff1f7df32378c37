//! A tiny synthetic hand-shaped data set (4 fingers × 3 points, 4 cable actions, chain edges)
//! for tests and examples: it has the layout of the simulated suite but costs nothing to make.

use smg_data::{Dataset, DatasetParts, Dims, Quantity};

/// `samples` trajectories of `frames` frames; `seed` shifts the phases. Finger `f` sits at
/// angle `f·π/2` on the palm and bends by `0.5·a_f(t)` with `a_f(t) = sin(0.13·t + phase)`.
pub fn hand_like(samples: usize, frames: usize, seed: u64) -> smg_data::Result<Dataset> {
    let (fingers, per, n) = (4usize, 3usize, 12usize);
    let mut state = Vec::with_capacity(samples * frames * n * 3);
    let mut actions = Vec::with_capacity(samples * frames * fingers);
    let mut edges = Vec::with_capacity(samples * n * n);
    for s in 0..samples {
        let phase = |f: usize| ((s as u64 * 7 + f as u64 * 3 + seed) % 11) as f64 * 0.57;
        for t in 0..frames {
            let act: Vec<f64> = (0..fingers)
                .map(|f| (0.13 * t as f64 + phase(f)).sin())
                .collect();
            for (f, a) in act.iter().enumerate() {
                let phi = f as f64 * std::f64::consts::FRAC_PI_2;
                let bend = 0.5 * a;
                for j in 0..per {
                    let r = 10.0 * (per - j) as f64;
                    let radial = 20.0 + r * bend.cos();
                    state.extend_from_slice(&[
                        (radial * phi.cos()) as f32,
                        (radial * phi.sin()) as f32,
                        (r * bend.sin()) as f32,
                    ]);
                }
            }
            actions.extend(act.iter().map(|&a| a as f32));
        }
        let mut e = vec![0u8; n * n];
        for f in 0..fingers {
            let b = f * per;
            for (i, j) in [(0, 1), (1, 2)] {
                e[(b + i) * n + b + j] = 1;
                e[(b + j) * n + b + i] = 1;
            }
        }
        edges.extend(e);
    }
    Dataset::from_parts(DatasetParts {
        dims: Dims {
            samples,
            frames,
            nodes: n,
            state_dims: 3,
            action_dims: fingers,
        },
        quantities: vec![Quantity::new("position", 3, "mm")],
        state,
        actions,
        edges: Some(edges),
        ..DatasetParts::default()
    })
}

//! The NRI "springs" benchmark generator (Kipf et al., 2018), re-implemented.
//!
//! N balls in a 2-D box `[−5, 5]²` with elastic walls. Each pair is joined by a spring with
//! probability ½ (symmetric, no self-springs). Forces `F_i = −k Σ_j A_ij (x_i − x_j)` with
//! k = 0.1, each component clipped to ±100. Integration with dt = 0.001: `v += dt·F` once
//! before the loop, then each step `x += dt·v`, reflect at the walls, record every 100th step,
//! recompute F, `v += dt·F`. Initial positions `N(0, 0.5²)` per coordinate, initial velocities
//! `N(0, 1)` per coordinate rescaled to norm 0.5. A trajectory of `length` steps records
//! `length / sample_freq − 1` frames (5,000 steps → 49 frames for train/valid, 10,000 → 99 for
//! test).
//!
//! Sample `i` of split `split` draws only from [`rng_for`]`(seed, split purpose, i)`, and
//! samples are simulated in parallel (rayon) and collected in index order, so the data set is
//! bit-identical for any thread count. (It is not bit-identical to NumPy's streams, only
//! equal in distribution.)

use std::collections::BTreeMap;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::dataset::{Dataset, DatasetParts, Dims, Quantity, SampleMeta};
use crate::error::{DataError, Result};
use crate::rng::{Gaussian, purpose, rng_for};

/// Parameters of the springs simulation; the defaults are NRI's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SpringsConfig {
    /// Number of balls, N (5).
    pub balls: usize,
    /// Half-width of the box (5.0): walls at ±`box_size`.
    pub box_size: f64,
    /// Standard deviation of the initial positions (0.5).
    pub loc_std: f64,
    /// Norm of the initial velocity of each ball (0.5).
    pub vel_norm: f64,
    /// Spring constant k (0.1).
    pub interaction_strength: f64,
    /// Probability that a pair is joined by a spring (0.5).
    pub spring_prob: f64,
    /// Time step (0.001).
    pub dt: f64,
    /// Record every `sample_freq` steps (100).
    pub sample_freq: usize,
    /// Force components are clipped to ±`max_force` (NRI: 0.1 / dt = 100).
    pub max_force: f64,
    /// Observation noise: NRI adds `noise_var · N(0, 1)` to recorded values (0 = none).
    pub noise_var: f64,
}

/// The most balls a springs trajectory may have (NRI uses 5 and 10).
pub const MAX_BALLS: usize = 1000;

/// The most simulation steps of one trajectory (NRI uses 5,000 and 10,000).
pub const MAX_STEPS: usize = 100_000_000;

/// The most `balls² · length` of one trajectory: every step visits every pair of balls.
pub const MAX_PAIR_STEPS: u128 = 1_000_000_000_000;

impl Default for SpringsConfig {
    fn default() -> Self {
        Self {
            balls: 5,
            box_size: 5.0,
            loc_std: 0.5,
            vel_norm: 0.5,
            interaction_strength: 0.1,
            spring_prob: 0.5,
            dt: 0.001,
            sample_freq: 100,
            max_force: 100.0,
            noise_var: 0.0,
        }
    }
}

impl SpringsConfig {
    /// Frames recorded from a trajectory of `length` steps, `length / sample_freq − 1`.
    pub fn frames(&self, length: usize) -> usize {
        (length / self.sample_freq.max(1)).saturating_sub(1)
    }

    fn check(&self, length: usize) -> Result<()> {
        let bad = |field: &'static str, expected: &str, found: String| {
            Err(DataError::InvalidArgument {
                field,
                expected: expected.into(),
                found,
            })
        };
        if !(2..=MAX_BALLS).contains(&self.balls) {
            return bad(
                "balls",
                &format!("2 to {MAX_BALLS}"),
                self.balls.to_string(),
            );
        }
        if length > MAX_STEPS {
            return bad(
                "length",
                &format!("at most {MAX_STEPS} steps per trajectory"),
                length.to_string(),
            );
        }
        // every step visits every ordered pair of balls
        let pair_steps = (self.balls as u128).pow(2) * length as u128;
        if pair_steps > MAX_PAIR_STEPS {
            return bad(
                "balls, length",
                &format!(
                    "balls² · length at most {MAX_PAIR_STEPS:e} per trajectory (about an hour \
                     of simulation)"
                ),
                format!("{} balls, {length} steps", self.balls),
            );
        }
        if self.sample_freq == 0 {
            return bad("sample_freq", "at least 1", "0".into());
        }
        if self.frames(length) == 0 {
            return bad(
                "length",
                "at least 2 · sample_freq steps (one recorded frame)",
                length.to_string(),
            );
        }
        // One trajectory's buffers (positions and velocities as f64, 4 values per ball and
        // frame; springs N × N) must be addressable.
        Dims {
            samples: 2,
            frames: self.frames(length),
            nodes: self.balls,
            state_dims: 4,
            action_dims: 0,
        }
        .check_buffers()
        .map_err(|_| DataError::InvalidArgument {
            field: "balls, length",
            expected: "a trajectory that fits in memory".into(),
            found: format!("{} balls, {length} steps", self.balls),
        })?;
        let positive = [
            ("box_size", self.box_size),
            ("dt", self.dt),
            ("max_force", self.max_force),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, "a finite value > 0", v.to_string());
            }
        }
        let non_negative = [
            ("loc_std", self.loc_std),
            ("vel_norm", self.vel_norm),
            ("interaction_strength", self.interaction_strength),
            ("noise_var", self.noise_var),
        ];
        for (field, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, "a finite value ≥ 0", v.to_string());
            }
        }
        if !(0.0..=1.0).contains(&self.spring_prob) {
            return bad(
                "spring_prob",
                "a probability in [0, 1]",
                self.spring_prob.to_string(),
            );
        }
        Ok(())
    }
}

/// One simulated trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct SpringsTrajectory {
    /// Recorded frames, T.
    pub frames: usize,
    /// Positions `[T, N, 2]`.
    pub loc: Vec<f64>,
    /// Velocities `[T, N, 2]`.
    pub vel: Vec<f64>,
    /// Springs `[N, N]`, symmetric 0/1 with zero diagonal.
    pub edges: Vec<u8>,
}

/// A split of the benchmark; each has its own random streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpringsSplit {
    /// Training split.
    Train,
    /// Validation split.
    Valid,
    /// Test split.
    Test,
}

impl SpringsSplit {
    /// `train`, `valid` or `test` (as in NRI's file names).
    pub fn name(self) -> &'static str {
        match self {
            SpringsSplit::Train => "train",
            SpringsSplit::Valid => "valid",
            SpringsSplit::Test => "test",
        }
    }
    /// The purpose id of the split's random streams.
    pub fn purpose(self) -> u64 {
        match self {
            SpringsSplit::Train => purpose::SPRINGS_TRAIN,
            SpringsSplit::Valid => purpose::SPRINGS_VALID,
            SpringsSplit::Test => purpose::SPRINGS_TEST,
        }
    }
}

fn forces(cfg: &SpringsConfig, loc: &[f64], edges: &[u8], out: &mut [f64]) {
    let n = cfg.balls;
    for i in 0..n {
        let (mut fx, mut fy) = (0.0, 0.0);
        for j in 0..n {
            if edges[i * n + j] != 0 {
                fx -= cfg.interaction_strength * (loc[2 * i] - loc[2 * j]);
                fy -= cfg.interaction_strength * (loc[2 * i + 1] - loc[2 * j + 1]);
            }
        }
        out[2 * i] = fx.clamp(-cfg.max_force, cfg.max_force);
        out[2 * i + 1] = fy.clamp(-cfg.max_force, cfg.max_force);
    }
}

/// Reflects every coordinate beyond a wall once, as NRI's `_clamp`. A coordinate still outside
/// afterwards was more than two half-widths beyond a wall, `|x| > 3·box_size` (NRI asserts
/// `|x| < 3·box_size` there), or not a number: `Err(x)` with its value before the reflection.
fn reflect(cfg: &SpringsConfig, loc: &mut [f64], vel: &mut [f64]) -> std::result::Result<(), f64> {
    let b = cfg.box_size;
    for (x, v) in loc.iter_mut().zip(vel.iter_mut()) {
        let before = *x;
        if *x > b {
            *x = 2.0 * b - *x;
            *v = -v.abs();
        }
        if *x < -b {
            *x = -2.0 * b - *x;
            *v = v.abs();
        }
        // NaN fails too (it is never inside).
        if x.is_nan() || x.abs() > b {
            return Err(before);
        }
    }
    Ok(())
}

/// The error of a ball that left the box by more than a reflection brings back.
fn out_of_box(cfg: &SpringsConfig, x: f64, step: usize) -> DataError {
    DataError::InvalidArgument {
        field: "loc_std, vel_norm, dt, interaction_strength, max_force, box_size",
        expected: format!(
            "balls within |x| ≤ {} (two half-widths beyond a wall) whenever a wall reflects \
             them, as NRI's generator asserts: a smaller loc_std or vel_norm (the start), dt, \
             interaction_strength or max_force (the speed the springs build up), or a larger \
             box_size",
            3.0 * cfg.box_size
        ),
        found: format!("a coordinate at {x} at step {step}"),
    }
}

/// Simulates one trajectory of `length` steps from the stream `g`.
///
/// # Errors
/// [`DataError::InvalidArgument`] naming the field of `cfg` (or `length`) that is out of
/// range, as [`generate_springs`].
pub fn simulate_springs(
    cfg: &SpringsConfig,
    length: usize,
    g: &mut Gaussian,
) -> Result<SpringsTrajectory> {
    cfg.check(length)?;
    simulate_checked(cfg, length, g)
}

fn simulate_checked(
    cfg: &SpringsConfig,
    length: usize,
    g: &mut Gaussian,
) -> Result<SpringsTrajectory> {
    let n = cfg.balls;
    let frames = cfg.frames(length);
    // Springs: one Bernoulli draw per unordered pair (i > j), mirrored.
    let mut edges = vec![0u8; n * n];
    for i in 1..n {
        for j in 0..i {
            let e = u8::from(g.uniform() < cfg.spring_prob);
            edges[i * n + j] = e;
            edges[j * n + i] = e;
        }
    }
    // Initial state (stored ball-major: [x0, y0, x1, y1, …]).
    let mut loc: Vec<f64> = (0..2 * n).map(|_| g.sample() * cfg.loc_std).collect();
    let mut vel: Vec<f64> = (0..2 * n).map(|_| g.sample()).collect();
    for i in 0..n {
        let norm = (vel[2 * i].powi(2) + vel[2 * i + 1].powi(2)).sqrt();
        if norm > 0.0 {
            vel[2 * i] *= cfg.vel_norm / norm;
            vel[2 * i + 1] *= cfg.vel_norm / norm;
        }
    }
    reflect(cfg, &mut loc, &mut vel).map_err(|x| out_of_box(cfg, x, 0))?;
    let mut f = vec![0.0; 2 * n];
    forces(cfg, &loc, &edges, &mut f);
    for (v, fi) in vel.iter_mut().zip(&f) {
        *v += cfg.dt * fi;
    }
    let mut rec_loc = Vec::with_capacity(frames * 2 * n);
    let mut rec_vel = Vec::with_capacity(frames * 2 * n);
    for step in 1..length {
        for (x, v) in loc.iter_mut().zip(&vel) {
            *x += cfg.dt * v;
        }
        reflect(cfg, &mut loc, &mut vel).map_err(|x| out_of_box(cfg, x, step))?;
        if step % cfg.sample_freq == 0 && rec_loc.len() < frames * 2 * n {
            rec_loc.extend_from_slice(&loc);
            rec_vel.extend_from_slice(&vel);
        }
        forces(cfg, &loc, &edges, &mut f);
        for (v, fi) in vel.iter_mut().zip(&f) {
            *v += cfg.dt * fi;
        }
    }
    if cfg.noise_var > 0.0 {
        for x in rec_loc.iter_mut() {
            *x += g.sample() * cfg.noise_var;
        }
        for v in rec_vel.iter_mut() {
            *v += g.sample() * cfg.noise_var;
        }
    }
    Ok(SpringsTrajectory {
        frames,
        loc: rec_loc,
        vel: rec_vel,
        edges,
    })
}

/// Total energy of one frame: `½ Σ_i |v_i|² + ½ k Σ_{i<j} A_ij |x_i − x_j|²` (unit masses).
/// `loc`, `vel`: `[N, 2]`; `edges`: `[N, N]`.
pub fn springs_energy(cfg: &SpringsConfig, loc: &[f64], vel: &[f64], edges: &[u8]) -> f64 {
    let n = cfg.balls;
    let kinetic: f64 = 0.5 * vel.iter().map(|v| v * v).sum::<f64>();
    let mut potential = 0.0;
    for i in 0..n {
        for j in 0..i {
            if edges[i * n + j] != 0 {
                let dx = loc[2 * i] - loc[2 * j];
                let dy = loc[2 * i + 1] - loc[2 * j + 1];
                potential += 0.5 * cfg.interaction_strength * (dx * dx + dy * dy);
            }
        }
    }
    kinetic + potential
}

/// Generates `samples` trajectories of `length` steps for `split`, in parallel, as a data set
/// with state `(x, y, vx, vy)` per ball (quantities `position` and `velocity`) and the springs
/// as edges. `progress` is called once per finished sample (from worker threads).
pub fn generate_springs(
    cfg: &SpringsConfig,
    split: SpringsSplit,
    samples: usize,
    length: usize,
    seed: u64,
    progress: Option<&(dyn Fn() + Sync)>,
) -> Result<Dataset> {
    cfg.check(length)?;
    Dims {
        samples,
        frames: cfg.frames(length),
        nodes: cfg.balls,
        state_dims: 4,
        action_dims: 0,
    }
    .check_buffers()?;
    let n = cfg.balls;
    let frames = cfg.frames(length);
    let dims = Dims {
        samples,
        frames,
        nodes: n,
        state_dims: 4,
        action_dims: 0,
    };
    // Each worker simulates a sample and writes it straight into its slice of the data set,
    // so the peak is the data set plus one trajectory per thread (collecting every f64
    // trajectory first took about three times the data set, past the check above).
    let per_sample = frames * n * 4;
    let mut state = vec![0.0f32; dims.state_len()];
    let mut edges = vec![0u8; dims.edges_len()];
    let results: Vec<Result<()>> = state
        .par_chunks_mut(per_sample.max(1))
        .zip(edges.par_chunks_mut((n * n).max(1)))
        .enumerate()
        .map(|(i, (out, out_edges))| {
            let mut g = Gaussian::new(rng_for(seed, split.purpose(), i as u64));
            let tr = simulate_checked(cfg, length, &mut g).map_err(|e| match e {
                DataError::InvalidArgument {
                    field,
                    expected,
                    found,
                } => DataError::InvalidArgument {
                    field,
                    expected,
                    found: format!("{found} of sample {i}"),
                },
                e => e,
            });
            if let Some(p) = progress {
                p();
            }
            let tr = tr?;
            for t in 0..frames {
                for b in 0..n {
                    let k = (t * n + b) * 2;
                    let v = [
                        tr.loc[k] as f32,
                        tr.loc[k + 1] as f32,
                        tr.vel[k] as f32,
                        tr.vel[k + 1] as f32,
                    ];
                    if let Some(x) = v.iter().find(|x| !x.is_finite()) {
                        return Err(DataError::InvalidArgument {
                            field: "noise_var, box_size, vel_norm, max_force",
                            expected: "values whose trajectories fit f32 (|x| < 3.4e38)".into(),
                            found: format!("{x} at sample {i}, frame {t}, ball {b}"),
                        });
                    }
                    out[(t * n + b) * 4..(t * n + b + 1) * 4].copy_from_slice(&v);
                }
            }
            out_edges.copy_from_slice(&tr.edges);
            Ok(())
        })
        .collect();
    // The first failure in sample order, whatever the threads did first.
    results.into_iter().collect::<Result<()>>()?;
    let meta = (0..samples)
        .map(|i| SampleMeta {
            configuration: format!("springs{n}"),
            motion: "free".into(),
            seed: Some(seed),
            extra: BTreeMap::from([
                ("split".to_string(), split.name().to_string()),
                ("index".to_string(), i.to_string()),
            ]),
            ..SampleMeta::default()
        })
        .collect();
    Dataset::from_parts(DatasetParts {
        dims,
        quantities: vec![
            Quantity::new("position", 2, ""),
            Quantity::new("velocity", 2, ""),
        ],
        state,
        edges: Some(edges),
        meta,
        ..DatasetParts::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sizes that aborted (10^5 balls: a failed allocation), hung (2·10^4 balls, 1.8·10^19
    /// steps) or overflowed f32 (noise 10^39) are refused naming the field.
    #[test]
    fn sizes_that_cannot_finish_and_values_beyond_f32_are_refused() {
        let field_of = |cfg: &SpringsConfig, length: usize| match generate_springs(
            cfg,
            SpringsSplit::Train,
            1,
            length,
            0,
            None,
        ) {
            Err(DataError::InvalidArgument { field, .. }) => field,
            other => panic!("{cfg:?}, {length}: {:?}", other.map(|d| d.samples())),
        };
        let with = |balls: usize| SpringsConfig {
            balls,
            ..SpringsConfig::default()
        };
        assert_eq!(field_of(&with(MAX_BALLS + 1), 5000), "balls");
        assert_eq!(field_of(&with(100_000), 5000), "balls");
        assert_eq!(field_of(&with(5), MAX_STEPS + 1), "length");
        assert_eq!(field_of(&with(5), usize::MAX), "length");
        assert_eq!(field_of(&with(MAX_BALLS), 2_000_000), "balls, length");
        let noisy = SpringsConfig {
            noise_var: 1e39,
            ..SpringsConfig::default()
        };
        assert!(field_of(&noisy, 1000).starts_with("noise_var"));
        assert!(generate_springs(&with(5), SpringsSplit::Train, 1, 1000, 0, None).is_ok());
    }

    #[test]
    fn frame_counts_match_nri() {
        let cfg = SpringsConfig::default();
        assert_eq!(cfg.frames(5000), 49);
        assert_eq!(cfg.frames(10000), 99);
        let mut g = Gaussian::new(rng_for(0, 1, 2));
        let tr = simulate_springs(&cfg, 5000, &mut g).unwrap();
        assert_eq!(tr.frames, 49);
        assert_eq!(tr.loc.len(), 49 * 5 * 2);
    }

    #[test]
    fn edges_are_symmetric_without_self_loops_and_half_dense() {
        let cfg = SpringsConfig::default();
        let ds = generate_springs(&cfg, SpringsSplit::Train, 400, 300, 9, None).unwrap();
        let n = 5;
        let mut springs = 0usize;
        for s in 0..ds.samples() {
            let e = ds.sample_edges(s).unwrap();
            for i in 0..n {
                assert_eq!(e[i * n + i], 0);
                for j in 0..n {
                    assert_eq!(e[i * n + j], e[j * n + i]);
                }
            }
            springs += ds.edge_count(s).unwrap() / 2;
        }
        let frac = springs as f64 / (400.0 * 10.0);
        assert!((frac - 0.5).abs() < 0.03, "spring fraction {frac}");
    }

    #[test]
    fn energy_is_nearly_conserved() {
        let cfg = SpringsConfig::default();
        let mut worst = 0.0f64;
        let mut kinetic_swing = 0.0f64;
        for i in 0..20 {
            let mut g = Gaussian::new(rng_for(3, purpose::SPRINGS_TEST, i));
            let tr = simulate_springs(&cfg, 10000, &mut g).unwrap();
            let frame = |t: usize| (&tr.loc[t * 10..t * 10 + 10], &tr.vel[t * 10..t * 10 + 10]);
            let e: Vec<f64> = (0..tr.frames)
                .map(|t| springs_energy(&cfg, frame(t).0, frame(t).1, &tr.edges))
                .collect();
            let kinetic: Vec<f64> = (0..tr.frames)
                .map(|t| 0.5 * frame(t).1.iter().map(|v| v * v).sum::<f64>())
                .collect();
            let e0 = e[0];
            let drift = e.iter().map(|x| (x - e0).abs()).fold(0.0, f64::max) / e0;
            worst = worst.max(drift);
            let k_max = kinetic.iter().cloned().fold(0.0, f64::max);
            let k_min = kinetic.iter().cloned().fold(f64::INFINITY, f64::min);
            kinetic_swing = kinetic_swing.max((k_max - k_min) / e0);
        }
        // No damping: total energy drifts by well under 0.2 % over 99 frames (9,900 steps) …
        assert!(worst < 2e-3, "worst relative energy drift {worst}");
        // … while the springs really exchange kinetic and potential energy.
        assert!(kinetic_swing > 0.1, "kinetic energy swing {kinetic_swing}");
    }

    #[test]
    fn balls_stay_in_the_box_and_initial_speed_is_set() {
        let cfg = SpringsConfig {
            loc_std: 4.0, // push balls into the walls
            ..SpringsConfig::default()
        };
        let mut g = Gaussian::new(rng_for(5, 0, 0));
        let tr = simulate_springs(&cfg, 3000, &mut g).unwrap();
        assert!(tr.loc.iter().all(|x| x.abs() <= cfg.box_size));
        // Balls that start (or move) more than three half-widths out cannot be brought back
        // by one reflection: NRI's generator asserts, ours names the fields (it used to
        // record positions outside the box).
        let far = SpringsConfig {
            loc_std: 100.0,
            ..SpringsConfig::default()
        };
        let e = simulate_springs(&far, 1000, &mut Gaussian::new(rng_for(5, 0, 0)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("loc_std") && e.contains("step 0"), "{e}");
        let e = generate_springs(&far, SpringsSplit::Train, 3, 1000, 0, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("of sample 0"), "{e}");
        // Without springs the speed stays at vel_norm (walls only flip signs).
        let free = SpringsConfig {
            spring_prob: 0.0,
            ..SpringsConfig::default()
        };
        let tr = simulate_springs(&free, 1000, &mut Gaussian::new(rng_for(5, 0, 1))).unwrap();
        for b in 0..5 {
            let (vx, vy) = (tr.vel[2 * b], tr.vel[2 * b + 1]);
            assert!(((vx * vx + vy * vy).sqrt() - 0.5).abs() < 1e-12);
        }
    }

    #[test]
    fn bit_identical_for_any_thread_count() {
        let cfg = SpringsConfig::default();
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| generate_springs(&cfg, SpringsSplit::Valid, 24, 500, 77, None).unwrap())
        };
        let one = run(1);
        let two = run(2);
        let three = run(3);
        assert_eq!(one, two);
        assert_eq!(one, three);
        // Sample i does not depend on how many samples are generated.
        let fewer = generate_springs(&cfg, SpringsSplit::Valid, 5, 500, 77, None).unwrap();
        assert_eq!(fewer.sample_state(4), one.sample_state(4));
        // Splits and seeds differ.
        let train = generate_springs(&cfg, SpringsSplit::Train, 5, 500, 77, None).unwrap();
        assert_ne!(train.sample_state(0), fewer.sample_state(0));
        let other = generate_springs(&cfg, SpringsSplit::Valid, 5, 500, 78, None).unwrap();
        assert_ne!(other.sample_state(0), fewer.sample_state(0));
    }

    #[test]
    fn bad_configs_are_rejected() {
        let cfg = SpringsConfig::default();
        assert!(matches!(
            generate_springs(&cfg, SpringsSplit::Train, 1, 150, 0, None),
            Err(DataError::InvalidArgument {
                field: "length",
                ..
            })
        ));
        let bad = SpringsConfig {
            dt: -1.0,
            ..SpringsConfig::default()
        };
        assert!(generate_springs(&bad, SpringsSplit::Train, 1, 5000, 0, None).is_err());
        // Sizes whose buffers overflow are errors, not wrapped indices or capacity panics.
        let huge = SpringsConfig {
            balls: 1 << 32,
            ..SpringsConfig::default()
        };
        assert!(matches!(
            generate_springs(&huge, SpringsSplit::Train, 1, 5000, 0, None),
            Err(DataError::InvalidArgument { field: "balls", .. })
        ));
        assert!(generate_springs(&cfg, SpringsSplit::Train, 1, usize::MAX, 0, None).is_err());
        assert!(matches!(
            generate_springs(&cfg, SpringsSplit::Train, usize::MAX, 5000, 0, None),
            Err(DataError::InvalidArgument { field: "dims", .. })
        ));
        // The single-trajectory entry point checks its configuration too.
        let every_step_zero = SpringsConfig {
            sample_freq: 0,
            ..SpringsConfig::default()
        };
        let mut g = Gaussian::new(rng_for(0, 0, 0));
        assert!(simulate_springs(&every_step_zero, 5000, &mut g).is_err());
    }
}

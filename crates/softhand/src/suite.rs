//! The thesis' six data sets (§5.1.3): which configurations, materials and motions go where,
//! and their generation as [`smg_data::Dataset`]s.
//!
//! ## The design (also in `docs/datasets-thesis-suite.md`)
//! - **Configurations.** The 43 four-finger necklaces sorted by canonical mask, index c = 0..42.
//!   *Held out*: every third one from index 1, the 13 indices 1, 4, …, 37. *Training*: the other
//!   30. The 19 three-finger necklaces are used only by Testset 3.
//! - **Materials.** Four (E, ν) pairs M0..M3 ([`SuiteConfig::materials`]).
//! - **Motion families.** Training: tri+tri, sincoscube, cos+tri (F0..F2). Unseen: tri+sincos,
//!   tri+random, sin+sin+sin (Testset 1); sin+sin+sin is also Testset 0's unseen actuation.
//! - **Combinations.** Training family Fi with material Mj is *seen* unless (i + j) mod 4 = 3;
//!   the 3 held-out combinations are (F0, M3), (F1, M2), (F2, M1); the 9 seen ones are listed
//!   in order of i then j.
//!
//! | set | samples | sample k uses |
//! |---|---|---|
//! | Trainset | 300 | training config ⌊k/10⌋, seen combo k mod 9 |
//! | Testset 0 | 180 | held-out config k mod 13; k even: held-out combo ⌊k/2⌋ mod 3; k odd: sin+sin+sin with M(⌊k/2⌋ mod 4) |
//! | Testset 1 | 360 | training config k mod 30, unseen family ⌊k/30⌋ mod 3, M(⌊k/90⌋), Gaussian noise σ = 0.2 mm |
//! | Testset 2 | 120 | held-out config ⌊k/12⌋ (the first 10), seen combo k mod 9 |
//! | Testset 3 | 228 | three-finger config ⌊k/12⌋, seen combo k mod 9, 4th finger absent (masked, zeros) |
//! | Testset 4 | 300 | as Trainset, fresh trajectories, the 12 nodes shuffled per sample |
//!
//! Every trajectory draws its motion parameters from its own stream
//! `rng_for(seed, TRAJECTORY, 1_000_000·set + k)`, so no two samples of the suite share a
//! trajectory, and the data are bit-identical for any number of threads.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use smg_data::rng::{purpose_id, rng_for};
use smg_data::{Dataset, DatasetParts, Dims, Quantity, SampleMeta};

use crate::error::{Result, SoftHandError, invalid, num};
use crate::finger::{FingerGeometry, FingerParams};
use crate::gripper::{Placement, PreparedFinger, Timing};
use crate::material::Material;
use crate::motion::{MotionFamily, MotionSpec};
use crate::necklace::{Configuration, configurations};

/// Purpose id of the per-trajectory motion streams.
pub const TRAJECTORY: u64 = purpose_id("smg-softhand/trajectory");
/// Purpose id of a custom [`HandRun`]'s motion streams (sample `k` draws from
/// `(seed, HAND_RUN, k)`), distinct from the suite's so that a custom hand never replays a
/// Trainset sample's motions.
pub const HAND_RUN: u64 = purpose_id("smg-softhand/hand-run");
/// Purpose id mixed into the seed of Testset 1's observation noise.
pub const NOISE_SEED: u64 = purpose_id("smg-softhand/testset1-noise");
/// Purpose id mixed into the seed of Testset 4's node permutations.
pub const PERMUTE_SEED: u64 = purpose_id("smg-softhand/testset4-permutation");

/// Finger slots per sample in the suite's data (3 points each): 4, so N = 12 nodes. A custom
/// [`HandRun`] with more fingers gets 3 nodes and one action per finger.
pub const MAX_FINGERS: usize = 4;
/// Sampled points per finger.
pub const POINTS_PER_FINGER: usize = 3;

/// The six sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum SetName {
    /// Training set (300 samples).
    Trainset,
    /// Baseline test set (180).
    Testset0,
    /// Unseen motions with observation noise (360).
    Testset1,
    /// Unseen configurations (120).
    Testset2,
    /// Three fingers, the fourth masked (228).
    Testset3,
    /// Shuffled node order (300).
    Testset4,
}

/// All six sets in order.
pub const ALL_SETS: [SetName; 6] = [
    SetName::Trainset,
    SetName::Testset0,
    SetName::Testset1,
    SetName::Testset2,
    SetName::Testset3,
    SetName::Testset4,
];

impl SetName {
    /// File stem: `trainset`, `testset0`, … `testset4`.
    pub fn file_stem(self) -> &'static str {
        match self {
            SetName::Trainset => "trainset",
            SetName::Testset0 => "testset0",
            SetName::Testset1 => "testset1",
            SetName::Testset2 => "testset2",
            SetName::Testset3 => "testset3",
            SetName::Testset4 => "testset4",
        }
    }

    /// Number of samples of the set.
    pub fn samples(self) -> usize {
        match self {
            SetName::Trainset => 300,
            SetName::Testset0 => 180,
            SetName::Testset1 => 360,
            SetName::Testset2 => 120,
            SetName::Testset3 => 228,
            SetName::Testset4 => 300,
        }
    }

    fn index(self) -> u64 {
        ALL_SETS.iter().position(|s| *s == self).unwrap_or(0) as u64
    }
}

/// Training motion families F0..F2.
pub const TRAIN_FAMILIES: [MotionFamily; 3] = [
    MotionFamily::TriTri,
    MotionFamily::SinCosCube,
    MotionFamily::CosTri,
];
/// Unseen motion families of Testset 1.
pub const UNSEEN_FAMILIES: [MotionFamily; 3] = [
    MotionFamily::TriSinCos,
    MotionFamily::TriRandom,
    MotionFamily::SinSinSin,
];
/// Testset 0's unseen actuation family.
pub const TESTSET0_FAMILY: MotionFamily = MotionFamily::SinSinSin;

/// Settings of the suite (defaults = the documented thesis suite).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SuiteConfig {
    /// Global seed.
    pub seed: u64,
    /// Finger geometry.
    pub geometry: FingerGeometry,
    /// Physics parameters except the material (replaced per sample).
    pub params: FingerParams,
    /// Palm placement.
    pub placement: Placement,
    /// Frames and internal steps per frame.
    pub timing: Timing,
    /// Cable command ranges.
    pub motion: MotionSpec,
    /// The four materials M0..M3.
    pub materials: [Material; 4],
    /// Standard deviation of Testset 1's observation noise (mm).
    pub noise_std_mm: f64,
}

impl Default for SuiteConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            geometry: FingerGeometry::thesis(),
            params: FingerParams::default(),
            placement: Placement::default(),
            timing: Timing::default(),
            motion: MotionSpec::default(),
            materials: [
                Material::new(300.0, 0.45),
                Material::new(450.0, 0.30),
                Material::new(650.0, 0.49),
                Material::new(900.0, 0.40),
            ],
            noise_std_mm: 0.2,
        }
    }
}

impl SuiteConfig {
    /// Checks every field; the names of refused fields are paths from the suite's root
    /// (`suite.params.dt`, `suite.materials[2].poisson`, …), as they appear in a hand
    /// description ([`HandRun`]).
    ///
    /// `params.material` must stay at its default: every sample's material is one of
    /// `materials` (a hand description's `young_kpa` and `poisson`), so a value there would be
    /// silently ignored.
    ///
    /// ```
    /// use smg_softhand::SuiteConfig;
    /// assert!(SuiteConfig::default().validate().is_ok());
    /// let mut cfg = SuiteConfig::default();
    /// cfg.materials[2].poisson = 0.5;
    /// let e = cfg.validate().unwrap_err().to_string();
    /// assert!(e.contains("suite.materials[2].poisson"), "{e}");
    /// ```
    pub fn validate(&self) -> Result<()> {
        let root = |e: SoftHandError| e.at("", "suite.");
        self.geometry.validate().map_err(root)?;
        self.params
            .validate()
            .map_err(|e| root(e.at("material.", "params.material.")))?;
        if self.params.material != FingerParams::default().material {
            return Err(invalid(
                "suite.params.material",
                "no value (each sample's material is one of suite.materials, or a hand \
                 description's young_kpa and poisson)",
                format!("{:?}", self.params.material),
            ));
        }
        self.placement.validate().map_err(root)?;
        self.timing.validate().map_err(root)?;
        self.motion.validate().map_err(root)?;
        for (i, m) in self.materials.iter().enumerate() {
            m.validate()
                .map_err(|e| e.at("material.", &format!("suite.materials[{i}].")))?;
        }
        if !(self.noise_std_mm.is_finite() && self.noise_std_mm >= 0.0) {
            return Err(invalid(
                "suite.noise_std_mm",
                "a finite value >= 0",
                self.noise_std_mm,
            ));
        }
        Ok(())
    }
}

/// What one sample of a set is made of.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SamplePlan {
    /// Position of the sample in its set.
    pub index: usize,
    /// The configuration.
    pub configuration: Configuration,
    /// Index into [`SuiteConfig::materials`].
    pub material: usize,
    /// Motion family (the same on every finger).
    pub family: MotionFamily,
    /// Index of the trajectory stream (unique over the whole suite).
    pub stream: u64,
}

/// The 4-finger configurations split into (training, held-out), see the module docs.
pub fn four_finger_split() -> (Vec<Configuration>, Vec<Configuration>) {
    let all = configurations(4);
    let (mut train, mut held) = (Vec::new(), Vec::new());
    for (i, c) in all.into_iter().enumerate() {
        if i % 3 == 1 && i <= 37 {
            held.push(c);
        } else {
            train.push(c);
        }
    }
    (train, held)
}

/// Whether training family `f` with material `m` is a seen (training) combination.
pub fn is_seen_combo(f: usize, m: usize) -> bool {
    (f + m) % 4 != 3
}

/// The 9 seen (family, material) combinations in order of family then material.
pub fn seen_combos() -> Vec<(usize, usize)> {
    (0..3)
        .flat_map(|f| (0..4).map(move |m| (f, m)))
        .filter(|(f, m)| is_seen_combo(*f, *m))
        .collect()
}

/// The 3 held-out (family, material) combinations.
pub fn unseen_combos() -> Vec<(usize, usize)> {
    (0..3)
        .flat_map(|f| (0..4).map(move |m| (f, m)))
        .filter(|(f, m)| !is_seen_combo(*f, *m))
        .collect()
}

/// The plan of every sample of a set.
pub fn plan(set: SetName) -> Vec<SamplePlan> {
    let (train, held) = four_finger_split();
    let three = configurations(3);
    let seen = seen_combos();
    let unseen = unseen_combos();
    let base = 1_000_000 * set.index();
    (0..set.samples())
        .map(|k| {
            let (configuration, family, material) = match set {
                SetName::Trainset | SetName::Testset4 => {
                    let (f, m) = seen[k % seen.len()];
                    (train[k / 10].clone(), TRAIN_FAMILIES[f], m)
                }
                SetName::Testset0 => {
                    let c = held[k % held.len()].clone();
                    if k % 2 == 0 {
                        let (f, m) = unseen[(k / 2) % unseen.len()];
                        (c, TRAIN_FAMILIES[f], m)
                    } else {
                        (c, TESTSET0_FAMILY, (k / 2) % 4)
                    }
                }
                SetName::Testset1 => (train[k % 30].clone(), UNSEEN_FAMILIES[(k / 30) % 3], k / 90),
                SetName::Testset2 => {
                    let (f, m) = seen[k % seen.len()];
                    (held[k / 12].clone(), TRAIN_FAMILIES[f], m)
                }
                SetName::Testset3 => {
                    let (f, m) = seen[k % seen.len()];
                    (three[k / 12].clone(), TRAIN_FAMILIES[f], m)
                }
            };
            SamplePlan {
                index: k,
                configuration,
                material,
                family,
                stream: base + k as u64,
            }
        })
        .collect()
}

/// One simulated sample before assembly.
struct SampleOut {
    state: Vec<f32>,
    actions: Vec<f32>,
    meta: SampleMeta,
    fingers: usize,
    width: usize,
}

fn simulate_sample(cfg: &SuiteConfig, set: SetName, p: &SamplePlan) -> Result<SampleOut> {
    let material = cfg.materials[p.material];
    let slots = p.configuration.slots();
    let what = format!("{} sample {}", set.file_stem(), p.index);
    let mut out = simulate_hand_sample(
        cfg,
        material,
        &slots,
        p.family,
        (TRAJECTORY, p.stream),
        MAX_FINGERS,
        &what,
    )?;
    let meta = &mut out.meta;
    meta.configuration = p.configuration.label();
    meta.material = format!("M{}", p.material);
    meta.extra.insert("set".into(), set.file_stem().to_string());
    meta.extra.insert("index".into(), p.index.to_string());
    Ok(out)
}

/// Simulates one hand (fingers on `slots`, in that node order) with motions drawn from the
/// stream `(cfg.seed, purpose, stream)` (purpose [`TRAJECTORY`] for the suite, [`HAND_RUN`]
/// for a custom hand), laid out for `width` finger slots (absent ones zero).
/// A failed simulation is reported as [`SoftHandError::Simulation`] naming `what` (the sample),
/// the finger and the physical parameters.
fn simulate_hand_sample(
    cfg: &SuiteConfig,
    material: Material,
    slots: &[usize],
    family: MotionFamily,
    (purpose, stream): (u64, u64),
    width: usize,
    what: &str,
) -> Result<SampleOut> {
    if slots.is_empty() || slots.len() > width {
        return Err(invalid(
            "slots",
            &format!("1 to {width} fingers"),
            slots.len(),
        ));
    }
    let params = FingerParams {
        material,
        ..cfg.params
    };
    let physics = format!(
        "E {} kPa, ν {}, density {} kg/mm³, dt {} s, gravity {} mm/s²",
        num(material.young_kpa),
        num(material.poisson),
        num(material.density),
        num(params.dt),
        num(params.gravity)
    );
    let failed = |stage: String, e: SoftHandError| match e {
        SoftHandError::NotPositiveDefinite { .. }
        | SoftHandError::Diverged { .. }
        | SoftHandError::NoConvergence { .. }
        | SoftHandError::OutOfRange { .. } => SoftHandError::Simulation {
            context: format!("{what}: {stage} ({physics})"),
            error: Box::new(e),
            hint: "the stiffness (young_kpa, suite.geometry), time step \
                   (suite.params.dt, suite.timing.substeps), damping, gravity \
                   (suite.params.gravity) or cable travel (suite.motion.delta_min/delta_max) \
                   are outside what the implicit solver handles; the thesis suite uses E \
                   300-900 kPa, dt 0.005 s, gravity 9810 mm/s² and cable commands of \
                   8.5-17.5 mm (delta_min 8.5, delta_max 28.5, amplitude at most 0.45)"
                .to_string(),
        },
        other => other,
    };
    let finger = PreparedFinger::new(&cfg.geometry, params)
        .map_err(|e| failed("the gravity equilibrium of the finger".to_string(), e))?;
    // The cable cannot be shortened by its own length or more.
    let rest_length = finger.model.cable_length(&finger.equilibrium);
    if !rest_length.is_finite() || cfg.motion.delta_max >= rest_length {
        return Err(invalid(
            "suite.motion.delta_max",
            &format!("less than the cable's rest length of this geometry, {rest_length:.3} mm"),
            cfg.motion.delta_max,
        ));
    }
    let frames = cfg.timing.frames;
    let n = width * POINTS_PER_FINGER;
    // A frame count from a hand description must not overflow the buffers below.
    Dims {
        samples: 1,
        frames,
        nodes: n,
        state_dims: 3,
        action_dims: width,
    }
    .check_buffers()
    .map_err(|_| {
        invalid(
            "suite.timing.frames",
            "a number of frames whose buffers fit in memory",
            frames,
        )
    })?;
    let mut state = vec![0.0f32; frames * n * 3];
    let mut actions = vec![0.0f32; frames * width];
    let mut rng = rng_for(cfg.seed, purpose, stream);
    let mut amps = Vec::new();
    let mut fallbacks = 0usize;
    for (fi, slot) in slots.iter().enumerate() {
        let (wave, cmd) = cfg.motion.command(family, frames, &mut rng);
        amps.push(format!("{:.4}", wave.amplitude));
        let stage = || format!("the finger on slot {slot}");
        let tr = finger
            .simulate(&cmd, cfg.timing)
            .map_err(|e| failed(stage(), e))?;
        fallbacks += tr.fallbacks;
        for t in 0..frames {
            for (k, pt) in tr.points[t].iter().enumerate() {
                let w = cfg.placement.world(*slot, *pt);
                let i = (t * n + fi * POINTS_PER_FINGER + k) * 3;
                for d in 0..3 {
                    let v = w[d] as f32;
                    if !v.is_finite() {
                        let e = SoftHandError::OutOfRange {
                            frame: t,
                            value: w[d],
                        };
                        return Err(failed(stage(), e));
                    }
                    state[i + d] = v;
                }
            }
            actions[t * width + fi] = cmd[t] as f32;
        }
    }
    let mut meta = SampleMeta {
        configuration: Configuration::from_slots(slots)?.label(),
        material: format!("E{}-nu{}", material.young_kpa, material.poisson),
        motion: family.name().to_string(),
        seed: Some(cfg.seed),
        ..SampleMeta::default()
    };
    let slot_list = slots
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(",");
    for (k, v) in [
        ("stream", stream.to_string()),
        ("slots", slot_list),
        ("young_kpa", format!("{}", material.young_kpa)),
        ("poisson", format!("{}", material.poisson)),
        (
            "constrained_modulus_kpa",
            format!("{:.3}", material.constrained_modulus()),
        ),
        ("amplitudes", amps.join(",")),
        // The time base (a frame is `substeps` steps of dt; the motions are defined per
        // frame) and the steps that had to drop the geometric stiffness (0 for a healthy run).
        ("dt_s", format!("{}", cfg.params.dt)),
        (
            "frame_period_s",
            format!("{}", cfg.params.dt * cfg.timing.substeps as f64),
        ),
        ("solver_fallbacks", fallbacks.to_string()),
    ] {
        meta.extra.insert(k.to_string(), v);
    }
    Ok(SampleOut {
        state,
        actions,
        meta,
        fingers: slots.len(),
        width,
    })
}

/// `f(0..n)` in parallel, in index order, or the error of the *lowest* failing index —
/// whatever the thread count or scheduling (rayon's collection into a `Result` keeps the
/// error found first in time). Indices above a known failure are skipped; those below still
/// run, so the lowest failing one always does.
fn first_error_by_index<T: Send>(
    n: usize,
    f: impl Fn(usize) -> Result<T> + Sync,
) -> Result<Vec<T>> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let failed = AtomicUsize::new(usize::MAX);
    let results: Vec<Option<Result<T>>> = (0..n)
        .into_par_iter()
        .map(|k| {
            if k > failed.load(Ordering::Relaxed) {
                return None;
            }
            let r = f(k);
            if r.is_err() {
                failed.fetch_min(k, Ordering::Relaxed);
            }
            Some(r)
        })
        .collect();
    let mut out = Vec::with_capacity(n);
    for r in results {
        match r {
            Some(Ok(v)) => out.push(v),
            Some(Err(e)) => return Err(e),
            // (skipped above a failure, so an error comes first in index order)
            None => {
                return Err(SoftHandError::Data(
                    "internal: a sample was skipped without an earlier failure".into(),
                ));
            }
        }
    }
    Ok(out)
}

/// Whether `samples` samples of the suite's shape fit in memory (`what` names them in the
/// error, which is reported against `suite.timing.frames`).
fn check_fits(cfg: &SuiteConfig, samples: usize, what: &str) -> Result<()> {
    Dims {
        samples,
        frames: cfg.timing.frames,
        nodes: MAX_FINGERS * POINTS_PER_FINGER,
        state_dims: 3,
        action_dims: MAX_FINGERS,
    }
    .check_buffers()
    .map_err(|e| {
        invalid(
            "suite.timing.frames",
            &format!("a number of frames for which {what} fit in memory"),
            format!("{} ({e})", cfg.timing.frames),
        )
    })
}

fn data_err(e: smg_data::DataError) -> SoftHandError {
    SoftHandError::Data(e.to_string())
}

/// Generates one set; `progress(done)` is called (from worker threads) after each sample.
pub fn generate_set(
    cfg: &SuiteConfig,
    set: SetName,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Dataset> {
    cfg.validate()?;
    let plans = plan(set);
    // The whole set must fit before the first simulation starts (each sample is checked on
    // its own as well).
    check_fits(cfg, plans.len(), &format!("{set:?}'s data"))?;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let outs = first_error_by_index(plans.len(), |k| {
        let out = simulate_sample(cfg, set, &plans[k]);
        progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
        out
    })?;
    let ds = assemble(cfg, outs)?;
    let s = ds.samples();
    let n = MAX_FINGERS * POINTS_PER_FINGER;
    match set {
        SetName::Testset1 => {
            let mut ds = ds
                .add_noise(cfg.noise_std_mm, cfg.seed ^ NOISE_SEED)
                .map_err(data_err)?;
            let mut meta = ds.meta().to_vec();
            for m in &mut meta {
                m.extra
                    .insert("noise_std_mm".into(), format!("{}", cfg.noise_std_mm));
            }
            ds.set_meta(meta).map_err(data_err)?;
            Ok(ds)
        }
        SetName::Testset4 => {
            let perms: Vec<Vec<usize>> = (0..s)
                .map(|k| smg_data::node_permutation(n, cfg.seed ^ PERMUTE_SEED, k as u64))
                .collect();
            ds.permute_nodes_with(&perms).map_err(data_err)
        }
        _ => Ok(ds),
    }
}

/// Assembles simulated samples of the same width into a data set (N = 3·width nodes, absent
/// fingers masked).
fn assemble(cfg: &SuiteConfig, outs: Vec<SampleOut>) -> Result<Dataset> {
    let frames = cfg.timing.frames;
    let width = outs.first().map_or(MAX_FINGERS, |o| o.width);
    let n = width * POINTS_PER_FINGER;
    let s = outs.len();
    let mut parts = DatasetParts {
        dims: Dims {
            samples: s,
            frames,
            nodes: n,
            state_dims: 3,
            action_dims: width,
        },
        quantities: vec![Quantity::new("position", 3, "mm")],
        state: Vec::with_capacity(s * frames * n * 3),
        actions: Vec::with_capacity(s * frames * width),
        edges: Some(Vec::with_capacity(s * n * n)),
        mask: Some(Vec::with_capacity(s * n)),
        meta: Vec::with_capacity(s),
        ..DatasetParts::default()
    };
    for o in outs {
        parts.state.extend_from_slice(&o.state);
        parts.actions.extend_from_slice(&o.actions);
        let mut e = vec![0u8; n * n];
        for f in 0..o.fingers {
            let b = f * POINTS_PER_FINGER;
            for (i, j) in [(0, 1), (1, 2)] {
                e[(b + i) * n + b + j] = 1;
                e[(b + j) * n + b + i] = 1;
            }
        }
        if let Some(edges) = parts.edges.as_mut() {
            edges.extend_from_slice(&e);
        }
        if let Some(mask) = parts.mask.as_mut() {
            mask.extend((0..n).map(|k| k < o.fingers * POINTS_PER_FINGER));
        }
        parts.meta.push(o.meta);
    }
    Dataset::from_parts(parts).map_err(data_err)
}

/// One custom hand for `smg simulate --config FILE`: a JSON object whose missing fields take
/// the defaults of the thesis suite.
///
/// ```
/// let run: smg_softhand::suite::HandRun =
///     serde_json::from_str(r#"{"slots": [0, 3, 6], "young_kpa": 400, "samples": 2}"#).unwrap();
/// assert_eq!(run.slots, vec![0, 3, 6]);
/// assert_eq!(run.poisson, 0.45);
/// // A misspelt field is an error naming it, not a silent default.
/// let typo = serde_json::from_str::<smg_softhand::suite::HandRun>(r#"{"sampels": 2}"#);
/// assert!(typo.unwrap_err().to_string().contains("unknown field `sampels`"));
/// let nested = r#"{"suite": {"timing": {"frame": 100}}}"#;
/// assert!(serde_json::from_str::<smg_softhand::suite::HandRun>(nested).is_err());
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandRun {
    /// Occupied slots 0..12 (1 to 12 fingers), in node order; hands with fewer than 4 fingers
    /// are zero-padded to 4 finger slots (12 nodes) like Testset 3.
    pub slots: Vec<usize>,
    /// Young's modulus (kPa).
    pub young_kpa: f64,
    /// Poisson ratio.
    pub poisson: f64,
    /// Motion family name (`tri+tri`, `sincoscube`, `cos+tri`, `tri+sincos`, `tri+random`,
    /// `sin+sin+sin`).
    pub motion: String,
    /// Number of trajectories (each with its own random motion parameters, from streams of
    /// their own: none replays a suite sample's).
    pub samples: usize,
    /// Everything else (seed, geometry, damping, timing, δ range, placement).
    pub suite: SuiteConfig,
}

impl Default for HandRun {
    fn default() -> Self {
        Self {
            slots: vec![0, 3, 6, 9],
            young_kpa: 500.0,
            poisson: 0.45,
            motion: "tri+tri".into(),
            samples: 1,
            suite: SuiteConfig::default(),
        }
    }
}

impl HandRun {
    /// Reads a JSON file.
    pub fn from_json_file(path: &Path) -> Result<Self> {
        let io = |m: String| SoftHandError::Io {
            path: path.display().to_string(),
            message: m,
        };
        let text = std::fs::read_to_string(path).map_err(|e| io(e.to_string()))?;
        serde_json::from_str(&text).map_err(|e| SoftHandError::BadConfig {
            path: path.display().to_string(),
            message: format!("not a hand description (smg_softhand::suite::HandRun): {e}"),
        })
    }

    /// Simulates the hand `samples` times (motion streams `(suite.seed, HAND_RUN, k)` for
    /// `k = 0..samples`).
    pub fn generate(&self, progress: &(dyn Fn(usize) + Sync)) -> Result<Dataset> {
        let material = Material::new(self.young_kpa, self.poisson);
        material.validate().map_err(|e| e.at("material.", ""))?;
        self.suite.validate()?;
        let defaults = SuiteConfig::default();
        if self.suite.materials != defaults.materials {
            return Err(invalid(
                "suite.materials",
                "no value (a hand description's material is young_kpa and poisson)",
                format!("{:?}", self.suite.materials),
            ));
        }
        if self.suite.noise_std_mm != defaults.noise_std_mm {
            return Err(invalid(
                "suite.noise_std_mm",
                "no value (only the suite's Testset 1 adds observation noise)",
                self.suite.noise_std_mm,
            ));
        }
        let family = MotionFamily::from_name(&self.motion)?;
        Configuration::from_slots(&self.slots)?;
        if self.samples == 0 {
            return Err(invalid("samples", "at least 1", 0));
        }
        // at least the suite's 4 finger slots, so 3-finger hands are zero-padded as in Testset 3
        let width = self.slots.len().max(MAX_FINGERS);
        // The whole set must fit before the first of `samples` simulations starts.
        let dims = Dims {
            samples: self.samples,
            frames: self.suite.timing.frames,
            nodes: width * POINTS_PER_FINGER,
            state_dims: 3,
            action_dims: width,
        };
        let one = Dims { samples: 1, ..dims };
        one.check_buffers().map_err(|e| {
            invalid(
                "suite.timing.frames",
                "a number of frames whose buffers fit in memory",
                format!("{} ({e})", dims.frames),
            )
        })?;
        dims.check_buffers().map_err(|e| {
            invalid(
                "samples",
                "a data set that fits in memory",
                format!("{} ({e})", self.samples),
            )
        })?;
        let done = std::sync::atomic::AtomicUsize::new(0);
        let outs = first_error_by_index(self.samples, |k| {
            let out = simulate_hand_sample(
                &self.suite,
                material,
                &self.slots,
                family,
                (HAND_RUN, k as u64),
                width,
                &format!("sample {k}"),
            );
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            out
        })?;
        assemble(&self.suite, outs)
    }
}

/// Generates only sample `index` of a set: a one-sample data set, bit-identical to that sample
/// of [`generate_set`] before Testset 1's noise and Testset 4's node permutation, which are
/// not applied here (the clean, unpermuted sample, as the simulator gives it).
pub fn generate_sample(cfg: &SuiteConfig, set: SetName, index: usize) -> Result<Dataset> {
    cfg.validate()?;
    let plans = plan(set);
    let p = plans
        .get(index)
        .ok_or_else(|| invalid("sample", &format!("an index below {}", plans.len()), index))?;
    assemble(cfg, vec![simulate_sample(cfg, set, p)?])
}

/// Generates all six sets in order; `progress(set, done, total)` after each sample.
pub fn generate_suite(
    cfg: &SuiteConfig,
    progress: &(dyn Fn(SetName, usize, usize) + Sync),
) -> Result<Vec<(SetName, Dataset)>> {
    ALL_SETS
        .iter()
        .map(|&set| {
            let total = set.samples();
            generate_set(cfg, set, &|done| progress(set, done, total)).map(|d| (set, d))
        })
        .collect()
}

/// Output formats of [`write_suite`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WriteOptions {
    /// Also export each set as `.npy` in the NRI/SMG layout (`loc_`, `vel_`, `edges_` files).
    pub npy: bool,
}

/// Generates all six sets and writes them to `dir` as `{set}.smg` (and `.npy` files with
/// `opts.npy`) plus `suite.json` (the configuration). Returns the paths written. Nothing is
/// written unless every set was generated; an I/O error while writing leaves the files
/// written before it (each one complete: they are written atomically). `suite.json` is written
/// last, after an earlier one is removed first: a directory with a `suite.json` holds a
/// complete suite of that configuration, one without it an interrupted write. NumPy exports
/// of an earlier suite that a write without `opts.npy` would leave beside the new sets are an
/// error, before anything is generated.
pub fn write_suite(
    cfg: &SuiteConfig,
    dir: &Path,
    opts: WriteOptions,
    progress: &(dyn Fn(SetName, usize, usize) + Sync),
) -> Result<Vec<PathBuf>> {
    let io = |path: &Path, e: &dyn std::fmt::Display| SoftHandError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    // A refused configuration writes nothing: neither one the checks refuse nor one whose
    // simulation fails (every set is generated before the first file is written; the six
    // sets of the thesis suite take about 21 MB).
    cfg.validate()?;
    if !opts.npy {
        let stale: Vec<String> = ALL_SETS
            .iter()
            .flat_map(|s| {
                ["loc", "vel", "edges"].map(|q| format!("{q}_{}_softhand.npy", s.file_stem()))
            })
            .filter(|name| dir.join(name).exists())
            .collect();
        if let Some(first) = stale.first() {
            return Err(invalid(
                "npy",
                &format!(
                    "--npy (or no NumPy exports in {}): its {} file(s) of an earlier suite \
                     ({first}, …) would stay beside the new sets, no longer matching them; \
                     remove them or rewrite them with the new sets",
                    dir.display(),
                    stale.len()
                ),
                "false",
            ));
        }
    }
    // All six sets are held at once: together they must fit (each set is checked alone too).
    check_fits(
        cfg,
        ALL_SETS.iter().map(|s| s.samples()).sum(),
        "the six sets' data together",
    )?;
    let sets = generate_suite(cfg, progress)?;
    std::fs::create_dir_all(dir).map_err(|e| io(dir, &e))?;
    let mut written = Vec::new();
    let cfg_path = dir.join("suite.json");
    let json = serde_json::to_string_pretty(cfg).map_err(|e| io(&cfg_path, &e))?;
    // The configuration of the sets about to be replaced goes first, so an interrupted write
    // never leaves it beside sets of another configuration.
    match std::fs::remove_file(&cfg_path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io(&cfg_path, &e)),
        _ => {}
    }
    for (set, ds) in sets {
        let path = dir.join(format!("{}.smg", set.file_stem()));
        ds.save(&path).map_err(data_err)?;
        written.push(path);
        if opts.npy {
            let paths = smg_data::export_npy(
                &ds,
                dir,
                set.file_stem(),
                "_softhand",
                &smg_data::NpyExport::default(),
            )
            .map_err(data_err)?;
            written.extend(paths);
        }
    }
    smg_data::native::write_atomic(&cfg_path, |f| {
        use std::io::Write;
        f.write_all(json.as_bytes())
    })
    .map_err(data_err)?;
    written.push(cfg_path);
    Ok(written)
}

//! Cable commands: the six trigonometric motion families of thesis Table 5.1.
//!
//! Each family is a waveform `w(t)` of the frame index t built from sines, cosines and the
//! triangle wave `tri(x) = asin(sin x)`, normalised by its largest possible magnitude so that
//! `w ∈ [−1, 1]`. The cable displacement is
//! `δ(t) = ramp(t) · [δ_min + A · (δ_max − δ_min) · (1 + w(t)) / 2]`,
//! with a smoothstep `ramp` over the first frames (smooth start from the rest pose) and the
//! amplitude A, the time scales f and the phases p drawn per finger.

use std::f64::consts::{FRAC_PI_2, PI, SQRT_2, TAU};

use rand::{Rng, RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid};

/// The six motion families (thesis Table 5.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum MotionFamily {
    /// `tri(t/f₁ + p) + tri(t/f₂ + p)`.
    TriTri,
    /// `(sin(t/f₃ + p) + cos(t/f₃ + p))³`.
    SinCosCube,
    /// `cos(t/f₄ + p) + 0.4·tri(t/f₅ + p)`.
    CosTri,
    /// `tri(t/f₆ + p) + 2·sin(cos(t/f₇ + p))`.
    TriSinCos,
    /// `tri(t/f₈ + p) + 0.15·U[−1, 1]` (fresh noise every frame).
    TriRandom,
    /// `sin(t/f₉ + p₁) + sin(t/f₁₀ + p₂) + sin(t/f₀ + p₃)`.
    SinSinSin,
}

/// All six families in table order.
pub const ALL_FAMILIES: [MotionFamily; 6] = [
    MotionFamily::TriTri,
    MotionFamily::SinCosCube,
    MotionFamily::CosTri,
    MotionFamily::TriSinCos,
    MotionFamily::TriRandom,
    MotionFamily::SinSinSin,
];

#[inline]
fn tri(x: f64) -> f64 {
    x.sin().asin()
}

impl MotionFamily {
    /// The thesis' name (`tri+tri`, `sincoscube`, …).
    pub fn name(self) -> &'static str {
        match self {
            MotionFamily::TriTri => "tri+tri",
            MotionFamily::SinCosCube => "sincoscube",
            MotionFamily::CosTri => "cos+tri",
            MotionFamily::TriSinCos => "tri+sincos",
            MotionFamily::TriRandom => "tri+random",
            MotionFamily::SinSinSin => "sin+sin+sin",
        }
    }

    /// The family with a given thesis name.
    pub fn from_name(name: &str) -> Result<Self> {
        ALL_FAMILIES
            .into_iter()
            .find(|f| f.name() == name)
            .ok_or_else(|| {
                invalid(
                    "motion.family",
                    "one of tri+tri, sincoscube, cos+tri, tri+sincos, tri+random, sin+sin+sin",
                    name,
                )
            })
    }

    /// Largest possible |raw waveform|, used for normalisation.
    fn bound(self) -> f64 {
        match self {
            MotionFamily::TriTri => PI,
            MotionFamily::SinCosCube => 2.0 * SQRT_2,
            MotionFamily::CosTri => 1.0 + 0.4 * FRAC_PI_2,
            MotionFamily::TriSinCos => FRAC_PI_2 + 2.0 * 1.0f64.sin(),
            MotionFamily::TriRandom => FRAC_PI_2 + 0.15,
            MotionFamily::SinSinSin => 3.0,
        }
    }

    /// Normalised waveform `w(t) ∈ [−1, 1]` at frame t for the given per-finger parameters,
    /// which must be finite with positive time scales (as [`MotionSpec::draw`] gives for a
    /// valid spec); otherwise the value may be NaN.
    pub fn waveform(self, t: f64, p: &WaveParams, noise: f64) -> f64 {
        let [f1, f2, f3] = p.scales;
        let [p1, p2, p3] = p.phases;
        let raw = match self {
            MotionFamily::TriTri => tri(t / f1 + p1) + tri(t / f2 + p1),
            MotionFamily::SinCosCube => ((t / f1 + p1).sin() + (t / f1 + p1).cos()).powi(3),
            MotionFamily::CosTri => (t / f1 + p1).cos() + 0.4 * tri(t / f2 + p1),
            MotionFamily::TriSinCos => tri(t / f1 + p1) + 2.0 * (t / f2 + p1).cos().sin(),
            MotionFamily::TriRandom => tri(t / f1 + p1) + 0.15 * noise,
            MotionFamily::SinSinSin => {
                (t / f1 + p1).sin() + (t / f2 + p2).sin() + (t / f3 + p3).sin()
            }
        };
        (raw / self.bound()).clamp(-1.0, 1.0)
    }
}

/// Randomised per-finger parameters of a waveform.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WaveParams {
    /// Amplitude A ∈ (0, 1] (fraction of the δ range).
    pub amplitude: f64,
    /// Time scales f (frames): the argument is t/f, so the period is 2πf frames.
    pub scales: [f64; 3],
    /// Phases p (rad).
    pub phases: [f64; 3],
}

/// Ranges of the randomised motion parameters and the δ mapping.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionSpec {
    /// Smallest cable displacement δ_min (mm), after the start ramp.
    pub delta_min: f64,
    /// Upper end δ_max (mm) of the δ range the amplitude is a fraction of: a command is
    /// `ramp·(δ_min + A·(δ_max − δ_min)·(1 + w)/2)`, so the largest one is
    /// `δ_min + A_max·(δ_max − δ_min)` (17.5 mm with the defaults), not δ_max itself unless
    /// the amplitude range reaches 1.
    pub delta_max: f64,
    /// Range of the amplitude A.
    pub amplitude: (f64, f64),
    /// Range of the time scales f (frames).
    pub scale: (f64, f64),
    /// Frames of the smoothstep start ramp.
    pub ramp_frames: f64,
}

impl Default for MotionSpec {
    fn default() -> Self {
        Self {
            delta_min: 8.5,
            delta_max: 28.5,
            amplitude: (0.22, 0.45),
            scale: (4.5, 10.0),
            ramp_frames: 25.0,
        }
    }
}

impl MotionSpec {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let ok = |a: f64, b: f64| a.is_finite() && b.is_finite() && a <= b;
        if !(ok(self.delta_min, self.delta_max) && self.delta_min >= 0.0) {
            return Err(invalid(
                "motion.delta_min/delta_max",
                "0 <= delta_min <= delta_max",
                format!("{}..{}", self.delta_min, self.delta_max),
            ));
        }
        if !(ok(self.amplitude.0, self.amplitude.1)
            && self.amplitude.0 > 0.0
            && self.amplitude.1 <= 1.0)
        {
            return Err(invalid(
                "motion.amplitude",
                "0 < min <= max <= 1",
                format!("{:?}", self.amplitude),
            ));
        }
        if !(ok(self.scale.0, self.scale.1) && self.scale.0 > 0.0) {
            return Err(invalid(
                "motion.scale",
                "0 < min <= max (frames)",
                format!("{:?}", self.scale),
            ));
        }
        if !(self.ramp_frames.is_finite() && self.ramp_frames >= 0.0) {
            return Err(invalid(
                "motion.ramp_frames",
                "a non-negative number of frames",
                self.ramp_frames,
            ));
        }
        Ok(())
    }

    /// Draws the per-finger parameters.
    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> WaveParams {
        let mut u = |a: f64, b: f64| if b > a { rng.random_range(a..b) } else { a };
        let amplitude = u(self.amplitude.0, self.amplitude.1);
        let scales = [
            u(self.scale.0, self.scale.1),
            u(self.scale.0, self.scale.1),
            u(self.scale.0, self.scale.1),
        ];
        let phases = [u(0.0, TAU), u(0.0, TAU), u(0.0, TAU)];
        WaveParams {
            amplitude,
            scales,
            phases,
        }
    }

    /// The cable command δ(t) for frames 0..frames of one finger; draws the parameters from
    /// `rng` (and for `tri+random` one seed of its own stream of per-frame noise, so `rng`
    /// advances by the same amount whatever the frame count: the next finger's parameters do
    /// not depend on it, and a longer command begins with the shorter one). The spec must be
    /// valid ([`MotionSpec::validate`]): a time scale of 0 or NaN gives NaN commands (which the
    /// simulator then refuses).
    pub fn command<R: Rng + ?Sized>(
        &self,
        family: MotionFamily,
        frames: usize,
        rng: &mut R,
    ) -> (WaveParams, Vec<f64>) {
        let p = self.draw(rng);
        let mut noise_rng = (family == MotionFamily::TriRandom)
            .then(|| rand_chacha::ChaCha8Rng::seed_from_u64(rng.random::<u64>()));
        let out = (0..frames)
            .map(|t| {
                let noise = match noise_rng.as_mut() {
                    Some(n) => n.random_range(-1.0..1.0),
                    None => 0.0,
                };
                let w = family.waveform(t as f64, &p, noise);
                let x = if self.ramp_frames > 0.0 {
                    (t as f64 / self.ramp_frames).min(1.0)
                } else {
                    1.0
                };
                let ramp = x * x * (3.0 - 2.0 * x);
                ramp * (self.delta_min
                    + p.amplitude * (self.delta_max - self.delta_min) * 0.5 * (1.0 + w))
            })
            .collect();
        (p, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn commands_are_bounded_and_start_smoothly() {
        let spec = MotionSpec::default();
        for (k, fam) in ALL_FAMILIES.into_iter().enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(k as u64);
            let (_, d) = spec.command(fam, 100, &mut rng);
            assert_eq!(d.len(), 100);
            assert_eq!(d[0], 0.0);
            assert!(
                d.iter()
                    .all(|x| x.is_finite() && *x >= 0.0 && *x <= spec.delta_max + 1e-12)
            );
            assert!(d[25..].iter().all(|x| *x >= spec.delta_min - 1e-12));
            // the start ramp keeps the first steps small
            assert!(
                (d[1] - d[0]).abs() < 0.1 * (spec.delta_max - spec.delta_min),
                "{}: {}",
                fam.name(),
                d[1]
            );
            // not constant
            let (lo, hi) = d[20..]
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(*x), b.max(*x)));
            assert!(hi - lo > 1.0, "{} spans only {}", fam.name(), hi - lo);
            assert_eq!(MotionFamily::from_name(fam.name()).unwrap(), fam);
        }
        assert!(MotionFamily::from_name("square").is_err());
    }

    /// Each family's bound really bounds its raw waveform (the waveform clamps, so a test of
    /// its output could not fail) and is nearly reached: the normalisation neither clips nor
    /// wastes range. Checked before the clamp, by scaling the clamped value back where it is
    /// strictly inside (a raw value beyond the bound would clamp to exactly ±1).
    /// tri+random's per-frame noise has a stream of its own: a longer command begins with
    /// the shorter one, and the parameters drawn next (the next finger's) do not depend on
    /// the frame count (they did when the noise came from the same stream).
    #[test]
    fn frame_count_changes_neither_the_start_nor_the_next_draw() {
        use rand_chacha::ChaCha8Rng;
        let spec = MotionSpec::default();
        for fam in ALL_FAMILIES {
            let mut a = ChaCha8Rng::seed_from_u64(9);
            let mut b = ChaCha8Rng::seed_from_u64(9);
            let (pa, short) = spec.command(fam, 100, &mut a);
            let (pb, long) = spec.command(fam, 200, &mut b);
            assert_eq!(pa, pb);
            assert_eq!(short[..], long[..100], "{}", fam.name());
            assert_eq!(spec.draw(&mut a), spec.draw(&mut b), "{}", fam.name());
        }
    }

    #[test]
    fn waveforms_stay_in_unit_range() {
        let p = WaveParams {
            amplitude: 1.0,
            scales: [3.0, 5.0, 7.0],
            phases: [0.1, 0.2, 0.3],
        };
        for fam in ALL_FAMILIES {
            let mut peak = 0.0f64;
            let mut at_bound = 0usize;
            for t in 0..20000 {
                for noise in [-1.0, 1.0] {
                    let w = fam.waveform(t as f64 * 0.01, &p, noise);
                    assert!(w.abs() < 1.0 + 1e-12, "{}: {w}", fam.name());
                    // |w| = 1 only where the raw value met or exceeded the bound.
                    if w.abs() >= 1.0 - 1e-12 {
                        at_bound += 1;
                    }
                    peak = peak.max(w.abs());
                }
            }
            // sincoscube attains its bound (2√2) exactly, at isolated instants; every other
            // family stays strictly inside. A bound too small clips whole stretches.
            let allowed = if fam == MotionFamily::SinCosCube {
                40
            } else {
                0
            };
            assert!(
                at_bound <= allowed,
                "{} clipped at {at_bound} of 40000 samples",
                fam.name()
            );
            assert!(peak > 0.8, "{} uses only {peak} of its range", fam.name());
        }
    }
}

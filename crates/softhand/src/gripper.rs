//! The gripper: fingers on dodecagon slots of a palm, their placement in 3-D and the simulation
//! of a whole hand over a trajectory.
//!
//! Finger k of a configuration sits at slot angle φ = 30°·slot on a circle of radius
//! `palm_radius` around the hand axis (the world y axis). Each finger moves in the plane
//! spanned by the hand axis and its radial direction e_r = (cos φ, 0, sin φ), which contains both
//! gravity and the cable, so the planar beam model is exact for this scene. A finger-local point
//! (X along the finger from the clamp, Y towards the cable side) maps to the world point
//! `clamp + X·(0, −1, 0) + Y·b·e_r` with b = +1 when fingers bend outward, −1 inward.

use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid};
use crate::finger::{
    Actuation, FingerGeometry, FingerModel, FingerParams, FingerState, StaticLoad, Stepper,
};
use crate::necklace::SLOTS;

/// Which way the fingers bend when the cable is pulled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum BendDirection {
    /// Away from the hand axis (what the thesis' SOFA data shows: tips move outward).
    Outward,
    /// Towards the hand axis (a closing gripper).
    Inward,
}

/// Placement of the fingers on the palm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Placement {
    /// Radius of the slot circle (mm).
    pub palm_radius: f64,
    /// Height of the clamps (mm); the fingers hang along −y from there.
    pub palm_y: f64,
    /// Bending direction.
    pub bend: BendDirection,
}

impl Default for Placement {
    fn default() -> Self {
        Self {
            palm_radius: 32.0,
            palm_y: -24.0,
            bend: BendDirection::Outward,
        }
    }
}

/// Largest palm radius and clamp height (mm) a placement may use: 1 km, far beyond any hand,
/// and small enough that every simulated position stays within the `f32` of a data set.
pub const MAX_PLACEMENT_MM: f64 = 1e6;

impl Placement {
    /// Checks the ranges: `0 < palm_radius <= MAX_PLACEMENT_MM`, `|palm_y| <= MAX_PLACEMENT_MM`.
    ///
    /// ```
    /// use smg_softhand::Placement;
    /// assert!(Placement::default().validate().is_ok());
    /// let flat = Placement { palm_radius: 0.0, ..Placement::default() };
    /// assert!(flat.validate().unwrap_err().to_string().contains("placement.palm_radius"));
    /// ```
    pub fn validate(&self) -> Result<()> {
        if !(self.palm_radius > 0.0 && self.palm_radius <= MAX_PLACEMENT_MM) {
            return Err(invalid(
                "placement.palm_radius",
                &format!("a radius 0 < r <= {MAX_PLACEMENT_MM:e} mm"),
                self.palm_radius,
            ));
        }
        if !self.palm_y.is_finite() || self.palm_y.abs() > MAX_PLACEMENT_MM {
            return Err(invalid(
                "placement.palm_y",
                &format!("a height of at most {MAX_PLACEMENT_MM:e} mm either way"),
                self.palm_y,
            ));
        }
        Ok(())
    }

    /// World position of a finger-local point (X, Y) of the finger on `slot`.
    pub fn world(&self, slot: usize, local: [f64; 2]) -> [f64; 3] {
        let phi = (slot % SLOTS) as f64 * std::f64::consts::TAU / SLOTS as f64;
        let (s, c) = phi.sin_cos();
        let b = match self.bend {
            BendDirection::Outward => 1.0,
            BendDirection::Inward => -1.0,
        };
        let radial = self.palm_radius + b * local[1];
        [radial * c, self.palm_y - local[0], radial * s]
    }
}

/// The most implicit steps per frame [`Timing::substeps`] may ask for (the suite uses 4).
pub const MAX_SUBSTEPS: usize = 10_000;

impl Timing {
    /// Checks the ranges: at least one frame and 1 to [`MAX_SUBSTEPS`] implicit steps per frame.
    pub fn validate(&self) -> Result<()> {
        if self.frames == 0 {
            return Err(invalid("timing.frames", "at least 1 frame", 0));
        }
        if self.substeps == 0 || self.substeps > MAX_SUBSTEPS {
            return Err(invalid(
                "timing.substeps",
                &format!("1 to {MAX_SUBSTEPS} implicit steps per frame"),
                self.substeps,
            ));
        }
        Ok(())
    }
}

/// Timing of a trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Timing {
    /// Number of recorded frames.
    pub frames: usize,
    /// Internal steps per frame (the frame period is `substeps · dt`).
    pub substeps: usize,
}

impl Default for Timing {
    fn default() -> Self {
        Self {
            frames: 100,
            substeps: 4,
        }
    }
}

/// One simulated finger trajectory in finger-local coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct FingerTrajectory {
    /// Sampled points per frame: `[frame][tip, middle, base]` as (X, Y) in mm.
    pub points: Vec<[[f64; 2]; 3]>,
    /// Cable tension at each frame (mN).
    pub tension: Vec<f64>,
    /// Internal steps whose factorisation needed the fallback without geometric terms.
    pub fallbacks: usize,
}

/// A finger ready to simulate: the FE model and its gravity equilibrium.
#[derive(Debug, Clone)]
pub struct PreparedFinger {
    /// The FE model.
    pub model: FingerModel,
    /// The rest state under gravity (cable slack, δ = 0).
    pub equilibrium: FingerState,
}

impl PreparedFinger {
    /// Builds the model and solves the gravity equilibrium.
    pub fn new(geometry: &FingerGeometry, params: FingerParams) -> Result<Self> {
        let model = FingerModel::new(geometry, params)?;
        let mut equilibrium = model.rest_state();
        model.solve_static(
            &mut equilibrium,
            &StaticLoad {
                gravity: true,
                ..Default::default()
            },
            1,
        )?;
        Ok(Self { model, equilibrium })
    }

    /// Simulates the finger driven by cable commands, one per frame, in displacement mode.
    ///
    /// Frame 0 is the gravity equilibrium. During the step from frame t to t+1, δ moves
    /// linearly from `commands[t−1]` to `commands[t]` over the internal steps (so the command of
    /// frame t drives the step t → t+1 and δ stays continuous; `commands[−1] := 0`, the
    /// equilibrium's, so a first command other than 0 is ramped to, not jumped to).
    pub fn simulate(&self, commands: &[f64], timing: Timing) -> Result<FingerTrajectory> {
        self.simulate_with(commands, timing, false)
    }

    /// As [`PreparedFinger::simulate`]; with `force_mode` the commands are tensions (mN).
    pub fn simulate_with(
        &self,
        commands: &[f64],
        timing: Timing,
        force_mode: bool,
    ) -> Result<FingerTrajectory> {
        if commands.len() < timing.frames {
            return Err(invalid(
                "commands",
                &format!("at least {} frames", timing.frames),
                commands.len(),
            ));
        }
        timing.validate()?;
        if let Some(c) = commands.iter().find(|c| !c.is_finite()) {
            return Err(invalid("commands", "finite values", c));
        }
        // A cable pulls only: a negative tension would push the finger (displacement mode has
        // the tension-only constraint; a slack δ < 0 is fine there).
        if force_mode && let Some(c) = commands.iter().find(|&&c| c < 0.0) {
            return Err(invalid(
                "commands",
                "tensions ≥ 0 mN in force mode (a cable cannot push)",
                c,
            ));
        }
        let model = &self.model;
        let mut state = self.equilibrium.clone();
        let mut stepper = Stepper::new(model, &self.equilibrium);
        let mut points = Vec::with_capacity(timing.frames);
        let mut tension = Vec::with_capacity(timing.frames);
        points.push(model.sampled_positions(&state));
        tension.push(0.0);
        for t in 0..timing.frames.saturating_sub(1) {
            // From the equilibrium's δ = 0 (tension 0) at the first step: starting from
            // commands[0] jumped to it within one internal step, which whips the finger
            // (the suite's commands start at 0 after their ramp, so its data is unchanged).
            let from = if t == 0 { 0.0 } else { commands[t - 1] };
            let to = commands[t];
            for k in 1..=timing.substeps {
                let c = from + (to - from) * k as f64 / timing.substeps as f64;
                let act = if force_mode {
                    Actuation::Force(c)
                } else {
                    Actuation::Displacement(c)
                };
                stepper.step(model, &mut state, act)?;
            }
            points.push(model.sampled_positions(&state));
            tension.push(state.tension);
        }
        Ok(FingerTrajectory {
            points,
            tension,
            fallbacks: stepper.fallbacks,
        })
    }
}

/// A hand: a configuration's slots, the finger design, material and placement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandSpec {
    /// Occupied slots, in node order (finger i of the data is `slots[i]`).
    pub slots: Vec<usize>,
    /// Finger geometry (all fingers alike).
    pub geometry: FingerGeometry,
    /// Physical parameters (all fingers alike).
    pub params: FingerParams,
    /// Palm placement.
    pub placement: Placement,
    /// Timing.
    pub timing: Timing,
}

/// A simulated hand trajectory in world coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct HandTrajectory {
    /// Positions `[frame][finger·3 + point][xyz]` (mm), points ordered tip, middle, base.
    pub positions: Vec<Vec<[f64; 3]>>,
    /// Cable tension `[frame][finger]` (mN).
    pub tension: Vec<Vec<f64>>,
}

impl HandSpec {
    /// Checks the slots (distinct, < 12, at least one).
    pub fn validate(&self) -> Result<()> {
        if self.slots.is_empty() {
            return Err(invalid("hand.slots", "at least one finger", 0));
        }
        for (i, s) in self.slots.iter().enumerate() {
            if *s >= SLOTS {
                return Err(invalid(
                    &format!("hand.slots[{i}]"),
                    "a slot index 0..12",
                    s,
                ));
            }
            if self.slots[..i].contains(s) {
                return Err(invalid(&format!("hand.slots[{i}]"), "distinct slots", s));
            }
        }
        Ok(())
    }

    /// Simulates the hand; `commands[f]` drives finger f (one δ per frame, mm).
    pub fn simulate(&self, commands: &[Vec<f64>]) -> Result<HandTrajectory> {
        self.validate()?;
        self.placement.validate()?;
        if commands.len() != self.slots.len() {
            return Err(invalid(
                "commands",
                &format!("one command series per finger ({})", self.slots.len()),
                commands.len(),
            ));
        }
        let finger = PreparedFinger::new(&self.geometry, self.params)?;
        let frames = self.timing.frames;
        // Every finger first: the simulation checks the timing and the commands' lengths
        // before anything of `frames` frames is allocated (a frame count of usize::MAX
        // overflowed the allocation below instead of naming the short commands).
        let trajectories = commands
            .iter()
            .map(|cmd| finger.simulate(cmd, self.timing))
            .collect::<Result<Vec<_>>>()?;
        let mut positions = vec![Vec::with_capacity(3 * self.slots.len()); frames];
        let mut tension = vec![Vec::with_capacity(self.slots.len()); frames];
        for (slot, tr) in self.slots.iter().zip(trajectories) {
            for t in 0..frames {
                for p in tr.points[t] {
                    positions[t].push(self.placement.world(*slot, p));
                }
                tension[t].push(tr.tension[t]);
            }
        }
        Ok(HandTrajectory { positions, tension })
    }
}

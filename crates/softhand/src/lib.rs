//! # smg-softhand — a beam-FE cable-driven soft gripper and the thesis' data sets
//!
//! Each finger is a chain of planar co-rotational Timoshenko beam elements (stiff phalanx
//! blocks, compliant flexure hinges), clamped at the palm, with lumped mass, gravity,
//! corotational stiffness-proportional damping and a tension-only cable length constraint
//! through guide points offset from the axis. Time integration is backward Euler with one
//! linearised solve per internal step, factorised by a banded Cholesky ([`banded`]). Units are
//! mm, kg, s (so forces are mN and E is in kPa).
//!
//! - [`finger`]: geometry, the FE model, the time step ([`Stepper`]) and static solves;
//! - [`gripper`]: slots on the palm, 3-D placement, whole-hand trajectories;
//! - [`necklace`]: configurations up to rotation (thesis Eq. 5.2);
//! - [`motion`]: the six motion families of thesis Table 5.1;
//! - [`suite`]: the thesis' six data sets as [`smg_data::Dataset`]s, and writing them.
//!
//! ```
//! use smg_softhand::{FingerGeometry, FingerParams, Material, PreparedFinger, Timing};
//!
//! let params = FingerParams { material: Material::new(500.0, 0.45), ..FingerParams::default() };
//! let finger = PreparedFinger::new(&FingerGeometry::thesis(), params)?;
//! // pull the cable by 0 → 8 mm over 20 frames and hold it (frames of 20 ms, 4 steps of 5 ms)
//! let cmd: Vec<f64> = (0..50).map(|t| 8.0 * (t as f64 / 20.0).min(1.0)).collect();
//! let tr = finger.simulate(&cmd, Timing { frames: 50, substeps: 4 })?;
//! let [tip, _middle, base] = tr.points[49];
//! assert!(tip[1] - base[1] > 5.0); // the finger bent towards its cable side
//! assert!(tr.tension.iter().all(|t| *t >= 0.0)); // the cable only pulls
//! # Ok::<(), smg_softhand::SoftHandError>(())
//! ```
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod banded;
pub mod beam;
pub mod cable;
pub mod error;
pub mod finger;
pub mod gripper;
pub mod material;
pub mod motion;
pub mod necklace;
pub mod suite;

pub use error::{Result, SoftHandError};
pub use finger::{
    Actuation, FingerGeometry, FingerModel, FingerParams, FingerState, MAX_BAND_WORK, MAX_ELEMENTS,
    StaticLoad, Stepper,
};
pub use gripper::{
    BendDirection, HandSpec, HandTrajectory, MAX_PLACEMENT_MM, MAX_SUBSTEPS, Placement,
    PreparedFinger, Timing,
};
pub use material::Material;
pub use motion::{ALL_FAMILIES, MotionFamily, MotionSpec, WaveParams};
pub use necklace::{Configuration, SLOTS, configurations, necklace_counts};
pub use suite::{ALL_SETS, SetName, SuiteConfig, generate_set, generate_suite, write_suite};

//! # smg-experiments — the thesis' experiment suite
//!
//! Reproduces the experiments of the thesis (§5.3, chapter 6) on data from the built-in
//! simulator, with every model evaluated through one metric code path:
//!
//! - [`profile`]: run profiles (TOML files: data, windows, per-family training settings, seeds);
//! - [`data`]: the six data sets, cached, subsampled, split and normalised;
//! - [`registry`]: the model registry — one adapter per family behind [`registry::TrainedModel`];
//! - [`experiments`]: the five experiments as model rows;
//! - [`runner`]: resumable cells keyed by a hash of their full configuration, progress bars;
//! - [`schedule`]: several cells trained at once on a pool of threads (results unchanged);
//! - [`eval`]: the one evaluation path (per-step MSE, `MSE_k`, `MSE_dist`, edge accuracy/F1);
//! - [`report`] and [`figures`]: `report.md`, CSV/JSON tables, SVG figures;
//! - [`regress`]: the CI regression check against a committed fixture.
//!
//! `cargo xtask experiments` and `cargo xtask regress` are thin wrappers around
//! [`runner::run_and_report`] (the run, then [`report::write`] under the run's directory lock,
//! [`store::DirLock`]) and [`regress`]; `docs/experiments.md` explains the protocol and the
//! report.
//!
//! ```
//! use std::collections::BTreeMap;
//! use smg_experiments::{data::SuiteData, profile::Profile, report, runner, synthetic};
//!
//! let profile = Profile::from_toml(r#"
//!     name = "doc"
//!     seeds = 1
//!     [data]
//!     valid_every = 4
//!     [protocol]
//!     context = 10
//!     encoder_frames = 10
//!     train_stride = 10
//!     eval_stride = 20
//!     eval_horizon = 12
//!     eval_batch = 32
//!     prediction_steps = 10
//!     prediction_step_sweep = [5, 10]
//!     edge_type_sweep = [2, 3]
//!     [models]
//! "#, "doc.toml".as_ref())?;
//!
//! // Tiny synthetic sets with the suite's layout (the real run simulates them).
//! let hand = |seed| synthetic::hand_like(8, 100, seed);
//! let tests: BTreeMap<String, _> = smg_experiments::data::TEST_SETS
//!     .iter()
//!     .map(|t| Ok((t.to_string(), hand(1)?)))
//!     .collect::<Result<_, smg_data::DataError>>()?;
//! let data = SuiteData::from_sets("doc".into(), &profile.data, hand(0)?, tests)?;
//!
//! let out = tempfile::tempdir()?;
//! let opts = runner::RunOptions { out: out.path().into(), ..Default::default() };
//! let res = runner::run_with_data(&profile, &data, &opts)?;
//! // The persistence reference ran on Testsets 0–4; the trained families have no
//! // [models.<family>] table in this profile, so their cells failed with a message naming it.
//! assert_eq!(res.work.evaluated, 5);
//! assert!(res.work.failed > 0);
//! let md = std::fs::read_to_string(report::write(&res, &out.path().join("doc"))?)?;
//! assert!(md.contains("Table 6.1"));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod data;
pub mod error;
pub mod eval;
pub mod experiments;
pub mod families;
pub mod figures;
pub mod profile;
pub mod registry;
pub mod regress;
pub mod report;
pub mod runner;
pub mod schedule;
pub mod standalone;
pub mod store;
pub mod synthetic;

pub use error::{ExpError, Result};

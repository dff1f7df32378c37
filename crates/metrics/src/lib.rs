//! # smg-metrics — the metrics every smg model is scored with, defined once
//!
//! The thesis' scripts computed its normalised metrics in different reference frames, so the
//! numbers were not comparable across models. This crate defines each metric exactly once, on
//! plain row-major slices, and every model is evaluated through it:
//!
//! * [`position`] — per-step squared error over predicted positions (masked nodes ignored),
//!   `MSE_k` (mean over the first k predicted steps), error at step k, the cumulative MSE curve,
//!   and `MSE_dist` (thesis Eq. 6.2: MSE normalised by the distance each node actually travelled
//!   over the same window, stationary nodes excluded) — in normalised units and in mm;
//! * [`edges`] — accuracy, precision, recall and F1 over directed edges, per sample and pooled,
//!   ignoring edges that touch masked nodes, with fixed labels and under the best permutation of
//!   edge-type labels (for unsupervised models);
//! * [`stats`] — mean, sample standard deviation and Student-t 95 % interval across seeds.
//!
//! The crate depends on no other smg crate: inputs are slices with explicit shapes
//! ([`PredictionView`] `[B, H, N, D]`, [`EdgeView`] `[B, E]` in NRI edge order). All
//! accumulation is in `f64`; every bad input is a typed [`MetricsError`], never a panic. The
//! formulas are repeated in `docs/metrics.md`.
//!
//! # Example
//!
//! ```
//! use smg_metrics::{
//!     DEFAULT_MIN_TRAVEL, EdgeMetrics, EdgeView, MmScale, PredictionView, SeedSummary,
//!     matrix_to_edges, mse_dist, step_errors,
//! };
//!
//! # fn main() -> Result<(), smg_metrics::MetricsError> {
//! // One sample, 2 predicted steps, 2 nodes in 1-D; node 1 is padded (masked out).
//! let last_context = [0.0f32, 0.0];
//! let target = [0.1f32, 0.0, /* step 2 */ 0.3, 0.0];
//! let pred = [0.2f32, 9.0, /* step 2 */ 0.3, 9.0];
//! let mask = [true, false];
//! let view = PredictionView::new(&pred, &target, 1, 2, 2, 1).with_mask(&mask);
//!
//! let steps = step_errors(&view)?;
//! assert!((steps.error_at_step(1)? - 0.01).abs() < 1e-9); // (0.2 − 0.1)²
//! assert!((steps.mse_k(2)? - 0.005).abs() < 1e-9); // mean of the first 2 steps
//! assert!((steps.cumulative()[1] - 0.01).abs() < 1e-9);
//!
//! // Raw positions spanned [−50, 50] mm: 1 normalised unit = 50 mm.
//! let scale = MmScale::from_min_max(-50.0, 50.0)?;
//! assert!((steps.to_mm(scale)?.mse_k(2)? - 12.5).abs() < 1e-5); // mm²
//!
//! // MSE_dist(2) = MSE over 2 steps / path length 0.3 = 0.005 / 0.3.
//! let dist = mse_dist(&view, &last_context, DEFAULT_MIN_TRAVEL)?;
//! assert!((dist.at(2)?.unwrap_or(f64::NAN) - 0.005 / 0.3).abs() < 1e-6);
//!
//! // Connectivity on 3 nodes: the model uses the two edge types the other way round.
//! let truth_adj = [0u8, 1, 0, /* */ 1, 0, 0, /* */ 0, 0, 0];
//! let truth = matrix_to_edges(&truth_adj, 1, 3)?; // [B, E], E = 6
//! let pred: Vec<u8> = truth.iter().map(|&t| 1 - t).collect();
//! let m = EdgeMetrics::compute(&EdgeView::new(&pred, &truth, 1, 3, 2))?;
//! assert_eq!(m.fixed.pooled.f1, Some(0.0));
//! assert_eq!(m.best_permutation.pooled.f1, Some(1.0));
//!
//! // Across three seeds.
//! let s = SeedSummary::of(&[1.0, 2.0, 3.0])?;
//! assert_eq!(s.std, Some(1.0));
//! # Ok(())
//! # }
//! ```

pub mod edges;
pub mod error;
pub mod position;
pub mod stats;

pub use edges::{
    Confusion, EdgeMetrics, EdgeScores, EdgeView, LabelledScores, MAX_PERMUTATION_TYPES,
    MeanScores, argmax_types, best_permutation, edge_endpoints, edge_id, edges_to_matrix,
    fixed_label_scores, labels_from_float, matrix_to_edges, num_edges,
};
pub use error::{MetricsError, Result};
pub use position::{
    DEFAULT_MIN_TRAVEL, DistAccumulator, ErrorUnit, MmScale, MseDist, PositionReport,
    PredictionView, StepAccumulator, StepErrors, mse_dist, mse_dist_over, step_errors,
};
pub use stats::{SeedSummary, T_975, Z_975, t_quantile_975};

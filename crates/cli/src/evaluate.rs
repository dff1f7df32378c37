//! `smg evaluate`: score a trained model on a data set file.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use smg_experiments::standalone;

/// Evaluate a trained model (a directory written by `smg train`) on a data set file.
///
/// Every window of every sample is rolled out HORIZON steps on the model's own predictions
/// with the known actions, through the same metric code as `cargo xtask experiments`: MSE_k
/// (mean over the first k steps, in the model's normalised units, and in original units² —
/// mm² for the soft hand — when the state is a single quantity with a unit), MSE_dist (thesis
/// Eq. 6.2, over the data's first quantity, the position: the springs' velocity is left out)
/// and, for NRI models on data with edges, edge accuracy and F1 with fixed labels and under the
/// best label permutation.
#[derive(Debug, Args)]
pub struct EvaluateArgs {
    /// Model directory (written by `smg train`).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Data set (.smg).
    #[arg(long)]
    pub data: PathBuf,
    /// Steps to roll out.
    #[arg(long, default_value_t = 10)]
    pub horizon: usize,
    /// Distance between window starts (0: one window per sample).
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Runs `smg evaluate`.
pub fn run(a: EvaluateArgs) -> anyhow::Result<()> {
    if a.horizon == 0 {
        anyhow::bail!("--horizon 0: expected at least 1");
    }
    let rec = crate::train::model_record(&a.checkpoint)?;
    let data = crate::train::load_data_for(&a.data, &rec)?;
    let frames = data.dims().frames;
    if rec.context.saturating_add(a.horizon) > frames {
        anyhow::bail!(
            "--horizon {}: samples of {} have {frames} frames and this model reads {} context \
             frames before its predictions; expected at most {}",
            a.horizon,
            a.data.display(),
            rec.context,
            frames.saturating_sub(rec.context)
        );
    }
    // Squared errors convert to original units only when the state is one quantity (the
    // soft hand's positions in mm); for several (springs: position and velocity) no single
    // unit applies.
    let unit = match data.quantities() {
        [q] if !q.unit.is_empty() => Some(q.unit.clone()),
        _ => None,
    };
    let m = standalone::evaluate(&a.checkpoint, &data, a.horizon, a.stride).with_context(|| {
        format!(
            "evaluating {} on {}",
            a.checkpoint.display(),
            a.data.display()
        )
    })?;
    let mut mse = serde_json::Map::new();
    let mut ks: Vec<usize> = [1, 5, 10, 25, 50]
        .into_iter()
        .filter(|&k| k <= m.horizon)
        .collect();
    if !ks.contains(&m.horizon) {
        ks.push(m.horizon);
    }
    for &k in &ks {
        mse.insert(format!("mse_{k}"), m.mse_k(k)?.into());
    }
    let dist = m.mse_dist_k(m.horizon)?;
    let original = match (&unit, m.mm2_factor) {
        (Some(_), Some(f)) => Some(m.mse_k(m.horizon)? * f),
        _ => None,
    };
    let mut out = serde_json::json!({
        "checkpoint": a.checkpoint.display().to_string(),
        "data": a.data.display().to_string(),
        "windows": m.windows,
        "horizon": m.horizon,
        "mse": mse,
        // e_t of docs/metrics.md: the error of step t alone
        "per_step": m.steps.per_step,
        // MSE_k for k = 1 … horizon (the mean of the first k steps)
        "mse_k": m.steps.mse_k_curve(),
        "cumulative": m.steps.cumulative(),
        "mse_dist": dist,
        "mse_original_units": original,
        "original_unit": unit.as_ref().map(|u| format!("{u}²")),
        "mse_mm2": if unit.as_deref() == Some("mm") { original } else { None },
    });
    if let Some(e) = &m.edges
        && let Some(o) = out.as_object_mut()
    {
        o.insert("edge_types".into(), e.num_types.into());
        o.insert("edge_accuracy".into(), serde_json::json!(e.edge_accuracy));
        o.insert("edge_f1".into(), serde_json::json!(e.edge_f1));
        o.insert(
            "edge_accuracy_perm".into(),
            serde_json::json!(e.edge_accuracy_perm),
        );
        o.insert("edge_f1_perm".into(), serde_json::json!(e.edge_f1_perm));
        o.insert(
            "edge_accuracy_sample_mean".into(),
            serde_json::json!(e.edge_accuracy_sample_mean),
        );
        o.insert(
            "edge_f1_sample_mean".into(),
            serde_json::json!(e.edge_f1_sample_mean),
        );
        o.insert("edge_permutation".into(), serde_json::json!(e.permutation));
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    outln!("{} windows, {} steps", m.windows, m.horizon);
    for &k in &ks {
        outln!("MSE_{k:<3} {:.4e}", m.mse_k(k)?);
    }
    if let Some(d) = dist {
        outln!("MSE_dist,{} {d:.4e}", m.horizon);
    }
    if let (Some(u), Some(v)) = (&unit, original) {
        outln!("MSE_{} [{u}²] {v:.4}", m.horizon);
    }
    if let Some(e) = &m.edges {
        let f = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.4}"));
        outln!(
            "edges (K = {}): accuracy {}  F1 {} (per-sample mean {})  | best permutation {:?}: \
             accuracy {}  F1 {}",
            e.num_types,
            f(e.edge_accuracy),
            f(e.edge_f1),
            f(e.edge_f1_sample_mean),
            e.permutation,
            f(e.edge_accuracy_perm),
            f(e.edge_f1_perm)
        );
    }
    Ok(())
}

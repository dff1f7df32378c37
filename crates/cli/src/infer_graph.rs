//! `smg infer-graph`: the graph an NRI model infers for one sample.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use smg_experiments::standalone;

/// Print the edge-type probabilities an NRI model infers from a sample's encoder frames.
///
/// Edges are in NRI order: edge e = (i, j), i ≠ j, row-major, receiver i, sender j. The JSON
/// output holds `probs` (E × K; all 0 for an edge of an absent node), `types` (E: the most
/// probable type per edge), the N × N matrix of those types (`matrix[i][j]`: receiver i,
/// sender j) and `present` (N), the sample's node mask. An edge from or to an absent node,
/// and the diagonal, have no type: `null` in `types` and `matrix`, `-` and `.` in the text.
#[derive(Debug, Args)]
pub struct InferGraphArgs {
    /// Model directory (an nri-mlp or nri-rnn written by `smg train`).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Data set (.smg).
    #[arg(long)]
    pub data: PathBuf,
    /// Sample index.
    #[arg(long, default_value_t = 0)]
    pub sample: usize,
    /// Print JSON (default: the type matrix as text).
    #[arg(long)]
    pub json: bool,
}

/// Runs `smg infer-graph`.
pub fn run(a: InferGraphArgs) -> anyhow::Result<()> {
    let rec = crate::train::model_record(&a.checkpoint)?;
    if !rec.spec.kind.is_nri() {
        anyhow::bail!(
            "--checkpoint {}: a {} model infers no graph; expected a graph-inferring model (nri-mlp, nri-rnn)",
            a.checkpoint.display(),
            rec.spec.kind.name()
        );
    }
    let data = crate::train::load_data(&a.data, "--data")?;
    standalone::check_quantities(&data, rec.quantities.as_deref())
        .with_context(|| format!("--data {}", a.data.display()))?;
    let frames = data.dims().frames;
    if frames <= rec.context {
        anyhow::bail!(
            "--data {}: samples of {frames} frames; this model was trained with {} context \
             frames (its encoder sees frames 0 .. {}) and reads one window of {} frames",
            a.data.display(),
            rec.context,
            rec.encoder_frames,
            rec.context.saturating_add(1)
        );
    }
    if data.samples() == 0 {
        anyhow::bail!("--data {}: the data set has no samples", a.data.display());
    }
    if a.sample >= data.samples() {
        anyhow::bail!(
            "--sample {}: {} has {} samples; expected 0 ..= {}",
            a.sample,
            a.data.display(),
            data.samples(),
            data.samples().saturating_sub(1)
        );
    }
    let present = data.sample_mask(a.sample).to_vec();
    let p = standalone::infer_graph(&a.checkpoint, &data, a.sample)
        .with_context(|| format!("inferring the graph of sample {}", a.sample))?;
    let n = data.dims().nodes;
    let k = p.types;
    let probs: Vec<Vec<f32>> = p.data.chunks(k).map(<[f32]>::to_vec).collect();
    // An edge from or to an absent node, and the diagonal, have no type: null in the JSON
    // (a 0 there read as "no edge" inferred), `-` and `.` in the text.
    let types: Vec<Option<usize>> = probs
        .iter()
        .enumerate()
        .map(|(e, q)| {
            let (i, j) = smg_metrics::edge_endpoints(n, e)?;
            (present[i] && present[j])
                .then(|| (0..q.len()).fold(0, |best, t| if q[t] > q[best] { t } else { best }))
        })
        .collect();
    let mut matrix: Vec<Vec<Option<usize>>> = vec![vec![None; n]; n];
    for (e, &t) in types.iter().enumerate() {
        if let Some((i, j)) = smg_metrics::edge_endpoints(n, e) {
            matrix[i][j] = t;
        }
    }
    if a.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "sample": a.sample, "nodes": n, "edge_types": k,
                "present": present, "probs": probs, "types": types, "matrix": matrix,
            }))?
        );
    } else {
        outln!(
            "most probable edge type, receiver i (rows) × sender j (columns); - : an absent node:"
        );
        for (i, row) in matrix.iter().enumerate() {
            let cells: Vec<String> = row
                .iter()
                .enumerate()
                .map(|(j, t)| match t {
                    _ if i == j => ".".into(),
                    None => "-".into(),
                    Some(t) => t.to_string(),
                })
                .collect();
            outln!("{i:>3}  {}", cells.join(" "));
        }
    }
    Ok(())
}

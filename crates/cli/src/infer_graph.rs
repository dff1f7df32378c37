//! `smg infer-graph`: the graph an NRI model infers for one sample.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use smg_experiments::standalone;

/// Print the edge-type probabilities an NRI model infers from a sample's encoder frames.
///
/// Edges are in NRI order: edge e = (i, j), i ≠ j, row-major, receiver i, sender j. The JSON
/// output holds `probs` [E][K], the most probable type per edge, and the N × N matrix of
/// those types (`matrix[i][j]`: receiver i, sender j).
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
    let data = crate::train::load_data(&a.data, "--data")?;
    let p = standalone::infer_graph(&a.checkpoint, &data, a.sample)
        .with_context(|| format!("inferring the graph of sample {}", a.sample))?;
    let n = data.dims().nodes;
    let k = p.types;
    let probs: Vec<Vec<f32>> = p.data.chunks(k).map(<[f32]>::to_vec).collect();
    let types: Vec<usize> = probs
        .iter()
        .map(|q| (0..q.len()).fold(0, |best, t| if q[t] > q[best] { t } else { best }))
        .collect();
    let mut matrix = vec![vec![0usize; n]; n];
    for (e, &t) in types.iter().enumerate() {
        if let Some((i, j)) = smg_metrics::edge_endpoints(n, e) {
            matrix[i][j] = t;
        }
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "sample": a.sample, "nodes": n, "edge_types": k,
                "probs": probs, "types": types, "matrix": matrix,
            }))?
        );
    } else {
        println!("most probable edge type, receiver i (rows) × sender j (columns):");
        for (i, row) in matrix.iter().enumerate() {
            let cells: Vec<String> = row
                .iter()
                .enumerate()
                .map(|(j, t)| if i == j { ".".into() } else { t.to_string() })
                .collect();
            println!("{i:>3}  {}", cells.join(" "));
        }
    }
    Ok(())
}

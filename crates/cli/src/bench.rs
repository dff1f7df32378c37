//! `smg bench …`: performance measurements.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use smg_gnn::DecoderKind;
use smg_gnn::bench::{TrainStepBench, train_step};

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time full NRI training steps (forward, backward, Adam) on random data.
    TrainStep(TrainStepArgs),
}

/// Which NRI model to time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchModel {
    /// NRI with the GRU decoder.
    NriRnn,
    /// NRI with the MLP decoder.
    NriMlp,
}

/// Options of `smg bench train-step` (defaults: the thesis' sizes).
#[derive(Debug, Args)]
pub struct TrainStepArgs {
    /// The model.
    #[arg(long, value_enum, default_value = "nri-rnn")]
    pub model: BenchModel,
    /// Batch size.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Nodes per sample.
    #[arg(long, default_value_t = 12)]
    pub nodes: usize,
    /// Frames the encoder sees.
    #[arg(long, default_value_t = 50)]
    pub enc_frames: usize,
    /// Decoder frames (context + predicted; the RNN decoder's context is 5 frames).
    #[arg(long, default_value_t = 15)]
    pub dec_frames: usize,
    /// Encoder hidden size.
    #[arg(long, default_value_t = 256)]
    pub enc_hidden: usize,
    /// Decoder hidden size.
    #[arg(long, default_value_t = 256)]
    pub dec_hidden: usize,
    /// Edge types.
    #[arg(long, default_value_t = 2)]
    pub edge_types: usize,
    /// Threads (batch shards run in parallel; matrix products stay sequential).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Batch shards (default: the thread count).
    #[arg(long)]
    pub shards: Option<usize>,
    /// Timed steps after one warm-up step.
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The most threads `smg bench` starts (each shard runs on one; more idle).
const MAX_THREADS: usize = 256;

/// Rejects sizes the benchmark cannot time as asked, naming the option.
fn validate(a: &TrainStepArgs) -> Result<()> {
    crate::checks::at_least(&[
        ("--batch", a.batch, 1),
        ("--nodes", a.nodes, 2),
        ("--enc-frames", a.enc_frames, 1),
        ("--dec-frames", a.dec_frames, 2),
        ("--enc-hidden", a.enc_hidden, 1),
        ("--dec-hidden", a.dec_hidden, 1),
        ("--edge-types", a.edge_types, 2),
        ("--threads", a.threads, 1),
        ("--steps", a.steps, 1),
    ])?;
    // Upper bounds named as the flags (they were reported as fields of the model's
    // configuration: `edge_types = 9`, `bench.steps`).
    for (flag, v, max) in [
        ("--edge-types", a.edge_types, smg_gnn::MAX_EDGE_TYPES),
        ("--steps", a.steps, smg_gnn::bench::MAX_STEPS),
    ] {
        if v > max {
            bail!("{flag} {v}: expected at most {max}");
        }
    }
    if a.threads > MAX_THREADS {
        // 10^5 threads took minutes to create (a hang) for shards that never used them
        bail!("--threads {}: expected at most {MAX_THREADS}", a.threads);
    }
    let shards = a.shards.unwrap_or(a.threads);
    if shards == 0 || shards > a.batch {
        // Without --shards the count is the thread count's: name the option that set it.
        let given = match a.shards {
            Some(_) => format!("--shards {shards}"),
            None => format!("--threads {shards} (batch shards default to the thread count)"),
        };
        bail!(
            "{given}: expected 1 ..= --batch {} shards (each shard holds whole batch items)",
            a.batch
        );
    }
    Ok(())
}

/// Runs a benchmark command.
pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::TrainStep(a) => {
            validate(&a)?;
            let b = TrainStepBench {
                decoder: match a.model {
                    BenchModel::NriRnn => DecoderKind::Rnn,
                    BenchModel::NriMlp => DecoderKind::Mlp,
                },
                batch: a.batch,
                nodes: a.nodes,
                enc_frames: a.enc_frames,
                dec_frames: a.dec_frames,
                enc_hidden: a.enc_hidden,
                dec_hidden: a.dec_hidden,
                edge_types: a.edge_types,
                steps: a.steps,
                shards: a.shards.unwrap_or(a.threads),
                threads: a.threads,
                ..TrainStepBench::default()
            };
            let r = train_step(&b).context("train-step benchmark")?;
            if a.json {
                outln!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                outln!(
                    "{} ({} decoder context + {} predicted frames): median {:.1} ms per step (min {:.1} ms), {:.1} GFLOP per step, {:.1} GFLOP/s, {} parameters, tape {:.0} MiB{}",
                    match a.model {
                        BenchModel::NriRnn => "nri-rnn",
                        BenchModel::NriMlp => "nri-mlp",
                    },
                    r.decoder_context_frames,
                    r.predicted_frames,
                    r.median_ms,
                    r.min_ms,
                    r.gflop_per_step,
                    r.gflops,
                    r.params,
                    r.tape_mib,
                    r.peak_rss_mib
                        .map(|m| format!(", peak RSS {m:.0} MiB"))
                        .unwrap_or_default()
                );
            }
            Ok(())
        }
    }
}

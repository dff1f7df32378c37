//! `smg check …`: reproducible checks against published results.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use smg_gnn::springs::{SpringsCheck, springs_check_with};

/// Checks.
#[derive(Debug, Subcommand)]
pub enum CheckCommand {
    /// Unsupervised NRI on the NRI springs benchmark must recover the springs (edge accuracy).
    Springs(SpringsArgs),
}

/// Options of `smg check springs`. Every option left out takes the check's default
/// (`SpringsCheck::default()`, printed at the start of the run).
#[derive(Debug, Args)]
pub struct SpringsArgs {
    /// Balls [default: 5].
    #[arg(long)]
    pub balls: Option<usize>,
    /// Training trajectories (the paper used 50,000) [default: 20000].
    #[arg(long)]
    pub train: Option<usize>,
    /// Validation trajectories [default: 500].
    #[arg(long)]
    pub valid: Option<usize>,
    /// Test trajectories [default: 1000].
    #[arg(long)]
    pub test: Option<usize>,
    /// Epochs [default: 36].
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Hidden size of the encoder [default: 256].
    #[arg(long)]
    pub hidden: Option<usize>,
    /// Hidden size of the decoder's message and output MLPs (the NRI reference: 256; 64
    /// learns the springs as fast per epoch in half the time) [default: 64].
    #[arg(long)]
    pub decoder_hidden: Option<usize>,
    /// Batches of 8 whole trajectories (their 4 decoder windows each, 32 windows), each
    /// trajectory encoded once, instead of 32 independent windows each encoded on its own:
    /// the same loss with a quarter of the encoder's work, ≈ 1.7× faster per epoch, but
    /// slower to learn per epoch (98.86 % test accuracy after the default 36 epochs; see
    /// docs/validation.md).
    #[arg(long)]
    pub group_by_sample: bool,
    /// Parallel batch shards [default: 2].
    #[arg(long)]
    pub shards: Option<usize>,
    /// Adam learning rate [default: 5e-4].
    #[arg(long)]
    pub lr: Option<f64>,
    /// Epochs between halvings of the learning rate; 0 = never [default: 12].
    #[arg(long)]
    pub lr_decay_every: Option<usize>,
    /// Seed of data and training [default: 42].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Required permutation-invariant edge accuracy [default: 0.99].
    #[arg(long)]
    pub require: Option<f64>,
    /// Checkpoint file written after every epoch; rerunning with the same options (more
    /// epochs allowed) resumes an interrupted check from it. The settings are kept in
    /// `<checkpoint>.settings.json`; other settings are refused.
    #[arg(long)]
    pub checkpoint: Option<std::path::PathBuf>,
    /// Print the full report as JSON.
    #[arg(long)]
    pub json: bool,
}

impl SpringsArgs {
    /// The check's settings: the defaults, overridden by the options given.
    pub fn settings(&self) -> SpringsCheck {
        let d = SpringsCheck::default();
        SpringsCheck {
            balls: self.balls.unwrap_or(d.balls),
            train: self.train.unwrap_or(d.train),
            valid: self.valid.unwrap_or(d.valid),
            test: self.test.unwrap_or(d.test),
            epochs: self.epochs.unwrap_or(d.epochs),
            hidden: self.hidden.unwrap_or(d.hidden),
            decoder_hidden: self.decoder_hidden.or(d.decoder_hidden),
            shards: self.shards.unwrap_or(d.shards),
            lr: self.lr.unwrap_or(d.lr),
            lr_decay_every: self.lr_decay_every.unwrap_or(d.lr_decay_every),
            seed: self.seed.unwrap_or(d.seed),
            required_accuracy: self.require.unwrap_or(d.required_accuracy),
            checkpoint: self.checkpoint.clone().or(d.checkpoint),
            batch_size: if self.group_by_sample {
                d.batch_size / smg_gnn::springs::WINDOWS_PER_TRAJECTORY
            } else {
                d.batch_size
            },
            group_by_sample: self.group_by_sample || d.group_by_sample,
        }
    }
}

/// Runs a check command; fails (exit code 1) if the check does not pass.
pub fn run(cmd: CheckCommand) -> Result<()> {
    match cmd {
        CheckCommand::Springs(a) => {
            let c = a.settings();
            eprintln!("springs check: {}", serde_json::to_string(&c)?);
            let r = springs_check_with(&c, &|e| {
                eprintln!(
                    "epoch {:>3}/{}  train {:.4e}  valid {:.4e}  valid edge accuracy {:.2} %  ({:.0} s)",
                    e.epoch,
                    e.epochs,
                    e.train_loss,
                    e.valid_loss,
                    100.0 * e.valid_accuracy,
                    e.seconds
                )
            })
            .context("springs check")?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "edge accuracy {:.4} (best labelling {:.4}) after {} epochs in {:.0} s",
                    r.edge_accuracy, r.edge_accuracy_perm, r.training.epochs_done, r.seconds
                );
            }
            if !r.passed {
                bail!(
                    "edge accuracy {:.4} is below the required {:.4}",
                    r.edge_accuracy_perm,
                    c.required_accuracy
                );
            }
            Ok(())
        }
    }
}

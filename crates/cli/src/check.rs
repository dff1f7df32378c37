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

/// Options of `smg check springs`.
#[derive(Debug, Args)]
pub struct SpringsArgs {
    /// Balls.
    #[arg(long, default_value_t = 5)]
    pub balls: usize,
    /// Training trajectories (the paper used 50,000).
    #[arg(long, default_value_t = 6000)]
    pub train: usize,
    /// Validation trajectories.
    #[arg(long, default_value_t = 500)]
    pub valid: usize,
    /// Test trajectories.
    #[arg(long, default_value_t = 1000)]
    pub test: usize,
    /// Epochs.
    #[arg(long, default_value_t = 20)]
    pub epochs: usize,
    /// Hidden size of encoder and decoder.
    #[arg(long, default_value_t = 256)]
    pub hidden: usize,
    /// Parallel batch shards.
    #[arg(long, default_value_t = 2)]
    pub shards: usize,
    /// Seed of data and training.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Required permutation-invariant edge accuracy.
    #[arg(long, default_value_t = 0.99)]
    pub require: f64,
    /// Print the full report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs a check command; fails (exit code 1) if the check does not pass.
pub fn run(cmd: CheckCommand) -> Result<()> {
    match cmd {
        CheckCommand::Springs(a) => {
            let c = SpringsCheck {
                balls: a.balls,
                train: a.train,
                valid: a.valid,
                test: a.test,
                epochs: a.epochs,
                hidden: a.hidden,
                shards: a.shards,
                seed: a.seed,
                required_accuracy: a.require,
                ..SpringsCheck::default()
            };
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
                    a.require
                );
            }
            Ok(())
        }
    }
}

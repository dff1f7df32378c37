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
    /// Required permutation-invariant edge accuracy, in [0, 1] (0: report only, never fail)
    /// [default: 0.99].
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

/// Rejects settings under which the check cannot mean anything (no test trajectory scores
/// every labelling 0 and its complement 1), naming the option.
fn validate(c: &SpringsCheck) -> Result<()> {
    crate::checks::at_least(&[
        ("--balls", c.balls, 2),
        ("--train", c.train, 1),
        ("--valid", c.valid, 1),
        ("--test", c.test, 1),
        ("--epochs", c.epochs, 1),
        ("--hidden", c.hidden, 1),
        ("--shards", c.shards, 1),
    ])?;
    if c.shards > c.batch_size {
        // found only after the data were generated, as the training's `shards`
        bail!(
            "--shards {}: expected at most the batch size, {} {}",
            c.shards,
            c.batch_size,
            if c.group_by_sample {
                "trajectories (--group-by-sample)"
            } else {
                "windows"
            }
        );
    }
    if let Some(h) = c.decoder_hidden
        && h == 0
    {
        bail!("--decoder-hidden 0: expected at least 1");
    }
    if !(c.lr.is_finite() && c.lr > 0.0) {
        bail!("--lr {}: expected a finite number > 0", c.lr);
    }
    if !(0.0..=1.0).contains(&c.required_accuracy) {
        bail!(
            "--require {}: expected an accuracy in [0, 1] (0: report only)",
            c.required_accuracy
        );
    }
    Ok(())
}

/// Runs a check command; fails (exit code 1) if the check does not pass.
pub fn run(cmd: CheckCommand) -> Result<()> {
    match cmd {
        CheckCommand::Springs(a) => {
            let c = a.settings();
            validate(&c)?;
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
                outln!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                outln!(
                    "edge accuracy {:.4} (best labelling {:.4}) after {} epochs in {:.0} s",
                    r.edge_accuracy,
                    r.edge_accuracy_perm,
                    r.training.epochs_done,
                    r.seconds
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_that_cannot_mean_anything_are_refused_by_name() {
        assert!(validate(&SpringsCheck::default()).is_ok());
        let bad = |f: fn(&mut SpringsCheck), flag: &str| {
            let mut c = SpringsCheck::default();
            f(&mut c);
            let e = validate(&c).unwrap_err().to_string();
            assert!(e.contains(flag), "{e}");
        };
        bad(|c| c.test = 0, "--test 0");
        bad(|c| c.valid = 0, "--valid 0");
        bad(|c| c.balls = 1, "--balls 1");
        bad(|c| c.shards = 0, "--shards 0");
        bad(
            |c| c.shards = 33,
            "--shards 33: expected at most the batch size, 32 windows",
        );
        bad(|c| c.decoder_hidden = Some(0), "--decoder-hidden 0");
        bad(|c| c.lr = f64::NAN, "--lr NaN");
        bad(|c| c.required_accuracy = 2.0, "--require 2");
        bad(|c| c.required_accuracy = f64::NAN, "--require NaN");
        bad(|c| c.required_accuracy = -0.1, "--require -0.1");
    }
}

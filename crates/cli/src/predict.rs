//! `smg predict`: roll a trained model out on one window of a sample.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use smg_experiments::standalone;

/// Roll a trained model out HORIZON steps after the context window starting at frame START
/// of one sample, and print (or write) the predicted and true states in the data's original
/// units (a --data file stored normalised is denormalised first).
///
/// The model sees the context frames START … START + context − 1 (its own burn-in out of
/// them) and the known actions; output rows: step, frame, node, present, predicted state…,
/// true state… (CSV), or JSON with `prediction` and `truth` (H × N × Ds) and `present` (N).
/// A node that is absent in the sample (`present` 0 / false: e.g. a finger the hand does not
/// have) holds zeros in both the prediction and the truth and is no part of any error: leave it
/// out when comparing.
#[derive(Debug, Args)]
pub struct PredictArgs {
    /// Model directory (written by `smg train`).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Data set (.smg).
    #[arg(long)]
    pub data: PathBuf,
    /// Sample index.
    #[arg(long, default_value_t = 0)]
    pub sample: usize,
    /// First context frame.
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// Steps to predict.
    #[arg(long, default_value_t = 10)]
    pub horizon: usize,
    /// Print JSON instead of CSV.
    #[arg(long)]
    pub json: bool,
    /// Write to this file instead of standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `smg predict`.
pub fn run(a: PredictArgs) -> anyhow::Result<()> {
    if a.horizon == 0 {
        anyhow::bail!("--horizon 0: expected at least 1");
    }
    if let Some(out) = &a.out {
        // The CSV replaces --out whole: never the data set or a file of the model (also one
        // not there yet: a new file inside --checkpoint).
        crate::paths::check_output(
            "--out",
            out,
            &[("--data", &a.data), ("--checkpoint", &a.checkpoint)],
        )?;
    }
    let rec = crate::train::model_record(&a.checkpoint)?;
    let data = crate::train::load_data_for(&a.data, &rec)?;
    let frames = data.dims().frames;
    // The window: context frames START … START + context − 1, then HORIZON predicted ones.
    let last = a
        .start
        .checked_add(rec.context)
        .and_then(|x| x.checked_add(a.horizon));
    if last.is_none_or(|l| l > frames) {
        let room = frames.saturating_sub(rec.context);
        if room < a.horizon {
            anyhow::bail!(
                "--horizon {}: samples of {} have {frames} frames and this model reads {} context \
                 frames first; expected at most {room}",
                a.horizon,
                a.data.display(),
                rec.context
            );
        }
        anyhow::bail!(
            "--start {}: with this model's {} context frames and --horizon {} in samples of \
             {frames} frames, expected at most {}",
            a.start,
            rec.context,
            a.horizon,
            room - a.horizon
        );
    }
    let (pred, truth) = standalone::predict(&a.checkpoint, &data, a.sample, a.start, a.horizon)
        .with_context(|| format!("predicting sample {} from frame {}", a.sample, a.start))?;
    let s = pred.shape;
    let first = a.start + rec.context;
    let present = data.sample_mask(a.sample).to_vec();
    let text = if a.json {
        let nest = |t: &smg_data::StateTensor| -> Vec<Vec<Vec<f32>>> {
            (0..s.frames)
                .map(|h| (0..s.nodes).map(|n| t.at(0, h, n).to_vec()).collect())
                .collect()
        };
        serde_json::to_string_pretty(&serde_json::json!({
            "sample": a.sample, "first_predicted_frame": first, "present": present,
            "prediction": nest(&pred), "truth": nest(&truth),
        }))? + "\n"
    } else {
        let mut out = String::from("step,frame,node,present");
        for d in 0..s.dims {
            out.push_str(&format!(",pred_{d}"));
        }
        for d in 0..s.dims {
            out.push_str(&format!(",true_{d}"));
        }
        out.push('\n');
        for h in 0..s.frames {
            for n in 0..s.nodes {
                let p: Vec<String> = pred.at(0, h, n).iter().map(f32::to_string).collect();
                let t: Vec<String> = truth.at(0, h, n).iter().map(f32::to_string).collect();
                out.push_str(&format!(
                    "{},{},{n},{},{},{}\n",
                    h + 1,
                    first + h,
                    u8::from(present.get(n).copied().unwrap_or(true)),
                    p.join(","),
                    t.join(",")
                ));
            }
        }
        out
    };
    match &a.out {
        Some(p) => smg_experiments::store::write_atomic(p, text.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?,
        None => out!("{text}"),
    }
    Ok(())
}

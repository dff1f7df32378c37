//! Times NRI training steps at the thesis' sizes: `cargo run --release -p smg-gnn --example
//! train_step [rnn|mlp] [steps]` (the CLI's `smg bench train-step` runs the same code).

use smg_gnn::DecoderKind;
use smg_gnn::bench::{TrainStepBench, train_step};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let decoder = match args.get(1).map(String::as_str) {
        Some("mlp") => DecoderKind::Mlp,
        _ => DecoderKind::Rnn,
    };
    let steps = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let r = train_step(&TrainStepBench {
        decoder,
        steps,
        ..TrainStepBench::default()
    })?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}

//! The NRI springs benchmark check (the CLI's `smg check springs` runs the same code):
//! `cargo run --release -p smg-gnn --example springs_check -- [train] [epochs]`.

use smg_gnn::springs::{SpringsCheck, springs_check_with};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let mut c = SpringsCheck::default();
    if let Some(t) = args.get(1).and_then(|s| s.parse().ok()) {
        c.train = t;
    }
    if let Some(e) = args.get(2).and_then(|s| s.parse().ok()) {
        c.epochs = e;
    }
    let r = springs_check_with(&c, &|e| {
        eprintln!(
            "epoch {}/{}: valid edge accuracy {:.2} % ({:.0} s)",
            e.epoch,
            e.epochs,
            100.0 * e.valid_accuracy,
            e.seconds
        )
    })?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}

//! The NRI springs benchmark check (the CLI's `smg check springs` runs the same code):
//! `cargo run --release -p smg-gnn --example springs_check -- [train] [epochs]`.

use smg_gnn::springs::{SpringsCheck, springs_check};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let mut c = SpringsCheck::default();
    if let Some(t) = args.get(1).and_then(|s| s.parse().ok()) {
        c.train = t;
    }
    if let Some(e) = args.get(2).and_then(|s| s.parse().ok()) {
        c.epochs = e;
    }
    let r = springs_check(&c)?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}

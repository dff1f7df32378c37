//! `smg` — the command-line tool of the Sensorimotor Graph project.
//!
//! One module per subcommand group (`data.rs` for `smg data …`). To add a group: write
//! `src/<group>.rs` with a clap `Subcommand` (or `Args`) type and a `run` function, declare the
//! module below, add a variant to [`Command`] and one arm to the `match` in `main`.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

mod bench;
mod check;
mod data;
mod evaluate;
mod infer_graph;
mod predict;
mod simulate;
mod train;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Sensorimotor Graph: data sets, simulation, training and evaluation of action-conditioned
/// relational forward models of soft robotic hands.
#[derive(Debug, Parser)]
#[command(name = "smg", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The subcommand groups. A variant without a doc comment takes its arguments type's (the
/// first paragraph for `smg --help`, all of it for `smg <command> --help`); a variant's own
/// doc comment would hide the longer text.
#[derive(Debug, Subcommand)]
enum Command {
    /// Data sets: import/export NumPy files, inspect, generate the NRI springs benchmark.
    #[command(subcommand)]
    Data(data::DataCommand),
    /// Simulate the soft hand: the thesis' six data sets, one custom hand, or an SVG plot.
    Simulate(simulate::SimulateArgs),
    Train(train::TrainArgs),
    Evaluate(evaluate::EvaluateArgs),
    InferGraph(infer_graph::InferGraphArgs),
    Predict(predict::PredictArgs),
    /// Benchmarks (e.g. `smg bench train-step --model nri-rnn --json`).
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Reproducible checks against published results (e.g. `smg check springs`).
    #[command(subcommand)]
    Check(check::CheckCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Data(cmd) => data::run(cmd),
        Command::Simulate(args) => simulate::run(args),
        Command::Train(args) => train::run(args),
        Command::Evaluate(args) => evaluate::run(args),
        Command::InferGraph(args) => infer_graph::run(args),
        Command::Predict(args) => predict::run(args),
        Command::Bench(cmd) => bench::run(cmd),
        Command::Check(cmd) => check::run(cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}

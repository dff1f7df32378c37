//! `smg` — the command-line tool of the Sensorimotor Graph project.
//!
//! One module per subcommand group (`data.rs` for `smg data …`). To add a group: write
//! `src/<group>.rs` with a clap `Subcommand` (or `Args`) type and a `run` function, declare the
//! module below, add a variant to [`Command`] and one arm to the `match` in `main`.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

#[macro_use]
mod stdout;

mod bench;
mod check;
mod checks;
mod data;
mod evaluate;
mod infer_graph;
mod paths;
mod predict;
mod simulate;
mod train;

use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand, parser::ValueSource};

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
    let matches = Cli::command().get_matches();
    let mut cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    // `smg train` refuses flags that do not apply to the model chosen, but only those the
    // user gave: their defaults are always there.
    if let (Command::Train(a), Some(("train", m))) = (&mut cli.command, matches.subcommand()) {
        a.given = m
            .ids()
            .filter(|id| m.value_source(id.as_str()) == Some(ValueSource::CommandLine))
            .map(|id| id.as_str().to_string())
            .collect();
    }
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
            for line in error_lines(&e) {
                eprintln!("{line}");
            }
            ExitCode::FAILURE
        }
    }
}

/// The lines printed for an error: the error, then each cause whose text the line before does
/// not already end with (library errors that embed their source's message, `data: <source>`,
/// would otherwise print it twice).
fn error_lines(e: &anyhow::Error) -> Vec<String> {
    let mut lines = vec![format!("error: {e}")];
    let mut previous = e.to_string();
    for cause in e.chain().skip(1) {
        let text = cause.to_string();
        if !previous.ends_with(&text) {
            lines.push(format!("  caused by: {text}"));
        }
        previous = text;
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    struct Inner;
    impl std::fmt::Display for Inner {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "file x: field y: expected z")
        }
    }
    impl std::error::Error for Inner {}

    #[derive(Debug)]
    struct Wrapping(Inner);
    impl std::fmt::Display for Wrapping {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "data: {}", self.0)
        }
    }
    impl std::error::Error for Wrapping {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn a_cause_already_in_the_line_before_is_not_repeated() {
        let e = anyhow::Error::new(Wrapping(Inner)).context("evaluating m on d");
        assert_eq!(
            error_lines(&e),
            [
                "error: evaluating m on d",
                "  caused by: data: file x: field y: expected z"
            ]
        );
        let e = anyhow::Error::new(Inner).context("loading d");
        assert_eq!(
            error_lines(&e),
            [
                "error: loading d",
                "  caused by: file x: field y: expected z"
            ]
        );
    }
}

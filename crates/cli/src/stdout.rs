//! Standard output without a panic when its reader has gone.
//!
//! Rust ignores `SIGPIPE`, so `print!` panics ("failed printing to stdout: Broken pipe") once
//! the reading end of a pipe is closed — `smg predict … | head -3` exited with status 101 and
//! a panic message. [`write()`] (and the `out!`/`outln!` macros over it) ends the output quietly
//! instead, as a command killed by `SIGPIPE` would, and reports every other write error.

use std::io::Write;

use anyhow::Context;

/// Writes `text` to standard output and flushes it. A closed pipe is not an error (the reader
/// asked for no more); other failures (a full disk behind a redirection) are.
pub fn write(text: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r.context("writing to standard output"),
    }
}

/// `print!` through [`write()`], returning its error with `?`.
#[allow(unused_macros)] // xtask shares this module and prints whole lines only
macro_rules! out {
    ($($t:tt)*) => {
        $crate::stdout::write(&format!($($t)*))?
    };
}

/// `println!` through [`write()`], returning its error with `?`.
macro_rules! outln {
    () => {
        $crate::stdout::write("\n")?
    };
    ($($t:tt)*) => {
        $crate::stdout::write(&format!("{}\n", format_args!($($t)*)))?
    };
}

//! Records the compiler that builds xtask (`$RUSTC -vV`, which cargo sets for build scripts to
//! the compiler it will use) as `SMG_RUSTC_VV`, for the cells' build key: the cells train inside
//! this binary, so its compiler — not whichever `rustc` is on `PATH` when it runs — is the one
//! that generated their floating-point code. A toolchain change recompiles everything and reruns
//! this script.

use std::process::{Command, ExitCode};

fn main() -> ExitCode {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=RUSTC");
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    match Command::new(&rustc).arg("-vV").output() {
        Ok(o) if o.status.success() => {
            let text = String::from_utf8_lossy(&o.stdout);
            let one_line: Vec<&str> = text.lines().map(str::trim).collect();
            println!("cargo:rustc-env=SMG_RUSTC_VV={}", one_line.join("; "));
            ExitCode::SUCCESS
        }
        Ok(o) => {
            eprintln!(
                "xtask build script: `{rustc} -vV` failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("xtask build script: cannot run `{rustc} -vV`: {e}");
            ExitCode::FAILURE
        }
    }
}

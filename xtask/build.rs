//! Records the compiler that builds xtask (`$RUSTC -vV`, which cargo sets for build scripts to
//! the compiler it will use) as `SMG_RUSTC_VV`, for the cells' build key: the cells train inside
//! this binary, so its compiler — not whichever `rustc` is on `PATH` when it runs — is the one
//! that generated their floating-point code. A toolchain change recompiles everything and reruns
//! this script. Likewise the code-generation settings cargo passes (`SMG_CODEGEN`: the
//! effective rustflags — from `RUSTFLAGS` or any cargo config, not only the repository's
//! `.cargo/config.toml` — the target features they enable, the optimisation level and profile).

use std::process::{Command, ExitCode};

fn main() -> ExitCode {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=RUSTC");
    let env = |k: &str| std::env::var(k).unwrap_or_default();
    println!(
        "cargo:rustc-env=SMG_CODEGEN=rustflags [{}]; target features [{}]; opt-level {}; \
         profile {}",
        env("CARGO_ENCODED_RUSTFLAGS").replace('\x1f', " "),
        env("CARGO_CFG_TARGET_FEATURE"),
        env("OPT_LEVEL"),
        env("PROFILE"),
    );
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

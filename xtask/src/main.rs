//! `cargo xtask` — project automation for smg (thin: the work is in `smg-experiments`).
//!
//! * `cargo xtask experiments [--profile quick|paper|tiny|FILE] [--seeds N] [--only NAME…]
//!   [--out results/]` — regenerate the data, train and evaluate every model, write the report
//!   to `<out>/<profile>/report.md`. Resumable: rerunning skips finished cells.
//!   `--report-only` writes the report from the finished cells alone.
//! * `cargo xtask regress [--bless]` — run the `tiny` profile and compare its metrics with
//!   `fixtures/regression/metrics.json`; check the thesis' qualitative claims.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

use std::collections::BTreeMap;
use std::num::NonZeroUsize;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use smg_experiments::experiments::{ALL_EXPERIMENTS, Experiment};
use smg_experiments::profile::Profile;
use smg_experiments::regress::{self, ClaimStatus, Fixture, Tolerances};
use smg_experiments::report;
use smg_experiments::runner::{self, RunOptions, RunResults};

/// Project automation for smg.
#[derive(Debug, Parser)]
#[command(name = "cargo xtask", about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Reproduce the thesis' experiments (§5.3, chapter 6) and write the report.
    ///
    /// Data come from the built-in simulator (generated once and cached). Every (model, seed)
    /// cell is stored under a key of its full configuration: an interrupted run resumes where
    /// it stopped, a changed configuration retrains.
    Experiments {
        /// A profile name (`tiny`, `quick`, `paper`: files in xtask/profiles/) or a TOML file.
        #[arg(long, default_value = "quick")]
        profile: String,
        /// Seeds per trained model (default: the profile's).
        #[arg(long)]
        seeds: Option<usize>,
        /// Run only these experiments: baseline, ablation, connectivity, prediction-step,
        /// edge-types.
        #[arg(long, num_args = 1..)]
        only: Vec<String>,
        /// Results root (the run writes to <out>/<profile>/).
        #[arg(long, default_value = "results")]
        out: PathBuf,
        /// Do not draw progress bars.
        #[arg(long)]
        no_progress: bool,
        /// Cells trained at the same time, one thread each (default: one per core, at most 8). The
        /// results are the same for every value.
        #[arg(long)]
        jobs: Option<NonZeroUsize>,
        /// Train and evaluate nothing: write the report from the cells already finished under
        /// --out (unfinished ones appear as not run). Reads only, so it is safe while another
        /// run of the same checkout trains into the same directory — e.g. to look at a
        /// `paper` run that takes days.
        #[arg(long)]
        report_only: bool,
    },
    /// Print the code versions that are part of every cell's key (one per crate, plus the
    /// build) — what a change must touch to make `experiments` retrain.
    CodeVersions,
    /// Run the `tiny` profile and compare its metrics with fixtures/regression/metrics.json.
    Regress {
        /// Rewrite the fixture with this run's metrics (a deliberate, reviewed act).
        #[arg(long)]
        bless: bool,
        /// Profile (default `tiny`).
        #[arg(long, default_value = "tiny")]
        profile: String,
        /// Where the run's cells go.
        #[arg(long, default_value = "target/regress")]
        out: PathBuf,
        /// The fixture file.
        #[arg(long, default_value = "fixtures/regression/metrics.json")]
        fixture: PathBuf,
        /// Cells trained at the same time (default: one per core, at most 8; same results).
        #[arg(long)]
        jobs: Option<NonZeroUsize>,
    },
}

fn workspace_root() -> PathBuf {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    here.parent().unwrap_or(here).to_path_buf()
}

fn resolve(root: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        root.join(p)
    }
}

fn load_profile(root: &Path, name: &str) -> anyhow::Result<(Profile, PathBuf)> {
    let as_file = PathBuf::from(name);
    let path = if name.ends_with(".toml") || as_file.components().count() > 1 {
        resolve(
            &std::env::current_dir().unwrap_or_else(|_| root.to_path_buf()),
            &as_file,
        )
    } else {
        root.join("xtask/profiles").join(format!("{name}.toml"))
    };
    if !path.exists() {
        let known: Vec<String> = std::fs::read_dir(root.join("xtask/profiles"))
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .filter_map(|e| {
                        e.path()
                            .file_stem()
                            .map(|s| s.to_string_lossy().into_owned())
                    })
                    .collect()
            })
            .unwrap_or_default();
        bail!(
            "--profile {name}: no file {} (known profiles: {})",
            path.display(),
            known.join(", ")
        );
    }
    let p = Profile::load(&path).with_context(|| format!("loading profile {}", path.display()))?;
    Ok((p, path))
}

fn git(root: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .current_dir(root)
        .args(args)
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// `HEAD` plus a note if the working tree has changes.
fn revision(root: &Path) -> String {
    match git(root, &["rev-parse", "HEAD"]) {
        Some(rev) => {
            let dirty = git(root, &["status", "--porcelain"]).is_some_and(|s| !s.is_empty());
            if dirty {
                format!("{rev} (with uncommitted changes)")
            } else {
                rev
            }
        }
        None => "unknown (not a git checkout)".into(),
    }
}

/// Versions of the code that produce data and models, one entry per crate: a hash of the
/// committed blobs of the files that can change a cell's numbers, plus a hash of their
/// uncommitted changes if any. Only `src/` and `Cargo.toml` count (tests, benches, examples
/// and docs cannot change a result), and in smg-experiments the modules that only present
/// results (report, figures, the regression comparison) or schedule cells onto threads are
/// left out — so editing the report does not retrain every cell. `build` covers `Cargo.lock` and the code-generation flags.
fn code_versions(root: &Path) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let presentation = [
        "crates/experiments/src/report.rs",
        "crates/experiments/src/figures.rs",
        "crates/experiments/src/regress.rs",
        "crates/experiments/src/schedule.rs",
    ];
    for c in [
        "autodiff",
        "nn",
        "data",
        "softhand",
        "metrics",
        "baselines",
        "gnn",
        "experiments",
    ] {
        let dir = format!("crates/{c}");
        if !root.join(&dir).exists() {
            continue;
        }
        let paths = [format!("{dir}/src"), format!("{dir}/Cargo.toml")];
        let paths: Vec<&str> = paths.iter().map(String::as_str).collect();
        out.insert(c.to_string(), version_of(root, &paths, &presentation));
    }
    out.insert(
        "build".into(),
        version_of(root, &["Cargo.lock", ".cargo/config.toml"], &[]),
    );
    out
}

/// Hash of the committed blobs under `paths` (minus `exclude`), with `+dirty-…` for
/// uncommitted or untracked changes there; `untracked` outside a git checkout.
fn version_of(root: &Path, paths: &[&str], exclude: &[&str]) -> String {
    let excluded: Vec<String> = exclude.iter().map(|e| format!(":(exclude){e}")).collect();
    let spec: Vec<&str> = paths
        .iter()
        .copied()
        .chain(excluded.iter().map(String::as_str))
        .collect();
    fn with<'a>(pre: &[&'a str], spec: &[&'a str]) -> Vec<&'a str> {
        let mut v = pre.to_vec();
        v.push("--");
        v.extend(spec);
        v
    }
    // `ls-tree` takes no exclude pathspecs: filter its lines (`mode type hash\tpath`).
    let Some(listing) = git(root, &with(&["ls-tree", "-r", "HEAD"], paths)) else {
        return "untracked".into();
    };
    let listing: String = listing
        .lines()
        .filter(|l| !l.split('\t').nth(1).is_some_and(|f| exclude.contains(&f)))
        .flat_map(|l| [l, "\n"])
        .collect();
    let mut v = format!("{:016x}", smg_data_fnv(listing.as_bytes()));
    let diff = git(root, &with(&["diff", "HEAD"], &spec)).unwrap_or_default();
    let untracked = git(
        root,
        &with(&["ls-files", "--others", "--exclude-standard"], &spec),
    )
    .unwrap_or_default();
    if !diff.is_empty() || !untracked.is_empty() {
        let mut bytes = diff.into_bytes();
        for f in untracked.lines() {
            bytes.extend(f.as_bytes());
            bytes.extend(std::fs::read(root.join(f)).unwrap_or_default());
        }
        v.push_str(&format!("+dirty-{:016x}", smg_data_fnv(&bytes)));
    }
    v
}

fn smg_data_fnv(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

fn run(profile: &Profile, path: &Path, opts: &RunOptions) -> anyhow::Result<(RunResults, PathBuf)> {
    println!("profile {} ({})", profile.name, path.display());
    println!("{}", profile.to_toml().context("printing the profile")?);
    println!("git revision: {}", opts.revision);
    let t0 = Instant::now();
    let res = runner::run(profile, opts).context("running the experiments")?;
    let dir = opts.out.join(&res.profile.name);
    let report = report::write(&res, &dir).context("writing the report")?;
    let w = &res.work;
    println!(
        "finished in {:.1} s: {} trained, {} loaded, {} evaluations computed, {} reused, {} cells not run, {} failed",
        t0.elapsed().as_secs_f64(),
        w.trained,
        w.loaded,
        w.evaluated,
        w.reused,
        w.not_run,
        w.failed
    );
    println!("report: {}", report.display());
    Ok((res, report))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Cmd::Experiments {
            profile,
            seeds,
            only,
            out,
            no_progress,
            jobs,
            report_only,
        } => experiments(
            &profile,
            seeds,
            &only,
            &out,
            !no_progress,
            jobs,
            report_only,
        ),
        Cmd::Regress {
            bless,
            profile,
            out,
            fixture,
            jobs,
        } => regress_cmd(&profile, bless, &out, &fixture, jobs),
        Cmd::CodeVersions => {
            for (k, v) in code_versions(&workspace_root()) {
                println!("{k:12} {v}");
            }
            Ok(())
        }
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

fn experiments(
    profile: &str,
    seeds: Option<usize>,
    only: &[String],
    out: &Path,
    progress: bool,
    jobs: Option<NonZeroUsize>,
    report_only: bool,
) -> anyhow::Result<()> {
    let root = workspace_root();
    let (p, path) = load_profile(&root, profile)?;
    let mut selected = Vec::new();
    for name in only {
        match Experiment::parse(name) {
            Some(e) => selected.push(e),
            None => bail!(
                "--only {name}: unknown experiment (expected one of {})",
                ALL_EXPERIMENTS.map(|e| e.name()).join(", ")
            ),
        }
    }
    let cwd = std::env::current_dir().context("reading the current directory")?;
    let opts = RunOptions {
        out: resolve(&cwd, out),
        seeds,
        only: selected,
        revision: revision(&root),
        code: code_versions(&root),
        progress,
        jobs,
        report_only,
    };
    let (res, _) = run(&p, &path, &opts)?;
    if res.work.failed > 0 {
        bail!("{} cell(s) failed; see the report", res.work.failed);
    }
    Ok(())
}

fn regress_cmd(
    profile: &str,
    bless: bool,
    out: &Path,
    fixture: &Path,
    jobs: Option<NonZeroUsize>,
) -> anyhow::Result<()> {
    let root = workspace_root();
    let (p, path) = load_profile(&root, profile)?;
    let opts = RunOptions {
        out: resolve(&root, out),
        seeds: None,
        only: Vec::new(),
        revision: revision(&root),
        code: code_versions(&root),
        progress: false,
        jobs,
        report_only: false,
    };
    let (res, _) = run(&p, &path, &opts)?;
    if res.work.failed > 0 {
        bail!("{} cell(s) failed; see the report", res.work.failed);
    }
    let metrics = regress::collect(&res);
    let fixture_path = resolve(&root, fixture);
    let claims = regress::claims(&res);
    let mut failed_claims = Vec::new();
    for c in &claims {
        let tag = match c.status {
            ClaimStatus::Pass => "PASS",
            ClaimStatus::Fail => "FAIL",
            ClaimStatus::Skipped => "SKIPPED",
        };
        let kind = if c.asserted {
            "claim"
        } else {
            "claim (reported only)"
        };
        println!("{kind} {tag}: {} — {}", c.claim, c.detail);
        if c.asserted && c.status == ClaimStatus::Fail {
            failed_claims.push(format!("{} ({})", c.claim, c.detail));
        }
    }
    if bless {
        let tolerances = Fixture::load(&fixture_path)
            .map(|f| f.tolerances)
            .unwrap_or_else(|_| Tolerances::default());
        let f = Fixture {
            profile: res.profile.name.clone(),
            revision: res.revision.clone(),
            tolerances,
            metrics,
        };
        f.save(&fixture_path)
            .with_context(|| format!("writing {}", fixture_path.display()))?;
        println!(
            "blessed {} metrics into {}",
            f.metrics.len(),
            fixture_path.display()
        );
    } else {
        let f = Fixture::load(&fixture_path).with_context(|| {
            format!(
                "reading the fixture {} (create it with `cargo xtask regress --bless`)",
                fixture_path.display()
            )
        })?;
        if f.profile != res.profile.name {
            bail!(
                "{}: blessed with profile `{}`, this run used `{}`",
                fixture_path.display(),
                f.profile,
                res.profile.name
            );
        }
        let bad = regress::compare(&f, &metrics);
        if !bad.is_empty() {
            bail!(
                "{} metric(s) differ from {}:\n  {}",
                bad.len(),
                fixture_path.display(),
                bad.join("\n  ")
            );
        }
        println!(
            "{} metrics match {}",
            f.metrics.len(),
            fixture_path.display()
        );
    }
    if !failed_claims.is_empty() {
        bail!(
            "{} qualitative claim(s) do not hold:\n  {}",
            failed_claims.len(),
            failed_claims.join("\n  ")
        );
    }
    Ok(())
}

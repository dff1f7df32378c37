//! `cargo xtask` — project automation for smg (thin: the work is in `smg-experiments`).
//!
//! * `cargo xtask experiments [--profile quick|paper|tiny|FILE] [--seeds N] [--only NAME…]
//!   [--out results/] [--jobs N] [--no-progress]` — regenerate the data, train and evaluate
//!   every model (`--jobs` cells at once), write the report to `<out>/<profile>/report.md`.
//!   Resumable: rerunning skips finished cells; one run at a time per directory.
//!   `--report-only` writes the report from the finished cells alone.
//! * `cargo xtask archive save|restore|status [--profile paper] [--out results/] [--archive runs/]`
//!   — carry a run that outlives a machine (days for `paper`) in the repository: `save` copies
//!   finished cells' records and unfinished cells' training checkpoints into the archive,
//!   `restore` copies them back so `experiments` resumes, `status` shows how far each cell is
//!   in the run and in the archive; see `archive.rs`.
//! * `cargo xtask regress [--bless]` — run the `tiny` profile and compare its metrics with
//!   `fixtures/regression/metrics.json`; check the thesis' qualitative claims.
//! * `cargo xtask code-versions` — print the code versions that are part of every cell's key
//!   (what a change must touch to make `experiments` retrain).
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

use std::collections::{BTreeMap, BTreeSet};
use std::num::NonZeroUsize;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::time::Instant;

// Standard output without a panic when its reader has gone (`cargo xtask archive status |
// head`): the `smg` CLI's module, shared (its own docs say more).
#[macro_use]
#[path = "../../crates/cli/src/stdout.rs"]
mod stdout;

mod archive;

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
        /// Results root (the run writes to OUT/PROFILE/).
        #[arg(long, default_value = "results")]
        out: PathBuf,
        /// Do not draw progress bars.
        #[arg(long)]
        no_progress: bool,
        /// Cells trained at the same time, one thread each (default: one per core, at most 8, and
        /// no more than the available memory holds at ≈ 2 GiB per cell). The results are the
        /// same for every value.
        #[arg(long)]
        jobs: Option<NonZeroUsize>,
        /// Train and evaluate nothing: write the report (report.md, results.json, tables/,
        /// figures/, all atomically) from the cells already finished under --out (unfinished
        /// ones appear as not run). It reads the cells and writes only the report files, so it
        /// is safe while another run of the same checkout trains into the same directory —
        /// e.g. to look at a `paper` run that takes days; while such a run holds the
        /// directory, the report goes to `<out>/<profile>/partial-report/` (the run writes
        /// `report.md` when it ends). With no run there it holds the directory's lock while it
        /// writes (a run started in those seconds is refused and can be started again).
        #[arg(long)]
        report_only: bool,
    },
    /// Carry a long run across machines: copy its progress into a directory committed with
    /// the code (`save`), back into a results directory to resume it (`restore`), or show
    /// how far each cell is (`status`).
    ///
    /// Typical use, for a long run of this checkout's own code (e.g. the `paper` profile,
    /// days on 2 cores): on a new machine `cargo xtask archive restore --profile paper`, then
    /// `cargo xtask experiments --profile paper`; before the machine goes away stop (or
    /// pause) the run, `cargo xtask archive save --profile paper` and commit `runs/` (`save`
    /// and `status` take the run's own `--seeds`/`--only`, e.g. `--seeds 1` for a one-seed
    /// run). The archived `paper` run in `runs/paper/` is pinned at another revision: use
    /// that revision's xtask, as runs/README.md says. Neither command replaces anything with
    /// something behind it (training is deterministic on one CPU type, so a later epoch is
    /// further along; records of another training of a cell are not mixed in).
    Archive {
        #[command(subcommand)]
        action: ArchiveCmd,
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
        /// Where the run's cells go (relative to the current directory; default
        /// `target/regress` of the workspace).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The fixture file (relative to the current directory; default
        /// `fixtures/regression/metrics.json` of the workspace).
        #[arg(long)]
        fixture: Option<PathBuf>,
        /// Cells trained at the same time (default: one per core, at most 8, no more than memory
        /// holds at ≈ 2 GiB per cell; same results).
        #[arg(long)]
        jobs: Option<NonZeroUsize>,
    },
}

/// Which run an archive command reads (the options `experiments` ran it with).
#[derive(Debug, clap::Args)]
struct RunSel {
    /// The profile of the run (as for `experiments`).
    #[arg(long, default_value = "paper")]
    profile: String,
    /// Seeds of the run (as for `experiments`; default: the profile's).
    #[arg(long)]
    seeds: Option<usize>,
    /// Experiments of the run (as for `experiments`; default: all).
    #[arg(long, num_args = 1..)]
    only: Vec<String>,
    /// The run's results root (OUT/PROFILE/).
    #[arg(long, default_value = "results")]
    out: PathBuf,
}

#[derive(Debug, Subcommand)]
enum ArchiveCmd {
    /// Copy into --archive the records of every finished cell and the training checkpoint of
    /// every unfinished one, list archived cells the current code or profile supersede
    /// (--prune removes those whose replacement the archive holds finished), and write the
    /// manifest (archive.json) and the partial report there.
    ///
    /// Reads the run like `experiments --report-only` (the data must be in --out); safe while
    /// the run trains (checkpoints are written atomically), but stop or pause it first to
    /// carry its latest epoch. Refuses to run from a checkout with uncommitted changes to the
    /// keyed code (no commit could reproduce such cells' keys).
    Save {
        #[command(flatten)]
        run: RunSel,
        /// The archive root (ARCHIVE/PROFILE/), committed with the code.
        #[arg(long, default_value = "runs")]
        archive: PathBuf,
        /// Remove archived cells superseded by the current plan (same model and seed, another
        /// key: changed code or profile) whose replacement the archive holds finished. Without
        /// it, and while the replacement is unfinished, they are listed and kept.
        #[arg(long)]
        prune: bool,
        /// Carry finished cells only and leave the archive's unfinished ones as they are (no
        /// checkpoints: for a commit in the middle of a run, which should not add megabytes
        /// to the history).
        #[arg(long)]
        no_checkpoints: bool,
        /// Save even though the archive's manifest records other keyed code (`cargo xtask
        /// code-versions`): this checkout takes the archive over. Without it such a save is
        /// refused, since its cells would be keyed differently from the archive's (and
        /// `--prune` would delete the archive's).
        #[arg(long)]
        new_code: bool,
    },
    /// Show where every planned cell of a run stands, locally and in the archive: finished,
    /// training (epochs done, best epoch and its validation loss, epochs since, age of the
    /// checkpoint) or not started. Reads only.
    Status {
        #[command(flatten)]
        run: RunSel,
        /// The archive root (ARCHIVE/PROFILE/).
        #[arg(long, default_value = "runs")]
        archive: PathBuf,
    },
    /// Copy every archived cell into --out where the archive is further along than what is
    /// there (nothing is replaced by something behind it).
    Restore {
        /// The profile of the run.
        #[arg(long, default_value = "paper")]
        profile: String,
        /// The run's results root (OUT/PROFILE/).
        #[arg(long, default_value = "results")]
        out: PathBuf,
        /// The archive root (ARCHIVE/PROFILE/).
        #[arg(long, default_value = "runs")]
        archive: PathBuf,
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

/// `p` with its longest existing ancestor canonicalised (links and `..` resolved), the rest
/// appended as given.
fn canonical(p: &Path) -> PathBuf {
    for base in p.ancestors() {
        if let Ok(c) = base.canonicalize() {
            let rest = p.strip_prefix(base).unwrap_or(Path::new(""));
            return c.join(rest);
        }
    }
    p.to_path_buf()
}

/// Refuses an archive that is, contains or lies inside the run's directory: `save` would
/// remove the run's own `model/` directories (and, with `--prune`, its cells of other keys),
/// and write its report into the running run.
fn distinct_dirs(archive: &Path, run: &Path) -> anyhow::Result<()> {
    let (a, r) = (canonical(archive), canonical(run));
    if a.starts_with(&r) || r.starts_with(&a) {
        bail!(
            "--archive {} and the run {} overlap: expected separate directories (the archive \
             is normally runs/ of the repository, the run --out)",
            archive.display(),
            run.display()
        );
    }
    Ok(())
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

/// `HEAD` plus a note if the working tree has changes (outside `runs/`, the archive of long
/// runs, which `cargo xtask archive save` itself is about to change).
fn revision(root: &Path) -> String {
    match git(root, &["rev-parse", "HEAD"]) {
        Some(rev) => {
            let dirty = git(
                root,
                &["status", "--porcelain", "--", ".", ":(exclude)runs"],
            )
            .is_some_and(|s| !s.is_empty());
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
/// and docs cannot change a result), and modules no cell runs are left out: in smg-experiments
/// those that only present results (report, figures, the regression comparison), schedule
/// cells onto threads, or serve the CLI's single models (`standalone`); in smg-gnn the
/// `smg bench` step timer and the `smg check springs` benchmark — so editing them does not
/// retrain every cell. (A cell that came to call one of them would have to take it off this
/// list.) `build` covers the
/// code-generation flags and the `Cargo.lock` entries the keyed crates depend on
/// ([`build_version`]).
fn code_versions(root: &Path) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let unkeyed = [
        "crates/experiments/src/report.rs",
        "crates/experiments/src/figures.rs",
        "crates/experiments/src/regress.rs",
        "crates/experiments/src/schedule.rs",
        "crates/experiments/src/standalone.rs",
        "crates/gnn/src/bench.rs",
        "crates/gnn/src/springs.rs",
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
        out.insert(c.to_string(), version_of(root, &paths, &unkeyed));
    }
    let keyed: Vec<String> = out.keys().map(|c| format!("smg-{c}")).collect();
    out.insert("build".into(), build_version(root, &keyed));
    out
}

/// The build's part of the key: the code-generation flags (`.cargo/config.toml`), the root
/// `Cargo.toml` (workspace dependency versions and features, profiles), the `Cargo.lock`
/// entries of the keyed crates and of everything they depend on — not the tools' entries, so
/// a dependency added to this xtask or the `smg` CLI retrains nothing — and the tools'
/// manifests' feature settings ([`manifest_features`]; cargo unifies features across the
/// build, so a feature a tool turns on can change how a keyed crate's dependency is
/// compiled). All as committed at `HEAD`, plus a `+dirty-…` hash when the working tree
/// differs; and `rustc -vV` of the compiler that built this binary and the code-generation
/// settings cargo built it with (recorded by `build.rs`), which are no file of the checkout.
/// The target features this binary was compiled with, as `cfg!` sees them: this code is
/// recompiled whenever the flags change, so unlike the build script's record (which cargo
/// need not rerun, e.g. for a `--target` build's flags) it cannot be stale.
fn compiled_target_features() -> String {
    let features = [
        ("sse4.2", cfg!(target_feature = "sse4.2")),
        ("avx", cfg!(target_feature = "avx")),
        ("avx2", cfg!(target_feature = "avx2")),
        ("fma", cfg!(target_feature = "fma")),
        ("bmi2", cfg!(target_feature = "bmi2")),
        ("f16c", cfg!(target_feature = "f16c")),
        ("avx512f", cfg!(target_feature = "avx512f")),
        ("avx512bw", cfg!(target_feature = "avx512bw")),
        ("avx512vl", cfg!(target_feature = "avx512vl")),
        ("neon", cfg!(target_feature = "neon")),
    ];
    let on: Vec<&str> = features
        .iter()
        .filter(|(_, on)| *on)
        .map(|(f, _)| *f)
        .collect();
    format!("{} {}", std::env::consts::ARCH, on.join(","))
}

/// The settings of a (tool's) manifest that select features: its `[features]` table and every
/// dependency's `features`, `default-features` and `optional`, one sorted line each — parsed,
/// so a `features = [` list over several lines counts whole (a line filter saw only its first
/// line). A manifest that does not parse counts whole.
fn manifest_features(text: &str) -> String {
    let Ok(doc) = text.parse::<toml::Table>() else {
        return format!("unparsed\n{text}");
    };
    let mut lines = Vec::new();
    if let Some(f) = doc.get("features") {
        lines.push(format!("[features] {f}"));
    }
    let mut sections: Vec<(String, &toml::Table)> = Vec::new();
    for kind in ["dependencies", "dev-dependencies", "build-dependencies"] {
        if let Some(t) = doc.get(kind).and_then(toml::Value::as_table) {
            sections.push((kind.to_string(), t));
        }
    }
    if let Some(targets) = doc.get("target").and_then(toml::Value::as_table) {
        for (cfg, t) in targets {
            for kind in ["dependencies", "dev-dependencies", "build-dependencies"] {
                if let Some(d) = t.get(kind).and_then(toml::Value::as_table) {
                    sections.push((format!("target.{cfg}.{kind}"), d));
                }
            }
        }
    }
    for (section, deps) in sections {
        for (name, spec) in deps {
            let Some(spec) = spec.as_table() else {
                continue;
            };
            for key in ["features", "default-features", "optional"] {
                if let Some(v) = spec.get(key) {
                    lines.push(format!("{section}.{name}.{key} = {v}"));
                }
            }
        }
    }
    lines.sort();
    lines.join("\n")
}

fn build_version(root: &Path, keyed: &[String]) -> String {
    let tools: Vec<String> = std::fs::read_dir(root.join("crates"))
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|c| !keyed.contains(&format!("smg-{c}")))
                .map(|c| format!("crates/{c}/Cargo.toml"))
                .collect()
        })
        .unwrap_or_default();
    let inputs = |rev: Option<&str>| -> Option<String> {
        let read = |path: &str| -> Option<String> {
            match rev {
                Some(r) => git(root, &["show", &format!("{r}:{path}")]),
                None => std::fs::read_to_string(root.join(path))
                    .ok()
                    .map(|t| t.trim().to_string()),
            }
        };
        let mut text = String::new();
        for path in [".cargo/config.toml", "Cargo.toml"] {
            text.push_str(&format!("== {path}\n{}\n", read(path).unwrap_or_default()));
        }
        let lock = read("Cargo.lock")?;
        text.push_str(&format!("== Cargo.lock\n{}\n", lock_closure(&lock, keyed)));
        let mut manifests = tools.clone();
        manifests.push("xtask/Cargo.toml".into());
        manifests.sort();
        for path in manifests {
            let features = manifest_features(&read(&path).unwrap_or_default());
            text.push_str(&format!("== {path} features\n{features}\n"));
        }
        Some(text)
    };
    // The compiler that built this binary, in which the cells train (build.rs): another rustc
    // (or LLVM) may generate other floating-point code.
    let with_compiler = |t: String| {
        format!(
            "{t}== rustc -vV\n{}\n== codegen\n{}\n== compiled target features\n{}\n",
            env!("SMG_RUSTC_VV"),
            env!("SMG_CODEGEN"),
            compiled_target_features()
        )
    };
    let committed = inputs(Some("HEAD")).map(with_compiler);
    let now = with_compiler(inputs(None).unwrap_or_default());
    let mut v = match &committed {
        Some(c) => format!("{:016x}", smg_data_fnv(c.as_bytes())),
        None => "untracked".into(),
    };
    if committed.as_deref() != Some(now.as_str()) {
        v.push_str(&format!("+dirty-{:016x}", smg_data_fnv(now.as_bytes())));
    }
    v
}

/// The `[[package]]` blocks of `lock` reachable from the packages named `roots` through
/// their `dependencies` (entries `name` or `name version`), sorted and joined.
fn lock_closure(lock: &str, roots: &[String]) -> String {
    // (name, version, block text, dependency entries) of every package.
    let mut pkgs: Vec<(String, String, String, Vec<String>)> = Vec::new();
    for block in lock.split("[[package]]").skip(1) {
        let field = |key: &str| {
            block
                .lines()
                .find_map(|l| l.strip_prefix(&format!("{key} = \"")))
                .and_then(|r| r.strip_suffix('"'))
                .unwrap_or_default()
                .to_string()
        };
        let deps: Vec<String> = block
            .split_once("dependencies = [")
            .map(|(_, rest)| {
                rest.split(']')
                    .next()
                    .unwrap_or_default()
                    .split(',')
                    .map(|d| d.trim().trim_matches('"').to_string())
                    .filter(|d| !d.is_empty())
                    .collect()
            })
            .unwrap_or_default();
        pkgs.push((
            field("name"),
            field("version"),
            block.trim().to_string(),
            deps,
        ));
    }
    let mut seen: BTreeSet<usize> = BTreeSet::new();
    let mut todo: Vec<String> = roots.to_vec();
    // An entry is `name`, `name version` or `name version (source)`; one that matches no
    // package (a renamed root, say) is part of the result, so it cannot go unnoticed.
    let mut unmatched: BTreeSet<String> = BTreeSet::new();
    while let Some(dep) = todo.pop() {
        let mut parts = dep.split_whitespace();
        let name = parts.next().unwrap_or_default();
        let version = parts.next();
        let mut found = false;
        for (i, p) in pkgs.iter().enumerate() {
            if p.0 == name && version.is_none_or(|v| v == p.1) {
                found = true;
                if seen.insert(i) {
                    todo.extend(p.3.iter().cloned());
                }
            }
        }
        if !found {
            unmatched.insert(dep);
        }
    }
    let mut blocks: Vec<&str> = seen.iter().map(|&i| pkgs[i].2.as_str()).collect();
    blocks.sort_unstable();
    let mut out = blocks.join("\n");
    for u in unmatched {
        out.push_str(&format!("\nunmatched dependency {u}"));
    }
    out
}

/// Hash of the committed blobs under `paths` (minus `exclude`), with `+dirty-…` for
/// uncommitted or untracked changes there. Outside a git checkout (a source archive, no `git`
/// on `PATH`, no commit yet) it is [`files_version`], a hash of the files themselves, so that
/// an edit there still changes the key (a constant had let edited code reuse finished cells).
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
        return files_version(root, paths, exclude);
    };
    let listing: String = listing
        .lines()
        .filter(|l| !l.split('\t').nth(1).is_some_and(|f| exclude.contains(&f)))
        .flat_map(|l| [l, "\n"])
        .collect();
    let mut v = format!("{:016x}", smg_data_fnv(listing.as_bytes()));
    // Either failing (a git that lists the tree but cannot diff it) is no evidence of a
    // clean tree: the files' own hash then keys the code (edited code took the committed key
    // and reused the committed code's cells).
    let (Some(diff), Some(untracked)) = (
        git(root, &with(&["diff", "HEAD"], &spec)),
        git(
            root,
            &with(&["ls-files", "--others", "--exclude-standard"], &spec),
        ),
    ) else {
        return files_version(root, paths, exclude);
    };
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

/// `files-<hash>` of every file under `paths` (files or directories, relative to `root`) minus
/// `exclude`: their relative paths (with `/`) and contents in path order. Hidden files and
/// editor leftovers (`.*`, `*~`, `*.swp`, `*.orig`, `*.bak`), which git would not track
/// either, are left out, so an open editor or a copy made on another system keeps the key; a
/// symbolic link counts by its target's path, never followed (no cycles). A file that cannot
/// be read counts by its path and the error, so it changes the key rather than dropping out.
fn files_version(root: &Path, paths: &[&str], exclude: &[&str]) -> String {
    fn ignored(name: &str) -> bool {
        name.starts_with('.')
            || name.ends_with('~')
            || [".swp", ".orig", ".bak"].iter().any(|e| name.ends_with(e))
    }
    fn walk(root: &Path, rel: String, out: &mut Vec<String>) {
        let full = root.join(&rel);
        let Ok(meta) = std::fs::symlink_metadata(&full) else {
            return;
        };
        if meta.file_type().is_symlink() {
            let target = std::fs::read_link(&full).unwrap_or_default();
            out.push(format!("{rel} -> {}", target.to_string_lossy()));
        } else if meta.is_dir() {
            let mut names: Vec<String> = std::fs::read_dir(&full)
                .map(|d| {
                    d.filter_map(|e| e.ok())
                        .map(|e| e.file_name().to_string_lossy().into_owned())
                        .collect()
                })
                .unwrap_or_default();
            names.retain(|n| !ignored(n));
            names.sort();
            for n in names {
                walk(root, format!("{rel}/{n}"), out);
            }
        } else {
            out.push(rel);
        }
    }
    let mut files = Vec::new();
    for p in paths {
        walk(root, p.trim_end_matches('/').to_string(), &mut files);
    }
    files.retain(|f| !exclude.contains(&f.as_str()));
    files.sort();
    files.dedup();
    let mut bytes = Vec::new();
    for f in &files {
        bytes.extend(f.as_bytes());
        bytes.push(0);
        if f.contains(" -> ") {
            continue; // a link: its target's path is the entry
        }
        match std::fs::read(root.join(f)) {
            Ok(b) => {
                bytes.extend((b.len() as u64).to_le_bytes());
                bytes.extend(b);
            }
            Err(e) => bytes.extend(format!("unreadable: {e}").as_bytes()),
        }
        bytes.push(0);
    }
    format!("files-{:016x}", smg_data_fnv(&bytes))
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
    outln!("profile {} ({})", profile.name, path.display());
    outln!("{}", profile.to_toml().context("printing the profile")?);
    outln!("git revision: {}", opts.revision);
    let t0 = Instant::now();
    // the report is written under the run's directory lock
    let (res, report) = runner::run_and_report(profile, opts).context("running the experiments")?;
    let w = &res.work;
    outln!(
        "finished in {:.1} s: {} trained, {} loaded, {} evaluations computed, {} reused, {} cells not run, {} failed",
        t0.elapsed().as_secs_f64(),
        w.trained,
        w.loaded,
        w.evaluated,
        w.reused,
        w.not_run,
        w.failed
    );
    outln!("report: {}", report.display());
    if report
        .parent()
        .and_then(Path::file_name)
        .is_some_and(|d| d == runner::PARTIAL_REPORT_DIR)
    {
        outln!(
            "note: a run holds {} (it writes report.md there when it ends), so this partial \
             report went to {}/",
            opts.out.join(&profile.name).display(),
            runner::PARTIAL_REPORT_DIR
        );
    }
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
        } => regress_cmd(&profile, bless, out.as_deref(), fixture.as_deref(), jobs),
        Cmd::Archive { action } => archive_cmd(action),
        Cmd::CodeVersions => (|| {
            for (k, v) in code_versions(&workspace_root()) {
                outln!("{k:12} {v}");
            }
            Ok(())
        })(),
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

fn print_summary(s: &archive::Summary) -> anyhow::Result<()> {
    for l in &s.copied {
        outln!("copied   {l}");
    }
    for l in &s.kept {
        outln!("kept     {l}");
    }
    for r in &s.superseded {
        if s.pruned {
            outln!(
                "removed  {} (superseded: same model and seed, another key)",
                r.display()
            );
        } else {
            outln!(
                "left     {} (superseded: same model and seed, another key; --prune removes it)",
                r.display()
            );
        }
    }
    for r in &s.superseded_kept {
        outln!(
            "left     {} (superseded, but its replacement is not archived finished yet; a \
             later save --prune removes it)",
            r.display()
        );
    }
    for r in &s.unplanned {
        outln!("left     {} (not in this plan)", r.display());
    }
    for e in &s.errors {
        outln!("FAILED   {e}");
    }
    Ok(())
}

fn archive_cmd(action: ArchiveCmd) -> anyhow::Result<()> {
    let root = workspace_root();
    let cwd = std::env::current_dir().context("reading the current directory")?;
    match action {
        ArchiveCmd::Save {
            run: sel,
            archive,
            prune,
            no_checkpoints,
            new_code,
        } => {
            let (p, _) = load_profile(&root, &sel.profile)?;
            let code = code_versions(&root);
            let dirty: Vec<&str> = code
                .iter()
                .filter(|(_, v)| v.contains("+dirty"))
                .map(|(k, _)| k.as_str())
                .collect();
            if !dirty.is_empty() {
                bail!(
                    "uncommitted changes to the code of {} (see `cargo xtask code-versions`): \
                     commit them first, or the archived cells' keys match no commit",
                    dirty.join(", ")
                );
            }
            if !new_code {
                let to = resolve(&cwd, &archive).join(&p.name);
                let known = |rev: &str| {
                    git(&root, &["cat-file", "-e", &format!("{rev}^{{commit}}")]).is_some()
                };
                check_archive_code(&to.join(archive::MANIFEST), &code, known)?;
            }
            let (res, cells, run) = plan(&p, &root, &cwd, &sel, code)?;
            let to = resolve(&cwd, &archive).join(&res.profile.name);
            distinct_dirs(&to, &run)?;
            // Under --only a cell can be finished with fewer evaluations than the profile needs.
            let partial = !sel.only.is_empty();
            let s = archive::save(&cells, &run, &to, prune, !no_checkpoints, partial)?;
            print_summary(&s)?;
            let report = report::write(&res, &to).context("writing the report into the archive")?;
            let manifest = serde_json::json!({
                "profile": res.profile.name,
                "seeds": res.profile.seeds,
                "revision": res.revision,
                "code": res.code,
                "data_key": res.data_key,
                "cells": s.archived.iter().map(|(label, dir, at)| serde_json::json!({
                    "cell": label,
                    "dir": dir.display().to_string(),
                    "archived": at,
                })).collect::<Vec<_>>(),
            });
            let path = to.join(archive::MANIFEST);
            smg_experiments::store::write_json(&path, &manifest)
                .with_context(|| format!("writing {}", path.display()))?;
            let finished = s.archived.iter().filter(|a| a.2 == "finished").count();
            outln!(
                "archive {}: {finished} of {} cells finished; report {}",
                to.display(),
                s.archived.len(),
                report.display()
            );
            if !s.errors.is_empty() {
                bail!("{} cell(s) could not be archived (above)", s.errors.len());
            }
            Ok(())
        }
        ArchiveCmd::Status { run: sel, archive } => {
            let (p, _) = load_profile(&root, &sel.profile)?;
            let code = code_versions(&root);
            if code.values().any(|v| v.contains("+dirty")) {
                eprintln!(
                    "note: uncommitted changes to keyed code: the keys below are this working \
                     tree's, which no run of a commit has (see `cargo xtask code-versions`)"
                );
            }
            let (res, cells, run) = plan(&p, &root, &cwd, &sel, code)?;
            let arch = resolve(&cwd, &archive).join(&res.profile.name);
            let now = std::time::SystemTime::now();
            let mut finished = 0;
            for c in &cells {
                let here = archive::describe(&run.join(&c.rel), now, Some(c.state), c.patience)
                    .unwrap_or_else(|e| format!("unreadable: {e:#}"));
                let there = archive::describe(&arch.join(&c.rel), now, None, c.patience)
                    .unwrap_or_else(|e| format!("unreadable: {e:#}"));
                finished += usize::from(c.state == archive::State::Finished);
                outln!("{}\n    run:     {here}\n    archive: {there}", c.label);
            }
            outln!(
                "{}: {finished} of {} cells finished (run {}, archive {})",
                res.profile.name,
                cells.len(),
                run.display(),
                arch.display()
            );
            // Archived cells under other keys: why the archive may look empty.
            let (superseded, unplanned) = archive::other_keys(&cells, &arch)?;
            if !superseded.is_empty() || !unplanned.is_empty() {
                outln!(
                    "the archive also holds {} cell(s) of these models and seeds under other keys \
                     (other code versions or profile settings; `archive save --prune` removes \
                     each once its replacement is archived finished) and {} outside this plan",
                    superseded.len(),
                    unplanned.len()
                );
            }
            let manifest = match read_manifest(&arch.join(archive::MANIFEST)) {
                Ok(m) => m,
                Err(e) => {
                    outln!("{e:#}");
                    None
                }
            };
            if let Some(m) = manifest {
                let differ = differing_code(&m, &res.code);
                if !differ.is_empty() {
                    outln!(
                        "the archive was saved at revision {} with other versions of: {} \
                         (`cargo xtask code-versions`): its cells are another run's, which \
                         this checkout neither continues nor may save over without \
                         --new-code (runs/README.md says how to run and save it pinned)",
                        m["revision"].as_str().unwrap_or("?"),
                        differ.join(", ")
                    );
                }
            }
            Ok(())
        }
        ArchiveCmd::Restore {
            profile,
            out,
            archive,
        } => {
            let (p, _) = load_profile(&root, &profile)?;
            let from = resolve(&cwd, &archive).join(&p.name);
            let to = resolve(&cwd, &out).join(&p.name);
            distinct_dirs(&from, &to)?;
            let s = archive::restore(&from, &to)?;
            print_summary(&s)?;
            outln!(
                "restored {} cell(s) into {} ({} kept as they were)",
                s.copied.len(),
                to.display(),
                s.kept.len()
            );
            // Restoring copies whatever the code; only an xtask of the archive's code finds
            // the cells under their keys (any other one would silently train them all again).
            if let Some(note) = restore_note(&from.join(archive::MANIFEST), &code_versions(&root)) {
                eprintln!("note: {note}");
            }
            if !s.errors.is_empty() {
                bail!("{} cell(s) could not be restored (above)", s.errors.len());
            }
            Ok(())
        }
    }
}

/// What to say after restoring an archive whose manifest (`path`) records keyed code other than
/// `code`: this checkout's xtask keys those cells differently, so it would train them all
/// again (`None` if the versions agree, or there is no readable manifest).
fn restore_note(path: &Path, code: &BTreeMap<String, String>) -> Option<String> {
    let m = read_manifest(path).ok().flatten()?;
    let differ = differing_code(&m, code);
    if differ.is_empty() {
        return None;
    }
    let rev = m["revision"]
        .as_str()
        .filter(|r| !r.is_empty())
        .unwrap_or("(none recorded)");
    Some(format!(
        "the archive was saved at revision {rev} with other keyed code than this checkout's \
         ({}; `cargo xtask code-versions`): an xtask of this checkout keys its cells \
         differently and would train every one of them again. Carry the run on with the xtask \
         of that revision (runs/README.md has the commands).",
        differ.join(", ")
    ))
}

/// Refuses to save into an archive whose manifest (`path`) records keyed code other than
/// `code`: the archive belongs to a run pinned at another revision (see `runs/README.md`), whose
/// cells this checkout would key differently. No manifest (a new archive) passes.
///
/// `known(rev)` says whether `rev` is a commit of this repository: only then does the message
/// spell out how to build that revision's xtask.
fn check_archive_code(
    path: &Path,
    code: &BTreeMap<String, String>,
    known: impl Fn(&str) -> bool,
) -> anyhow::Result<()> {
    let Some(m) = read_manifest(path).context(
        "comparing the archive's code versions with this checkout's (--new-code saves without \
         comparing and rewrites the manifest)",
    )?
    else {
        return Ok(());
    };
    let differ = differing_code(&m, code);
    if differ.is_empty() {
        return Ok(());
    }
    let rev = m["revision"].as_str().filter(|r| !r.is_empty());
    let what = if differ == ["build"] {
        "only the build key differs (compiler, Cargo.lock or code-generation flags), but that \
         changes every cell's key too"
            .to_string()
    } else {
        format!("other versions of: {}", differ.join(", "))
    };
    let how = match rev {
        Some(r) if known(r) => {
            let short: String = r.chars().take(12).collect();
            format!(
                "Save it with that revision's xtask: `git worktree add ../pinned {short} && cd \
                 ../pinned && CARGO_TARGET_DIR=../pinned-target cargo build --release -p xtask`, \
                 then `../pinned-target/release/xtask archive save --archive <this archive root> \
                 …` (runs/README.md)"
            )
        }
        Some(_) => "That revision is not a commit of this repository: save it with the xtask of a \
                    revision whose `cargo xtask code-versions` equal the manifest's (runs/README.md \
                    names the run's pinned revision and the commands)"
            .to_string(),
        None => "Save it with the xtask of a revision whose `cargo xtask code-versions` equal the \
                 manifest's (runs/README.md)"
            .to_string(),
    };
    bail!(
        "{}: the archive was saved at revision {} with keyed code other than this checkout's \
         ({what}; `cargo xtask code-versions`), so this checkout would archive its cells under \
         other keys. {how}; or pass --new-code to take the archive over for this code",
        path.display(),
        rev.unwrap_or("(none recorded)")
    )
}

/// The fixture of `regress`, read before the run (a bad one was found only after the
/// training): compared against, or, when blessing, the tolerances to keep (`None`: no file
/// yet). Blessing writes over a fixture or nothing: any other file is refused, not replaced (it
/// silently took default tolerances and overwrote whatever was there).
fn read_fixture(path: &Path, bless: bool) -> anyhow::Result<Option<Fixture>> {
    match Fixture::load(path) {
        Ok(f) => Ok(Some(f)),
        Err(_) if bless && !path.exists() => Ok(None),
        Err(e) => Err(anyhow::Error::from(e).context(if bless {
            format!(
                "--bless rewrites a regression fixture, and {} is not one (choose a new file, \
                 or fix or delete this one)",
                path.display()
            )
        } else {
            format!(
                "reading the fixture {} (create it with `cargo xtask regress --bless`)",
                path.display()
            )
        })),
    }
}

/// Reads an archive's manifest: `None` if there is none, an error naming the file if it is not
/// what `archive save` writes (a JSON object with the code versions under `code`).
fn read_manifest(path: &Path) -> anyhow::Result<Option<serde_json::Value>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => {
            return Err(e)
                .with_context(|| format!("reading the archive's manifest {}", path.display()));
        }
    };
    let not_one = || {
        format!(
            "{}: not a manifest written by `archive save`",
            path.display()
        )
    };
    let m: serde_json::Value = serde_json::from_str(&text).with_context(not_one)?;
    if !m.get("code").is_some_and(serde_json::Value::is_object) {
        bail!(
            "{} (expected a JSON object with the code versions under `code`)",
            not_one()
        );
    }
    Ok(Some(m))
}

/// The keyed parts of `code` whose version the manifest `m` records differently (or not at all).
fn differing_code(m: &serde_json::Value, code: &BTreeMap<String, String>) -> Vec<String> {
    code.iter()
        .filter(|(k, v)| m["code"][k.as_str()].as_str() != Some(v.as_str()))
        .map(|(k, _)| k.clone())
        .collect()
}

/// The plan of a run as `--report-only` reads it: its results, its keyed cells and the run's
/// profile root (`<out>/<profile>/`).
fn plan(
    p: &Profile,
    root: &Path,
    cwd: &Path,
    sel: &RunSel,
    code: BTreeMap<String, String>,
) -> anyhow::Result<(runner::RunResults, Vec<archive::PlannedCell>, PathBuf)> {
    let opts = RunOptions {
        out: resolve(cwd, &sel.out),
        seeds: sel.seeds,
        only: parse_only(&sel.only)?,
        revision: revision(root),
        code,
        progress: false,
        jobs: None,
        report_only: true,
    };
    let res = runner::run(p, &opts).context("reading the run (as --report-only)")?;
    let cells: Vec<archive::PlannedCell> = res
        .cells
        .iter()
        .filter(|c| !c.key.is_empty())
        .map(|c| archive::PlannedCell {
            label: format!("{} seed {}", c.spec.label(), c.seed_index),
            rel: runner::cell_dir(Path::new(""), &c.spec, c.seed_index, &c.key),
            patience: if c.spec.kind.is_trained() {
                c.spec
                    .patience
                    .or_else(|| p.family(c.spec.kind).ok().and_then(|f| f.patience))
            } else {
                None
            },
            state: if c.status == runner::CellStatus::Done {
                archive::State::Finished
            } else {
                archive::State::Unfinished
            },
        })
        .collect();
    let run = opts.out.join(&res.profile.name);
    Ok((res, cells, run))
}

fn parse_only(only: &[String]) -> anyhow::Result<Vec<Experiment>> {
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
    Ok(selected)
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
    let selected = parse_only(only)?;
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
    out: Option<&Path>,
    fixture: Option<&Path>,
    jobs: Option<NonZeroUsize>,
) -> anyhow::Result<()> {
    let root = workspace_root();
    let (p, path) = load_profile(&root, profile)?;
    // Given paths are the caller's (as for `experiments`); the defaults are the workspace's.
    let cwd = std::env::current_dir().context("reading the current directory")?;
    let out = out.map_or_else(|| root.join("target/regress"), |o| resolve(&cwd, o));
    let fixture_path = fixture.map_or_else(
        || root.join("fixtures/regression/metrics.json"),
        |f| resolve(&cwd, f),
    );
    let existing = read_fixture(&fixture_path, bless)?;
    // Checked before the run too (a `--profile quick` against the tiny fixture trained for
    // twenty minutes before it failed on this).
    if let Some(f) = &existing
        && !bless
        && f.profile != p.name
    {
        bail!(
            "{}: blessed with profile `{}`, this run would use `{}` (choose its fixture with \
             --fixture, or bless one)",
            fixture_path.display(),
            f.profile,
            p.name
        );
    }
    let opts = RunOptions {
        out,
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
        outln!("{kind} {tag}: {} — {}", c.claim, c.detail);
        if c.asserted && c.status == ClaimStatus::Fail {
            failed_claims.push(format!("{} ({})", c.claim, c.detail));
        }
    }
    if bless {
        let tolerances = existing.map_or_else(Tolerances::default, |f| f.tolerances);
        let f = Fixture {
            profile: res.profile.name.clone(),
            revision: res.revision.clone(),
            tolerances,
            metrics,
        };
        f.save(&fixture_path)
            .with_context(|| format!("writing {}", fixture_path.display()))?;
        outln!(
            "blessed {} metrics into {}",
            f.metrics.len(),
            fixture_path.display()
        );
    } else {
        let f = existing.context("the fixture was read before the run")?;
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
        outln!(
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

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("smg-xtask-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn saving_over_an_archive_of_other_keyed_code_is_refused() {
        let d = temp_dir("manifest");
        let path = d.join("archive.json");
        let code: BTreeMap<String, String> = [("gnn", "aaaa"), ("nn", "bbbb"), ("build", "cccc")]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        // No manifest yet: a new archive.
        let known = |r: &str| r.starts_with("0123");
        check_archive_code(&path, &code, known).unwrap();
        let write = |gnn: &str, build: &str| {
            let m = serde_json::json!({
                "revision": "0123456789abcdef0123",
                "code": {"gnn": gnn, "nn": "bbbb", "build": build},
            });
            std::fs::write(&path, m.to_string()).unwrap();
        };
        write("aaaa", "cccc");
        check_archive_code(&path, &code, known).unwrap();
        write("ffff", "cccc");
        let e = format!("{:#}", check_archive_code(&path, &code, known).unwrap_err());
        assert!(e.contains("other versions of: gnn"), "{e}");
        assert!(e.contains("0123456789abcdef0123"), "{e}");
        assert!(e.contains("git worktree add ../pinned 0123456789ab"), "{e}");
        assert!(e.contains("--new-code"), "{e}");
        // A revision this repository does not have: no command that would fail.
        let e = format!(
            "{:#}",
            check_archive_code(&path, &code, |_| false).unwrap_err()
        );
        assert!(e.contains("not a commit of this repository"), "{e}");
        assert!(!e.contains("git worktree add"), "{e}");
        write("aaaa", "dddd");
        let e = format!("{:#}", check_archive_code(&path, &code, known).unwrap_err());
        assert!(e.contains("only the build key differs"), "{e}");
        // Neither JSON nor a JSON object with the code versions ([] was reported as an archive
        // of other keyed code): named as what it is.
        for text in ["{ not json", "[]", r#"{"code": 3}"#] {
            std::fs::write(&path, text).unwrap();
            let e = format!("{:#}", check_archive_code(&path, &code, known).unwrap_err());
            assert!(
                e.contains("not a manifest written by `archive save`") && e.contains("--new-code"),
                "{text}: {e}"
            );
            assert!(!e.contains("other versions"), "{text}: {e}");
        }
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// A restore of an archive of other keyed code says that this checkout would retrain its
    /// cells (restoring copied them, and the run then started every one afresh, silently).
    #[test]
    fn restoring_an_archive_of_other_keyed_code_says_so() {
        let d = temp_dir("restore-note");
        let path = d.join("archive.json");
        let code: BTreeMap<String, String> = [("gnn", "aaaa"), ("build", "cccc")]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        assert_eq!(restore_note(&path, &code), None, "no manifest");
        let write = |gnn: &str| {
            let m = serde_json::json!({
                "revision": "0123456789abcdef0123",
                "code": {"gnn": gnn, "build": "cccc"},
            });
            std::fs::write(&path, m.to_string()).unwrap();
        };
        write("aaaa");
        assert_eq!(restore_note(&path, &code), None, "same code");
        write("ffff");
        let note = restore_note(&path, &code).unwrap();
        assert!(
            note.contains("0123456789abcdef0123")
                && note.contains("(gnn;")
                && note.contains("train every one of them again"),
            "{note}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn an_archive_overlapping_the_run_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let run = d.path().join("results/paper");
        std::fs::create_dir_all(&run).unwrap();
        let e = distinct_dirs(&run, &run).unwrap_err().to_string();
        assert!(e.contains("overlap"), "{e}");
        // Also through `..` and inside it, and the other way round.
        std::fs::create_dir_all(d.path().join("results/x")).unwrap();
        let dotted = d.path().join("results/x/../paper");
        assert!(distinct_dirs(&dotted, &run).is_err());
        assert!(distinct_dirs(&run.join("cells"), &run).is_err());
        assert!(distinct_dirs(&d.path().join("results"), &run).is_err());
        // Separate directories, existing or not, pass.
        assert!(distinct_dirs(&d.path().join("runs/paper"), &run).is_ok());
        assert!(distinct_dirs(&d.path().join("results/paper2"), &run).is_ok());
    }

    #[test]
    fn a_fixture_is_read_before_the_run_and_bless_replaces_only_a_fixture() {
        let d = temp_dir("fixture");
        let path = d.join("metrics.json");
        // none yet: a blessing creates it; a comparison needs it
        assert!(read_fixture(&path, true).unwrap().is_none());
        assert!(read_fixture(&path, false).is_err());
        // not a fixture (notes, or a misspelt tolerance): never overwritten by --bless
        std::fs::write(&path, "precious notes\n").unwrap();
        let e = format!("{:#}", read_fixture(&path, true).unwrap_err());
        assert!(e.contains("--bless rewrites a regression fixture"), "{e}");
        let f = Fixture {
            profile: "tiny".into(),
            revision: "r".into(),
            tolerances: Tolerances {
                trained_relative: 0.3,
                ..Tolerances::default()
            },
            metrics: BTreeMap::new(),
        };
        f.save(&path).unwrap();
        let kept = read_fixture(&path, true).unwrap().unwrap();
        assert_eq!(kept.tolerances.trained_relative, 0.3);
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, text.replace("0.3", "-0.1")).unwrap();
        let e = format!("{:#}", read_fixture(&path, false).unwrap_err());
        assert!(e.contains("tolerances.trained_relative"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn outside_git_the_code_version_follows_the_files() {
        let d = temp_dir("nogit");
        let src = d.join("crates/x/src");
        std::fs::create_dir_all(src.join("sub")).unwrap();
        std::fs::write(src.join("lib.rs"), "pub fn a() {}\n").unwrap();
        std::fs::write(src.join("sub/m.rs"), "pub fn b() {}\n").unwrap();
        std::fs::write(src.join("report.rs"), "// presentation only\n").unwrap();
        std::fs::write(d.join("crates/x/Cargo.toml"), "[package]\n").unwrap();
        let paths = ["crates/x/src", "crates/x/Cargo.toml"];
        let exclude = ["crates/x/src/report.rs"];
        let v = |d: &Path| files_version(d, &paths, &exclude);
        let base = v(&d);
        assert!(base.starts_with("files-"), "{base}");
        assert_eq!(v(&d), base, "deterministic");
        // Outside a git checkout version_of is this (it returned the constant `untracked`);
        // a temporary directory is normally none, unless TMPDIR lies inside one.
        if git(&d, &["rev-parse", "--git-dir"]).is_none() {
            assert_eq!(version_of(&d, &paths, &exclude), base);
        }
        // An edit of a keyed file, a new file, a renamed one and the manifest change it ...
        std::fs::write(src.join("sub/m.rs"), "pub fn b() { 1; }\n").unwrap();
        let edited = v(&d);
        assert_ne!(edited, base);
        std::fs::write(src.join("new.rs"), "").unwrap();
        let added = v(&d);
        assert_ne!(added, edited);
        std::fs::rename(src.join("new.rs"), src.join("renamed.rs")).unwrap();
        assert_ne!(v(&d), added);
        std::fs::remove_file(src.join("renamed.rs")).unwrap();
        assert_eq!(v(&d), edited);
        std::fs::write(d.join("crates/x/Cargo.toml"), "[package]\nname = \"x\"\n").unwrap();
        let manifest = v(&d);
        assert_ne!(manifest, edited);
        // ... an excluded module, an editor's swap file or backup and a hidden file do not.
        std::fs::write(src.join("report.rs"), "// another table layout\n").unwrap();
        for junk in [".lib.rs.swp", "lib.rs~", "m.rs.orig", ".DS_Store"] {
            std::fs::write(src.join(junk), "junk").unwrap();
        }
        assert_eq!(v(&d), manifest);
        // A symbolic link counts by its target, and a cycle is not walked.
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink("..", src.join("sub/up")).unwrap();
            let linked = v(&d);
            assert_ne!(linked, manifest);
            std::fs::remove_file(src.join("sub/up")).unwrap();
            assert_eq!(v(&d), manifest);
        }
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn the_build_key_knows_the_compiler_that_built_this_binary() {
        let vv = env!("SMG_RUSTC_VV");
        assert!(vv.starts_with("rustc ") && vv.contains("host: "), "{vv}");
        // And the code generation: this repository's x86-64-v3 rustflags enable AVX2 and FMA
        // (on x86-64; the flags reach the key whichever cargo config or RUSTFLAGS set them).
        let cg = env!("SMG_CODEGEN");
        assert!(
            cg.starts_with("rustflags [") && cg.contains("opt-level "),
            "{cg}"
        );
        if cfg!(all(target_arch = "x86_64", target_feature = "avx2")) {
            assert!(cg.contains("avx2") && cg.contains("fma"), "{cg}");
            assert!(compiled_target_features().contains("avx2"));
        }
    }

    const LOCK: &str = r#"version = 4

[[package]]
name = "faer"
version = "0.22.0"
dependencies = [
 "rand 0.9.2",
]

[[package]]
name = "rand"
version = "0.9.2"

[[package]]
name = "rand"
version = "0.10.5"

[[package]]
name = "smg-nn"
version = "0.1.0"
dependencies = [
 "faer",
]

[[package]]
name = "xtask"
version = "0.1.0"
dependencies = [
 "rand 0.10.5",
 "smg-nn",
]
"#;

    #[test]
    fn a_tools_feature_settings_count_whole_and_nothing_else_does() {
        let one = "[dependencies]\nfaer = { workspace = true, features = [\"std\"] }\nclap.workspace = true\n";
        let multi = "[dependencies]\nfaer = { workspace = true, features = [\n  \"std\",\n  \"rayon\",\n] }\nclap.workspace = true\n";
        let (a, b) = (manifest_features(one), manifest_features(multi));
        assert_ne!(a, b, "the second line of a features list counts");
        assert!(b.contains("rayon"), "{b}");
        // Other settings (a new dependency without features, a description) do not.
        let other = format!("[package]\ndescription = \"x\"\n{one}anyhow = \"1\"\n");
        assert_eq!(manifest_features(&other), a);
        // A [features] table, default-features and target dependencies count.
        let t = "[features]\nfast = [\"smg-gnn/x\"]\n[target.'cfg(unix)'.dependencies]\nlibc = { version = \"0.2\", default-features = false }\n";
        let f = manifest_features(t);
        assert!(
            f.contains("fast") && f.contains("default-features = false"),
            "{f}"
        );
        assert!(manifest_features("not [ toml").starts_with("unparsed"));
    }

    #[test]
    fn the_build_key_follows_the_keyed_crates_dependencies_only() {
        let roots = ["smg-nn".to_string()];
        let base = lock_closure(LOCK, &roots);
        assert!(base.contains("name = \"faer\"") && base.contains("\"0.9.2\""));
        assert!(!base.contains("0.10.5") && !base.contains("xtask"));
        // A dependency added to a tool leaves the key alone...
        let tool = LOCK.replace(" \"smg-nn\",\n]", " \"smg-nn\",\n \"serde_json\",\n]");
        assert_ne!(tool, LOCK);
        assert_eq!(lock_closure(&tool, &roots), base);
        // ... a changed version of something a keyed crate uses does not.
        let bumped = LOCK.replace("0.22.0", "0.22.1");
        assert_ne!(lock_closure(&bumped, &roots), base);
        // Source-qualified entries resolve; an entry that matches nothing is named.
        let qualified = LOCK.replace(
            " \"rand 0.9.2\",",
            " \"rand 0.9.2 (registry+https://github.com/rust-lang/crates.io-index)\",",
        );
        assert_ne!(qualified, LOCK);
        let q = lock_closure(&qualified, &roots);
        assert!(q.contains("name = \"rand\"\nversion = \"0.9.2\""), "{q}");
        assert!(!q.contains("unmatched") && !q.contains("0.10.5"), "{q}");
        let missing = lock_closure(LOCK, &["smg-gone".to_string()]);
        assert!(
            missing.contains("unmatched dependency smg-gone"),
            "{missing}"
        );
    }
}

//! The resumable runner: plans the (model, seed) cells of the selected experiments, trains
//! each model configuration once, evaluates it on the test sets the experiments need, and
//! stores everything under a key derived from the full configuration.
//!
//! ## Cell layout (under `<out>/<profile>/`)
//! ```text
//! data/<data-key>/{trainset,testset0..4}.smg, suite.json    generated once, reused
//! cells/<model-slug>/seed<k>-<train-key>/
//!     cell.json        the full configuration the key hashes (for humans)
//!     model/           the family's checkpoint files (training resumes from them)
//!     trained.json     written last after training: the cell is trained
//!     eval-<set>.json  metrics on one test set, keyed by the evaluation configuration
//! ```
//! A model configuration used by several experiments (e.g. unsupervised NRI-rnn with ps = 10
//! appears in four, or five when the profile gives the edge-type rows no overrides of their
//! own) is trained once. Records are written atomically and carry their key;
//! a record with another key (changed configuration) is ignored and recomputed, so an
//! interrupted run resumes exactly where it stopped and a changed configuration retrains.

use std::collections::{BTreeMap, BTreeSet};
use std::io::IsTerminal;
use std::num::NonZeroUsize;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, PoisonError};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};
use smg_data::{FrameRange, WindowSpec};

use crate::data::{SuiteData, TEST_SETS};
use crate::error::{ExpError, Result};
use crate::eval::{self, EvalMetrics};
use crate::experiments::{ALL_EXPERIMENTS, Experiment};
use crate::profile::{FamilySettings, Profile};
use crate::registry::{self, FitRequest, FitSummary, ModelSpec};
use crate::{schedule, store};

/// Version of the cell layout; part of every key.
pub const CELL_SCHEMA: u32 = 1;

/// How to run.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Results root; the run writes to `<out>/<profile name>/`.
    pub out: PathBuf,
    /// Seeds per cell (`None`: the profile's).
    pub seeds: Option<usize>,
    /// Run only these experiments (empty: all).
    pub only: Vec<Experiment>,
    /// Git revision of the code (stored in the report).
    pub revision: String,
    /// Versions of the code that produce data and models (e.g. git tree hashes per crate);
    /// part of every key, so changed code recomputes.
    pub code: BTreeMap<String, String>,
    /// Draw progress bars (only on a terminal).
    pub progress: bool,
    /// Cells trained at the same time, each on one thread (`None`: one per core, at most 8;
    /// see [`crate::schedule`]). Results do not depend on it, only the wall time and the
    /// order of the summary lines.
    pub jobs: Option<NonZeroUsize>,
    /// Train and evaluate nothing: collect the cells already finished under `out` (trained
    /// and evaluated on every test set they need) and report the rest as not run. Reads the
    /// cells only; safe while another process is training into the same directory
    /// ([`run_and_report`] then writes the report into [`PARTIAL_REPORT_DIR`]).
    pub report_only: bool,
}

/// What happened to a cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "kebab-case")]
pub enum CellStatus {
    /// Trained (or loaded) and evaluated.
    Done,
    /// Not run; the reason (e.g. the family is not in this build).
    NotRun {
        /// Why.
        reason: String,
    },
    /// Training or evaluation failed.
    Failed {
        /// The error.
        message: String,
    },
}

/// One (model, seed) cell and its results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    /// The model.
    pub spec: ModelSpec,
    /// Seed index `k` (0-based).
    pub seed_index: usize,
    /// Training seed.
    pub seed: u64,
    /// The training key.
    pub key: String,
    /// Outcome.
    pub status: CellStatus,
    /// Trainable parameters.
    pub params: Option<usize>,
    /// Training summary.
    pub fit: Option<FitSummary>,
    /// Metrics per test set.
    pub evals: BTreeMap<String, EvalMetrics>,
    /// The experiments that use the cell.
    pub experiments: BTreeSet<Experiment>,
}

/// Counts of work done by a run (to see what resuming skipped).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Work {
    /// Models trained in this run.
    pub trained: usize,
    /// Trained models loaded from their cells.
    pub loaded: usize,
    /// Evaluations computed in this run.
    pub evaluated: usize,
    /// Evaluations read back from their cells.
    pub reused: usize,
    /// Cells not run.
    pub not_run: usize,
    /// Cells that failed.
    pub failed: usize,
}

impl Work {
    fn add(&mut self, other: &Work) {
        self.trained += other.trained;
        self.loaded += other.loaded;
        self.evaluated += other.evaluated;
        self.reused += other.reused;
        self.not_run += other.not_run;
        self.failed += other.failed;
    }
}

/// The outcome of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResults {
    /// The profile as run (seeds overridden by the options).
    pub profile: Profile,
    /// Experiments run.
    pub experiments: Vec<Experiment>,
    /// Git revision.
    pub revision: String,
    /// Code versions in the keys.
    pub code: BTreeMap<String, String>,
    /// Data key.
    pub data_key: String,
    /// Every cell.
    pub cells: Vec<CellResult>,
    /// The ground-truth graph of the first Testset 0 sample (for Fig. 6.5).
    pub truth_graph: Option<eval::GraphExample>,
    /// Work done.
    pub work: Work,
}

impl RunResults {
    /// The cells of `spec`, ordered by seed.
    pub fn cells_of(&self, spec: &ModelSpec) -> Vec<&CellResult> {
        self.cells.iter().filter(|c| &c.spec == spec).collect()
    }
}

#[derive(Serialize)]
struct TrainKey<'a> {
    schema: u32,
    spec: &'a ModelSpec,
    settings: Option<&'a FamilySettings>,
    data: &'a str,
    windows: &'a WindowSpec,
    seed: u64,
    code: &'a BTreeMap<String, String>,
}

#[derive(Serialize)]
struct EvalKey<'a> {
    train: &'a str,
    set: &'a str,
    windows: &'a WindowSpec,
    batch: usize,
}

#[derive(Serialize, Deserialize)]
struct Trained {
    fit: FitSummary,
    params: usize,
}

/// An evaluation record, checked against the protocol's horizon (see [`EvalMetrics::check`]):
/// a damaged one is an error naming the file, not a number in the report.
fn read_eval(path: &Path, key: &str, horizon: usize) -> Result<Option<EvalMetrics>> {
    let m = store::read_record::<EvalMetrics>(path, key)?;
    if let Some(m) = &m {
        m.check(horizon).map_err(|message| ExpError::Corrupt {
            path: path.to_path_buf(),
            message,
        })?;
    }
    Ok(m)
}

/// The record of a trained cell, with a finite non-negative training time and a kept epoch
/// among those trained.
fn read_trained(path: &Path, key: &str) -> Result<Option<Trained>> {
    let t = store::read_record::<Trained>(path, key)?;
    let corrupt = |message: String| ExpError::Corrupt {
        path: path.to_path_buf(),
        message,
    };
    if let Some(t) = &t {
        if !(t.fit.seconds.is_finite() && t.fit.seconds >= 0.0) {
            return Err(corrupt(format!(
                "`fit.seconds` is {}: expected a finite time >= 0",
                t.fit.seconds
            )));
        }
        if let Some(b) = t.fit.best_epoch
            && b >= t.fit.epochs_done
        {
            // (an epoch of u64::MAX overflowed when the report numbered it from 1)
            return Err(corrupt(format!(
                "`fit.best_epoch` is {b}: expected an epoch (from 0) below `fit.epochs_done` = {}",
                t.fit.epochs_done
            )));
        }
    }
    Ok(t)
}

/// The planned cells: each distinct model of the selected experiments × seeds (the untrained
/// reference only once), with the union of the test sets its experiments need.
pub fn plan(profile: &Profile, experiments: &[Experiment], seeds: usize) -> Vec<CellResult> {
    let mut uses: BTreeMap<ModelSpec, BTreeSet<Experiment>> = BTreeMap::new();
    let mut order: Vec<ModelSpec> = Vec::new();
    for &e in experiments {
        for row in e.rows(&profile.protocol) {
            if !uses.contains_key(&row.spec) {
                order.push(row.spec.clone());
            }
            uses.entry(row.spec).or_default().insert(e);
        }
    }
    let mut cells = Vec::new();
    for spec in order {
        let n = if spec.kind.is_trained() { seeds } else { 1 };
        for k in 0..n {
            cells.push(CellResult {
                spec: spec.clone(),
                seed_index: k,
                seed: profile.seed_base + k as u64,
                key: String::new(),
                status: CellStatus::NotRun {
                    reason: "not run yet".into(),
                },
                params: None,
                fit: None,
                evals: BTreeMap::new(),
                experiments: uses.get(&spec).cloned().unwrap_or_default(),
            });
        }
    }
    cells
}

fn sets_of(profile: &Profile, cell: &CellResult) -> Vec<&'static str> {
    let mut s: BTreeSet<&'static str> = BTreeSet::new();
    for &e in &cell.experiments {
        for row in e.rows(&profile.protocol) {
            if row.spec == cell.spec {
                s.extend(row.sets.iter().copied());
            }
        }
    }
    TEST_SETS
        .iter()
        .copied()
        .filter(|t| s.contains(t))
        .collect()
}

/// Training windows of `spec`: context + prediction step, encoder frames `0 .. E`.
pub fn train_spec(profile: &Profile, spec: &ModelSpec) -> WindowSpec {
    let p = &profile.protocol;
    WindowSpec {
        context: p.context,
        horizon: spec.prediction_steps.max(1),
        first_start: 0,
        stride: p.train_stride,
        max_per_sample: p.train_windows_per_sample,
        encoder: Some(FrameRange::new(0, p.encoder_frames)),
    }
}

/// The evaluation windows of the profile.
pub fn eval_windows(profile: &Profile) -> WindowSpec {
    let p = &profile.protocol;
    eval::eval_spec(
        p.context,
        p.eval_horizon,
        p.eval_stride,
        p.eval_windows_per_sample,
        p.encoder_frames,
    )
}

struct Ui {
    multi: MultiProgress,
    visible: bool,
}

impl Ui {
    fn new(progress: bool) -> Self {
        let visible = progress && std::io::stderr().is_terminal();
        let target = if visible {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        };
        Ui {
            multi: MultiProgress::with_draw_target(target),
            visible,
        }
    }

    fn bar(&self, len: u64, template: &str) -> ProgressBar {
        let bar = self.multi.add(ProgressBar::new(len));
        if let Ok(style) = ProgressStyle::with_template(template) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar
    }

    fn line(&self, text: &str) {
        if self.visible {
            let _ = self.multi.println(text);
        } else {
            eprintln!("{text}");
        }
    }
}

/// What a refused second run may do meanwhile.
const SUITE_HINT: &str =
    "; `--report-only` and `cargo xtask archive status` read a running run safely";

/// Takes the run directory's lock, saying so on stderr when the file system cannot lock.
fn lock_dir(root: &Path) -> Result<store::DirLock> {
    let lock = store::DirLock::acquire_with_hint(root, SUITE_HINT)?;
    if let Some(note) = lock.note() {
        eprintln!("{note}");
    }
    Ok(lock)
}

/// Generates (or loads) the data and runs the experiments. A real run (not `--report-only`)
/// holds `<out>/<profile>`'s [`store::DirLock`] while it works; another process holding it is
/// [`ExpError::Busy`].
pub fn run(profile: &Profile, opts: &RunOptions) -> Result<RunResults> {
    run_holding(profile, opts).map(|(res, _lock)| res)
}

/// The directory under `<out>/<profile>/` that receives the report of a `--report-only` pass
/// made while a run holds the results directory ([`run_and_report`]).
pub const PARTIAL_REPORT_DIR: &str = "partial-report";

/// [`run`], then [`crate::report::write`] into `<out>/<profile>` while still holding the
/// directory's lock (so that no other run's report is written between). Returns the results
/// and the report's path.
///
/// A `--report-only` pass takes the lock too when no run holds it (for the few seconds of
/// reading and writing, so the report is of one state). When a run holds it, the pass writes
/// into [`PARTIAL_REPORT_DIR`] instead: the run writes `report.md` itself when it ends, and a
/// pass that read the cells just before must not replace that report with a partial one. A
/// report written under the lock removes a partial report left from the run's time.
pub fn run_and_report(profile: &Profile, opts: &RunOptions) -> Result<(RunResults, PathBuf)> {
    let root = opts.out.join(&profile.name);
    if opts.report_only {
        return report_only_pass(&root, || run(profile, opts));
    }
    let (res, _lock) = run_holding(profile, opts)?;
    let report = write_locked_report(&res, &root)?;
    Ok((res, report))
}

/// [`run_and_report`] on prepared data, as [`run_with_data`] is to [`run`] (tests use small
/// synthetic sets).
pub fn run_with_data_and_report(
    profile: &Profile,
    data: &SuiteData,
    opts: &RunOptions,
) -> Result<(RunResults, PathBuf)> {
    let root = opts.out.join(&profile.name);
    if opts.report_only {
        return report_only_pass(&root, || run_with_data(profile, data, opts));
    }
    let _lock = lock_dir(&root)?;
    let res = run_prepared(profile, data, opts, true)?;
    let report = write_locked_report(&res, &root)?;
    Ok((res, report))
}

/// The report into `root` (whose lock the caller holds), and no stale partial report beside
/// it. Removing that one is best effort: a `--report-only` pass may be writing into it at this
/// moment, and a leftover partial report must not fail a run that has finished its work.
fn write_locked_report(res: &RunResults, root: &Path) -> Result<PathBuf> {
    let report = crate::report::write(res, root)?;
    let partial = root.join(PARTIAL_REPORT_DIR);
    if partial.is_dir()
        && let Err(e) = std::fs::remove_dir_all(&partial)
    {
        eprintln!(
            "note: could not remove the stale partial report {} ({e}); {} is the current one",
            partial.display(),
            report.display()
        );
    }
    Ok(report)
}

/// What the lock file says while a `--report-only` pass holds it (for a refused run).
const REPORT_ONLY_PURPOSE: &str = "a --report-only pass, for a few seconds: start again";

/// The lock of `root` for a `--report-only` pass: `Some` when taken, `None` when a run holds
/// it (or `root` does not exist: it holds no data either, which `collect` reports).
fn report_only_lock(root: &Path) -> Result<Option<store::DirLock>> {
    if !root.is_dir() {
        return Ok(None);
    }
    match store::DirLock::acquire_for(root, SUITE_HINT, REPORT_ONLY_PURPOSE) {
        Ok(lock) => {
            if let Some(note) = lock.note() {
                eprintln!("{note}");
            }
            Ok(Some(lock))
        }
        Err(ExpError::Busy { .. }) => Ok(None),
        Err(e) => Err(e),
    }
}

/// A `--report-only` pass: `collect` the finished cells and write their report, into `root`
/// under its lock when no run holds it, else into `root`/[`PARTIAL_REPORT_DIR`]. A run that
/// ended while the partial report was written leaves the lock free: the pass then collects
/// again and writes the report into `root` after all (so it never leaves a stale partial
/// report beside the run's final one).
fn report_only_pass(
    root: &Path,
    collect: impl Fn() -> Result<RunResults>,
) -> Result<(RunResults, PathBuf)> {
    let existed = root.is_dir();
    if let Some(_lock) = report_only_lock(root)? {
        let res = collect()?;
        let report = write_locked_report(&res, root)?;
        return Ok((res, report));
    }
    let res = collect()?;
    if !existed {
        // nothing there to race with (only a test's in-memory data gets this far)
        let report = crate::report::write(&res, root)?;
        return Ok((res, report));
    }
    let partial = crate::report::write(&res, &root.join(PARTIAL_REPORT_DIR))?;
    if let Some(_lock) = report_only_lock(root)? {
        let res = collect()?;
        let report = write_locked_report(&res, root)?;
        return Ok((res, report));
    }
    Ok((res, partial))
}

/// [`run`], returning the lock it holds (`None` for `--report-only`).
fn run_holding(
    profile: &Profile,
    opts: &RunOptions,
) -> Result<(RunResults, Option<store::DirLock>)> {
    let root = opts.out.join(&profile.name);
    // Found only when the first data set was written (named as a data directory), or with
    // --report-only as "no data of this profile here".
    for dir in [&opts.out, &root] {
        if dir.exists() && !dir.is_dir() {
            return Err(ExpError::config(
                "--out",
                format!(
                    "a directory (the run writes {}/<profile>/)",
                    opts.out.display()
                ),
                format!("{} is a file", dir.display()),
            ));
        }
    }
    // One run at a time per results directory, from before its data are made (a
    // --report-only pass reads here without the lock; `run_and_report` takes it for the pass
    // when no run holds it).
    let lock = if opts.report_only {
        None
    } else {
        Some(lock_dir(&root)?)
    };
    let ui = Ui::new(opts.progress);
    let bar = ui.bar(0, "data  {bar:30.cyan} {pos}/{len} samples {msg}");
    let data = if opts.report_only {
        SuiteData::load_cached(&profile.data, &root.join("data"), &opts.code, &bar)?
    } else {
        SuiteData::prepare(&profile.data, &root.join("data"), &opts.code, &bar)?
    };
    bar.finish_and_clear();
    let res = run_prepared(profile, &data, opts, lock.is_some())?;
    Ok((res, lock))
}

/// Runs the experiments on prepared data (tests use small synthetic sets). Like [`run`], a
/// real run (not `--report-only`) holds `<out>/<profile>`'s [`store::DirLock`] while it
/// trains: a second run into the same directory is [`ExpError::Busy`].
pub fn run_with_data(profile: &Profile, data: &SuiteData, opts: &RunOptions) -> Result<RunResults> {
    run_prepared(profile, data, opts, false)
}

/// [`run_with_data`]; `locked`: the caller holds the directory's lock already.
fn run_prepared(
    profile: &Profile,
    data: &SuiteData,
    opts: &RunOptions,
    locked: bool,
) -> Result<RunResults> {
    let mut profile = profile.clone();
    if let Some(s) = opts.seeds {
        if s == 0 || s > crate::profile::MAX_SEEDS {
            return Err(ExpError::config(
                "--seeds",
                format!("1 to {}", crate::profile::MAX_SEEDS),
                s,
            ));
        }
        profile.seeds = s;
    }
    profile.validate()?;
    let experiments: Vec<Experiment> = if opts.only.is_empty() {
        ALL_EXPERIMENTS.to_vec()
    } else {
        ALL_EXPERIMENTS
            .into_iter()
            .filter(|e| opts.only.contains(e))
            .collect()
    };
    let root = opts.out.join(&profile.name);
    let mut cells = plan(&profile, &experiments, profile.seeds);
    let ui = Ui::new(opts.progress);
    let runnable = cells.len();
    let overall = ui.bar(
        runnable as u64,
        "cells {bar:30.green} {pos}/{len} [{elapsed_precise}] {msg}",
    );
    let eval_spec = eval_windows(&profile);
    let ctx = RunCtx {
        profile: &profile,
        data,
        eval_spec: &eval_spec,
        root: &root,
        code: &opts.code,
    };
    // --report-only too: a misspelt extra changes its cells' keys, and they would be reported
    // as not started rather than as misconfigured.
    check_configurations(&ctx, &cells)?;
    let _lock = if locked || opts.report_only {
        None
    } else {
        Some(lock_dir(&root)?)
    };
    // The run's work counts and the number of finished cells, updated as cells finish.
    let progress = Mutex::new((Work::default(), 0usize));
    let run_one = |cell: &mut CellResult| {
        let mut work = Work::default();
        overall.set_message(format!(
            "last started: {} seed {}",
            cell.spec.label(),
            cell.seed_index
        ));
        let sets = sets_of(&profile, cell);
        let outcome = if opts.report_only {
            collect_cell(&ctx, cell, &sets, &mut work)
        } else {
            run_cell(&ctx, cell, &sets, &ui, &mut work).map(|()| None)
        };
        match outcome {
            Ok(None) => cell.status = CellStatus::Done,
            Ok(Some(reason)) => {
                cell.status = CellStatus::NotRun { reason };
                work.not_run += 1;
            }
            Err(e) => {
                cell.status = CellStatus::Failed {
                    message: e.to_string(),
                };
                work.failed += 1;
            }
        }
        let mut p = progress.lock().unwrap_or_else(PoisonError::into_inner);
        p.0.add(&work);
        p.1 += 1;
        overall.inc(1);
        ui.line(&summary_line(cell, p.1, runnable));
    };
    // At most one worker per cell: more never run (and made the memory note of --jobs 10^5
    // speak of 10^5 cells).
    let jobs = opts
        .jobs
        .map(|j| j.min(NonZeroUsize::new(cells.len()).unwrap_or(NonZeroUsize::MIN)));
    let workers = schedule::workers_here(jobs);
    if let Some(note) = workers.note.as_deref().filter(|_| !opts.report_only) {
        ui.line(note);
    }
    schedule::for_each_by_priority(
        &mut cells,
        workers.count,
        |c| schedule::cost_rank(&c.spec),
        run_one,
    );
    let work = progress
        .into_inner()
        .unwrap_or_else(PoisonError::into_inner)
        .0;
    overall.finish_and_clear();
    let truth_graph = data
        .tests
        .get(TEST_SETS[0])
        .and_then(|ds| truth_graph(ds, &eval_spec));
    Ok(RunResults {
        profile,
        experiments,
        revision: opts.revision.clone(),
        code: opts.code.clone(),
        data_key: data.key.clone(),
        cells,
        truth_graph,
        work,
    })
}

/// Builds every trained cell's effective configuration (the profile's settings with its
/// extras merged) before any cell starts: a misspelt or refused extra of a family is an error
/// at the start of the run, not when that family's first cell comes up hours later.
fn check_configurations(ctx: &RunCtx<'_>, cells: &[CellResult]) -> Result<()> {
    let hidden = ProgressBar::hidden();
    // A family without a [models.<family>] table stays a failure of its own cells (the run
    // goes on with the others), as without this check.
    let configured = |c: &&CellResult| ctx.profile.family(c.spec.kind).is_ok();
    for cell in cells
        .iter()
        .filter(|c| c.spec.kind.is_trained())
        .filter(configured)
    {
        let keys = CellKeys::of(ctx, cell)?;
        let req = FitRequest {
            spec: &cell.spec,
            settings: keys.settings,
            train: &ctx.data.train,
            valid: &ctx.data.valid,
            windows: &keys.windows,
            seed: cell.seed,
            dir: &keys.dir,
            progress: &hidden,
        };
        crate::families::baseline_config(&req)?;
    }
    Ok(())
}

/// What every cell of a run shares.
struct RunCtx<'a> {
    profile: &'a Profile,
    data: &'a SuiteData,
    /// The evaluation windows of the protocol (before [`registry::context_for`]).
    eval_spec: &'a WindowSpec,
    /// `<out>/<profile>`.
    root: &'a Path,
    code: &'a BTreeMap<String, String>,
}

/// Trains (or loads) `cell` and evaluates it on `sets`, storing every record.
fn run_cell(
    ctx: &RunCtx<'_>,
    cell: &mut CellResult,
    sets: &[&'static str],
    ui: &Ui,
    work: &mut Work,
) -> Result<()> {
    let (profile, data) = (ctx.profile, ctx.data);
    let keys = CellKeys::of(ctx, cell)?;
    let (key, dir) = (&keys.key, &keys.dir);
    cell.key = key.clone();
    let model_dir = dir.join("model");
    std::fs::create_dir_all(&model_dir)
        .map_err(|e| ExpError::io("create directory", &model_dir, e))?;
    store::write_json(
        &dir.join("cell.json"),
        &serde_json::json!({
            "key": key,
            "configuration": keys.configuration,
        }),
    )?;
    let trained_path = dir.join("trained.json");
    // The evaluation records already stored; the model is loaded (or trained) only when one
    // is missing, so a finished cell needs its records alone, not its checkpoint files.
    let mut stored = BTreeMap::new();
    for &set in sets {
        let (path, eval_key) = keys.eval(set, profile.protocol.eval_batch)?;
        if let Some(m) = read_eval(&path, &eval_key, profile.protocol.eval_horizon)? {
            stored.insert(set, m);
        }
    }
    let trained = read_trained(&trained_path, key)?;
    if let Some(t) = &trained
        && stored.len() == sets.len()
    {
        work.loaded += 1;
        work.reused += stored.len();
        cell.fit = Some(t.fit.clone());
        cell.params = Some(t.params);
        cell.evals = stored
            .into_iter()
            .map(|(set, m)| (set.to_string(), m))
            .collect();
        return Ok(());
    }
    // A trained cell whose model files are gone (one carried as records alone by `cargo xtask
    // archive`) that now needs an evaluation it lacks (e.g. a changed evaluation protocol) is
    // trained again: training is deterministic, so that reproduces the same model.
    let loadable = !cell.spec.kind.is_trained() || has_files(&model_dir);
    let model = match trained {
        Some(t) if loadable => {
            work.loaded += 1;
            cell.fit = Some(t.fit);
            registry::load(&cell.spec, &model_dir)?
        }
        _ => {
            let bar = ui.bar(
                0,
                "train {bar:30.yellow} {pos}/{len} {msg} [{elapsed_precise}<{eta_precise}]",
            );
            bar.set_message(format!("{} seed {}", cell.spec.label(), cell.seed_index));
            let req = FitRequest {
                spec: &cell.spec,
                settings: keys.settings,
                train: &data.train,
                valid: &data.valid,
                windows: &keys.windows,
                seed: cell.seed,
                dir: &model_dir,
                progress: &bar,
            };
            let fitted = registry::fit(&req);
            bar.finish_and_clear();
            ui.multi.remove(&bar);
            let (model, fit) = fitted?;
            model.save(&model_dir)?;
            store::write_record(
                &trained_path,
                key,
                &Trained {
                    fit: fit.clone(),
                    params: model.num_params(),
                },
            )?;
            work.trained += 1;
            cell.fit = Some(fit);
            model
        }
    };
    cell.params = Some(model.num_params());
    for &set in sets {
        let (path, eval_key) = keys.eval(set, profile.protocol.eval_batch)?;
        let metrics = match stored.remove(set) {
            Some(m) => {
                work.reused += 1;
                m
            }
            None => {
                let test = registry::eval_data(&cell.spec, data.test(set)?)?;
                let m = eval::evaluate(
                    model.as_ref(),
                    &test,
                    &keys.eval_windows,
                    profile.protocol.eval_batch,
                    data.mm2_factor(),
                )?;
                store::write_record(&path, &eval_key, &m)?;
                work.evaluated += 1;
                m
            }
        };
        cell.evals.insert(set.to_string(), metrics);
    }
    Ok(())
}

/// Whether `dir` holds any file other than a temporary one (of a write in flight).
fn has_files(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries.filter_map(|e| e.ok()).any(|e| {
            let name = e.file_name();
            let name = name.to_string_lossy();
            !name.starts_with('.') && !name.ends_with(".tmp")
        })
    })
}

/// The directory of a cell: `<root>/cells/<model slug>/seed<k>-<key>`, where `root` is
/// `<out>/<profile name>` and `key` the cell's training key ([`CellResult::key`]).
pub fn cell_dir(root: &Path, spec: &ModelSpec, seed_index: usize, key: &str) -> PathBuf {
    root.join("cells")
        .join(spec.slug())
        .join(format!("seed{seed_index}-{key}"))
}

/// What a cell's records are keyed by, and where they are.
struct CellKeys<'a> {
    /// The family settings of a trained model (`None` for the untrained reference).
    settings: Option<&'a FamilySettings>,
    /// The training windows.
    windows: WindowSpec,
    /// The training key.
    key: String,
    /// The configuration the key hashes (stored in `cell.json` for humans).
    configuration: Option<serde_json::Value>,
    /// `<root>/cells/<slug>/seed<k>-<key>`.
    dir: PathBuf,
    /// The evaluation windows of this model: every model predicts the same frames, only its
    /// burn-in (context) differs.
    eval_windows: WindowSpec,
}

impl<'a> CellKeys<'a> {
    fn of(ctx: &RunCtx<'a>, cell: &CellResult) -> Result<Self> {
        let RunCtx {
            profile,
            data,
            eval_spec,
            root,
            code,
        } = *ctx;
        let settings = if cell.spec.kind.is_trained() {
            Some(profile.family(cell.spec.kind)?)
        } else {
            None
        };
        let windows = train_spec(profile, &cell.spec);
        let body = TrainKey {
            schema: CELL_SCHEMA,
            spec: &cell.spec,
            settings,
            data: &data.key,
            windows: &windows,
            seed: cell.seed,
            code,
        };
        let key = store::config_key(&body)?;
        let configuration = serde_json::to_value(&body).ok();
        let dir = cell_dir(root, &cell.spec, cell.seed_index, &key);
        let ctx = registry::context_for(&cell.spec, eval_spec.context);
        let eval_windows = WindowSpec {
            context: ctx,
            first_start: eval_spec.first_start + (eval_spec.context - ctx),
            ..eval_spec.clone()
        };
        Ok(Self {
            settings,
            windows,
            key,
            configuration,
            dir,
            eval_windows,
        })
    }

    /// The record file of the evaluation on `set` and its key.
    fn eval(&self, set: &str, batch: usize) -> Result<(PathBuf, String)> {
        let key = store::config_key(&EvalKey {
            train: &self.key,
            set,
            windows: &self.eval_windows,
            batch,
        })?;
        Ok((self.dir.join(format!("eval-{set}.json")), key))
    }
}

/// `--report-only`: reads what [`run_cell`] stored for `cell`, writing nothing. Returns
/// `Ok(None)` when the cell is trained and evaluated on every set in `sets` (the cell then
/// holds its records), or why it is not finished yet.
fn collect_cell(
    ctx: &RunCtx<'_>,
    cell: &mut CellResult,
    sets: &[&'static str],
    work: &mut Work,
) -> Result<Option<String>> {
    let profile = ctx.profile;
    let keys = CellKeys::of(ctx, cell)?;
    let (key, dir) = (&keys.key, &keys.dir);
    cell.key = key.clone();
    let Some(trained) = read_trained(&dir.join("trained.json"), key)? else {
        return Ok(Some(if dir.join("trained.json").is_file() {
            // a record under another key: copied from another cell, or of other code
            format!(
                "report only: {} is the record of another cell or code version (not this \
                 cell's key {key})",
                dir.join("trained.json").display()
            )
        } else if dir.join("model").exists() {
            "report only: training started, not finished yet".into()
        } else {
            "report only: not started yet".into()
        }));
    };
    let mut evals = BTreeMap::new();
    for &set in sets {
        let (path, eval_key) = keys.eval(set, profile.protocol.eval_batch)?;
        match read_eval(&path, &eval_key, profile.protocol.eval_horizon)? {
            Some(m) => {
                evals.insert(set.to_string(), m);
            }
            None => {
                return Ok(Some(format!(
                    "report only: trained, not yet evaluated on {set}"
                )));
            }
        }
    }
    // Counted only for a finished cell: an unfinished one counts as not run alone.
    work.loaded += 1;
    work.reused += evals.len();
    cell.fit = Some(trained.fit);
    cell.params = Some(trained.params);
    cell.evals = evals;
    Ok(None)
}

fn summary_line(cell: &CellResult, done: usize, total: usize) -> String {
    let head = format!(
        "[{done}/{total}] {} seed {}",
        cell.spec.label(),
        cell.seed_index
    );
    match &cell.status {
        CellStatus::Done => {
            let fit = cell
                .fit
                .as_ref()
                .filter(|f| f.epochs_done > 0)
                .map(|f| format!(", {} epochs in {:.1} s", f.epochs_done, f.seconds))
                .unwrap_or_default();
            let m = cell
                .evals
                .iter()
                .next()
                .and_then(|(set, m)| {
                    let k = 10.min(m.horizon);
                    m.mse_k(k).ok().map(|v| format!("; {set} MSE_{k} {v:.3e}"))
                })
                .unwrap_or_default();
            format!("{head}: done ({} params{fit}{m})", cell.params.unwrap_or(0))
        }
        CellStatus::NotRun { reason } => format!("{head}: not run ({reason})"),
        CellStatus::Failed { message } => format!("{head}: FAILED: {message}"),
    }
}

/// The ground-truth graph of the first sample of `ds` (positions in mm); `None` when the set
/// has no sample, no graph, or fewer frames than the frame drawn (a data set shorter than the
/// profile's windows: its cells fail with that error, and the report is still written).
fn truth_graph(ds: &smg_data::Dataset, spec: &WindowSpec) -> Option<eval::GraphExample> {
    let d = ds.dims();
    let frame = spec
        .encoder
        .map_or(spec.context.checked_sub(1), |r| r.end().checked_sub(1))?;
    if d.samples == 0 || frame >= d.frames {
        return None;
    }
    let m = ds.sample_edges(0)?;
    let truth = smg_metrics::matrix_to_edges(m, 1, d.nodes).ok()?;
    let mut pos: Vec<f32> = (0..d.nodes)
        .flat_map(|n| ds.state_at(0, frame, n).to_vec())
        .collect();
    if let Some(nm) = ds.normalisation() {
        nm.denormalise_state(&mut pos).ok()?;
    }
    if d.state_dims < 2 {
        return None;
    }
    Some(eval::GraphExample {
        nodes: d.nodes,
        positions: (0..d.nodes)
            .map(|n| {
                let p = &pos[n * d.state_dims..(n + 1) * d.state_dims];
                [p[0], p[1], p.get(2).copied().unwrap_or(0.0)]
            })
            .collect(),
        present: ds.sample_mask(0).to_vec(),
        predicted: truth.clone(),
        confidence: vec![1.0; truth.len()],
        truth: Some(truth),
    })
}

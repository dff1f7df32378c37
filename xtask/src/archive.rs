//! `cargo xtask archive save|restore`: carry a run that takes longer than one machine's life
//! (the `paper` profile: days per seed on 2 cores) across machines, in the repository.
//!
//! `save` copies what a run has achieved from its results directory (`<out>/<profile>/`) into
//! an archive directory (by default `runs/<profile>/`, committed): the records of every
//! finished cell (`cell.json`, `trained.json`, `eval-*.json` — a finished cell needs nothing
//! else, see [`smg_experiments::runner`]) and the training checkpoint of every cell still
//! training (`model/`, so the next machine resumes it mid-way), plus a manifest and the
//! partial report. `restore` copies the archive back into a results directory, and the same
//! `cargo xtask experiments` command then resumes the run.
//!
//! Training is deterministic: the same key and seed go through the same checkpoints on every
//! machine of a CPU type (faer dispatches other kernels on other CPUs, whose roundings
//! training amplifies), so a checkpoint of a later epoch is simply further along; records of
//! two trainings of one cell (`trained.json` differs) are never mixed. Neither command ever
//! replaces a file with one that is behind it: a finished cell wins over a training one, a
//! later epoch over an earlier one, and whatever the destination has ahead is kept (and
//! named). `save --prune` removes archived cells whose key the current code and profile
//! supersede (same model and seed, another key; without `--prune` they are listed); cells
//! outside the current plan are kept and listed. A `save --only …` (a part of the profile's
//! experiments) adds and updates records but removes none, nor an archived `model/` the
//! rest of the profile's evaluations need. A damaged archived copy is replaced by a local one
//! that reads, or named; the archive may not overlap the run's directory.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use smg_experiments::families::TRAIN_CHECKPOINT;

/// The manifest file written into the archive by `save`.
pub const MANIFEST: &str = "archive.json";

/// Where a planned cell of the local run stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Trained and evaluated on every test set it needs.
    Finished,
    /// Not finished (its `model/` directory may hold a training checkpoint).
    Unfinished,
}

/// A cell of the current plan.
#[derive(Debug, Clone)]
pub struct PlannedCell {
    /// Human-readable name (`NRI-rnn, ps=10 seed 0`).
    pub label: String,
    /// The cell directory relative to the profile root: `cells/<slug>/seed<k>-<key>`.
    pub rel: PathBuf,
    /// Its state in the local run.
    pub state: State,
    /// Its early-stopping patience (`None`: untrained, or trains every epoch).
    pub patience: Option<usize>,
}

/// `1 epoch`, `5 epochs`.
fn epochs(n: usize) -> String {
    if n == 1 {
        "1 epoch".into()
    } else {
        format!("{n} epochs")
    }
}

/// How far a cell directory is: finished, training at some epoch, or nothing yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Progress {
    Nothing,
    Epoch(usize),
    Finished,
}

impl std::fmt::Display for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Progress::Nothing => write!(f, "not started"),
            Progress::Epoch(e) => write!(f, "training, {} done", epochs(*e)),
            Progress::Finished => write!(f, "finished"),
        }
    }
}

/// What `save` or `restore` did, for the summary lines.
#[derive(Debug, Default)]
pub struct Summary {
    /// One line per cell copied (`label: state`).
    pub copied: Vec<String>,
    /// Cells left as they were because the destination is as far or further.
    pub kept: Vec<String>,
    /// Superseded cell directories (same model and seed, another key): removed from the
    /// archive with `prune`, else listed and left.
    pub superseded: Vec<PathBuf>,
    /// Whether `superseded` were removed.
    pub pruned: bool,
    /// Superseded cells kept although `prune` was asked for: the archive does not hold their
    /// replacement (the planned cell of the same model and seed) finished yet — after a profile
    /// or code change every cell is superseded, and pruning them all at once threw away
    /// finished work for cells not even started.
    pub superseded_kept: Vec<PathBuf>,
    /// Cells that could not be carried (e.g. a damaged checkpoint), with the error; the
    /// others were carried all the same.
    pub errors: Vec<String>,
    /// Archived cell directories outside the current plan, left alone.
    pub unplanned: Vec<PathBuf>,
    /// After `save`: every planned cell with what the archive now holds of it
    /// (`label`, directory, `finished` / `training, k epochs done` / `not started`).
    pub archived: Vec<(String, PathBuf, String)>,
}

/// The record files of a finished cell.
fn is_record(name: &str) -> bool {
    name == "cell.json"
        || name == "trained.json"
        || (name.starts_with("eval-") && name.ends_with(".json"))
}

/// Checks that every record file of the cell directory `dir` (see [`is_record`]) is one of
/// this suite (`trained.json` and `eval-*.json`: JSON objects of format
/// [`smg_experiments::store::RECORD_FORMAT`]; `cell.json`: a JSON object); a damaged or foreign
/// one is an error naming it, so that it is neither counted as finished nor carried.
fn check_records(dir: &Path) -> anyhow::Result<()> {
    for e in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let e = e.with_context(|| format!("listing {}", dir.display()))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if !is_record(&name) || !e.file_type().is_ok_and(|t| t.is_file()) {
            continue;
        }
        let path = e.path();
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let value = serde_json::from_str::<serde_json::Value>(&text).ok();
        // `cell.json` is the configuration for humans (a JSON object); the others are records
        let ok = if name == "cell.json" {
            value.as_ref().is_some_and(serde_json::Value::is_object)
        } else {
            value.as_ref().and_then(|v| v.get("format")?.as_str())
                == Some(smg_experiments::store::RECORD_FORMAT)
        };
        if !ok {
            bail!(
                "{}: not a record of this suite (expected {})",
                path.display(),
                if name == "cell.json" {
                    "the JSON object of a cell's configuration".to_string()
                } else {
                    format!(
                        "a JSON object of format `{}`",
                        smg_experiments::store::RECORD_FORMAT
                    )
                }
            );
        }
    }
    Ok(())
}

/// The epochs a training checkpoint records, after checking its header, length and checksum
/// (a torn or foreign file is an error naming it).
fn checkpoint_epoch(path: &Path) -> anyhow::Result<usize> {
    Ok(read_checkpoint(path)?.epoch)
}

/// Reads and fully checks a training checkpoint (see [`checkpoint_epoch`]).
fn read_checkpoint(path: &Path) -> anyhow::Result<smg_nn::Checkpoint> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    // The architecture hash sits after the magic and the format version; decoding with the
    // file's own hash checks everything else (magic, version, length, checksum, payload).
    let arch = bytes
        .get(12..20)
        .and_then(|b| <[u8; 8]>::try_from(b).ok())
        .map(u64::from_le_bytes)
        .with_context(|| format!("{}: too short for a checkpoint", path.display()))?;
    smg_nn::Checkpoint::from_bytes(&bytes, arch, path)
        .with_context(|| format!("{} is not a complete checkpoint", path.display()))
}

/// One line of `archive status` for a cell directory. `verdict` is the runner's (the run's
/// side; `None` for the archive, where a cell counts as finished when it holds its records and
/// no model): finished, trained with evaluations pending, not started, or for a cell in
/// training its checkpoint's epochs, best epoch and epochs without improvement against
/// `patience`, the hours trained (summed over resumptions; not recorded by format-1
/// checkpoints) and the checkpoint's age.
pub fn describe(
    dir: &Path,
    now: std::time::SystemTime,
    verdict: Option<State>,
    patience: Option<usize>,
) -> anyhow::Result<String> {
    if verdict == Some(State::Finished) {
        return Ok("finished".into());
    }
    if dir.join("trained.json").is_file() {
        check_records(dir)?;
        let pending = verdict == Some(State::Unfinished) || dir.join("model").is_dir();
        return Ok(if pending {
            "trained, evaluations pending".into()
        } else {
            "finished".into()
        });
    }
    let path = dir.join("model").join(TRAIN_CHECKPOINT);
    if !path.is_file() {
        return Ok("not started".into());
    }
    let ck = read_checkpoint(&path)?;
    let stopped = ck.train.as_ref().is_some_and(|t| t.stopped);
    let mut line = if stopped {
        format!("stopped early after {}, not yet recorded", epochs(ck.epoch))
    } else {
        format!("training, {} done", epochs(ck.epoch))
    };
    if let Some(t) = &ck.train
        && let Some(b) = t.best_epoch
    {
        line.push_str(&format!(
            "; best epoch {} (validation {:.4e}), {} without improvement",
            b + 1,
            t.best_valid,
            t.bad_epochs
        ));
        if let Some(p) = patience {
            line.push_str(&format!(" (patience {p})"));
        }
    }
    if let Some(t) = &ck.train
        && t.seconds > 0.0
    {
        line.push_str(&format!("; {:.1} h trained", t.seconds / 3600.0));
    }
    let age = std::fs::metadata(&path)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| now.duration_since(t).ok());
    if let Some(a) = age {
        line.push_str(&format!(
            "; checkpoint written {} min ago",
            a.as_secs() / 60
        ));
    }
    Ok(line)
}

/// How far the cell directory `dir` is.
fn progress(dir: &Path) -> anyhow::Result<Progress> {
    if dir.join("trained.json").is_file() {
        check_records(dir)?;
        return Ok(Progress::Finished);
    }
    let ck = dir.join("model").join(TRAIN_CHECKPOINT);
    if ck.is_file() {
        return Ok(Progress::Epoch(checkpoint_epoch(&ck)?));
    }
    Ok(Progress::Nothing)
}

/// The files of `dir` (recursively, relative to it) that carry a cell's progress: its records
/// and its `model/` files, without temporary files of writes in flight.
fn cell_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![PathBuf::new()];
    while let Some(rel) = stack.pop() {
        let here = dir.join(&rel);
        let entries =
            std::fs::read_dir(&here).with_context(|| format!("listing {}", here.display()))?;
        for e in entries {
            let e = e.with_context(|| format!("listing {}", here.display()))?;
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') || name.ends_with(".tmp") {
                continue;
            }
            let path = rel.join(&name);
            // Through symbolic links (a linked `model/` was listed as neither file nor
            // directory: "copied" while nothing was carried).
            let ty = std::fs::metadata(e.path())
                .with_context(|| format!("reading {}", e.path().display()))?;
            if ty.is_dir() {
                if path.components().count() > MAX_DEPTH {
                    bail!(
                        "{}: directories nested deeper than {MAX_DEPTH} levels (a link to a parent?)",
                        e.path().display()
                    );
                }
                stack.push(path);
            } else if ty.is_file()
                && (rel.as_os_str().is_empty() && is_record(&name)
                    || path.components().count() > 1 && path.starts_with("model"))
            {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The deepest directory level a cell directory may have (`model/` and its files need 2).
const MAX_DEPTH: usize = 8;

/// Whether `name` is the temporary file of an atomic write (`.<name>.tmp-<pid>-<n>`, see
/// `smg_data::write_atomic`).
fn is_atomic_temp(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp-")
}

/// Makes `dst` hold exactly `files` of `src` (relative paths): copies each atomically and
/// removes everything else in `dst` but dot files and `.tmp` files (a write in flight
/// there). In the archive (`archive_side`), which nothing writes into but `save`, the
/// temporary files of atomic writes are removed too: one there was cut off by a kill (and
/// would be committed). In a run directory they are left alone: the pinned binary of a long
/// run takes no lock.
fn mirror(src: &Path, dst: &Path, files: &[PathBuf], archive_side: bool) -> anyhow::Result<()> {
    for f in files {
        copy_atomic(&src.join(f), &dst.join(f))?;
    }
    let keep: BTreeSet<&PathBuf> = files.iter().collect();
    for f in cell_files_all(dst)? {
        let name = f
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let other = !name.starts_with('.') && !name.ends_with(".tmp");
        if !keep.contains(&f) && (other || archive_side && is_atomic_temp(&name)) {
            let p = dst.join(&f);
            std::fs::remove_file(&p).with_context(|| format!("removing {}", p.display()))?;
        }
    }
    remove_empty_dirs(dst)
}

/// Every file under `dir` (relative), whatever its name.
fn cell_files_all(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    let mut stack = vec![PathBuf::new()];
    while let Some(rel) = stack.pop() {
        let here = dir.join(&rel);
        for e in std::fs::read_dir(&here).with_context(|| format!("listing {}", here.display()))? {
            let e = e.with_context(|| format!("listing {}", here.display()))?;
            let path = rel.join(e.file_name());
            // through links, as `cell_files` (a linked directory was removed as a file)
            if e.path().is_dir() {
                if path.components().count() > MAX_DEPTH {
                    bail!(
                        "{}: directories nested deeper than {MAX_DEPTH} levels (a link to a parent?)",
                        e.path().display()
                    );
                }
                stack.push(path);
            } else {
                out.push(path);
            }
        }
    }
    Ok(out)
}

/// Removes the empty directories below `dir` (not `dir` itself).
fn remove_empty_dirs(dir: &Path) -> anyhow::Result<()> {
    if !dir.is_dir() {
        return Ok(());
    }
    for e in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let p = e
            .with_context(|| format!("listing {}", dir.display()))?
            .path();
        let linked = std::fs::symlink_metadata(&p).is_ok_and(|m| m.file_type().is_symlink());
        if p.is_dir() && !linked {
            remove_empty_dirs(&p)?;
            if std::fs::read_dir(&p).is_ok_and(|mut d| d.next().is_none()) {
                std::fs::remove_dir(&p).with_context(|| format!("removing {}", p.display()))?;
            }
        }
    }
    Ok(())
}

/// How [`carry`] treats a cell: `authority` — the source's records are the runner's current
/// verdict of a finished cell (see [`carry`]); `archive_side` — the destination is the archive
/// (see [`mirror`]).
#[derive(Debug, Clone, Copy)]
struct Carry {
    authority: bool,
    archive_side: bool,
}

/// Copies the cell `rel` (its `files`, relative to the cell directory) from `src` to `dst`
/// if `src` is further along, and says what it did. When both are finished and `authority`
/// (the source's records are the runner's current ones), the destination is made to hold
/// exactly them; otherwise records the destination lacks are added and nothing is replaced.
fn carry(
    src: &Path,
    dst: &Path,
    rel: &Path,
    label: &str,
    files: &[PathBuf],
    mode: Carry,
    s: &mut Summary,
) -> anyhow::Result<()> {
    let Carry {
        authority,
        archive_side,
    } = mode;
    let (from, to) = (src.join(rel), dst.join(rel));
    let have = if from.is_dir() {
        progress(&from)?
    } else {
        Progress::Nothing
    };
    // A damaged destination (a truncated checkpoint, a Git LFS pointer, a broken record)
    // is replaced by a source that reads and cannot be behind it: a finished source, or any
    // source where the destination has no `trained.json` (the damage is in its training
    // checkpoint). A finished destination with one bad record is the error: its other
    // records are not thrown away for a source's checkpoint.
    let (there, damaged) = if to.is_dir() {
        match progress(&to) {
            Ok(p) => (p, None),
            Err(e)
                if have == Progress::Finished
                    || have != Progress::Nothing && !to.join("trained.json").is_file() =>
            {
                (Progress::Nothing, Some(e))
            }
            Err(e) => return Err(e),
        }
    } else {
        (Progress::Nothing, None)
    };
    if have == Progress::Nothing && there == Progress::Nothing {
        return Ok(());
    }
    // What the source holds, as `status` says it: a trained cell that is not `authority`
    // (the runner's verdict finished) and keeps its model still awaits evaluations.
    let shown = if have == Progress::Finished && !authority && from.join("model").is_dir() {
        "trained, evaluations pending".to_string()
    } else {
        have.to_string()
    };
    if have == Progress::Finished && there == Progress::Finished && authority {
        let mut same = cell_files_all(&to)?.len() == files.len();
        for f in files {
            same = same
                && std::fs::read(to.join(f)).ok()
                    == Some(
                        std::fs::read(from.join(f))
                            .with_context(|| format!("reading {}", from.join(f).display()))?,
                    );
        }
        if same {
            s.kept.push(format!("{label}: {there}, up to date"));
        } else {
            mirror(&from, &to, files, archive_side)?;
            s.copied.push(format!("{label}: {have}, records updated"));
        }
        return Ok(());
    }
    if have == Progress::Finished && there == Progress::Finished {
        // Records of two trainings of the same key (two machines: faer's kernels differ
        // between CPUs, and training amplifies the difference) are not mixed into one cell.
        if !same_training(&from, &to) {
            s.kept.push(format!(
                "{label}: {there}; the source's records are of another training (its \
                 trained.json differs), not mixed in"
            ));
            return Ok(());
        }
        let missing: Vec<PathBuf> = files
            .iter()
            .filter(|f| !to.join(f).exists())
            .cloned()
            .collect();
        for f in &missing {
            copy_atomic(&from.join(f), &to.join(f))?;
        }
        if missing.is_empty() {
            s.kept.push(format!("{label}: {there}, up to date"));
        } else {
            s.copied.push(format!(
                "{label}: {shown}, {} record(s) added",
                missing.len()
            ));
        }
        return Ok(());
    }
    if have <= there {
        s.kept
            .push(format!("{label}: {there} (the source has: {shown})"));
        return Ok(());
    }
    mirror(&from, &to, files, archive_side)?;
    match damaged {
        Some(e) => s
            .copied
            .push(format!("{label}: {shown} (replaced a damaged copy: {e:#})")),
        None => s.copied.push(format!("{label}: {shown}")),
    }
    Ok(())
}

fn copy_atomic(from: &Path, to: &Path) -> anyhow::Result<()> {
    let bytes = std::fs::read(from).with_context(|| format!("reading {}", from.display()))?;
    smg_experiments::store::write_atomic(to, &bytes)
        .with_context(|| format!("writing {}", to.display()))
}

/// Whether the cells `a` and `b` hold the records of the same training: their `trained.json`
/// equal but for the wall time (`seconds`: the same deterministic training redone, or resumed
/// from one checkpoint on two machines of a CPU type, takes another time), byte for byte if
/// either does not parse.
fn same_training(a: &Path, b: &Path) -> bool {
    fn without_time(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(m) => {
                m.remove("seconds");
                m.values_mut().for_each(without_time);
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(without_time),
            _ => {}
        }
    }
    let read = |d: &Path| std::fs::read(d.join("trained.json")).ok();
    let (ra, rb) = (read(a), read(b));
    let parse = |r: &Option<Vec<u8>>| {
        let mut v: serde_json::Value = serde_json::from_slice(r.as_deref()?).ok()?;
        without_time(&mut v);
        Some(v)
    };
    match (parse(&ra), parse(&rb)) {
        (Some(x), Some(y)) => x == y,
        _ => ra == rb,
    }
}

/// The seed part (`seed<k>`) of a cell directory name `seed<k>-<16 hex digits key>`.
fn seed_of(name: &str) -> Option<&str> {
    let (seed, key) = name.split_once('-')?;
    let ok = seed
        .strip_prefix("seed")?
        .chars()
        .all(|c| c.is_ascii_digit())
        && key.len() == 16
        && key.chars().all(|c| c.is_ascii_hexdigit());
    ok.then_some(seed)
}

/// `save`: carries every planned cell from the run's profile root `run` into the archive's
/// profile root `archive`, and lists (with `prune`: removes) archived cells the plan
/// supersedes. A cell that cannot be carried is named in [`Summary::errors`] and the
/// others are carried all the same.
/// With `checkpoints == false` only finished cells are carried (records, a few KB each) and
/// the archive's unfinished cells are left as they are — for a commit in the middle of a run
/// that should not add megabytes of checkpoints to the history.
///
/// `partial`: the plan is a subset of the profile's experiments (`--only`), under which a
/// cell can be "finished" with fewer evaluations than the whole profile needs (the MLP needs
/// Testset 0 for Table 6.1 but all five for Fig. 6.4). Such a save then adds and updates
/// records and never removes any, nor an archived `model/` that the remaining evaluations
/// need (it carries the local `model/` too, if there is one).
pub fn save(
    cells: &[PlannedCell],
    run: &Path,
    archive: &Path,
    prune: bool,
    checkpoints: bool,
    partial: bool,
) -> anyhow::Result<Summary> {
    let mut s = Summary::default();
    for c in cells {
        if !checkpoints && c.state == State::Unfinished {
            continue;
        }
        if let Err(e) = save_cell(c, run, archive, partial, &mut s) {
            s.errors.push(format!("{}: {e:#}", c.label));
        }
    }
    s.pruned = prune;
    prune_and_list(cells, archive, prune, &mut s)?;
    Ok(s)
}

fn save_cell(
    c: &PlannedCell,
    run: &Path,
    archive: &Path,
    partial: bool,
    s: &mut Summary,
) -> anyhow::Result<()> {
    let from = run.join(&c.rel);
    if !from.is_dir() {
        let mode = Carry {
            authority: false,
            archive_side: true,
        };
        return carry(run, archive, &c.rel, &c.label, &[], mode, s);
    }
    let all = cell_files(&from)?;
    // The runner's own verdict decides "finished" (every evaluation it needs stored under
    // its current key): then the records alone. A cell trained but not yet evaluated
    // everywhere keeps its model too, so the next machine can evaluate it; one in
    // training carries its checkpoint.
    let files: Vec<PathBuf> = match c.state {
        State::Finished if !partial => all
            .into_iter()
            .filter(|f| f.parent() == Some(Path::new("")))
            .collect(),
        // Under --only: the model too (the rest of the profile may need it), unless the
        // archive holds the cell finished without one (records alone: nothing to evaluate).
        State::Finished => {
            let dst = archive.join(&c.rel);
            let archived_done = dst.join("trained.json").is_file() && !dst.join("model").is_dir();
            all.into_iter()
                .filter(|f| !(archived_done && f.starts_with("model")))
                .collect()
        }
        State::Unfinished if from.join("trained.json").is_file() => all,
        State::Unfinished => all
            .into_iter()
            .filter(|f| f == Path::new("cell.json") || f.starts_with("model"))
            .collect(),
    };
    // Finished under the whole profile's plan: the local records are the runner's verdict.
    let authority = c.state == State::Finished && !partial;
    let mode = Carry {
        authority,
        archive_side: true,
    };
    carry(run, archive, &c.rel, &c.label, &files, mode, s)?;
    // A finished cell needs no model: drop one an earlier save carried mid-training.
    let stale_model = archive.join(&c.rel).join("model");
    if authority && stale_model.is_dir() {
        std::fs::remove_dir_all(&stale_model)
            .with_context(|| format!("removing {}", stale_model.display()))?;
    }
    Ok(())
}

/// The archived cell directories that are not the plan's: superseded (a planned model and
/// seed under another key) and unplanned (no planned cell of that model and seed). Reads only.
pub fn other_keys(
    cells: &[PlannedCell],
    archive: &Path,
) -> anyhow::Result<(Vec<PathBuf>, Vec<PathBuf>)> {
    let planned: BTreeMap<(PathBuf, String), &Path> = cells
        .iter()
        .filter_map(|c| {
            let slug = c.rel.parent()?.to_path_buf();
            let name = c.rel.file_name()?.to_string_lossy().into_owned();
            let seed = seed_of(&name)?.to_string();
            Some(((slug, seed), c.rel.as_path()))
        })
        .collect();
    let (mut superseded, mut unplanned) = (Vec::new(), Vec::new());
    let cells_dir = archive.join("cells");
    if cells_dir.is_dir() {
        for slug in read_dirs(&cells_dir)? {
            for cell in read_dirs(&cells_dir.join(&slug))? {
                let name = cell.to_string_lossy().into_owned();
                let rel = Path::new("cells").join(&slug).join(&cell);
                let planned_here = seed_of(&name)
                    .and_then(|seed| planned.get(&(Path::new("cells").join(&slug), seed.into())));
                match planned_here {
                    Some(p) if *p == rel => {}
                    Some(_) => superseded.push(rel),
                    None => unplanned.push(rel),
                }
            }
        }
    }
    Ok((superseded, unplanned))
}

/// Whether the archive holds the planned replacement of the superseded cell `rel` (same
/// model directory and seed) finished: its records alone, readable.
fn replacement_finished(cells: &[PlannedCell], archive: &Path, rel: &Path) -> bool {
    let seed = |p: &Path| {
        p.file_name()
            .and_then(|n| seed_of(&n.to_string_lossy()).map(str::to_string))
    };
    cells
        .iter()
        .find(|c| {
            c.rel.parent() == rel.parent() && seed(&c.rel).is_some() && seed(&c.rel) == seed(rel)
        })
        .is_some_and(|c| {
            let dir = archive.join(&c.rel);
            !dir.join("model").is_dir() && matches!(progress(&dir), Ok(Progress::Finished))
        })
}

fn prune_and_list(
    cells: &[PlannedCell],
    archive: &Path,
    prune: bool,
    s: &mut Summary,
) -> anyhow::Result<()> {
    let (superseded, unplanned) = other_keys(cells, archive)?;
    let mut removable = Vec::new();
    for rel in superseded {
        if !prune || replacement_finished(cells, archive, &rel) {
            removable.push(rel);
        } else {
            s.superseded_kept.push(rel);
        }
    }
    if prune {
        for rel in &removable {
            let p = archive.join(rel);
            std::fs::remove_dir_all(&p).with_context(|| format!("removing {}", p.display()))?;
        }
    }
    s.superseded.extend(removable);
    s.unplanned.extend(unplanned);
    let cells_dir = archive.join("cells");
    if cells_dir.is_dir() {
        remove_empty_dirs(&cells_dir)?;
    }
    for c in cells {
        let dir = archive.join(&c.rel);
        let at = if dir.is_dir() {
            // one damaged cell (named in the errors too) does not cost the others their
            // summary, manifest and report
            progress(&dir).map_err(|e| format!("unreadable: {e:#}"))
        } else {
            Ok(Progress::Nothing)
        };
        // A trained cell archived with its model still awaits evaluations (as `status`
        // reports it); only one holding its records alone is finished.
        let at = match at {
            Ok(Progress::Finished) if dir.join("model").is_dir() => {
                "trained, evaluations pending".to_string()
            }
            Ok(at) => at.to_string(),
            Err(unreadable) => unreadable,
        };
        s.archived.push((c.label.clone(), c.rel.clone(), at));
    }
    Ok(())
}

/// `restore`: carries every cell of the archive's profile root `archive` into the run's
/// profile root `run` where the archive is further along.
pub fn restore(archive: &Path, run: &Path) -> anyhow::Result<Summary> {
    let mut s = Summary::default();
    // one error, not one per cell
    if let Some(dir) = run.ancestors().find(|d| d.exists())
        && !dir.is_dir()
    {
        bail!(
            "{}: a file where the run's directory (or a parent of it) should be; restore into \
             a directory (--out)",
            dir.display()
        );
    }
    let cells_dir = archive.join("cells");
    if !cells_dir.is_dir() {
        bail!(
            "{}: no archived cells (expected cells/<model>/seed<k>-<key>/ written by `cargo xtask archive save`)",
            cells_dir.display()
        );
    }
    // Restoring under a running run would replace checkpoints it is writing: refused while
    // a run holds the directory (and no run starts while this restores).
    let lock = smg_experiments::store::DirLock::acquire(run)?;
    if let Some(note) = lock.note() {
        eprintln!("{note}");
    }
    for slug in read_dirs(&cells_dir)? {
        for cell in read_dirs(&cells_dir.join(&slug))? {
            let rel = Path::new("cells").join(&slug).join(&cell);
            let label = rel.display().to_string();
            if seed_of(&cell.to_string_lossy()).is_none() {
                // a backup or stray directory, not a cell `save` wrote
                s.errors.push(format!(
                    "{label}: not a cell directory (expected seed<k>-<16 hex digits>); not restored"
                ));
                continue;
            }
            let carried = cell_files(&archive.join(&rel)).and_then(|files| {
                let mode = Carry {
                    authority: false,
                    archive_side: false,
                };
                carry(archive, run, &rel, &label, &files, mode, &mut s)
            });
            if let Err(e) = carried {
                s.errors.push(format!("{label}: {e:#}"));
            }
        }
    }
    Ok(s)
}

/// The names of the subdirectories of `dir`, sorted.
fn read_dirs(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let e = e.with_context(|| format!("listing {}", dir.display()))?;
        // through links (a linked cell directory was skipped without a word)
        if e.path().is_dir() {
            out.push(PathBuf::from(e.file_name()));
        }
    }
    out.sort();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ckpt(path: &Path, epoch: usize) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let ck = smg_nn::Checkpoint {
            epoch,
            tensors: Vec::new(),
            optimizer: None,
            train: None,
        };
        ck.save(path, 0x5eed).unwrap();
    }

    /// A record of this suite with `body` (JSON).
    fn rec(body: &str) -> String {
        format!(
            r#"{{"format": "{}", "key": "k", "body": {body}}}"#,
            smg_experiments::store::RECORD_FORMAT
        )
    }

    /// Writes `text`; a record file's (`cell.json`, `trained.json`, `eval-*.json`) as the
    /// body of a record.
    fn write(path: &Path, text: &str) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let name = path.file_name().unwrap().to_string_lossy();
        let text = if is_record(&name) {
            rec(text)
        } else {
            text.to_string()
        };
        std::fs::write(path, text).unwrap();
    }

    fn files(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = cell_files_all(dir)
            .unwrap()
            .into_iter()
            .map(|p| p.display().to_string())
            .collect();
        v.sort();
        v
    }

    /// A run with a finished cell (model files too), one in training, one not started.
    fn run_dir(root: &Path) -> Vec<PlannedCell> {
        let done = root.join("cells/mlp/seed0-aaaaaaaaaaaaaaaa");
        write(&done.join("cell.json"), "{}");
        write(&done.join("trained.json"), "{\"t\": 1}");
        write(&done.join("eval-testset0.json"), "{\"m\": 1}");
        write(&done.join("model/weights.ckpt"), "weights");
        ckpt(&done.join("model/train.ckpt"), 40);
        let training = root.join("cells/nri/seed0-bbbbbbbbbbbbbbbb");
        write(&training.join("cell.json"), "{}");
        ckpt(&training.join("model/train.ckpt"), 5);
        write(&training.join("model/train.ckpt.1234.tmp"), "torn");
        std::fs::create_dir_all(root.join("cells/lstm/seed0-cccccccccccccccc/model")).unwrap();
        let cell = |label: &str, rel: &str, state| PlannedCell {
            label: label.into(),
            rel: rel.into(),
            state,
            patience: Some(5),
        };
        vec![
            cell(
                "MLP seed 0",
                "cells/mlp/seed0-aaaaaaaaaaaaaaaa",
                State::Finished,
            ),
            cell(
                "NRI seed 0",
                "cells/nri/seed0-bbbbbbbbbbbbbbbb",
                State::Unfinished,
            ),
            cell(
                "LSTM seed 0",
                "cells/lstm/seed0-cccccccccccccccc",
                State::Unfinished,
            ),
        ]
    }

    #[test]
    fn a_save_under_only_keeps_the_records_and_model_the_rest_of_the_profile_needs() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cells = run_dir(run.path());
        // The archive's MLP cell was trained by a whole-profile run and awaits evaluations on
        // Testsets 1-4 (its model kept for them); the local run, under --only baseline, is
        // finished with Testset 0 alone.
        let mlp = arch.path().join("cells/mlp/seed0-aaaaaaaaaaaaaaaa");
        write(&mlp.join("cell.json"), "{}");
        write(&mlp.join("trained.json"), "{\"t\": 1}");
        write(&mlp.join("eval-testset1.json"), "{\"m\": 2}");
        write(&mlp.join("model/weights.ckpt"), "weights");
        let s = save(&cells, run.path(), arch.path(), true, true, true).unwrap();
        assert!(s.errors.is_empty(), "{:?}", s.errors);
        let kept = files(&mlp);
        for f in [
            "eval-testset0.json",
            "eval-testset1.json",
            "model/weights.ckpt",
            "trained.json",
        ] {
            assert!(kept.iter().any(|k| k == f), "{f} lost: {kept:?}");
        }
        // A whole-profile save makes it hold the runner's records alone.
        save(&cells, run.path(), arch.path(), true, true, false).unwrap();
        assert_eq!(
            files(&mlp),
            ["cell.json", "eval-testset0.json", "trained.json"]
        );
    }

    #[test]
    fn a_damaged_archived_cell_is_replaced_or_named_and_the_save_goes_on() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cells = run_dir(run.path());
        // The training cell's archived checkpoint arrived as a Git LFS pointer: the local
        // checkpoint (epoch 5) replaces it.
        let nri = arch.path().join("cells/nri/seed0-bbbbbbbbbbbbbbbb");
        write(&nri.join("cell.json"), "{}");
        write(
            &nri.join("model/train.ckpt"),
            "version https://git-lfs.github.com/spec/v1\n",
        );
        // The not-started cell's archived copy is damaged too, with nothing local to
        // replace it: named, and every other cell still saved and listed.
        let lstm = arch.path().join("cells/lstm/seed0-cccccccccccccccc");
        write(&lstm.join("model/train.ckpt"), "torn");
        // The temporary file of a save killed mid-write goes with the copy it was for.
        write(&nri.join("model/.train.ckpt.tmp-99-0"), "cut off");
        let s = save(&cells, run.path(), arch.path(), true, true, false).unwrap();
        assert!(
            s.copied
                .iter()
                .any(|c| c.starts_with("NRI seed 0") && c.contains("replaced a damaged copy")),
            "{:?}",
            s.copied
        );
        assert_eq!(
            std::fs::read(nri.join("model/train.ckpt")).unwrap(),
            std::fs::read(
                run.path()
                    .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/train.ckpt")
            )
            .unwrap()
        );
        assert_eq!(files(&nri), ["cell.json", "model/train.ckpt"]);
        assert!(
            s.errors.iter().any(|e| e.starts_with("LSTM seed 0")),
            "{:?}",
            s.errors
        );
        let listed: Vec<&str> = s.archived.iter().map(|(_, _, at)| at.as_str()).collect();
        assert_eq!(s.archived.len(), 3, "{:?}", s.archived);
        assert!(
            listed.iter().any(|at| at.starts_with("unreadable")),
            "{listed:?}"
        );
    }

    #[test]
    fn save_carries_records_of_finished_cells_and_checkpoints_of_training_ones() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cells = run_dir(run.path());
        // Archived cells the plan supersedes (same model and seed, older key) — the MLP's,
        // whose replacement this save archives finished, and the NRI's, whose replacement is
        // still training — one of another seed (not in the plan), and a finished cell's
        // leftover model.
        write(
            &arch
                .path()
                .join("cells/mlp/seed0-0000000000000000/cell.json"),
            "{}",
        );
        write(
            &arch
                .path()
                .join("cells/nri/seed0-0000000000000000/cell.json"),
            "{}",
        );
        write(
            &arch
                .path()
                .join("cells/nri/seed1-ffffffffffffffff/cell.json"),
            "{}",
        );
        let s = save(&cells, run.path(), arch.path(), true, true, false).unwrap();
        assert_eq!(
            files(&arch.path().join("cells/mlp/seed0-aaaaaaaaaaaaaaaa")),
            ["cell.json", "eval-testset0.json", "trained.json"]
        );
        assert_eq!(
            files(&arch.path().join("cells/nri/seed0-bbbbbbbbbbbbbbbb")),
            ["cell.json", "model/train.ckpt"]
        );
        assert!(!arch.path().join("cells/lstm").exists());
        assert!(
            !arch
                .path()
                .join("cells/mlp/seed0-0000000000000000")
                .exists()
        );
        // Kept until its replacement is finished: a profile or code change supersedes every
        // cell at once, and pruning then threw finished work away.
        assert!(
            arch.path()
                .join("cells/nri/seed0-0000000000000000")
                .exists()
        );
        assert_eq!(
            s.superseded_kept,
            [PathBuf::from("cells/nri/seed0-0000000000000000")]
        );
        assert!(
            arch.path()
                .join("cells/nri/seed1-ffffffffffffffff")
                .exists()
        );
        assert_eq!(
            s.superseded,
            [PathBuf::from("cells/mlp/seed0-0000000000000000")]
        );
        assert_eq!(
            s.unplanned,
            [PathBuf::from("cells/nri/seed1-ffffffffffffffff")]
        );
        let states: Vec<&str> = s.archived.iter().map(|a| a.2.as_str()).collect();
        assert_eq!(
            states,
            ["finished", "training, 5 epochs done", "not started"]
        );
        assert_eq!(
            std::fs::read(
                arch.path()
                    .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/train.ckpt")
            )
            .unwrap(),
            std::fs::read(
                run.path()
                    .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/train.ckpt")
            )
            .unwrap()
        );

        // The run goes on: a later epoch replaces the archived one; the training cell
        // finishes and its archived checkpoint gives way to its records.
        ckpt(
            &run.path()
                .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/train.ckpt"),
            9,
        );
        let s = save(&cells, run.path(), arch.path(), true, true, false).unwrap();
        assert_eq!(s.archived[1].2, "training, 9 epochs done");
        write(
            &run.path()
                .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/trained.json"),
            "{}",
        );
        write(
            &run.path()
                .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/eval-testset0.json"),
            "{}",
        );
        // Trained and evaluated on one set, the runner still wanting others: archived with
        // its model, and reported as such, not as finished.
        let s = save(&cells, run.path(), arch.path(), true, true, false).unwrap();
        assert_eq!(s.archived[1].2, "trained, evaluations pending");
        // ... and so is what was copied (it said "finished")
        assert!(
            s.copied
                .iter()
                .any(|c| c == "NRI seed 0: trained, evaluations pending"),
            "{:?}",
            s.copied
        );
        assert!(
            arch.path()
                .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/train.ckpt")
                .is_file()
        );
        let mut finished = cells.clone();
        finished[1].state = State::Finished;
        let s = save(&finished, run.path(), arch.path(), true, true, false).unwrap();
        assert_eq!(s.archived[1].2, "finished");
        assert_eq!(
            files(&arch.path().join("cells/nri/seed0-bbbbbbbbbbbbbbbb")),
            ["cell.json", "eval-testset0.json", "trained.json"]
        );
    }

    #[test]
    fn nothing_is_replaced_by_something_behind_it() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cells = run_dir(run.path());
        // The archive is ahead (another machine trained further, this one did not restore).
        ckpt(
            &arch
                .path()
                .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/train.ckpt"),
            12,
        );
        write(
            &arch
                .path()
                .join("cells/lstm/seed0-cccccccccccccccc/trained.json"),
            "{}",
        );
        let s = save(&cells, run.path(), arch.path(), true, true, false).unwrap();
        assert_eq!(
            checkpoint_epoch(
                &arch
                    .path()
                    .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/train.ckpt")
            )
            .unwrap(),
            12
        );
        assert!(
            arch.path()
                .join("cells/lstm/seed0-cccccccccccccccc/trained.json")
                .exists()
        );
        assert_eq!(s.kept.len(), 2, "{:?}", s.kept);
        assert!(s.kept[0].contains("12 epochs") && s.kept[0].contains("5 epochs"));

        // Restoring brings the local run up to the archive and keeps what is ahead locally.
        let s = restore(arch.path(), run.path()).unwrap();
        assert_eq!(
            checkpoint_epoch(
                &run.path()
                    .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/train.ckpt")
            )
            .unwrap(),
            12
        );
        assert!(
            run.path()
                .join("cells/lstm/seed0-cccccccccccccccc/trained.json")
                .exists()
        );
        // The local finished MLP is ahead of the archive (which holds it finished too now,
        // records only): left as it is, model files included.
        assert!(
            run.path()
                .join("cells/mlp/seed0-aaaaaaaaaaaaaaaa/model/weights.ckpt")
                .exists()
        );
        assert_eq!(s.copied.len(), 2, "{:?}", s.copied);
        let again = restore(arch.path(), run.path()).unwrap();
        assert!(again.copied.is_empty(), "{:?}", again.copied);
    }

    #[test]
    fn restore_into_a_running_run_is_refused_and_changes_nothing() {
        let (run, arch, busy) = (
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
        );
        let cells = run_dir(run.path());
        // saving reads a run while it trains: no lock needed, none refused
        let running = smg_experiments::store::DirLock::acquire(run.path()).unwrap();
        save(&cells, run.path(), arch.path(), true, true, false).unwrap();
        drop(running);
        let held = smg_experiments::store::DirLock::acquire(busy.path()).unwrap();
        let e = format!("{:#}", restore(arch.path(), busy.path()).unwrap_err());
        assert!(e.contains("in use by another run"), "{e}");
        assert!(!busy.path().join("cells").exists());
        drop(held);
        assert_eq!(restore(arch.path(), busy.path()).unwrap().copied.len(), 2);
    }

    #[test]
    fn restore_on_a_new_machine_reproduces_the_archive_and_adds_missing_records() {
        let (run, arch, fresh) = (
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
        );
        let cells = run_dir(run.path());
        save(&cells, run.path(), arch.path(), true, true, false).unwrap();
        let s = restore(arch.path(), fresh.path()).unwrap();
        assert_eq!(s.copied.len(), 2);
        for rel in [
            "cells/mlp/seed0-aaaaaaaaaaaaaaaa",
            "cells/nri/seed0-bbbbbbbbbbbbbbbb",
        ] {
            assert_eq!(
                files(&fresh.path().join(rel)),
                files(&arch.path().join(rel))
            );
            for f in files(&arch.path().join(rel)) {
                assert_eq!(
                    std::fs::read(fresh.path().join(rel).join(&f)).unwrap(),
                    std::fs::read(arch.path().join(rel).join(&f)).unwrap()
                );
            }
        }
        // A finished cell evaluated on one more set since: the new record is added, the
        // others are left as they are.
        write(
            &run.path()
                .join("cells/mlp/seed0-aaaaaaaaaaaaaaaa/eval-testset1.json"),
            "{\"m\": 2}",
        );
        let s = save(&cells, run.path(), arch.path(), true, true, false).unwrap();
        assert!(s.copied[0].contains("records updated"), "{:?}", s.copied);
        assert!(
            arch.path()
                .join("cells/mlp/seed0-aaaaaaaaaaaaaaaa/eval-testset1.json")
                .exists()
        );
    }

    #[test]
    fn records_of_another_training_of_the_cell_are_not_mixed_in() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        run_dir(run.path());
        // Another machine trained the same cell (another trained.json) and evaluated it on
        // Testset 1 too: restoring adds none of its records to the local training's.
        let mlp = "cells/mlp/seed0-aaaaaaaaaaaaaaaa";
        write(&arch.path().join(mlp).join("cell.json"), "{}");
        write(&arch.path().join(mlp).join("trained.json"), "{\"t\": 2}");
        write(
            &arch.path().join(mlp).join("eval-testset1.json"),
            "{\"m\": 9}",
        );
        let s = restore(arch.path(), run.path()).unwrap();
        assert!(!run.path().join(mlp).join("eval-testset1.json").exists());
        assert!(
            s.kept.iter().any(|k| k.contains("another training")),
            "{:?}",
            s.kept
        );
        // Of the same training (the same trained.json) the missing record is added.
        write(&arch.path().join(mlp).join("trained.json"), "{\"t\": 1}");
        restore(arch.path(), run.path()).unwrap();
        assert!(run.path().join(mlp).join("eval-testset1.json").exists());
        // So it is when only the wall time differs: the same training, redone or resumed
        // elsewhere.
        let rec = |secs: f64| format!("{{\"fit\": {{\"epochs_done\": 3, \"seconds\": {secs}}}}}");
        write(&run.path().join(mlp).join("trained.json"), &rec(1.5));
        write(&arch.path().join(mlp).join("trained.json"), &rec(9.25));
        write(
            &arch.path().join(mlp).join("eval-testset2.json"),
            "{\"m\": 7}",
        );
        restore(arch.path(), run.path()).unwrap();
        assert!(run.path().join(mlp).join("eval-testset2.json").exists());
    }

    #[test]
    fn a_finished_cell_with_one_bad_record_is_not_replaced_by_a_checkpoint() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cells = run_dir(run.path());
        // The archive holds the NRI cell finished, one of its records damaged; the local
        // run has it at epoch 5 only.
        let nri = arch.path().join("cells/nri/seed0-bbbbbbbbbbbbbbbb");
        write(&nri.join("cell.json"), "{}");
        write(&nri.join("trained.json"), "{\"t\": 1}");
        write(&nri.join("eval-testset0.json"), "{\"m\": 1}");
        std::fs::write(nri.join("eval-testset1.json"), "version https://git-lfs").unwrap();
        let before = files(&nri);
        let s = save(&cells, run.path(), arch.path(), false, true, false).unwrap();
        assert!(
            s.errors.iter().any(|e| e.starts_with("NRI seed 0")),
            "{:?}",
            s.errors
        );
        assert_eq!(files(&nri), before, "nothing of the finished cell removed");
    }

    #[test]
    fn a_partial_save_adds_no_model_to_a_cell_archived_finished() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cells = run_dir(run.path());
        // A whole-profile save archives the MLP cell as records alone; a later save under
        // --only (whose local cell keeps its model) leaves it so.
        save(&cells, run.path(), arch.path(), false, true, false).unwrap();
        let mlp = arch.path().join("cells/mlp/seed0-aaaaaaaaaaaaaaaa");
        let records = files(&mlp);
        assert!(
            !records.iter().any(|f| f.starts_with("model")),
            "{records:?}"
        );
        save(&cells, run.path(), arch.path(), false, true, true).unwrap();
        assert_eq!(files(&mlp), records);
    }

    #[test]
    fn save_makes_finished_records_current_restore_only_adds_and_temporaries_survive() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cells = run_dir(run.path());
        save(&cells, run.path(), arch.path(), false, true, false).unwrap();
        let rec = "cells/mlp/seed0-aaaaaaaaaaaaaaaa/eval-testset0.json";
        // A re-evaluated record (another evaluation key, same cell directory) replaces the
        // archived one on save: the runner vouched for the local records.
        write(&run.path().join(rec), "{\"m\": 3}");
        save(&cells, run.path(), arch.path(), false, true, false).unwrap();
        assert_eq!(
            std::fs::read_to_string(arch.path().join(rec)).unwrap(),
            self::rec("{\"m\": 3}")
        );
        // Restore never replaces a local record, and leaves a temporary file of a write in
        // flight alone.
        write(&arch.path().join(rec), "{\"m\": 4}");
        let tmp = run
            .path()
            .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/.train.ckpt.tmp-1");
        write(&tmp, "in flight");
        ckpt(
            &arch
                .path()
                .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/train.ckpt"),
            8,
        );
        let s = restore(arch.path(), run.path()).unwrap();
        assert_eq!(
            std::fs::read_to_string(run.path().join(rec)).unwrap(),
            self::rec("{\"m\": 3}")
        );
        assert!(tmp.exists());
        assert_eq!(
            s.copied,
            ["cells/nri/seed0-bbbbbbbbbbbbbbbb: training, 8 epochs done"]
        );
        // Without --prune a superseded cell is listed, not removed.
        let old = arch.path().join("cells/mlp/seed0-1111111111111111");
        write(&old.join("trained.json"), "{}");
        let s = save(&cells, run.path(), arch.path(), false, true, false).unwrap();
        assert!(old.exists());
        assert_eq!(
            s.superseded,
            [PathBuf::from("cells/mlp/seed0-1111111111111111")]
        );
        assert_eq!(seed_of("seed12-0123456789abcdef"), Some("seed12"));
        for bad in [
            "seed0-aaaa",
            "seed0-0123456789abcdef.bak",
            "seedx-0123456789abcdef",
            "x",
        ] {
            assert_eq!(seed_of(bad), None, "{bad}");
        }
    }

    #[test]
    fn without_checkpoints_only_finished_cells_are_carried() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cells = run_dir(run.path());
        let archived = arch
            .path()
            .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/train.ckpt");
        ckpt(&archived, 2);
        let s = save(&cells, run.path(), arch.path(), false, false, false).unwrap();
        assert_eq!(s.copied, ["MLP seed 0: finished"]);
        assert_eq!(checkpoint_epoch(&archived).unwrap(), 2);
        assert_eq!(s.archived[1].2, "training, 2 epochs done");
    }

    #[test]
    fn a_damaged_checkpoint_or_an_empty_archive_is_an_error_naming_the_file() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cells = run_dir(run.path());
        let ck = run
            .path()
            .join("cells/nri/seed0-bbbbbbbbbbbbbbbb/model/train.ckpt");
        let mut bytes = std::fs::read(&ck).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 0xff;
        std::fs::write(&ck, bytes).unwrap();
        // The damaged cell is named and not carried; the others are carried all the same.
        let s = save(&cells, run.path(), arch.path(), true, true, false).unwrap();
        assert_eq!(s.errors.len(), 1, "{:?}", s.errors);
        assert!(
            s.errors[0].starts_with("NRI seed 0: ") && s.errors[0].contains("train.ckpt"),
            "{:?}",
            s.errors
        );
        assert!(!arch.path().join("cells/nri").exists());
        assert!(
            arch.path()
                .join("cells/mlp/seed0-aaaaaaaaaaaaaaaa/trained.json")
                .exists()
        );
        let err = format!(
            "{:#}",
            restore(&arch.path().join("none"), run.path()).unwrap_err()
        );
        assert!(err.contains("no archived cells"), "{err}");
    }

    #[test]
    fn status_describes_finished_training_and_unstarted_cells() {
        let run = tempfile::tempdir().unwrap();
        let cells = run_dir(run.path());
        let now = std::time::SystemTime::now() + std::time::Duration::from_secs(180);
        // The run's side, with the runner's verdicts.
        let lines: Vec<String> = cells
            .iter()
            .map(|c| describe(&run.path().join(&c.rel), now, Some(c.state), c.patience).unwrap())
            .collect();
        assert_eq!(lines[0], "finished");
        assert!(
            lines[1].starts_with("training, 5 epochs done;") && lines[1].ends_with("3 min ago"),
            "{}",
            lines[1]
        );
        assert_eq!(lines[2], "not started");
        // Trained but not evaluated everywhere (the runner says unfinished).
        let done = run.path().join(&cells[0].rel);
        let pending = describe(&done, now, Some(State::Unfinished), None).unwrap();
        assert_eq!(pending, "trained, evaluations pending");
        // The archive's side: records without a model are finished, with one pending.
        assert_eq!(describe(&done, now, None, None).unwrap(), pending);
        std::fs::remove_dir_all(done.join("model")).unwrap();
        assert_eq!(describe(&done, now, None, None).unwrap(), "finished");
        // With the training loop's state: the best epoch (1-based), the epochs since, patience.
        let dir = run.path().join("cells/nri/seed0-dddddddddddddddd");
        let state = smg_nn::TrainState {
            epochs_done: 9,
            train_losses: vec![1.0; 9],
            valid_losses: vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.25, 1.0, 1.0],
            best_valid: 0.25,
            best_epoch: Some(6),
            bad_epochs: 2,
            stopped: false,
            best: Vec::new(),
            seconds: 0.0,
            settings: None,
        };
        let save = |t: smg_nn::TrainState| {
            let ck = smg_nn::Checkpoint {
                epoch: t.epochs_done,
                tensors: Vec::new(),
                optimizer: None,
                train: Some(t),
            };
            std::fs::create_dir_all(dir.join("model")).unwrap();
            ck.save(&dir.join("model").join(TRAIN_CHECKPOINT), 7)
                .unwrap();
        };
        save(state.clone());
        let line = describe(&dir, now, Some(State::Unfinished), Some(5)).unwrap();
        assert!(
            line.starts_with(
                "training, 9 epochs done; best epoch 7 (validation 2.5000e-1), \
                 2 without improvement (patience 5); checkpoint written"
            ),
            "{line}"
        );
        let mut twelve = state.valid_losses.clone();
        twelve.extend([1.0; 3]);
        save(smg_nn::TrainState {
            epochs_done: 12,
            train_losses: vec![1.0; 12],
            valid_losses: twelve,
            bad_epochs: 5,
            stopped: true,
            ..state.clone()
        });
        let line = describe(&dir, now, Some(State::Unfinished), Some(5)).unwrap();
        assert!(
            line.starts_with("stopped early after 12 epochs, not yet recorded; best epoch 7"),
            "{line}"
        );
        // Format 2 records the time trained (format 1's checkpoints show none).
        save(smg_nn::TrainState {
            seconds: 5400.0,
            ..state.clone()
        });
        let line = describe(&dir, now, Some(State::Unfinished), Some(5)).unwrap();
        assert!(
            line.contains("(patience 5); 1.5 h trained; checkpoint written"),
            "{line}"
        );
        // A torn checkpoint is an error naming the file.
        std::fs::write(dir.join("model").join(TRAIN_CHECKPOINT), b"SMGCKPT\0torn").unwrap();
        let e = format!("{:#}", describe(&dir, now, None, None).unwrap_err());
        assert!(e.contains(TRAIN_CHECKPOINT), "{e}");
    }

    /// A cell whose `model/` is a symbolic link is carried through the link (it was reported
    /// as copied while only `cell.json` arrived), a file named `model` is not carried, and a
    /// directory that is not a cell is named by `restore` instead of restored.
    #[cfg(unix)]
    #[test]
    fn linked_directories_are_carried_and_strays_are_named() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cells = run_dir(run.path());
        let training = run.path().join(&cells[1].rel);
        let elsewhere = run.path().join("elsewhere");
        std::fs::rename(training.join("model"), &elsewhere).unwrap();
        std::os::unix::fs::symlink(&elsewhere, training.join("model")).unwrap();
        let s = save(&cells, run.path(), arch.path(), true, true, false).unwrap();
        assert!(s.errors.is_empty(), "{:?}", s.errors);
        assert_eq!(s.archived[1].2, "training, 5 epochs done");
        let ck = arch.path().join(&cells[1].rel).join("model/train.ckpt");
        assert_eq!(checkpoint_epoch(&ck).unwrap(), 5);
        // the run's link and its target are as they were
        assert!(
            std::fs::symlink_metadata(training.join("model"))
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert!(elsewhere.join("train.ckpt").is_file());
        let done = arch.path().join(&cells[0].rel);
        write(&done.join("model"), "a file, not the model directory");
        assert!(!cell_files(&done).unwrap().contains(&PathBuf::from("model")));
        std::fs::create_dir_all(arch.path().join("cells/mlp/backup")).unwrap();
        let back = tempfile::tempdir().unwrap();
        let r = restore(arch.path(), back.path()).unwrap();
        assert!(
            r.errors
                .iter()
                .any(|e| e.contains("cells/mlp/backup: not a cell directory")),
            "{:?}",
            r.errors
        );
        assert!(!back.path().join("cells/mlp/backup").exists());
        // a run directory (or its parent) that is a file: one error naming it
        let file = back.path().join("a-file");
        std::fs::write(&file, "x").unwrap();
        let e = format!(
            "{:#}",
            restore(arch.path(), &file.join("tiny")).unwrap_err()
        );
        assert!(
            e.contains("a-file: a file where the run's directory"),
            "{e}"
        );
    }

    /// A damaged or foreign record file is neither shown as finished nor carried: it is named.
    #[test]
    fn damaged_records_are_named_not_counted_as_finished() {
        let (run, arch) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cells = run_dir(run.path());
        let now = std::time::SystemTime::now();
        let done = run.path().join(&cells[0].rel);
        for garbage in ["", "not json", "[]", r#"{"format": "other/v9"}"#] {
            std::fs::write(done.join("trained.json"), garbage).unwrap();
            let e = format!("{:#}", describe(&done, now, None, None).unwrap_err());
            assert!(
                e.contains("trained.json") && e.contains("not a record of this suite"),
                "{garbage:?}: {e}"
            );
            let s = save(&cells, run.path(), arch.path(), true, true, false).unwrap();
            assert!(
                s.errors.len() == 1 && s.errors[0].starts_with("MLP seed 0: "),
                "{:?}",
                s.errors
            );
            assert!(
                !arch
                    .path()
                    .join(&cells[0].rel)
                    .join("trained.json")
                    .exists()
            );
        }
    }

    #[test]
    fn other_keys_lists_superseded_and_unplanned_without_touching_anything() {
        let arch = tempfile::tempdir().unwrap();
        let cells = run_dir(arch.path());
        let old = arch.path().join("cells/nri/seed0-eeeeeeeeeeeeeeee");
        write(&old.join("cell.json"), "{}");
        let foreign = arch.path().join("cells/gru/seed0-ffffffffffffffff");
        write(&foreign.join("cell.json"), "{}");
        std::fs::create_dir_all(arch.path().join("cells/empty")).unwrap();
        let (sup, unpl) = other_keys(&cells, arch.path()).unwrap();
        assert_eq!(sup, [PathBuf::from("cells/nri/seed0-eeeeeeeeeeeeeeee")]);
        assert_eq!(unpl, [PathBuf::from("cells/gru/seed0-ffffffffffffffff")]);
        assert!(old.is_dir() && foreign.is_dir() && arch.path().join("cells/empty").is_dir());
    }
}

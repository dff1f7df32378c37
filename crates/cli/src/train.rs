//! `smg train`: train one model on a data set file.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use smg_baselines::{FlatInput, LinearConfig, MlpConfig, ModelDims};
use smg_data::Dataset;
use smg_experiments::families::TRAIN_CHECKPOINT;
use smg_experiments::profile::FamilySettings;
use smg_experiments::registry::{ModelKind, ModelSpec};
use smg_experiments::standalone::{self, TrainOptions};
use smg_metrics::MAX_PERMUTATION_TYPES;

/// A model family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModelArg {
    /// LINEAR: ridge least squares on the last 5 frames and 6 actions.
    Linear,
    /// MLP baseline (two ReLU layers).
    Mlp,
    /// LSTM baseline (per node, shared parameters, 50-frame burn-in).
    Lstm,
    /// NRI with the Markovian MLP decoder.
    NriMlp,
    /// NRI with the GRU decoder (the SMG model).
    NriRnn,
    /// Repeat the last observed frame (no training; a reference).
    HoldLast,
}

impl ModelArg {
    /// The registry kind.
    pub fn kind(self) -> ModelKind {
        match self {
            ModelArg::Linear => ModelKind::Linear,
            ModelArg::Mlp => ModelKind::Mlp,
            ModelArg::Lstm => ModelKind::Lstm,
            ModelArg::NriMlp => ModelKind::NriMlp,
            ModelArg::NriRnn => ModelKind::NriRnn,
            ModelArg::HoldLast => ModelKind::HoldLast,
        }
    }
}

/// Train a forward model on a data set file and write it to a directory.
///
/// The files are `.smg` data sets (written by `smg simulate`, `smg data springs --format smg`,
/// or imported from NumPy with `smg data import-npy`), in original or normalised units: the
/// normalisation is fitted on the training file (unless it carries one) and stored with the
/// model. Defaults are the thesis' settings. Training checkpoints every epoch into
/// DIR/model/train.ckpt; rerun the same command to resume an interrupted training (a larger
/// --epochs continues it). The settings and the data files' checksums are kept in DIR/smg-train-request.json: a rerun with
/// other settings or other data is refused rather than mixed into the saved training.
///
/// The training-loop flags (--hidden, --epochs, --batch-size, --lr, --patience, --seed) do not
/// apply to linear (a least-squares fit; its optional refinement is set with --config) and,
/// with --stride and --config, not to hold-last; --supervised, --edge-types and
/// --encoder-frames apply to nri-mlp and nri-rnn only. Given where they do not apply (even at
/// their default values), they are refused rather than ignored.
///
/// --valid chooses the early-stopping epoch and the kept weights: give it a file you do not
/// evaluate on (e.g. one simulated with `smg simulate --config`), or the test score is
/// selected on the test set.
///
/// Example: smg train --model nri-rnn --train data/thesis/trainset.smg --valid
/// data/valid.smg --epochs 50 --out results/nri-rnn
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Model family.
    #[arg(long, value_enum)]
    pub model: ModelArg,
    /// NRI: decode on the ground-truth graph and train the encoder on it (needs edges).
    #[arg(long)]
    pub supervised: bool,
    /// NRI: number of edge types K, 2 to 8 (3 = none / toward tip / toward base).
    #[arg(long, default_value_t = 2)]
    pub edge_types: usize,
    /// Training data set (.smg).
    #[arg(long)]
    pub train: PathBuf,
    /// Validation data set (.smg), for early stopping and model selection.
    #[arg(long)]
    pub valid: PathBuf,
    /// Maximum epochs.
    #[arg(long, default_value_t = 200)]
    pub epochs: usize,
    /// Hidden width.
    #[arg(long, default_value_t = 256)]
    pub hidden: usize,
    /// Mini-batch size.
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    /// Learning rate (Adam).
    #[arg(long, default_value_t = 5e-4)]
    pub lr: f64,
    /// Early-stopping patience in epochs (0: none; 5 is the thesis code's).
    #[arg(long, default_value_t = 5)]
    pub patience: usize,
    /// Steps predicted in training.
    #[arg(long, default_value_t = 10)]
    pub prediction_steps: usize,
    /// Context frames before the predicted ones (models use their own burn-in out of these:
    /// LSTM the last min(50, C), NRI-rnn min(5, C), NRI-mlp the last 1, LINEAR/MLP their 5–6
    /// input frames).
    #[arg(long, default_value_t = 50)]
    pub context: usize,
    /// NRI encoder frames (frames 0 .. N of each sample; at most --context) [default: 50, or
    /// --context if smaller]. nri-mlp and nri-rnn only.
    #[arg(long)]
    pub encoder_frames: Option<usize>,
    /// Distance between training window starts.
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    /// Seed of initialisation, shuffling and sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A JSON file merged into the family's own configuration (see docs/experiments.md).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// The ids of the flags given on the command line (not defaulted), set by `main`.
    #[arg(skip)]
    pub given: Vec<String>,
}

/// Flags `model` does not read, as (argument id, flag): LINEAR is a least-squares fit (its
/// optional gradient refinement takes its settings from `--config`, `{"refine": {…}}`), and
/// hold-last has nothing to fit.
fn ignored_flags(model: ModelKind) -> &'static [(&'static str, &'static str)] {
    const LOOP: [(&str, &str); 6] = [
        ("hidden", "--hidden"),
        ("epochs", "--epochs"),
        ("batch_size", "--batch-size"),
        ("lr", "--lr"),
        ("patience", "--patience"),
        ("seed", "--seed"),
    ];
    // (--prediction-steps stays: it sizes the windows hold-last is checked and evaluated on.)
    const ALL: [(&str, &str); 8] = [
        LOOP[0],
        LOOP[1],
        LOOP[2],
        LOOP[3],
        LOOP[4],
        LOOP[5],
        ("stride", "--stride"),
        ("config", "--config"),
    ];
    match model {
        ModelKind::Linear => &LOOP,
        ModelKind::HoldLast => &ALL,
        _ => &[],
    }
}

/// Loads a `.smg` data set, with a hint for NumPy files.
pub fn load_data(path: &Path, flag: &str) -> anyhow::Result<Dataset> {
    if path.extension().is_some_and(|e| e == "npy") || path.is_dir() {
        bail!(
            "{flag} {}: expected a .smg data set; import NumPy files first with `smg data import-npy`",
            path.display()
        );
    }
    Dataset::load(path).with_context(|| format!("{flag}: loading {}", path.display()))
}

/// `--data` for the model of `rec`, which reads `rec.context` frames before it predicts:
/// loaded, with the model's state quantities and units, at least one sample and samples
/// longer than the context (`smg evaluate`, `smg predict`).
pub fn load_data_for(path: &Path, rec: &standalone::ModelRecord) -> anyhow::Result<Dataset> {
    let context = rec.context;
    let data = load_data(path, "--data")?;
    standalone::check_quantities(&data, rec.quantities.as_deref())
        .with_context(|| format!("--data {}", path.display()))?;
    if data.samples() == 0 {
        bail!("--data {}: the data set has no samples", path.display());
    }
    let frames = data.dims().frames;
    if frames <= context {
        bail!(
            "--data {}: samples of {frames} frames, but this model reads {context} context \
             frames before its first prediction; expected samples of at least {} frames",
            path.display(),
            context.saturating_add(1)
        );
    }
    Ok(data)
}

/// File (in the output directory) of the settings a training was started with.
pub const REQUEST_FILE: &str = "smg-train-request.json";

/// Rejects option values no training can use, naming the option.
fn validate(a: &TrainArgs) -> anyhow::Result<()> {
    crate::checks::at_least(&[
        ("--epochs", a.epochs, 1),
        ("--hidden", a.hidden, 1),
        ("--batch-size", a.batch_size, 1),
        ("--prediction-steps", a.prediction_steps, 1),
        ("--context", a.context, 1),
        ("--stride", a.stride, 1),
    ])?;
    if !(a.lr.is_finite() && a.lr > 0.0) {
        bail!("--lr {}: expected a finite number > 0", a.lr);
    }
    let kind = a.model.kind();
    let ignored: Vec<&str> = ignored_flags(kind)
        .iter()
        .filter(|(id, _)| a.given.iter().any(|g| g == id))
        .map(|&(_, flag)| flag)
        .collect();
    if !ignored.is_empty() {
        bail!(
            "{} {} not apply to --model {} ({}); leave {} out",
            ignored.join(", "),
            if ignored.len() == 1 { "does" } else { "do" },
            kind.name(),
            if kind == ModelKind::Linear {
                "a least-squares fit without a training loop; its optional gradient refinement \
                 takes its settings from --config, {\"refine\": {…}}"
            } else {
                "the untrained reference: it repeats the last context frame"
            },
            if ignored.len() == 1 { "it" } else { "them" }
        );
    }
    if !kind.is_nri() {
        // Given at all (as the flags above), not only with a value other than the default:
        // `--edge-types 2` for an MLP is as much a mistake as `--edge-types 3`.
        let given = |id: &str| a.given.iter().any(|g| g == id);
        let nri_only: Vec<&str> = [
            ("supervised", "--supervised", a.supervised),
            ("edge_types", "--edge-types", a.edge_types != 2),
        ]
        .iter()
        .filter(|&&(id, _, set)| set || given(id))
        .map(|&(_, flag, _)| flag)
        .collect();
        if !nri_only.is_empty() {
            bail!(
                "{} {} to nri-mlp and nri-rnn only, not --model {}",
                nri_only.join(" and "),
                if nri_only.len() == 1 {
                    "applies"
                } else {
                    "apply"
                },
                kind.name()
            );
        }
    }
    if let Some(n) = a.encoder_frames {
        if !kind.is_nri() {
            bail!("--encoder-frames applies to nri-mlp and nri-rnn only");
        }
        if n == 0 {
            bail!("--encoder-frames 0: expected at least 1");
        }
    }
    if a.edge_types < 2 || a.edge_types > MAX_PERMUTATION_TYPES {
        bail!(
            "--edge-types {}: expected 2 ..= {MAX_PERMUTATION_TYPES} (evaluation scores every \
             relabelling of the K types, K! of them)",
            a.edge_types
        );
    }
    if encoder_frames(a) > a.context {
        bail!(
            "--encoder-frames {}: expected at most --context {} (the encoder must not see predicted frames)",
            encoder_frames(a),
            a.context
        );
    }
    Ok(())
}

/// The default of `--encoder-frames`: the thesis' encoder sees 50 frames.
const DEFAULT_ENCODER_FRAMES: usize = 50;

/// The encoder frames a training uses: `--encoder-frames`, else 50 or `--context` if smaller
/// (for the non-NRI models, which have no encoder, the same default is recorded).
fn encoder_frames(a: &TrainArgs) -> usize {
    a.encoder_frames
        .unwrap_or(DEFAULT_ENCODER_FRAMES.min(a.context))
}

/// The context frames LINEAR and the MLP read (`max(state, action frames)` of their flat
/// input, the family's default overridden by `--config`'s `input`); `None` for the others.
fn flat_context_needed(
    kind: ModelKind,
    extra: &serde_json::Map<String, serde_json::Value>,
    action_dims: usize,
    config: Option<&Path>,
) -> anyhow::Result<Option<usize>> {
    let default = match kind {
        ModelKind::Linear => LinearConfig::default().input,
        ModelKind::Mlp => MlpConfig::default().input,
        _ => return Ok(None),
    };
    let mut input = serde_json::to_value(default)?;
    if let (Some(serde_json::Value::Object(o)), serde_json::Value::Object(m)) =
        (extra.get("input"), &mut input)
    {
        for (k, v) in o {
            m.insert(k.clone(), v.clone());
        }
    }
    let input: FlatInput = serde_json::from_value(input).with_context(|| {
        format!(
            "--config {}: field `input`: expected {{\"state_frames\": n, \"action_frames\": n, \"residual\": bool}}",
            config.map_or("-".into(), |p| p.display().to_string())
        )
    })?;
    Ok(Some(input.context_needed(ModelDims {
        nodes: 1,
        state_dims: 1,
        action_dims,
    })))
}

/// FNV-1a 64 of a file's bytes, as 16 hex digits.
fn file_checksum(path: &Path, flag: &str) -> anyhow::Result<String> {
    let bytes =
        std::fs::read(path).with_context(|| format!("{flag}: reading {}", path.display()))?;
    Ok(format!("{:016x}", smg_data::native::fnv1a64(&bytes)))
}

/// What must be the same for a rerun into the same directory to continue a training: every
/// setting the model reads but `--epochs` (a larger one extends the training), and the data
/// files' contents.
fn request(
    a: &TrainArgs,
    extra: &serde_json::Map<String, serde_json::Value>,
) -> anyhow::Result<serde_json::Value> {
    let mut req = serde_json::json!({
        "model": a.model.kind().name(),
        "supervised": a.supervised,
        "edge_types": a.edge_types,
        "hidden": a.hidden,
        "batch_size": a.batch_size,
        "lr": a.lr,
        "patience": a.patience,
        "prediction_steps": a.prediction_steps,
        "context": a.context,
        "encoder_frames": encoder_frames(a),
        "stride": a.stride,
        "seed": a.seed,
        "config": extra,
        "train_checksum": file_checksum(&a.train, "--train")?,
        "valid_checksum": file_checksum(&a.valid, "--valid")?,
    });
    drop_ignored(&mut req, a.model.kind());
    Ok(req)
}

/// Removes the settings `model` does not read (its [`ignored_flags`]) from a request: they
/// are no part of what a rerun must repeat. (A directory of an older `smg train`, which
/// recorded them — e.g. LINEAR trained with `--lr 0.01`, now refused — is then compared
/// without them too, instead of refusing both the old command and the one without the flag.)
fn drop_ignored(req: &mut serde_json::Value, model: ModelKind) {
    if let Some(m) = req.as_object_mut() {
        for (id, _) in ignored_flags(model) {
            m.remove(*id);
        }
    }
}

/// The fields in which `now` differs from `then`, as `field: then → now`.
fn differences(then: &serde_json::Value, now: &serde_json::Value) -> Vec<String> {
    let (Some(t), Some(n)) = (then.as_object(), now.as_object()) else {
        return vec![format!("{then} → {now}")];
    };
    let mut keys: Vec<&String> = t.keys().chain(n.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| t.get(*k) != n.get(*k))
        .map(|k| {
            let show = |v: Option<&serde_json::Value>| v.map_or("(none)".into(), |v| v.to_string());
            format!("{k}: {} → {}", show(t.get(k)), show(n.get(k)))
        })
        .collect()
}

/// Refuses to continue a training of `model` in `out` that was started with other settings or
/// data, and records this request for the next rerun.
fn guard_resume(out: &Path, req: &serde_json::Value, model: ModelKind) -> anyhow::Result<()> {
    if out.exists() && !out.is_dir() {
        bail!(
            "--out {}: expected a directory, found a file",
            out.display()
        );
    }
    let path = out.join(REQUEST_FILE);
    let started = out.join(standalone::MODEL_RECORD).is_file()
        || out.join("model").join(TRAIN_CHECKPOINT).is_file();
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let mut then: serde_json::Value = serde_json::from_str(&text).with_context(|| {
                format!("{}: not a training request of `smg train`", path.display())
            })?;
            // (another recorded model is a difference in "model" all the same)
            drop_ignored(&mut then, model);
            let diff = differences(&then, req);
            if started && !diff.is_empty() {
                bail!(
                    "--out {} holds a training started with other settings or data ({}); rerun \
                     with the same ones to resume it, or choose another --out (or delete the \
                     directory) to train anew",
                    out.display(),
                    diff.join("; ")
                );
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if started {
                eprintln!(
                    "note: {} holds a training without {REQUEST_FILE} (an older `smg train`); \
                     continuing it as if started with these settings",
                    out.display()
                );
            }
        }
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating --out {}", out.display()))?;
    let text = serde_json::to_string_pretty(req)? + "\n";
    smg_experiments::store::write_atomic(&path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// What of `--out` existed before this run touched it, so that a training refused before its
/// first checkpoint can leave the file system as it found it.
struct OutBefore {
    /// `--out` and its ancestors that did not exist, deepest first.
    created: Vec<PathBuf>,
    /// Whether `--out/model` existed.
    model_dir: bool,
    /// Whether the request file existed.
    request: bool,
    /// Whether the directory's lock file existed.
    lock: bool,
    /// Size and modification time of the training checkpoint, if one existed.
    checkpoint: Option<(u64, Option<std::time::SystemTime>)>,
}

/// Size and modification time of `out`'s training checkpoint, if it has one.
fn checkpoint_stamp(out: &Path) -> Option<(u64, Option<std::time::SystemTime>)> {
    let m = std::fs::metadata(out.join("model").join(TRAIN_CHECKPOINT)).ok()?;
    Some((m.len(), m.modified().ok()))
}

impl OutBefore {
    fn look(out: &Path) -> Self {
        let mut created = Vec::new();
        let mut p = Some(out);
        while let Some(d) = p {
            if d.as_os_str().is_empty() || d.exists() {
                break;
            }
            created.push(d.to_path_buf());
            p = d.parent();
        }
        Self {
            created,
            model_dir: out.join("model").exists(),
            request: out.join(REQUEST_FILE).exists(),
            lock: out.join(smg_experiments::store::LOCK_FILE).exists(),
            checkpoint: checkpoint_stamp(out),
        }
    }

    /// Removes what this run added, unless a training has started in `out` (a checkpoint or a
    /// model record exists). Only ever removes the request file this run wrote and directories
    /// that are empty.
    fn undo(&self, out: &Path) {
        if !self.lock {
            // still held by this process: removing the name leaves the lock to the end
            let _ = std::fs::remove_file(out.join(smg_experiments::store::LOCK_FILE));
        }
        let started = out.join(standalone::MODEL_RECORD).is_file()
            || out.join("model").join(TRAIN_CHECKPOINT).is_file();
        if started {
            // A training from before the request file (an older `smg train`) that this run
            // refused without training on: the request this run wrote is not that training's,
            // and would refuse the rerun with its real settings.
            if !self.request
                && self.checkpoint.is_some()
                && checkpoint_stamp(out) == self.checkpoint
            {
                let _ = std::fs::remove_file(out.join(REQUEST_FILE));
            }
            return;
        }
        if !self.request {
            let _ = std::fs::remove_file(out.join(REQUEST_FILE));
        }
        if !self.model_dir {
            // remove_dir refuses a non-empty directory: nothing but emptiness is removed.
            let _ = std::fs::remove_dir(out.join("model"));
        }
        for d in &self.created {
            let _ = std::fs::remove_dir(d);
        }
    }
}

/// Whether a training error comes from the family's configuration merged with `--config`
/// (`models.<family>.extra`), not from another setting.
fn is_config_error(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        matches!(
            c.downcast_ref::<smg_experiments::ExpError>(),
            Some(smg_experiments::ExpError::Config { field, .. })
                if field.starts_with("models.") && field.ends_with(".extra")
        )
    })
}

/// Reads the record of a model directory written by `smg train` (without loading the model),
/// for checking options against it before the work starts.
pub fn model_record(dir: &Path) -> anyhow::Result<standalone::ModelRecord> {
    let path = dir.join(standalone::MODEL_RECORD);
    smg_experiments::store::read_record(&path, standalone::MODEL_FORMAT)
        .with_context(|| format!("--checkpoint {}", dir.display()))?
        .with_context(|| {
            format!(
                "--checkpoint {}: no {} — not a model directory written by `smg train`",
                dir.display(),
                standalone::MODEL_RECORD
            )
        })
}

/// Runs `smg train`.
pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    validate(&a)?;
    let kind = a.model.kind();
    let extra = match &a.config {
        None => serde_json::Map::new(),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading --config {}", p.display()))?;
            match serde_json::from_str(&text)
                .with_context(|| format!("--config {}: expected a JSON object", p.display()))?
            {
                serde_json::Value::Object(m) => m,
                other => bail!(
                    "--config {}: expected a JSON object, found {other}",
                    p.display()
                ),
            }
        }
    };
    let settings = FamilySettings {
        hidden: a.hidden,
        epochs: a.epochs,
        batch_size: a.batch_size,
        lr: a.lr,
        patience: (a.patience > 0).then_some(a.patience),
        // One model, not a profile's rows: its dropouts come from --config
        // (`{"model": {"dropout": …, "encoder_dropout": …}}`).
        supervised_encoder_dropout: None,
        extra,
    };
    let train = crate::train::load_data(&a.train, "--train")?;
    let valid = crate::train::load_data(&a.valid, "--valid")?;
    if let Some(need) = flat_context_needed(
        kind,
        &settings.extra,
        train.dims().action_dims,
        a.config.as_deref(),
    )? && a.context < need
    {
        bail!(
            "--context {}: {} reads the last {need} frames before each prediction (its input's \
             state_frames and action_frames); expected --context {need} or more, or fewer \
             input frames in --config's `input`",
            a.context,
            kind.name()
        );
    }
    for (flag, path, ds) in [("--train", &a.train, &train), ("--valid", &a.valid, &valid)] {
        let frames = ds.dims().frames;
        if a.context.saturating_add(a.prediction_steps) > frames {
            let fix = if a.prediction_steps < frames {
                format!(
                    "choose a smaller --context (at most {})",
                    frames - a.prediction_steps
                )
            } else {
                format!(
                    "--prediction-steps alone needs more frames (at most {} leaves one context frame)",
                    frames.saturating_sub(1)
                )
            };
            bail!(
                "{flag} {}: samples of {frames} frames are shorter than --context {} + \
                 --prediction-steps {}; {fix}",
                path.display(),
                a.context,
                a.prediction_steps,
            );
        }
    }
    let req = request(&a, &settings.extra)?;
    let before = OutBefore::look(&a.out);
    if a.out.exists() && !a.out.is_dir() {
        bail!(
            "--out {}: expected a directory, found a file",
            a.out.display()
        );
    }
    // One training at a time in --out: two would interleave their checkpoints and leave a
    // model directory of mixed files. Held until this function returns.
    let _lock = match smg_experiments::store::DirLock::acquire(&a.out) {
        Ok(l) => {
            if let Some(note) = l.note() {
                eprintln!("{note}");
            }
            l
        }
        Err(e) => {
            if !matches!(e, smg_experiments::ExpError::Busy { .. }) {
                before.undo(&a.out);
            }
            return Err(e).with_context(|| format!("--out {}", a.out.display()));
        }
    };
    if let Err(e) = guard_resume(&a.out, &req, a.model.kind()) {
        // e.g. the request file could not be written after --out was created: the run
        // leaves the file system as it found it
        before.undo(&a.out);
        return Err(e);
    }
    let spec = ModelSpec::new(kind, a.supervised, a.edge_types, a.prediction_steps);
    eprintln!(
        "training {} on {} ({})",
        spec.label(),
        a.train.display(),
        train.dims().describe()
    );
    let rec = standalone::train(
        &train,
        &valid,
        &[&a.train, &a.valid],
        &TrainOptions {
            spec,
            settings,
            context: a.context,
            encoder_frames: encoder_frames(&a),
            stride: a.stride,
            seed: a.seed,
            out: a.out.clone(),
            progress: true,
        },
    )
    .map_err(|e| {
        // Refused before anything was trained (e.g. a --config of the wrong shape): leave no
        // trace of this run, so the directory is not mistaken for a started training.
        before.undo(&a.out);
        let e = anyhow::Error::from(e);
        match &a.config {
            Some(p) if is_config_error(&e) => e.context(format!("--config {}", p.display())),
            _ => e,
        }
    })
    .with_context(|| format!("training {}", a.model.kind().name()))?;
    outln!(
        "{}: {} parameters, {} epochs (best: epoch {}), {:.1} s → {}",
        rec.spec.label(),
        rec.params,
        rec.fit.epochs_done,
        rec.fit
            .best_epoch
            .map_or("—".to_string(), |e| (e + 1).to_string()),
        rec.fit.seconds,
        a.out.display()
    );
    Ok(())
}

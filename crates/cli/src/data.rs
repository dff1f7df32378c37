//! `smg data …`: import/export NumPy files, inspect data sets, generate the springs benchmark.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use smg_data::springs::{SpringsConfig, SpringsSplit, generate_springs};
use smg_data::{
    Dataset, NpyExport, NpyFloat, NpyImport, VelExport, VelMeaning, export_npy, import_npy,
};

/// `smg data` subcommands.
#[derive(Debug, Subcommand)]
pub enum DataCommand {
    /// Import one split of NRI/SMG `.npy` files (`loc_`, `vel_`, `edges_`) as a `.smg` file.
    ImportNpy(ImportNpyArgs),
    /// Export a `.smg` data set as NRI/SMG `.npy` files.
    ExportNpy(ExportNpyArgs),
    /// Print shapes, value ranges, edge counts, masks, normalisation and metadata of a `.smg` file.
    Inspect(InspectArgs),
    /// Generate the NRI springs benchmark (train/valid/test).
    Springs(SpringsArgs),
}

/// What the `vel_…` file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum VelArg {
    /// Velocities, appended to the predicted state (NRI springs).
    Velocities,
    /// Actions copied on every node (SMG soft hand: 4 cable commands).
    Actions,
    /// Do not read `vel_…`.
    Ignore,
}

/// Options of `smg data import-npy`.
#[derive(Debug, Args)]
pub struct ImportNpyArgs {
    /// Directory holding the `.npy` files.
    #[arg(long)]
    pub dir: PathBuf,
    /// Split name in the file names (`loc_{split}{suffix}.npy`).
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Suffix in the file names, e.g. `_springs5` or `_softtt`.
    #[arg(long, default_value = "")]
    pub suffix: String,
    /// What `vel_…` holds.
    #[arg(long, value_enum)]
    pub vel: VelArg,
    /// Do not mark all-zero nodes as absent.
    #[arg(long)]
    pub no_infer_mask: bool,
    /// Unit of the positions (e.g. `mm`).
    #[arg(long, default_value = "")]
    pub unit: String,
    /// Fit min–max normalisation on this data (use for the training split) and store it.
    #[arg(long, conflicts_with = "normalisation_from")]
    pub fit_normalisation: bool,
    /// Copy the normalisation stored in this `.smg` file (the training split).
    #[arg(long)]
    pub normalisation_from: Option<PathBuf>,
    /// Output `.smg` file.
    #[arg(long, short)]
    pub out: PathBuf,
}

/// What to write as `vel_…` on export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum VelOut {
    /// Actions if present, else the state after its first quantity, else nothing.
    Auto,
    /// The actions, copied on every present node.
    Actions,
    /// The state dims from `--state-split` on.
    State,
    /// No `vel_…` file.
    None,
}

/// Float type of exported files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DtypeArg {
    /// float64.
    F64,
    /// float32.
    F32,
}

/// Options of `smg data export-npy`.
#[derive(Debug, Args)]
pub struct ExportNpyArgs {
    /// Input `.smg` file.
    pub input: PathBuf,
    /// Output directory.
    #[arg(long)]
    pub dir: PathBuf,
    /// Split name in the file names (`loc_{split}{suffix}.npy`); default: the input file's
    /// name without `.smg`, so `test_springs5.smg` becomes `loc_test_springs5.npy`.
    #[arg(long)]
    pub split: Option<String>,
    /// Suffix in the file names.
    #[arg(long, default_value = "")]
    pub suffix: String,
    /// What to write as `vel_…`.
    #[arg(long, value_enum, default_value_t = VelOut::Auto)]
    pub vel: VelOut,
    /// With `--vel state`: `loc` gets state dims `0..K`, `vel` the rest.
    #[arg(long, value_name = "K")]
    pub state_split: Option<usize>,
    /// Float type of `loc_…` and `vel_…`.
    #[arg(long, value_enum, default_value_t = DtypeArg::F64)]
    pub dtype: DtypeArg,
    /// Convert a normalised data set back to original units before export.
    #[arg(long)]
    pub original_units: bool,
}

/// Options of `smg data inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The `.smg` file (or give `--npy-dir` to inspect a `.npy` split).
    #[arg(required_unless_present = "npy_dir")]
    pub input: Option<PathBuf>,
    /// Inspect the `.npy` split `loc_/vel_/edges_{split}{suffix}.npy` in this directory instead.
    #[arg(long, conflicts_with = "input")]
    pub npy_dir: Option<PathBuf>,
    /// With `--npy-dir`: split name [default: train].
    #[arg(long)]
    pub split: Option<String>,
    /// With `--npy-dir`: file name suffix [default: none].
    #[arg(long)]
    pub suffix: Option<String>,
    /// With `--npy-dir`: what `vel_…` holds [default: velocities].
    #[arg(long, value_enum)]
    pub vel: Option<VelArg>,
    /// Also list every sample (edge count, present nodes, configuration).
    #[arg(long)]
    pub per_sample: bool,
}

/// Output format of `smg data springs`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FormatArg {
    /// NRI `.npy` files (`loc_`, `vel_`, `edges_` per split).
    Npy,
    /// Native `.smg` files (`{split}{suffix}.smg`), normalisation fitted on train.
    Smg,
    /// Both.
    Both,
}

/// Options of `smg data springs`.
#[derive(Debug, Args)]
pub struct SpringsArgs {
    /// Number of balls.
    #[arg(long, default_value_t = 5)]
    pub balls: usize,
    /// Training samples.
    #[arg(long, default_value_t = 50_000)]
    pub train: usize,
    /// Validation samples.
    #[arg(long, default_value_t = 10_000)]
    pub valid: usize,
    /// Test samples.
    #[arg(long, default_value_t = 10_000)]
    pub test: usize,
    /// Simulation steps of train/valid trajectories (5,000 → 49 frames).
    #[arg(long, default_value_t = 5_000)]
    pub length: usize,
    /// Simulation steps of test trajectories (10,000 → 99 frames).
    #[arg(long, default_value_t = 10_000)]
    pub length_test: usize,
    /// Record every this many steps.
    #[arg(long, default_value_t = 100)]
    pub sample_freq: usize,
    /// Observation noise (NRI's `noise_var`, multiplies N(0, 1)).
    #[arg(long, default_value_t = 0.0)]
    pub noise_var: f64,
    /// Seed of all random streams.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Output directory.
    #[arg(long, short)]
    pub out: PathBuf,
    /// File name suffix (default `_springs{balls}`).
    #[arg(long)]
    pub suffix: Option<String>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = FormatArg::Npy)]
    pub format: FormatArg,
    /// Do not draw progress bars.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs an `smg data` subcommand.
pub fn run(cmd: DataCommand) -> Result<()> {
    match cmd {
        DataCommand::ImportNpy(a) => import(&a),
        DataCommand::ExportNpy(a) => export(&a),
        DataCommand::Inspect(a) => inspect(&a),
        DataCommand::Springs(a) => springs(&a),
    }
}

fn vel_meaning(v: VelArg) -> VelMeaning {
    match v {
        VelArg::Velocities => VelMeaning::Velocities,
        VelArg::Actions => VelMeaning::Actions,
        VelArg::Ignore => VelMeaning::Ignore,
    }
}

fn inspect(a: &InspectArgs) -> Result<()> {
    let (path, ds) = match (&a.input, &a.npy_dir) {
        (Some(input), _) => {
            // the .npy options would be silently ignored for a .smg file
            if a.split.is_some() || a.suffix.is_some() || a.vel.is_some() {
                bail!("--split, --suffix and --vel apply to --npy-dir only");
            }
            let ds = Dataset::load(input)
                .with_context(|| format!("cannot inspect {}", input.display()))?;
            (input.clone(), ds)
        }
        (None, Some(dir)) => {
            let opts = NpyImport {
                vel: vel_meaning(a.vel.unwrap_or(VelArg::Velocities)),
                ..NpyImport::default()
            };
            let split = a.split.as_deref().unwrap_or("train");
            let suffix = a.suffix.as_deref().unwrap_or("");
            let ds = import_npy(dir, split, suffix, &opts).with_context(|| {
                format!(
                    "cannot inspect split `{split}` (suffix `{suffix}`) in {}",
                    dir.display()
                )
            })?;
            (smg_data::NpyPaths::new(dir, split, suffix).loc, ds)
        }
        (None, None) => bail!("give a .smg file or --npy-dir"),
    };
    out!("{}", report(&path, &ds, a.per_sample));
    Ok(())
}

fn import(a: &ImportNpyArgs) -> Result<()> {
    // --out replaces its file: never one of the split's own files or the normalisation source
    let npy = smg_data::NpyPaths::new(&a.dir, &a.split, &a.suffix);
    let mut inputs = vec![
        ("the split's loc file", npy.loc.as_path()),
        ("the split's vel file", npy.vel.as_path()),
        ("the split's edges file", npy.edges.as_path()),
    ];
    if let Some(from) = &a.normalisation_from {
        inputs.push(("--normalisation-from", from.as_path()));
    }
    crate::paths::check_output("--out", &a.out, &inputs)?;
    let opts = NpyImport {
        vel: vel_meaning(a.vel),
        infer_mask: !a.no_infer_mask,
        position_unit: a.unit.clone(),
    };
    let mut ds = import_npy(&a.dir, &a.split, &a.suffix, &opts).with_context(|| {
        format!(
            "cannot import split `{}` (suffix `{}`) from {}",
            a.split,
            a.suffix,
            a.dir.display()
        )
    })?;
    if a.fit_normalisation {
        ds.fit_normalisation()
            .context("cannot fit the normalisation on the imported data")?;
    }
    if let Some(from) = &a.normalisation_from {
        let train = Dataset::load(from)
            .with_context(|| format!("cannot read the normalisation source {}", from.display()))?;
        if train.quantities() != ds.quantities() {
            // its ranges are of those quantities in those units (mm statistics on cm data
            // would normalise silently wrong)
            bail!(
                "--normalisation-from {}: its state quantities are {}, the imported data's {} \
                 (names, dimensions and units must agree; see --unit)",
                from.display(),
                smg_data::describe_quantities(train.quantities()),
                smg_data::describe_quantities(ds.quantities())
            );
        }
        let Some(norm) = train.normalisation() else {
            bail!(
                "{} has no stored normalisation (import the training split with --fit-normalisation)",
                from.display()
            );
        };
        ds.set_normalisation(Some(norm.clone())).with_context(|| {
            format!(
                "the normalisation of {} does not fit the imported data",
                from.display()
            )
        })?;
    }
    ds.save(&a.out)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    let d = ds.dims();
    outln!(
        "wrote {} ({} samples × {} frames × {} nodes, state {}, actions {})",
        a.out.display(),
        d.samples,
        d.frames,
        d.nodes,
        d.state_dims,
        d.action_dims
    );
    Ok(())
}

fn export(a: &ExportNpyArgs) -> Result<()> {
    let mut ds =
        Dataset::load(&a.input).with_context(|| format!("cannot read {}", a.input.display()))?;
    if a.original_units && ds.units() == smg_data::Units::Normalised {
        ds = ds
            .to_original()
            .context("cannot convert to original units")?;
    }
    let state_dims = ds.dims().state_dims;
    if let Some(k) = a.state_split
        && (k == 0 || k >= state_dims)
    {
        bail!(
            "--state-split {k}: expected 1 to {} ({} has {state_dims} state dims: loc gets \
             0..K, vel the rest)",
            state_dims.saturating_sub(1),
            a.input.display()
        );
    }
    let vel = match (a.vel, a.state_split) {
        (VelOut::State, Some(k)) => VelExport::StateAfter(k),
        (VelOut::State, None) => bail!("--vel state needs --state-split K"),
        (_, Some(_)) => bail!("--state-split only applies with --vel state"),
        (VelOut::Auto, None) => VelExport::Auto,
        (VelOut::Actions, None) => VelExport::Actions,
        (VelOut::None, None) => VelExport::None,
    };
    let opts = NpyExport {
        vel,
        float: match a.dtype {
            DtypeArg::F64 => NpyFloat::F64,
            DtypeArg::F32 => NpyFloat::F32,
        },
    };
    let split = match &a.split {
        Some(s) => s.clone(),
        None => a
            .input
            .file_stem()
            .and_then(|s| s.to_str())
            .filter(|s| !s.is_empty())
            .map(str::to_string)
            .with_context(|| {
                format!(
                    "{}: no file name to name the .npy files after; give --split",
                    a.input.display()
                )
            })?,
    };
    let npy = smg_data::NpyPaths::new(&a.dir, &split, &a.suffix);
    for out in [&npy.loc, &npy.vel, &npy.edges] {
        crate::paths::check_output("--dir", out, &[("the input", &a.input)])?;
    }
    let written = export_npy(&ds, &a.dir, &split, &a.suffix, &opts)
        .with_context(|| format!("cannot export {} to {}", a.input.display(), a.dir.display()))?;
    for p in written {
        outln!("wrote {}", p.display());
    }
    Ok(())
}

fn progress_bar(quiet: bool, len: u64, label: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len);
    if let Ok(style) =
        ProgressStyle::with_template("{prefix:>6} [{bar:40}] {pos}/{len} samples ({eta})")
    {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_prefix(label.to_string());
    pb
}

fn springs(a: &SpringsArgs) -> Result<()> {
    let cfg = SpringsConfig {
        balls: a.balls,
        sample_freq: a.sample_freq,
        noise_var: a.noise_var,
        ..SpringsConfig::default()
    };
    let suffix = a
        .suffix
        .clone()
        .unwrap_or_else(|| format!("_springs{}", a.balls));
    outln!(
        "springs: {cfg:?}; seed {}; train {} / valid {} / test {} samples; {} / {} steps",
        a.seed,
        a.train,
        a.valid,
        a.test,
        a.length,
        a.length_test
    );
    if a.train == 0 && matches!(a.format, FormatArg::Smg | FormatArg::Both) {
        bail!(
            "--train 0: the .smg files' normalisation is fitted on the training split; expected \
             at least 1 training sample (or --format npy)"
        );
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create output directory {}", a.out.display()))?;
    let mut normalisation = None;
    for (split, samples, length, length_flag) in [
        (SpringsSplit::Train, a.train, a.length, "--length"),
        (SpringsSplit::Valid, a.valid, a.length, "--length"),
        (SpringsSplit::Test, a.test, a.length_test, "--length-test"),
    ] {
        let pb = progress_bar(a.quiet, samples as u64, split.name());
        let tick = || pb.inc(1);
        let mut ds = generate_springs(&cfg, split, samples, length, a.seed, Some(&tick))
            .with_context(|| {
                format!(
                    "cannot generate the {0} split (--{0} {samples} samples, {length_flag} \
                     {length} steps, --balls {1}, --sample-freq {2}, --noise-var {3:?})",
                    split.name(),
                    a.balls,
                    a.sample_freq,
                    a.noise_var
                )
            })?;
        pb.finish_and_clear();
        if matches!(a.format, FormatArg::Npy | FormatArg::Both) {
            let written = export_npy(&ds, &a.out, split.name(), &suffix, &NpyExport::default())
                .with_context(|| format!("cannot write the {} split", split.name()))?;
            for p in written {
                outln!("wrote {}", p.display());
            }
        }
        if matches!(a.format, FormatArg::Smg | FormatArg::Both) {
            if split == SpringsSplit::Train {
                if samples > 0 {
                    normalisation = Some(
                        ds.fit_normalisation()
                            .context("cannot fit the normalisation on the training split")?
                            .clone(),
                    );
                }
            } else {
                ds.set_normalisation(normalisation.clone())?;
            }
            let path = a.out.join(format!("{}{suffix}.smg", split.name()));
            ds.save(&path)
                .with_context(|| format!("cannot write {}", path.display()))?;
            outln!("wrote {}", path.display());
        }
    }
    Ok(())
}

fn range_of<'a>(values: impl Iterator<Item = &'a f32>) -> Option<(f32, f32)> {
    values.fold(None, |acc, &v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

fn fmt_range(r: Option<(f32, f32)>) -> String {
    match r {
        Some((lo, hi)) => format!("[{lo:.6}, {hi:.6}]"),
        None => "(no values)".into(),
    }
}

fn histogram(counts: impl Iterator<Item = usize>) -> String {
    let mut h: BTreeMap<usize, usize> = BTreeMap::new();
    for c in counts {
        *h.entry(c).or_default() += 1;
    }
    h.iter()
        .map(|(k, v)| format!("{k}: {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The text `smg data inspect` prints.
pub fn report(path: &Path, ds: &Dataset, per_sample: bool) -> String {
    let d = ds.dims();
    let mut o = String::new();
    let _ = writeln!(o, "file         {}", path.display());
    let _ = writeln!(
        o,
        "shape        {} samples × {} frames × {} nodes; state dims {}; action dims {}",
        d.samples, d.frames, d.nodes, d.state_dims, d.action_dims
    );
    let _ = writeln!(o, "units        {}", ds.units().as_str());
    // State ranges per quantity and per dim, over present nodes.
    let _ = writeln!(o, "state        (present nodes, all frames)");
    let mut dim = 0;
    for q in ds.quantities() {
        let unit = if q.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", q.unit)
        };
        let mut per_dim = Vec::new();
        for k in dim..dim + q.dims {
            let values = (0..d.samples).flat_map(|s| {
                (0..d.frames).flat_map(move |t| {
                    (0..d.nodes)
                        .filter(move |&n| ds.sample_mask(s)[n])
                        .map(move |n| &ds.state_at(s, t, n)[k])
                })
            });
            per_dim.push(range_of(values));
        }
        let all = per_dim
            .iter()
            .flatten()
            .fold(None, |acc: Option<(f32, f32)>, &(lo, hi)| {
                Some(acc.map_or((lo, hi), |(a, b)| (a.min(lo), b.max(hi))))
            });
        let _ = writeln!(
            o,
            "  {:<10} dims {}..{}{unit}: {}  per dim: {}",
            q.name,
            dim,
            dim + q.dims,
            fmt_range(all),
            per_dim
                .iter()
                .map(|r| fmt_range(*r))
                .collect::<Vec<_>>()
                .join(" ")
        );
        dim += q.dims;
    }
    if ds.has_actions() {
        let per_dim: Vec<String> = (0..d.action_dims)
            .map(|f| fmt_range(range_of(ds.actions().iter().skip(f).step_by(d.action_dims))))
            .collect();
        let _ = writeln!(
            o,
            "actions      {}  per dim: {}",
            fmt_range(range_of(ds.actions().iter())),
            per_dim.join(" ")
        );
    } else {
        let _ = writeln!(o, "actions      none");
    }
    match ds.edges() {
        Some(edges) => {
            let counts: Vec<usize> = (0..d.samples)
                .map(|s| ds.edge_count(s).unwrap_or(0))
                .collect();
            let mut types: BTreeMap<u8, usize> = BTreeMap::new();
            for &e in edges {
                *types.entry(e).or_default() += 1;
            }
            let n = d.nodes;
            let symmetric = (0..d.samples).all(|s| {
                let e = &edges[s * n * n..(s + 1) * n * n];
                (0..n).all(|i| (0..n).all(|j| e[i * n + j] == e[j * n + i]))
            });
            let total: usize = counts.iter().sum();
            let _ = writeln!(
                o,
                "edges        directed edges per sample: min {}, mean {:.3}, max {} (of {} possible)",
                counts.iter().min().copied().unwrap_or(0),
                if d.samples > 0 {
                    total as f64 / d.samples as f64
                } else {
                    0.0
                },
                counts.iter().max().copied().unwrap_or(0),
                n * (n - 1)
            );
            let _ = writeln!(
                o,
                "             count histogram {{{}}}; entries by type {{{}}}; symmetric: {}",
                histogram(counts.iter().copied()),
                types
                    .iter()
                    .map(|(k, v)| format!("{k}: {v}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                if symmetric { "yes" } else { "no" }
            );
        }
        None => {
            let _ = writeln!(o, "edges        none (no ground-truth graph)");
        }
    }
    let masks: BTreeMap<Vec<bool>, usize> = (0..d.samples).fold(BTreeMap::new(), |mut m, s| {
        *m.entry(ds.sample_mask(s).to_vec()).or_default() += 1;
        m
    });
    let _ = writeln!(
        o,
        "mask         present nodes per sample {{{}}}; {} distinct masks",
        histogram((0..d.samples).map(|s| ds.present_nodes(s))),
        masks.len()
    );
    for (m, count) in masks.iter().filter(|(m, _)| m.iter().any(|p| !p)).take(8) {
        let absent: Vec<String> = m
            .iter()
            .enumerate()
            .filter(|(_, p)| !**p)
            .map(|(k, _)| k.to_string())
            .collect();
        let _ = writeln!(
            o,
            "             {count} samples with absent nodes [{}]",
            absent.join(", ")
        );
    }
    match ds.normalisation() {
        Some(norm) => {
            let _ = writeln!(
                o,
                "normalisation (min–max to [−1, 1], fitted on training data)"
            );
            for (q, r) in ds.quantities().iter().zip(&norm.state) {
                let unit = if q.unit.is_empty() {
                    "units"
                } else {
                    q.unit.as_str()
                };
                let _ = writeln!(
                    o,
                    "  {:<10} [{}, {}]  squared-error factor {:.6e} ({unit}² per normalised²)",
                    r.name,
                    r.range.min,
                    r.range.max,
                    r.range.squared_error_factor()
                );
            }
            if let Some(a) = &norm.actions {
                let _ = writeln!(o, "  {:<10} [{}, {}]", "actions", a.min, a.max);
            }
        }
        None => {
            let _ = writeln!(o, "normalisation none");
        }
    }
    let mut configs: BTreeMap<&str, usize> = BTreeMap::new();
    let mut motions: BTreeMap<&str, usize> = BTreeMap::new();
    let mut materials: BTreeMap<&str, usize> = BTreeMap::new();
    for m in ds.meta() {
        *configs.entry(m.configuration.as_str()).or_default() += 1;
        *motions.entry(m.motion.as_str()).or_default() += 1;
        *materials.entry(m.material.as_str()).or_default() += 1;
    }
    let list = |m: &BTreeMap<&str, usize>| {
        let mut items: Vec<String> = m
            .iter()
            .take(10)
            .map(|(k, v)| format!("{}: {v}", if k.is_empty() { "(none)" } else { k }))
            .collect();
        if m.len() > 10 {
            items.push(format!("… {} more", m.len() - 10));
        }
        items.join(", ")
    };
    let _ = writeln!(o, "meta         configurations {{{}}}", list(&configs));
    let _ = writeln!(o, "             motions {{{}}}", list(&motions));
    let _ = writeln!(o, "             materials {{{}}}", list(&materials));
    // The simulator's time base and solver health, where the samples record them.
    let mut periods: BTreeMap<&str, usize> = BTreeMap::new();
    let mut fallbacks: Option<u64> = None;
    for m in ds.meta() {
        if let Some(p) = m.extra.get("frame_period_s") {
            *periods.entry(p.as_str()).or_default() += 1;
        }
        if let Some(n) = m
            .extra
            .get("solver_fallbacks")
            .and_then(|v| v.parse::<u64>().ok())
        {
            fallbacks = Some(fallbacks.unwrap_or(0).saturating_add(n));
        }
    }
    if !periods.is_empty() {
        let _ = writeln!(o, "             frame period [s] {{{}}}", list(&periods));
    }
    if let Some(n) = fallbacks {
        let _ = writeln!(
            o,
            "             solver fallbacks {n} (steps that dropped the geometric stiffness)"
        );
    }
    if per_sample {
        let _ = writeln!(
            o,
            "samples      index, edges, present nodes, configuration, motion, seed"
        );
        for s in 0..d.samples {
            let m = &ds.meta()[s];
            let _ = writeln!(
                o,
                "  {s:>6} {:>5} {:>3} {} {} {}",
                ds.edge_count(s).map_or("-".to_string(), |c| c.to_string()),
                ds.present_nodes(s),
                m.configuration,
                m.motion,
                m.seed.map_or("-".to_string(), |x| x.to_string())
            );
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use smg_data::{DatasetParts, Dims, Quantity};

    #[test]
    fn report_lists_shapes_edges_masks_and_normalisation() {
        let dims = Dims {
            samples: 2,
            frames: 2,
            nodes: 3,
            state_dims: 1,
            action_dims: 1,
        };
        let mut ds = Dataset::from_parts(DatasetParts {
            dims,
            quantities: vec![Quantity::new("position", 1, "mm")],
            state: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 1.0, 2.0, 0.0, 3.0, 4.0, 0.0],
            actions: vec![0.0, 1.0, 0.5, 0.25],
            edges: Some(vec![0, 1, 0, 1, 0, 1, 0, 1, 0, 0, 1, 0, 1, 0, 0, 0, 0, 0]),
            mask: Some(vec![true, true, true, true, true, false]),
            ..DatasetParts::default()
        })
        .unwrap();
        ds.fit_normalisation().unwrap();
        let r = report(Path::new("x.smg"), &ds, true);
        assert!(r.contains("2 samples × 2 frames × 3 nodes"), "{r}");
        assert!(r.contains("min 2, mean 3.000, max 4"), "{r}");
        assert!(r.contains("symmetric: yes"), "{r}");
        assert!(r.contains("present nodes per sample {2: 1, 3: 1}"), "{r}");
        assert!(r.contains("1 samples with absent nodes [2]"), "{r}");
        assert!(r.contains("[1.000000, 6.000000]"), "{r}");
        assert!(r.contains("squared-error factor 6.25"), "{r}");
        assert!(r.contains("mm²"), "{r}");
    }
}

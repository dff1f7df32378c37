//! `smg simulate …`: the beam-FE soft-hand simulator (crate `smg-softhand`).
//!
//! - `smg simulate --suite thesis --out DIR [--seed S] [--npy]`: the thesis' six data sets;
//! - `smg simulate --config HAND.json --out FILE.smg`: one custom hand (see
//!   `smg_softhand::suite::HandRun` for the JSON fields; missing fields take the suite defaults);
//! - `smg simulate --plot --out FILE.svg [--input FILE.smg] [--sample K]`: an SVG of one
//!   sample's points and trails (without `--input`, Trainset sample K is simulated).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use plotters::prelude::*;
use smg_data::Dataset;
use smg_softhand::suite::{
    ALL_SETS, HandRun, SetName, SuiteConfig, WriteOptions, generate_sample, write_suite,
};

/// Which suite to generate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Suite {
    /// The six data sets of the thesis (§5.1.3): Trainset and Testsets 0–4, 1,488 samples.
    Thesis,
}

/// Options of `smg simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Generate a whole suite of data sets into the directory `--out`.
    #[arg(long, value_enum, conflicts_with_all = ["config", "plot"])]
    pub suite: Option<Suite>,
    /// Simulate one custom hand described by this JSON file; writes the `.smg` file `--out`.
    #[arg(long, conflicts_with = "plot")]
    pub config: Option<PathBuf>,
    /// Draw an SVG (`--out`) of one sample's points and their trails.
    #[arg(long)]
    pub plot: bool,
    /// With `--plot`: the `.smg` data set to draw from (default: simulate a Trainset sample).
    #[arg(long, requires = "plot")]
    pub input: Option<PathBuf>,
    /// With `--plot`: the sample index [default: 0].
    #[arg(long)]
    pub sample: Option<usize>,
    /// Output directory (`--suite`), `.smg` file (`--config`) or `.svg` file (`--plot`).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Global seed (overrides the one of the configuration; with `--plot`, of the simulated
    /// sample, so not with `--input`).
    #[arg(long, conflicts_with = "input")]
    pub seed: Option<u64>,
    /// With `--suite`: also export every set as NRI/SMG `.npy` files.
    #[arg(long)]
    pub npy: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `smg simulate`.
pub fn run(a: SimulateArgs) -> Result<()> {
    // Options of one mode given in another would be silently ignored.
    if a.npy && a.suite.is_none() {
        bail!("--npy applies to --suite only (export the suite's sets as .npy files)");
    }
    if a.sample.is_some() && !a.plot {
        bail!("--sample applies to --plot only (the sample to draw)");
    }
    if a.suite.is_some() {
        suite(&a)
    } else if let Some(cfg) = &a.config {
        custom(&a, cfg)
    } else if a.plot {
        plot(&a)
    } else {
        bail!("smg simulate: give one of --suite thesis, --config FILE or --plot")
    }
}

fn bar(quiet: bool, len: u64) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len);
    if let Ok(style) =
        ProgressStyle::with_template("{msg:>9} [{bar:40}] {pos}/{len} trajectories ({eta})")
    {
        pb.set_style(style.progress_chars("=> "));
    }
    pb
}

fn suite(a: &SimulateArgs) -> Result<()> {
    let mut cfg = SuiteConfig::default();
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    outln!(
        "smg simulate --suite thesis: seed {}, {} frames × {} steps of {} ms, materials {}",
        cfg.seed,
        cfg.timing.frames,
        cfg.timing.substeps,
        cfg.params.dt * 1000.0,
        cfg.materials
            .iter()
            .map(|m| format!("(E {} kPa, ν {})", m.young_kpa, m.poisson))
            .collect::<Vec<_>>()
            .join(" ")
    );
    let total: usize = ALL_SETS.iter().map(|s| s.samples()).sum();
    let pb = bar(a.quiet, total as u64);
    let start = Instant::now();
    let written = write_suite(&cfg, &a.out, WriteOptions { npy: a.npy }, &|set, _, _| {
        pb.set_message(set.file_stem());
        pb.inc(1);
    })
    .with_context(|| format!("generating the thesis suite into {}", a.out.display()))?;
    pb.finish_and_clear();
    outln!(
        "simulated {total} trajectories in {:.2} s; the full configuration is in {}",
        start.elapsed().as_secs_f64(),
        a.out.join("suite.json").display()
    );
    for p in written {
        outln!("wrote {}", p.display());
    }
    Ok(())
}

fn custom(a: &SimulateArgs, path: &std::path::Path) -> Result<()> {
    crate::paths::check_output("--out", &a.out, &[("--config", path)])?;
    let mut run = HandRun::from_json_file(path)?;
    if let Some(s) = a.seed {
        run.suite.seed = s;
    }
    outln!(
        "smg simulate --config {}: slots {:?}, E {:?} kPa, ν {:?}, motion {}, {} samples, seed {}",
        path.display(),
        run.slots,
        run.young_kpa,
        run.poisson,
        run.motion,
        run.samples,
        run.suite.seed
    );
    let pb = bar(a.quiet, run.samples as u64);
    pb.set_message("hand");
    let ds = run.generate(&|_| pb.inc(1))?;
    pb.finish_and_clear();
    ds.save(&a.out)
        .with_context(|| format!("writing {}", a.out.display()))?;
    outln!("wrote {}", a.out.display());
    Ok(())
}

fn plot(a: &SimulateArgs) -> Result<()> {
    if !a
        .out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("svg"))
    {
        bail!(
            "--out {}: --plot writes an SVG; expected a file name ending in .svg",
            a.out.display()
        );
    }
    if let Some(input) = &a.input {
        crate::paths::check_output("--out", &a.out, &[("--input", input)])?;
    }
    let sample = a.sample.unwrap_or(0);
    let (ds, k) = match &a.input {
        Some(p) => (
            Dataset::load(p).with_context(|| format!("reading {}", p.display()))?,
            sample,
        ),
        None => {
            let n = SetName::Trainset.samples();
            if sample >= n {
                bail!(
                    "--sample {sample}: expected an index below {n} (the Trainset's samples, \
                     simulated when there is no --input)"
                );
            }
            let mut cfg = SuiteConfig::default();
            if let Some(s) = a.seed {
                cfg.seed = s;
            }
            (generate_sample(&cfg, SetName::Trainset, sample)?, 0)
        }
    };
    if k >= ds.samples() {
        bail!(
            "--sample {k} is out of range: the data set has {} samples",
            ds.samples()
        );
    }
    match ds.quantities().first() {
        Some(q) if q.dims == 3 => {}
        q => bail!(
            "--plot needs a state whose first quantity is a 3-D position; the data set's is {}",
            q.map_or("missing".to_string(), |q| format!(
                "`{}` with {} dims",
                q.name, q.dims
            ))
        ),
    }
    let svg = draw(&ds, k).with_context(|| format!("drawing {}", a.out.display()))?;
    // Drawn in memory and written whole: an error leaves no partial file behind.
    smg_experiments::store::write_atomic(&a.out, svg.as_bytes())
        .with_context(|| format!("writing {}", a.out.display()))?;
    outln!("wrote {}", a.out.display());
    Ok(())
}

/// Front view (x, y) and top view (x, z) of sample `k`: trails of every present node, its
/// last position, and the ground-truth edges at the last frame; the SVG document.
fn draw(ds: &Dataset, k: usize) -> Result<String> {
    let d = ds.dims();
    let mask = ds.sample_mask(k).to_vec();
    let present: Vec<usize> = (0..d.nodes).filter(|&n| mask[n]).collect();
    if present.is_empty() {
        bail!("sample {k} has no present nodes");
    }
    let pos = |t: usize, n: usize| {
        let p = ds.state_at(k, t, n);
        (p[0] as f64, p[1] as f64, p[2] as f64)
    };
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    for t in 0..d.frames {
        for &n in &present {
            let p = pos(t, n);
            for (i, v) in [p.0, p.1, p.2].into_iter().enumerate() {
                lo[i] = lo[i].min(v);
                hi[i] = hi[i].max(v);
            }
        }
    }
    let meta = &ds.meta()[k];
    let title = format!(
        "{} · {} · {} (sample {k}, {} frames)",
        meta.configuration, meta.material, meta.motion, d.frames
    );
    let unit = match ds.quantities().first() {
        Some(q) if !q.unit.is_empty() => q.unit.clone(),
        _ => "original units".to_string(),
    };
    let mut svg = String::new();
    draw_into(&mut svg, ds, k, &present, &title, &unit, (lo, hi))?;
    Ok(svg)
}

/// Draws the two views of [`draw`] into `svg`.
fn draw_into(
    svg: &mut String,
    ds: &Dataset,
    k: usize,
    present: &[usize],
    title: &str,
    unit: &str,
    (lo, hi): ([f64; 3], [f64; 3]),
) -> Result<()> {
    let d = ds.dims();
    let pad = 5.0;
    let pos = |t: usize, n: usize| {
        let p = ds.state_at(k, t, n);
        (p[0] as f64, p[1] as f64, p[2] as f64)
    };
    let root = SVGBackend::with_string(svg, (1200, 620)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 20))?;
    let panels = root.split_evenly((1, 2));
    let (x_label, y_label, z_label) = (
        format!("x ({unit})"),
        format!("y ({unit})"),
        format!("z ({unit})"),
    );
    let views = [
        ("front view", 1usize, y_label.as_str()),
        ("top view", 2usize, z_label.as_str()),
    ];
    let colours = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
    let last = d.frames - 1;
    let edges = ds.sample_edges(k).map(|e| e.to_vec());
    for (panel, (name, axis, label)) in panels.iter().zip(views) {
        let coord = |p: (f64, f64, f64)| if axis == 1 { (p.0, p.1) } else { (p.0, p.2) };
        let mut chart = ChartBuilder::on(panel)
            .caption(name, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(lo[0] - pad..hi[0] + pad, lo[axis] - pad..hi[axis] + pad)?;
        chart
            .configure_mesh()
            .x_desc(x_label.as_str())
            .y_desc(label)
            .draw()?;
        if let Some(e) = &edges {
            for &i in present {
                for &j in present {
                    if i < j && (e[i * d.nodes + j] != 0 || e[j * d.nodes + i] != 0) {
                        chart.draw_series(LineSeries::new(
                            [coord(pos(last, i)), coord(pos(last, j))],
                            BLACK.stroke_width(2),
                        ))?;
                    }
                }
            }
        }
        for &n in present {
            let colour = colours[(n / 3) % colours.len()];
            chart.draw_series(LineSeries::new(
                (0..d.frames).map(|t| coord(pos(t, n))),
                colour.mix(0.6),
            ))?;
            chart.draw_series(std::iter::once(Circle::new(
                coord(pos(last, n)),
                4,
                colour.filled(),
            )))?;
        }
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(out: PathBuf) -> SimulateArgs {
        SimulateArgs {
            suite: None,
            config: None,
            plot: false,
            input: None,
            sample: None,
            out,
            seed: None,
            npy: false,
            quiet: true,
        }
    }

    #[test]
    fn custom_hand_writes_a_data_set_and_plot_draws_it() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = dir.path().join("hand.json");
        std::fs::write(
            &cfg,
            r#"{"slots": [0, 4, 8], "samples": 2, "motion": "tri+sincos",
                "suite": {"timing": {"frames": 12, "substeps": 4}}}"#,
        )
        .unwrap();
        let smg = dir.path().join("hand.smg");
        run(SimulateArgs {
            config: Some(cfg),
            seed: Some(3),
            ..args(smg.clone())
        })
        .unwrap();
        let ds = Dataset::load(&smg).unwrap();
        assert_eq!((ds.samples(), ds.dims().frames), (2, 12));
        assert_eq!(ds.present_nodes(0), 9);
        let svg = dir.path().join("hand.svg");
        run(SimulateArgs {
            plot: true,
            input: Some(smg.clone()),
            sample: Some(1),
            ..args(svg.clone())
        })
        .unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.starts_with("<svg") && text.contains("tri+sincos"));
        // out-of-range sample and missing mode are errors
        assert!(
            run(SimulateArgs {
                plot: true,
                input: Some(smg.clone()),
                sample: Some(2),
                ..args(svg.clone())
            })
            .is_err()
        );
        assert!(run(args(svg)).is_err());
        let e = run(SimulateArgs {
            npy: true,
            ..args(dir.path().join("x.smg"))
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("--npy"), "{e}");
        let e = run(SimulateArgs {
            suite: Some(Suite::Thesis),
            sample: Some(3),
            ..args(dir.path().join("suite"))
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("--sample"), "{e}");
        // A plot is an SVG: another extension is refused before any work.
        let png = dir.path().join("hand.png");
        let e = run(SimulateArgs {
            plot: true,
            input: Some(smg),
            ..args(png.clone())
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains(".svg"), "{e}");
        assert!(!png.exists());
    }
}

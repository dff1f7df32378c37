//! Cache, resume, report and regression logic on tiny synthetic cells (seconds).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::collections::BTreeMap;
use std::path::Path;

use smg_experiments::data::{SuiteData, TEST_SETS};
use smg_experiments::experiments::Experiment;
use smg_experiments::profile::Profile;
use smg_experiments::registry::ModelKind;
use smg_experiments::regress::{self, ClaimStatus, Fixture, Tolerances};
use smg_experiments::runner::{self, CellStatus, RunOptions};
use smg_experiments::{ExpError, report, synthetic};

fn profile(eval_stride: usize) -> Profile {
    Profile::from_toml(
        &format!(
            r#"
name = "unit"
seeds = 1
[data]
valid_every = 4
[protocol]
context = 10
encoder_frames = 10
train_stride = 10
eval_stride = {eval_stride}
eval_horizon = 12
eval_batch = 7
prediction_steps = 10
prediction_step_sweep = [5, 10]
edge_type_sweep = [2, 3]
[models.linear]
hidden = 4
epochs = 1
batch_size = 8
lr = 1e-3
[models.mlp]
hidden = 4
epochs = 2
batch_size = 8
lr = 1e-3
[models.lstm]
hidden = 4
epochs = 1
batch_size = 8
lr = 1e-3
[models.nri-mlp]
hidden = 4
epochs = 1
batch_size = 8
lr = 1e-3
[models.nri-rnn]
hidden = 4
epochs = 2
batch_size = 8
lr = 1e-3
"#
        ),
        Path::new("unit.toml"),
    )
    .unwrap()
}

fn data(p: &Profile) -> SuiteData {
    let tests: BTreeMap<String, _> = TEST_SETS
        .iter()
        .enumerate()
        .map(|(i, t)| {
            (
                t.to_string(),
                synthetic::hand_like(6, 100, 10 + i as u64).unwrap(),
            )
        })
        .collect();
    SuiteData::from_sets(
        "synthetic".into(),
        &p.data,
        synthetic::hand_like(12, 100, 0).unwrap(),
        tests,
    )
    .unwrap()
}

fn opts(out: &Path) -> RunOptions {
    RunOptions {
        out: out.to_path_buf(),
        revision: "test".into(),
        ..RunOptions::default()
    }
}

#[test]
fn second_run_reuses_cells_and_a_changed_configuration_recomputes() {
    let dir = tempfile::tempdir().unwrap();
    let p = profile(20);
    let d = data(&p);
    let first = runner::run_with_data(&p, &d, &opts(dir.path())).unwrap();
    let planned: usize = first.cells.iter().map(|c| c.evals.len()).sum();
    assert_eq!(first.work.trained, first.cells.len());
    assert_eq!(first.work.evaluated, planned);
    assert_eq!(
        (first.work.not_run, first.work.failed),
        (0, 0),
        "{:?}",
        first.cells
    );
    // Every fit records its wall time, also one without a training loop (LINEAR's least
    // squares, 0 epochs).
    for c in first.cells.iter().filter(|c| c.spec.kind.is_trained()) {
        let fit = c.fit.as_ref().unwrap();
        assert!(fit.seconds > 0.0, "{}: {fit:?}", c.spec.label());
    }
    let again = runner::run_with_data(&p, &d, &opts(dir.path())).unwrap();
    assert_eq!(
        (again.work.trained, again.work.loaded),
        (0, first.cells.len())
    );
    assert_eq!((again.work.evaluated, again.work.reused), (0, planned));
    assert_eq!(regress::collect(&first), regress::collect(&again));

    // A finished cell needs its records alone: without its checkpoint files (an archived
    // run, `cargo xtask archive`) it is reused as it is, neither retrained nor re-evaluated.
    let root = dir.path().join("unit");
    for c in first.cells.iter().filter(|c| c.spec.kind.is_trained()) {
        let model = runner::cell_dir(&root, &c.spec, c.seed_index, &c.key).join("model");
        assert!(model.is_dir(), "{}", model.display());
        std::fs::rename(&model, model.with_extension("away")).unwrap();
    }
    let records_only = runner::run_with_data(&p, &d, &opts(dir.path())).unwrap();
    assert_eq!(
        (records_only.work.trained, records_only.work.evaluated),
        (0, 0)
    );
    assert_eq!(records_only.work.reused, planned);
    assert_eq!(regress::collect(&first), regress::collect(&records_only));
    // Such a cell that needs an evaluation it lacks is trained again (deterministically: the
    // same model, the same metrics).
    let lstm = first
        .cells
        .iter()
        .find(|c| c.spec.kind == smg_experiments::registry::ModelKind::Lstm)
        .unwrap();
    let lstm_dir = runner::cell_dir(&root, &lstm.spec, lstm.seed_index, &lstm.key);
    std::fs::remove_file(lstm_dir.join("eval-testset0.json")).unwrap();
    let retrained = runner::run_with_data(&p, &d, &opts(dir.path())).unwrap();
    assert_eq!((retrained.work.trained, retrained.work.evaluated), (1, 1));
    let (a, b) = (regress::collect(&first), regress::collect(&retrained));
    for (k, v) in &a {
        assert_eq!(v.to_bits(), b[k].to_bits(), "{k}");
    }
    // Put the checkpoints back for the resumption checks below.
    for c in first.cells.iter().filter(|c| c.spec.kind.is_trained()) {
        let model = runner::cell_dir(&root, &c.spec, c.seed_index, &c.key).join("model");
        std::fs::remove_dir_all(&model).unwrap();
        std::fs::rename(model.with_extension("away"), &model).unwrap();
    }

    // A training interrupted after its last checkpoint but before `trained.json`: it resumes
    // from the checkpoint and reproduces the same model bit for bit.
    let nri = first
        .cells
        .iter()
        .find(|c| c.spec.kind == smg_experiments::registry::ModelKind::NriRnn && !c.spec.supervised)
        .unwrap();
    let nri_dir = dir
        .path()
        .join("unit/cells")
        .join(nri.spec.slug())
        .join(format!("seed0-{}", nri.key));
    std::fs::remove_file(nri_dir.join("trained.json")).unwrap();
    for e in std::fs::read_dir(&nri_dir).unwrap() {
        let e = e.unwrap().path();
        if e.file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with("eval-")
        {
            std::fs::remove_file(e).unwrap();
        }
    }
    let resumed = runner::run_with_data(&p, &d, &opts(dir.path())).unwrap();
    assert_eq!(resumed.work.trained, 1);
    assert_eq!(resumed.work.evaluated, nri.evals.len());
    let (a, b) = (regress::collect(&first), regress::collect(&resumed));
    for (k, v) in &a {
        assert_eq!(v.to_bits(), b[k].to_bits(), "{k}");
    }

    // An interrupted run: one evaluation record is missing -> only it is recomputed.
    let cell = first
        .cells
        .iter()
        .find(|c| c.status == CellStatus::Done)
        .unwrap();
    let cell_dir = dir
        .path()
        .join("unit/cells")
        .join(cell.spec.slug())
        .join(format!("seed0-{}", cell.key));
    std::fs::remove_file(cell_dir.join("eval-testset3.json")).unwrap();
    let resumed = runner::run_with_data(&p, &d, &opts(dir.path())).unwrap();
    assert_eq!(
        (resumed.work.evaluated, resumed.work.reused),
        (1, planned - 1)
    );
    assert_eq!(regress::collect(&first), regress::collect(&resumed));

    // A changed evaluation protocol re-evaluates everything.
    let changed = runner::run_with_data(&profile(5), &d, &opts(dir.path())).unwrap();
    assert_eq!((changed.work.evaluated, changed.work.trained), (planned, 0));
    assert_ne!(regress::collect(&first), regress::collect(&changed));

    // Changed data (another key) retrains.
    let mut d2 = d.clone();
    d2.key = "other".into();
    let retrained = runner::run_with_data(&p, &d2, &opts(dir.path())).unwrap();
    assert_eq!(retrained.work.trained, first.cells.len());

    // A damaged record is an error naming the file, never silently used.
    std::fs::write(cell_dir.join("eval-testset1.json"), "{ torn").unwrap();
    let err = runner::run_with_data(&p, &d, &opts(dir.path()))
        .map(|r| {
            r.cells
                .iter()
                .find_map(|c| match &c.status {
                    CellStatus::Failed { message } => Some(message.clone()),
                    _ => None,
                })
                .unwrap_or_default()
        })
        .unwrap();
    assert!(err.contains("eval-testset1.json"), "{err}");
}

#[test]
fn runs_are_deterministic_whatever_the_jobs_and_only_selects_experiments() {
    let p = profile(20);
    let d = data(&p);
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let one = |out: &Path, jobs: usize| RunOptions {
        jobs: std::num::NonZeroUsize::new(jobs),
        ..opts(out)
    };
    // One cell at a time against three at once: the same numbers bit for bit, in every cell
    // and in every stored evaluation record.
    let ra = runner::run_with_data(&p, &d, &one(a.path(), 1)).unwrap();
    let rb = runner::run_with_data(&p, &d, &one(b.path(), 3)).unwrap();
    let (ma, mb) = (regress::collect(&ra), regress::collect(&rb));
    assert!(!ma.is_empty());
    for (k, v) in &ma {
        assert_eq!(v.to_bits(), mb[k].to_bits(), "{k}");
    }
    assert_eq!(ra.cells.len(), rb.cells.len());
    for (ca, cb) in ra.cells.iter().zip(&rb.cells) {
        assert_eq!(
            (&ca.spec, &ca.key, &ca.status),
            (&cb.spec, &cb.key, &cb.status)
        );
        assert_eq!(ca.evals, cb.evals, "{:?}", ca.spec);
        let dir = |root: &Path, c: &runner::CellResult| {
            root.join("unit/cells")
                .join(c.spec.slug())
                .join(format!("seed{}-{}", c.seed_index, c.key))
        };
        for set in ca.evals.keys() {
            let file = format!("eval-{set}.json");
            assert_eq!(
                std::fs::read(dir(a.path(), ca).join(&file)).unwrap(),
                std::fs::read(dir(b.path(), cb).join(&file)).unwrap(),
                "{:?} {file}",
                ca.spec
            );
        }
    }
    assert_eq!(ra.work, rb.work);
    let mut o = opts(a.path());
    o.only = vec![smg_experiments::experiments::Experiment::Connectivity];
    let only = runner::run_with_data(&p, &d, &o).unwrap();
    assert!(only.cells.iter().all(|c| c.spec.kind.is_nri()));
    o.seeds = Some(0);
    assert!(matches!(
        runner::run_with_data(&p, &d, &o),
        Err(ExpError::Config { .. })
    ));
}

#[test]
fn report_has_every_table_marks_missing_rows_and_draws_figures() {
    let dir = tempfile::tempdir().unwrap();
    let p = profile(20);
    let res = runner::run_with_data(&p, &data(&p), &opts(dir.path())).unwrap();
    let out = dir.path().join("unit");
    let md = std::fs::read_to_string(report::write(&res, &out).unwrap()).unwrap();
    for t in [
        "Table 6.1",
        "Table 6.2",
        "Table 6.3",
        "Fig. 6.3",
        "Fig. 6.4",
        "Fig. 6.6",
    ] {
        assert!(md.contains(t), "{t} missing");
    }
    assert!(md.contains("7.987e-4")); // thesis LINEAR MSE_5 alongside
    assert!(md.contains("git revision: `test`"));
    for id in [
        "table6_1", "fig6_3", "fig6_4", "table6_2", "fig6_6", "table6_3",
    ] {
        let csv = std::fs::read_to_string(out.join(format!("tables/{id}.csv"))).unwrap();
        assert!(csv.lines().count() >= 2, "{id}");
        let json: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(format!("tables/{id}.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(json["id"], id);
    }
    for f in ["fig6_3", "fig6_4", "fig6_5"] {
        let svg = std::fs::read_to_string(out.join(format!("figures/{f}.svg"))).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("</svg>"), "{f}");
    }
    let g = std::fs::read_to_string(out.join("figures/fig6_5.svg")).unwrap();
    assert!(g.matches("<circle").count() >= 12, "12 nodes drawn");
    assert!(out.join("figures/fig6_6.svg").exists());
    assert!(g.contains("(b) supervised") && g.contains("(c) unsupervised"));
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["revision"], "test");
    assert_eq!(cfg["profile"]["protocol"]["context"], 10);

    // A full report writes every table and figure there is, and nothing else there.
    let listing = |d: &str| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(out.join(d))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    let mut want: Vec<String> = report::TABLE_IDS
        .iter()
        .flat_map(|id| [format!("{id}.csv"), format!("{id}.json")])
        .collect();
    want.sort();
    assert_eq!(listing("tables"), want);
    let mut want: Vec<String> = report::FIGURE_IDS
        .iter()
        .map(|id| format!("{id}.svg"))
        .collect();
    want.sort();
    assert_eq!(listing("figures"), want);
    // A figure with no data this time goes (its table stays, with the rows marked not run).
    let mut no_ps = res.clone();
    for c in no_ps
        .cells
        .iter_mut()
        .filter(|c| c.experiments.contains(&Experiment::PredictionStep))
    {
        c.evals.clear();
    }
    report::write(&no_ps, &out).unwrap();
    assert!(!out.join("figures/fig6_6.svg").exists());
    assert!(out.join("tables/fig6_6.csv").exists());
    assert!(out.join("figures/fig6_3.svg").exists());

    // A later report of fewer experiments (--only) leaves no table or figure of the others
    // beside it; files that are not the report's own stay.
    std::fs::write(out.join("tables/notes.txt"), "mine").unwrap();
    let only = runner::RunResults {
        experiments: vec![Experiment::EdgeTypes],
        ..res.clone()
    };
    report::write(&only, &out).unwrap();
    let mut left: Vec<String> = ["tables", "figures"]
        .iter()
        .flat_map(|d| std::fs::read_dir(out.join(d)).unwrap())
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(left, ["notes.txt", "table6_3.csv", "table6_3.json"]);
    // and the full report writes them all again
    report::write(&res, &out).unwrap();
    assert!(out.join("figures/fig6_5.svg").exists() && out.join("tables/table6_1.csv").exists());
}

/// Table 6.2 carries the per-sample mean F1 (the thesis' aggregation) beside the pooled one,
/// older records without it still load, and an `MSE_k` past the evaluated horizon is undefined
/// rather than a shorter horizon's value under that label.
#[test]
fn table_6_2_has_the_per_sample_f1_and_mse_k_is_not_clamped() {
    let dir = tempfile::tempdir().unwrap();
    let p = profile(20);
    let res = runner::run_with_data(&p, &data(&p), &opts(dir.path())).unwrap();
    let table = |res: &runner::RunResults, id: &str| {
        report::tables(res)
            .into_iter()
            .find(|t| t.id == id)
            .unwrap()
    };
    let t = table(&res, "table6_2");
    let col = |t: &report::Table, name: &str| t.columns.iter().position(|c| c == name).unwrap();
    let (pooled, per_sample) = (col(&t, "F1"), col(&t, "F1 (per-sample mean)"));
    for row in &t.rows {
        for c in [pooled, per_sample] {
            match &row[c] {
                report::Entry::Stat { mean, .. } => assert!((0.0..=1.0).contains(mean), "{row:?}"),
                other => panic!("{}: {other:?}", t.columns[c]),
            }
        }
    }
    // The evaluation stores what smg-metrics computes per sample and pooled.
    let nri = res
        .cells
        .iter()
        .find_map(|c| c.evals.get("testset0").and_then(|m| m.edges.clone()))
        .expect("an NRI evaluation with edge scores");
    assert!(nri.edge_f1_sample_mean.is_some() && nri.edge_accuracy_sample_mean.is_some());
    // A record written before the field existed loads, and its column says so.
    let mut v = serde_json::to_value(&nri).unwrap();
    let o = v.as_object_mut().unwrap();
    o.remove("edge_f1_sample_mean");
    o.remove("edge_accuracy_sample_mean");
    let old: smg_experiments::eval::EdgeEval = serde_json::from_value(v).unwrap();
    assert_eq!(old.edge_f1_sample_mean, None);
    assert_eq!(old.edge_f1, nri.edge_f1);
    let mut older = res.clone();
    for c in &mut older.cells {
        for m in c.evals.values_mut() {
            if let Some(e) = &mut m.edges {
                e.edge_f1_sample_mean = None;
            }
        }
    }
    let t = table(&older, "table6_2");
    assert!(
        t.rows
            .iter()
            .all(|r| matches!(r[per_sample], report::Entry::Missing { .. }))
    );
    assert!(
        t.rows
            .iter()
            .all(|r| matches!(r[pooled], report::Entry::Stat { .. }))
    );

    // Evaluations of 4 steps: no MSE_5 (it showed MSE_4 under that name).
    let mut short = res.clone();
    for c in &mut short.cells {
        for m in c.evals.values_mut() {
            m.horizon = 4;
            m.steps.per_step.truncate(4);
        }
    }
    let full = table(&res, "table6_1");
    let cut = table(&short, "table6_1");
    let k5 = col(&full, "MSE_5");
    assert!(
        full.rows
            .iter()
            .any(|r| matches!(r[k5], report::Entry::Stat { .. }))
    );
    assert!(
        cut.rows
            .iter()
            .all(|r| matches!(r[k5], report::Entry::Missing { .. })),
        "{:?}",
        cut.rows
    );
    // The claims on MSE_10 cannot be checked on them (they compared MSE_4 with itself).
    let (before, after) = (regress::claims(&res), regress::claims(&short));
    assert!(
        after.iter().any(|c| c.status == ClaimStatus::Skipped),
        "{after:?}"
    );
    for (b, a) in before.iter().zip(&after) {
        assert!(
            a.status == b.status || a.status == ClaimStatus::Skipped,
            "{b:?} -> {a:?}"
        );
    }
    // Evaluations of exactly 10 steps: the sanity claim compares MSE_5 with MSE_10 once (it
    // asserted MSE_10 < MSE_10 and always failed).
    let mut ten = res.clone();
    ten.profile.protocol.eval_horizon = 10;
    for c in &mut ten.cells {
        for m in c.evals.values_mut() {
            m.horizon = 10;
            m.steps.per_step.truncate(10);
        }
    }
    let (full, cut) = (&regress::claims(&res)[0], &regress::claims(&ten)[0]);
    assert_eq!(full.status, ClaimStatus::Pass, "{full:?}");
    assert_eq!(cut.status, ClaimStatus::Pass, "{cut:?}");
    assert!(cut.claim.ends_with("(MSE_5 < MSE_10)"), "{cut:?}");
}

#[test]
fn regression_names_the_metric_that_moved() {
    let dir = tempfile::tempdir().unwrap();
    let p = profile(20);
    let res = runner::run_with_data(&p, &data(&p), &opts(dir.path())).unwrap();
    let metrics = regress::collect(&res);
    let fixture = Fixture {
        profile: "unit".into(),
        revision: "test".into(),
        tolerances: Tolerances::default(),
        metrics: metrics.clone(),
    };
    assert!(regress::compare(&fixture, &metrics).is_empty());
    let path = dir.path().join("fixture.json");
    fixture.save(&path).unwrap();
    assert_eq!(Fixture::load(&path).unwrap(), fixture);

    let name = "hold-last/seed0/testset0/mse_10";
    let mut moved = metrics.clone();
    *moved.get_mut(name).unwrap() *= 1.001;
    let bad = regress::compare(&fixture, &moved);
    assert_eq!(bad.len(), 1);
    assert!(bad[0].starts_with(name), "{bad:?}");
    let mut missing = metrics.clone();
    missing.remove(name);
    missing.insert("new/metric".into(), 1.0);
    let bad = regress::compare(&fixture, &missing);
    assert_eq!(bad.len(), 2, "{bad:?}");

    let claims = regress::claims(&res);
    let sanity = &claims[0];
    assert_eq!(sanity.status, ClaimStatus::Pass, "{sanity:?}");
    assert!(
        claims.iter().all(|c| c.status != ClaimStatus::Skipped),
        "{claims:?}"
    );
}

/// Every file under `root` with its contents, and every directory (with no contents), to
/// check that a run wrote nothing.
fn snapshot(root: &Path) -> BTreeMap<std::path::PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.insert(p.join(""), Vec::new());
                stack.push(p);
            } else {
                out.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn report_only_reads_finished_cells_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let p = profile(20);
    let d = data(&p);
    let ro = RunOptions {
        report_only: true,
        ..opts(dir.path())
    };
    // Nothing has run: every cell is reported as not started, and no file appears.
    let empty = runner::run_with_data(&p, &d, &ro).unwrap();
    assert!(snapshot(dir.path()).is_empty());
    assert_eq!(empty.work.not_run, empty.cells.len());
    assert_eq!((empty.work.trained, empty.work.evaluated), (0, 0));
    assert!(empty.cells.iter().all(|c| matches!(
        &c.status,
        CellStatus::NotRun { reason } if reason.contains("not started")
    )));

    // After a full run it reproduces the run's results from the records alone.
    let full = runner::run_with_data(&p, &d, &opts(dir.path())).unwrap();
    let before = snapshot(&dir.path().join("unit/cells"));
    let read = runner::run_with_data(&p, &d, &ro).unwrap();
    assert_eq!(snapshot(&dir.path().join("unit/cells")), before);
    let planned: usize = full.cells.iter().map(|c| c.evals.len()).sum();
    assert_eq!(
        (read.work.trained, read.work.evaluated, read.work.not_run),
        (0, 0, 0)
    );
    assert_eq!(
        (read.work.loaded, read.work.reused),
        (full.cells.len(), planned)
    );
    assert_eq!(regress::collect(&full), regress::collect(&read));
    for (a, b) in full.cells.iter().zip(&read.cells) {
        assert_eq!((&a.key, &a.params, &a.fit), (&b.key, &b.params, &b.fit));
    }

    // A cell whose training has not finished (checkpoint but no `trained.json`) and one not
    // yet evaluated everywhere are reported as not run, the rest as before; the report says
    // it is partial.
    let cell_dir = |c: &runner::CellResult| {
        dir.path()
            .join("unit/cells")
            .join(c.spec.slug())
            .join(format!("seed0-{}", c.key))
    };
    let trained: Vec<&runner::CellResult> = full
        .cells
        .iter()
        .filter(|c| c.spec.kind.is_trained())
        .collect();
    std::fs::remove_file(cell_dir(trained[0]).join("trained.json")).unwrap();
    let set = trained[1].evals.keys().next_back().unwrap().clone();
    std::fs::remove_file(cell_dir(trained[1]).join(format!("eval-{set}.json"))).unwrap();
    let partial = runner::run_with_data(&p, &d, &ro).unwrap();
    assert_eq!(partial.work.not_run, 2);
    // The two unfinished cells count as not run only (not also as loaded or reused).
    let reused: usize = partial
        .cells
        .iter()
        .filter(|c| c.status == CellStatus::Done)
        .map(|c| c.evals.len())
        .sum();
    assert_eq!(
        (partial.work.loaded, partial.work.reused),
        (partial.cells.len() - 2, reused)
    );
    let status = |c: &runner::CellResult| {
        partial
            .cells
            .iter()
            .find(|x| x.spec == c.spec)
            .unwrap()
            .status
            .clone()
    };
    assert!(
        matches!(status(trained[0]), CellStatus::NotRun { reason } if reason.contains("not finished")),
        "{:?}",
        status(trained[0])
    );
    assert!(
        matches!(status(trained[1]), CellStatus::NotRun { reason } if reason.contains(&set)),
        "{:?}",
        status(trained[1])
    );
    let out = dir.path().join("unit");
    let md = std::fs::read_to_string(report::write(&partial, &out).unwrap()).unwrap();
    assert!(
        md.contains(&format!(
            "Partial report: {} of {} cells finished",
            partial.cells.len() - 2,
            partial.cells.len()
        )),
        "{md}"
    );
    assert!(md.contains(&format!("**{}** (seed 0)", trained[0].spec.label())));
}

#[test]
fn report_only_without_data_is_a_clear_error_and_simulates_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let ro = RunOptions {
        report_only: true,
        progress: false,
        ..opts(dir.path())
    };
    let err = runner::run(&profile(20), &ro).unwrap_err();
    assert!(matches!(err, ExpError::NoData { .. }), "{err}");
    assert!(err.to_string().contains("trainset.smg"), "{err}");
    assert!(snapshot(dir.path()).is_empty());
}

#[test]
fn a_bad_extra_stops_the_run_before_any_cell_trains() {
    // The LSTM's cells come first by cost; the misspelt NRI-rnn extra would only have been
    // found when an NRI-rnn cell started.
    let dir = tempfile::tempdir().unwrap();
    let mut p = profile(20);
    let fam = p.models.get_mut("nri-rnn").unwrap();
    fam.extra = serde_json::from_str(r#"{"model": {"tua": 0.3}}"#).unwrap();
    let d = data(&p);
    // --report-only too: it reported every NRI-rnn cell as "not started yet" (the misspelt
    // extra changes their keys), hiding the misspelling.
    for report_only in [false, true] {
        let o = RunOptions {
            report_only,
            ..opts(dir.path())
        };
        let e = runner::run_with_data(&p, &d, &o)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("models.nri-rnn.extra") && e.contains("model.tua"),
            "report_only {report_only}: {e}"
        );
        assert!(
            !dir.path().join("unit").join("cells").exists(),
            "no cell was started"
        );
    }
}

/// A second run into the same results directory is refused while the first holds it
/// (both would train the same cells and interleave their checkpoints); a report-only reader
/// goes on, and the directory is free again once the holder is gone.
#[test]
fn a_second_run_into_a_busy_directory_is_refused_and_readers_go_on() {
    let dir = tempfile::tempdir().unwrap();
    let p = profile(20);
    let d = data(&p);
    let root = dir.path().join("unit");
    let held = smg_experiments::store::DirLock::acquire(&root).unwrap();
    match runner::run_with_data(&p, &d, &opts(dir.path())) {
        Err(ExpError::Busy { dir: busy, .. }) => assert_eq!(busy, root),
        other => panic!("{:?}", other.map(|_| ())),
    }
    assert!(!root.join("cells").exists(), "no cell was started");
    let ro = RunOptions {
        report_only: true,
        ..opts(dir.path())
    };
    let partial = runner::run_with_data(&p, &d, &ro).unwrap();
    assert_eq!(partial.work.trained, 0);
    // Its report goes beside the run's, never over the report the run writes when it ends
    // (a pass that read the cells just before the end had replaced it with a partial one).
    std::fs::write(root.join("report.md"), "the run's own report").unwrap();
    let (_, at) = runner::run_with_data_and_report(&p, &d, &ro).unwrap();
    assert_eq!(at, root.join(runner::PARTIAL_REPORT_DIR).join("report.md"));
    assert!(
        std::fs::read_to_string(&at)
            .unwrap()
            .contains("Partial report")
    );
    assert_eq!(
        std::fs::read_to_string(root.join("report.md")).unwrap(),
        "the run's own report"
    );
    drop(held);
    let (res, at) = runner::run_with_data_and_report(&p, &d, &opts(dir.path())).unwrap();
    assert_eq!(res.work.failed, 0);
    assert!(res.work.trained > 0);
    // The run's report, under its lock, replaces the partial one and removes partial-report/.
    assert_eq!(at, root.join("report.md"));
    assert!(
        !std::fs::read_to_string(&at)
            .unwrap()
            .contains("Partial report")
    );
    assert!(!root.join(runner::PARTIAL_REPORT_DIR).exists());
    // With no run there, a pass writes report.md itself (holding the lock while it does)...
    std::fs::write(root.join("report.md"), "stale").unwrap();
    let (_, at) = runner::run_with_data_and_report(&p, &d, &ro).unwrap();
    assert_eq!(at, root.join("report.md"));
    assert_ne!(std::fs::read_to_string(&at).unwrap(), "stale");
    // ... and releases it: a run can start afterwards.
    let again = smg_experiments::store::DirLock::acquire(&root).unwrap();
    drop(again);
}

/// `--seeds` out of range is named as the flag (1001 was reported as the profile's `seeds`).
#[test]
fn a_seed_count_out_of_range_names_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let p = profile(20);
    let d = data(&p);
    for seeds in [0, smg_experiments::profile::MAX_SEEDS + 1, usize::MAX] {
        let o = RunOptions {
            seeds: Some(seeds),
            ..opts(dir.path())
        };
        match runner::run_with_data(&p, &d, &o) {
            Err(ExpError::Config {
                field, expected, ..
            }) => {
                assert_eq!(field, "--seeds", "{seeds}");
                assert_eq!(expected, "1 to 1000", "{seeds}");
            }
            other => panic!("{seeds}: {:?}", other.map(|_| ())),
        }
    }
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
}

/// An `--out` that is a file is named as such before any data are made.
#[test]
fn an_out_that_is_a_file_is_refused_up_front() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("results.txt");
    std::fs::write(&file, "not a directory").unwrap();
    let p = profile(20);
    for report_only in [false, true] {
        let o = RunOptions {
            report_only,
            ..opts(&file)
        };
        match runner::run(&p, &o) {
            Err(ExpError::Config { field, found, .. }) => {
                assert_eq!(field, "--out");
                assert!(found.contains("results.txt is a file"), "{found}");
            }
            other => panic!("{:?}", other.map(|_| ())),
        }
    }
    assert_eq!(std::fs::read(&file).unwrap(), b"not a directory");
}

/// A stored evaluation record edited by hand (a negative error, a shorter horizon, a score
/// above 1) was reported as it stood; it is an error naming the file.
#[test]
fn implausible_records_are_named_not_reported() {
    let dir = tempfile::tempdir().unwrap();
    let p = profile(20);
    let d = data(&p);
    let o = RunOptions {
        only: vec![smg_experiments::experiments::Experiment::Baseline],
        ..opts(dir.path())
    };
    runner::run_with_data(&p, &d, &o).unwrap();
    let record = walk(dir.path())
        .into_iter()
        .find(|f| f.to_string_lossy().contains("/lstm") && f.ends_with("eval-testset0.json"))
        .expect("an LSTM evaluation record");
    let text = std::fs::read_to_string(&record).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let edits = [
        (
            "error of -",
            "/body/steps/per_step/0",
            serde_json::json!(-1.0),
        ),
        (
            "`horizon` has 5 steps",
            "/body/horizon",
            serde_json::json!(5),
        ),
        (
            "`mm2_factor` is -5",
            "/body/mm2_factor",
            serde_json::json!(-5.0),
        ),
    ];
    for (want, at, value) in edits {
        let mut bad = v.clone();
        *bad.pointer_mut(at).unwrap() = value;
        std::fs::write(&record, bad.to_string()).unwrap();
        let o = RunOptions {
            report_only: true,
            ..o.clone()
        };
        let res = runner::run_with_data(&p, &d, &o).unwrap();
        let lstm = res
            .cells
            .iter()
            .find(|c| c.spec.kind == smg_experiments::registry::ModelKind::Lstm)
            .unwrap();
        match &lstm.status {
            CellStatus::Failed { message } => {
                assert!(message.contains("eval-testset0.json"), "{message}");
                assert!(message.contains(want), "{want}: {message}");
            }
            other => panic!("{want}: {other:?}"),
        }
        assert!(lstm.evals.is_empty());
    }
    std::fs::write(&record, text).unwrap();
    let ro = RunOptions {
        report_only: true,
        ..o
    };
    let res = runner::run_with_data(&p, &d, &ro).unwrap();
    assert!(res.cells.iter().all(|c| c.status == CellStatus::Done));
    // a kept epoch beyond those trained (u64::MAX overflowed in the report): named
    let trained = record.with_file_name("trained.json");
    let kept = std::fs::read_to_string(&trained).unwrap();
    let mut bad: serde_json::Value = serde_json::from_str(&kept).unwrap();
    *bad.pointer_mut("/body/fit/best_epoch").unwrap() = serde_json::json!(u64::MAX);
    std::fs::write(&trained, bad.to_string()).unwrap();
    let res = runner::run_with_data(&p, &d, &ro).unwrap();
    let lstm = res
        .cells
        .iter()
        .find(|c| c.spec.kind == smg_experiments::registry::ModelKind::Lstm)
        .unwrap();
    assert!(
        matches!(&lstm.status, CellStatus::Failed { message }
            if message.contains("trained.json") && message.contains("`fit.best_epoch`")),
        "{:?}",
        lstm.status
    );
    std::fs::write(&trained, kept).unwrap();
    // another cell's training record copied over this one's: said so, not "training started"
    let other = walk(dir.path())
        .into_iter()
        .find(|f| f.to_string_lossy().contains("/mlp") && f.ends_with("trained.json"))
        .expect("an MLP training record");
    std::fs::copy(&other, &trained).unwrap();
    let res = runner::run_with_data(&p, &d, &ro).unwrap();
    let lstm = res
        .cells
        .iter()
        .find(|c| c.spec.kind == smg_experiments::registry::ModelKind::Lstm)
        .unwrap();
    assert!(
        matches!(&lstm.status, CellStatus::NotRun { reason } if reason.contains("record of another cell")),
        "{:?}",
        lstm.status
    );
}

/// Every file below `dir`.
fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out
}

#[test]
fn data_shorter_than_the_profile_fails_its_cells_and_still_reports() {
    // 8 frames per sample where the profile's windows need context 10 + 10 steps: every cell
    // fails with that error, and the report (with Fig. 6.5's ground-truth graph drawn from
    // frame 9) is still written instead of panicking.
    let dir = tempfile::tempdir().unwrap();
    let p = profile(20);
    let tests: BTreeMap<String, _> = TEST_SETS
        .iter()
        .map(|t| (t.to_string(), synthetic::hand_like(2, 8, 1).unwrap()))
        .collect();
    let d = SuiteData::from_sets(
        "short".into(),
        &p.data,
        synthetic::hand_like(4, 8, 0).unwrap(),
        tests,
    )
    .unwrap();
    let res = runner::run_with_data(&p, &d, &opts(dir.path())).unwrap();
    assert!(res.truth_graph.is_none());
    assert_eq!(res.work.failed, res.cells.len(), "{:?}", res.cells);
    let md =
        std::fs::read_to_string(report::write(&res, &dir.path().join("unit")).unwrap()).unwrap();
    assert!(md.contains("## Failed cells"), "{md}");
}

#[test]
fn linear_with_a_refinement_trains_all_its_epochs_through_the_suite() {
    let dir = tempfile::tempdir().unwrap();
    let p = Profile::from_toml(
        r#"
name = "unit"
seeds = 1
[data]
valid_every = 4
[protocol]
context = 10
encoder_frames = 10
train_stride = 10
eval_stride = 20
eval_horizon = 12
eval_batch = 7
prediction_steps = 10
prediction_step_sweep = [10]
edge_type_sweep = [2]
[models.linear]
hidden = 4
epochs = 1
batch_size = 8
lr = 1e-3
extra = { refine = { epochs = 3, batch_size = 8, lr = 1e-3, patience = 10 } }
"#,
        Path::new("unit.toml"),
    )
    .unwrap();
    let o = RunOptions {
        only: vec![Experiment::Baseline],
        ..opts(dir.path())
    };
    let res = runner::run_with_data(&p, &data(&p), &o).unwrap();
    let lin = res
        .cells
        .iter()
        .find(|c| c.spec.kind == ModelKind::Linear)
        .unwrap();
    assert_eq!(lin.status, CellStatus::Done, "{lin:?}");
    let fit = lin.fit.as_ref().unwrap();
    assert_eq!(fit.epochs_done, 3, "{fit:?}");
    assert!(fit.best_valid.is_some_and(f64::is_finite), "{fit:?}");
    // A second run reuses the cell.
    let again = runner::run_with_data(&p, &data(&p), &o).unwrap();
    assert_eq!(again.work.trained, 0);
    let lin2 = again
        .cells
        .iter()
        .find(|c| c.spec.kind == ModelKind::Linear)
        .unwrap();
    assert_eq!(lin2.evals, lin.evals);
}

//! The report: every table in the thesis' layout with the thesis' values alongside (mean ± std
//! over seeds), CSV and JSON per table, SVG figures, the configuration and git revision.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use smg_metrics::SeedSummary;

use crate::data::TEST_SETS;
use crate::error::Result;
use crate::eval::{EvalMetrics, GraphExample};
use crate::experiments::Experiment;
use crate::figures::{self, Series};
use crate::registry::{ModelKind, ModelSpec};
use crate::runner::{CellStatus, RunResults};
use crate::store;

/// One table entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Entry {
    /// A metric over seeds.
    Stat {
        /// Mean.
        mean: f64,
        /// Sample standard deviation (`None` for one seed).
        std: Option<f64>,
        /// Seeds the mean is over (those that finished).
        n: usize,
        /// Seeds planned for the row (`n` or more; 0, in JSON written before this field, for
        /// unknown): a row over fewer seeds than planned says so in `report.md`.
        #[serde(default)]
        planned: usize,
    },
    /// A value reported by the thesis.
    Thesis {
        /// The value.
        value: f64,
    },
    /// A count (parameters).
    Count {
        /// The value.
        value: usize,
    },
    /// A label.
    Text {
        /// The text.
        text: String,
    },
    /// Not available, with the reason.
    Missing {
        /// Why.
        reason: String,
    },
}

/// A cell's seed as the report's other sections name it (the index `k`), with the training
/// seed `seed_base + k` when `seed_base` is not 0.
fn seed_shown(index: usize, seed: u64) -> String {
    if u64::try_from(index) == Ok(seed) {
        index.to_string()
    } else {
        format!("{index} (training seed {seed})")
    }
}

/// The short status of a missing value shown in the tables: `not run` and `failed` without
/// their (long) reasons, listed in the report's own sections; other reasons (`not planned`,
/// `not defined`) as they are.
fn missing_status(reason: &str) -> String {
    if reason.starts_with("not run") {
        "not run".into()
    } else if reason.starts_with("failed") {
        "failed".into()
    } else {
        reason.to_string()
    }
}

impl Entry {
    fn text(s: impl Into<String>) -> Self {
        Entry::Text { text: s.into() }
    }

    fn markdown(&self) -> String {
        match self {
            Entry::Stat {
                mean,
                std,
                n,
                planned,
            } => {
                let seeds = if planned > n {
                    format!(" ({n} of {planned} seeds)")
                } else if *n == 1 {
                    " (1 seed)".into()
                } else {
                    String::new()
                };
                match std {
                    Some(s) => format!("{} ± {s:.1e}{seeds}", sci(*mean)),
                    None => format!("{}{seeds}", sci(*mean)),
                }
            }
            Entry::Thesis { value } => sci(*value),
            Entry::Count { value } => value.to_string(),
            Entry::Text { text } => text.clone(),
            Entry::Missing { reason } => format!("— ({})", missing_status(reason)),
        }
    }

    /// The mean / value of a numeric entry.
    pub fn value(&self) -> Option<f64> {
        match self {
            Entry::Stat { mean, .. } => Some(*mean),
            Entry::Thesis { value } => Some(*value),
            Entry::Count { value } => Some(*value as f64),
            _ => None,
        }
    }
}

fn sci(v: f64) -> String {
    if v == 0.0 || (1e-2..1e3).contains(&v.abs()) {
        format!("{v:.3}")
    } else {
        format!("{v:.3e}")
    }
}

/// A report table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table {
    /// File stem (`table6_1`).
    pub id: String,
    /// Caption.
    pub title: String,
    /// Column names.
    pub columns: Vec<String>,
    /// Rows, one entry per column.
    pub rows: Vec<Vec<Entry>>,
    /// Notes printed under the table.
    pub notes: Vec<String>,
}

impl Table {
    fn markdown(&self) -> String {
        let mut s = format!("**{}**\n\n| {} |\n|", self.title, self.columns.join(" | "));
        for _ in &self.columns {
            s.push_str("---|");
        }
        s.push('\n');
        for r in &self.rows {
            let cells: Vec<String> = r.iter().map(Entry::markdown).collect();
            let _ = writeln!(s, "| {} |", cells.join(" | "));
        }
        for n in &self.notes {
            let _ = write!(s, "\n{n}\n");
        }
        s
    }

    /// The table as CSV: a stat column is followed by its std and seed-count columns; a missing
    /// value is written as its status (`not run`, `failed`, `not planned`, `not defined`, …;
    /// the reasons are in `report.md` and the JSON).
    fn csv(&self) -> String {
        let stat_col: Vec<bool> = (0..self.columns.len())
            .map(|c| {
                self.rows
                    .iter()
                    .any(|r| matches!(r.get(c), Some(Entry::Stat { .. })))
            })
            .collect();
        let q = |s: &str| {
            if s.contains([',', '"', '\n']) {
                format!("\"{}\"", s.replace('"', "\"\""))
            } else {
                s.to_string()
            }
        };
        let mut head = Vec::new();
        for (c, name) in self.columns.iter().enumerate() {
            head.push(q(name));
            if stat_col[c] {
                head.push(q(&format!("{name} std")));
                head.push(q(&format!("{name} seeds")));
            }
        }
        let mut out = head.join(",") + "\n";
        for r in &self.rows {
            let mut cells = Vec::new();
            for (c, e) in r.iter().enumerate() {
                let (v, std, n) = match e {
                    Entry::Stat { mean, std, n, .. } => (
                        format!("{mean:e}"),
                        std.map(|s| format!("{s:e}")).unwrap_or_default(),
                        n.to_string(),
                    ),
                    Entry::Thesis { value } => (format!("{value:e}"), String::new(), String::new()),
                    Entry::Count { value } => (value.to_string(), String::new(), String::new()),
                    Entry::Text { text } => (text.clone(), String::new(), String::new()),
                    Entry::Missing { reason } => {
                        (missing_status(reason), String::new(), String::new())
                    }
                };
                cells.push(q(&v));
                if stat_col.get(c).copied().unwrap_or(false) {
                    cells.push(std);
                    cells.push(n);
                }
            }
            out.push_str(&cells.join(","));
            out.push('\n');
        }
        out
    }
}

/// The thesis' values (Tables 6.1–6.3, Testset 0, trained for 10 prediction steps).
pub mod thesis {
    /// Table 6.1: (model, supervised, MSE_5, MSE_10, MSE_dist,10).
    pub const TABLE_6_1: [(&str, bool, f64, f64, f64); 7] = [
        ("linear", false, 7.987e-4, 1.268e-3, 1.839e-2),
        ("mlp", false, 7.878e-4, 1.117e-3, 1.698e-2),
        ("lstm", false, 6.157e-4, 1.354e-3, 1.964e-2),
        ("nri-mlp", true, 4.753e-4, 1.281e-3, 1.846e-2),
        ("nri-rnn", true, 2.108e-4, 7.457e-4, 1.063e-2),
        ("nri-mlp", false, 4.962e-4, 1.336e-3, 1.926e-2),
        ("nri-rnn", false, 2.200e-4, 8.013e-4, 1.142e-2),
    ];
    /// Table 6.2: (supervised, MSE_10, accuracy, F1).
    pub const TABLE_6_2: [(bool, f64, f64, f64); 2] = [
        (true, 7.499e-4, 0.998, 0.991),
        (false, 8.062e-4, 0.486, 0.176),
    ];
    /// Table 6.3: (d, supervised, MSE_10).
    pub const TABLE_6_3: [(usize, bool, f64); 4] = [
        (2, true, 8.045e-4),
        (2, false, 8.206e-4),
        (3, true, 7.588e-4),
        (3, false, 8.083e-4),
    ];
}

/// The metrics of `spec` on `set` over the seeds that finished, or why there are none.
fn metric(
    res: &RunResults,
    spec: &ModelSpec,
    set: &str,
    f: impl Fn(&EvalMetrics) -> Option<f64>,
) -> Entry {
    let cells = res.cells_of(spec);
    let mut vals = Vec::new();
    let mut reason = None;
    for c in &cells {
        match &c.status {
            CellStatus::Done => {
                if let Some(v) = c.evals.get(set).and_then(&f) {
                    vals.push(v);
                }
            }
            CellStatus::NotRun { reason: r } => reason = Some(format!("not run: {r}")),
            CellStatus::Failed { message } => reason = Some(format!("failed: {message}")),
        }
    }
    if cells.is_empty() {
        return Entry::Missing {
            reason: "not planned".into(),
        };
    }
    match SeedSummary::of(&vals) {
        Ok(s) => Entry::Stat {
            mean: s.mean,
            std: s.std,
            n: s.n,
            planned: cells.len(),
        },
        Err(_) => Entry::Missing {
            reason: reason.unwrap_or_else(|| "not defined".into()),
        },
    }
}

fn params(res: &RunResults, spec: &ModelSpec) -> Entry {
    res.cells_of(spec).iter().find_map(|c| c.params).map_or(
        Entry::Missing {
            reason: "not run".into(),
        },
        |value| Entry::Count { value },
    )
}

/// `MSE_k`, undefined (not a shorter horizon's value under this label) when the evaluation
/// rolled out fewer than `k` steps.
fn mse(k: usize) -> impl Fn(&EvalMetrics) -> Option<f64> {
    move |m| (k <= m.horizon).then(|| m.mse_k(k).ok()).flatten()
}

fn thesis_entry(v: Option<f64>) -> Entry {
    v.map_or(Entry::text("—"), |value| Entry::Thesis { value })
}

/// Builds every table of the experiments in `res`.
pub fn tables(res: &RunResults) -> Vec<Table> {
    let p = &res.profile.protocol;
    let ps = p.prediction_steps;
    let t0 = TEST_SETS[0];
    let mut out = Vec::new();
    let has = |e: Experiment| res.experiments.contains(&e);
    if has(Experiment::Baseline) {
        let mut rows = Vec::new();
        for row in Experiment::Baseline.rows(p) {
            let s = &row.spec;
            let group = if !s.kind.is_nri() {
                if s.kind.is_trained() {
                    "non-structured"
                } else {
                    "reference"
                }
            } else if s.supervised {
                "supervised"
            } else {
                "unsupervised (SMG)"
            };
            let th = thesis::TABLE_6_1
                .iter()
                .find(|t| t.0 == s.kind.name() && t.1 == s.supervised);
            rows.push(vec![
                Entry::text(group),
                Entry::text(s.kind.display()),
                params(res, s),
                metric(res, s, t0, mse(5)),
                metric(res, s, t0, mse(ps)),
                metric(res, s, t0, |m| {
                    m.mse_dist_k(ps.min(m.horizon)).ok().flatten()
                }),
                metric(res, s, t0, |m| {
                    Some(m.mse_k(ps.min(m.horizon)).ok()? * m.mm2_factor?)
                }),
                thesis_entry(th.map(|t| t.2)),
                thesis_entry(th.map(|t| t.3)),
                thesis_entry(th.map(|t| t.4)),
            ]);
        }
        out.push(Table {
            id: "table6_1".into(),
            title: format!(
                "Table 6.1 — Mean squared error of the NRI model and baselines on Testset 0 (trained for ps = {ps} steps; normalised units)"
            ),
            columns: [
                "group", "model", "parameters", "MSE_5", &format!("MSE_{ps}"),
                &format!("MSE_dist,{ps}"), &format!("MSE_{ps} [mm²]"), "thesis MSE_5",
                "thesis MSE_10", "thesis MSE_dist,10",
            ]
            .map(String::from)
            .to_vec(),
            rows,
            notes: vec![
                "MSE_k is the mean over the first k predicted steps (normalised to [−1, 1] by the training split's min–max); MSE_dist is thesis Eq. 6.2 as defined in docs/metrics.md. The thesis' values come from SOFA data, ours from the built-in beam-FE simulator: compare orderings, not absolute values.".into(),
            ],
        });
        // Fig. 6.3 data: cumulative MSE over the first ps steps.
        let mut rows = Vec::new();
        for row in Experiment::Baseline.rows(p) {
            let mut r = vec![Entry::text(row.spec.label())];
            for k in 1..=ps.min(p.eval_horizon) {
                r.push(metric(res, &row.spec, t0, move |m| {
                    m.steps.cumulative().get(k - 1).copied()
                }));
            }
            rows.push(r);
        }
        let mut columns = vec!["model".to_string()];
        columns.extend((1..=ps.min(p.eval_horizon)).map(|k| format!("step {k}")));
        out.push(Table {
            id: "fig6_3".into(),
            title: format!("Fig. 6.3 — Cumulative MSE over {ps} steps on Testset 0"),
            columns,
            rows,
            notes: vec![],
        });
    }
    if has(Experiment::Ablation) {
        let h = p.eval_horizon;
        let mut rows = Vec::new();
        for row in Experiment::Ablation.rows(p) {
            let mut r = vec![Entry::text(row.spec.label())];
            for set in TEST_SETS {
                r.push(metric(res, &row.spec, set, mse(h)));
            }
            rows.push(r);
        }
        let mut columns = vec!["model".to_string()];
        columns.extend(
            [
                "Testset 0 (longer horizon)",
                "Testset 1 (motions)",
                "Testset 2 (configurations)",
                "Testset 3 (fewer fingers)",
                "Testset 4 (shuffled points)",
            ]
            .map(String::from),
        );
        out.push(Table {
            id: "fig6_4".into(),
            title: format!(
                "Fig. 6.4 — MSE_{h} (mean over {h} roll-out steps) per test set, trained for ps = {ps}"
            ),
            columns,
            rows,
            notes: vec!["The thesis gives Fig. 6.4 only as a bar chart (no numbers). Its reading: the MLP is best on Testsets 0–1, NRI-rnn best on Testsets 2–4 (configurations, fewer fingers, shuffled points).".into()],
        });
    }
    if has(Experiment::Connectivity) {
        let mut rows = Vec::new();
        for row in Experiment::Connectivity.rows(p) {
            let s = &row.spec;
            let th = thesis::TABLE_6_2.iter().find(|t| t.0 == s.supervised);
            let edge = |f: fn(&crate::eval::EdgeEval) -> Option<f64>| {
                move |m: &EvalMetrics| m.edges.as_ref().and_then(f)
            };
            rows.push(vec![
                Entry::text(if s.supervised {
                    "supervised"
                } else {
                    "unsupervised"
                }),
                metric(res, s, t0, mse(ps)),
                metric(res, s, t0, edge(|e| e.edge_accuracy)),
                metric(res, s, t0, edge(|e| e.edge_f1)),
                metric(res, s, t0, edge(|e| e.edge_f1_sample_mean)),
                metric(res, s, t0, edge(|e| e.edge_accuracy_perm)),
                metric(res, s, t0, edge(|e| e.edge_f1_perm)),
                thesis_entry(th.map(|t| t.1)),
                thesis_entry(th.map(|t| t.2)),
                thesis_entry(th.map(|t| t.3)),
            ]);
        }
        out.push(Table {
            id: "table6_2".into(),
            title: "Table 6.2 — Connectivity inference performance of NRI-rnn on Testset 0".into(),
            columns: [
                "training", &format!("MSE_{ps}"), "accuracy", "F1", "F1 (per-sample mean)", "accuracy (best permutation)",
                "F1 (best permutation)", "thesis MSE_10", "thesis accuracy", "thesis F1",
            ]
            .map(String::from)
            .to_vec(),
            rows,
            notes: vec![
                "Accuracy and F1 over directed edges between present nodes, pooled over the test samples (the scores of their summed confusion matrix); 'best permutation' relabels the unsupervised model's edge types by the permutation that maximises accuracy on the whole test set (the thesis scored fixed labels only).".into(),
                "'F1 (per-sample mean)' averages each test sample's own F1 (labels as predicted), as the thesis' code does; it is the column to compare with the thesis' F1. (Pooled and per-sample accuracy coincide here: every sample of Testset 0 scores all its edges.)".into(),
            ],
        });
    }
    if has(Experiment::PredictionStep) {
        let h = p.eval_horizon;
        let mut rows = Vec::new();
        for row in Experiment::PredictionStep.rows(p) {
            let mut r = vec![Entry::text(format!("ps = {}", row.spec.prediction_steps))];
            r.push(metric(res, &row.spec, t0, mse(10.min(h))));
            r.push(metric(res, &row.spec, t0, mse(h)));
            r.push(metric(res, &row.spec, t0, move |m| {
                m.steps.cumulative().get(h - 1).copied()
            }));
            rows.push(r);
        }
        out.push(Table {
            id: "fig6_6".into(),
            title: format!("Fig. 6.6 — Effect of the prediction step: unsupervised NRI-rnn on Testset 0, {h}-step roll-out"),
            columns: vec![
                "trained with".into(),
                format!("MSE_{}", 10.min(h)),
                format!("MSE_{h}"),
                format!("cumulative MSE at step {h}"),
            ],
            rows,
            notes: vec!["Thesis reading of Fig. 6.6: after 25 steps ps = 25 has the smallest accumulated error and ps = 5 the largest; larger ps does not hurt the first steps.".into()],
        });
    }
    if has(Experiment::EdgeTypes) {
        let mut rows = Vec::new();
        for row in Experiment::EdgeTypes.rows(p) {
            let s = &row.spec;
            let th = thesis::TABLE_6_3
                .iter()
                .find(|t| t.0 == s.edge_types && t.1 == s.supervised);
            rows.push(vec![
                Entry::Count {
                    value: s.edge_types,
                },
                Entry::text(if s.supervised {
                    "supervised"
                } else {
                    "unsupervised"
                }),
                metric(res, s, t0, mse(ps)),
                thesis_entry(th.map(|t| t.2)),
            ]);
        }
        out.push(Table {
            id: "table6_3".into(),
            title: "Table 6.3 — Effect of the number of edge types d on NRI-rnn (Testset 0)".into(),
            columns: vec![
                "d".into(),
                "training".into(),
                format!("MSE_{ps}"),
                "thesis MSE_10".into(),
            ],
            rows,
            notes: vec![],
        });
    }
    out
}

fn mean_curve(
    res: &RunResults,
    spec: &ModelSpec,
    set: &str,
    f: impl Fn(&EvalMetrics) -> Vec<f64>,
) -> Option<Vec<f64>> {
    let curves: Vec<Vec<f64>> = res
        .cells_of(spec)
        .iter()
        .filter(|c| c.status == CellStatus::Done)
        .filter_map(|c| c.evals.get(set).map(&f))
        .collect();
    // Seeds of one model have curves of one length; a record edited by hand might not, so
    // average over the common length rather than index past a shorter one.
    let n = curves.iter().map(Vec::len).min()?;
    Some(
        (0..n)
            .map(|i| curves.iter().map(|c| c[i]).sum::<f64>() / curves.len() as f64)
            .collect(),
    )
}

/// How the note of a figure drawn with part of its data begins ([`figures()`] returns it as the
/// figure's `Err`, the SVG written all the same).
pub const PARTLY_DRAWN: &str = "drawn with the ground truth only";

/// Whether [`figures()`] wrote the SVG of a figure with outcome `f` (drawn fully, or partly
/// with a note).
pub fn figure_written(f: &std::result::Result<PathBuf, String>) -> bool {
    match f {
        Ok(_) => true,
        Err(why) => why.starts_with(PARTLY_DRAWN),
    }
}

/// Draws the figures that have data; returns `(figure id, path or why not drawn)` (see
/// [`figure_written`]).
pub fn figures(
    res: &RunResults,
    dir: &Path,
) -> Result<Vec<(String, std::result::Result<PathBuf, String>)>> {
    let p = &res.profile.protocol;
    let ps = p.prediction_steps;
    let t0 = TEST_SETS[0];
    let mut out = Vec::new();
    let has = |e: Experiment| res.experiments.contains(&e);
    if has(Experiment::Baseline) {
        let series: Vec<Series> = Experiment::Baseline
            .rows(p)
            .iter()
            .filter_map(|r| {
                let c = mean_curve(res, &r.spec, t0, |m| m.steps.cumulative())?;
                Some(Series {
                    label: r.spec.label(),
                    points: c
                        .iter()
                        .take(ps)
                        .enumerate()
                        .map(|(i, &v)| ((i + 1) as f64, v))
                        .collect(),
                })
            })
            .collect();
        let path = dir.join("fig6_3.svg");
        out.push((
            "fig6_3".into(),
            if series.is_empty() {
                Err("no model finished".into())
            } else {
                figures::line_chart(
                    &path,
                    &format!("Fig. 6.3 — cumulative MSE over {ps} steps (Testset 0)"),
                    "predicted step",
                    "cumulative MSE (normalised)",
                    &series,
                )?;
                Ok(path)
            },
        ));
    }
    if has(Experiment::Ablation) {
        let h = p.eval_horizon;
        let series: Vec<(String, Vec<Option<f64>>)> = Experiment::Ablation
            .rows(p)
            .iter()
            .map(|r| {
                (
                    r.spec.label(),
                    TEST_SETS
                        .iter()
                        .map(|s| metric(res, &r.spec, s, mse(h)).value())
                        .collect::<Vec<_>>(),
                )
            })
            .filter(|(_, v)| v.iter().any(Option::is_some))
            .collect();
        let path = dir.join("fig6_4.svg");
        out.push((
            "fig6_4".into(),
            if series.is_empty() {
                Err("no model finished".into())
            } else {
                let groups: Vec<String> = (0..5).map(|i| format!("Testset {i}")).collect();
                figures::bar_chart(
                    &path,
                    &format!("Fig. 6.4 — MSE over {h} steps per test set"),
                    &format!("MSE_{h} (normalised)"),
                    &groups,
                    &series,
                )?;
                Ok(path)
            },
        ));
    }
    if has(Experiment::Connectivity) {
        let mut panels: Vec<(String, GraphExample)> = Vec::new();
        if let Some(g) = &res.truth_graph {
            panels.push(("(a) ground truth".into(), g.clone()));
        }
        let mut missing = Vec::new();
        for row in Experiment::Connectivity.rows(p) {
            let name = if row.spec.supervised {
                "(b) supervised"
            } else {
                "(c) unsupervised"
            };
            match res
                .cells_of(&row.spec)
                .iter()
                .find(|c| c.status == CellStatus::Done)
                .and_then(|c| c.evals.get(t0).and_then(|m| m.graph.clone()))
            {
                Some(g) => panels.push((name.into(), g)),
                None => missing.push(name),
            }
        }
        let path = dir.join("fig6_5.svg");
        out.push(("fig6_5".into(), if panels.is_empty() {
            Err("no graph available".into())
        } else {
            figures::graph_panels(&path, "Fig. 6.5 — connectivity over the hand's points (red: link, yellow: no link), Testset 0 sample 0", &panels)?;
            if missing.is_empty() { Ok(path) } else { Err(format!("{PARTLY_DRAWN}; {} not available (NRI not run)", missing.join(", "))) }
        }));
    }
    if has(Experiment::PredictionStep) {
        let h = p.eval_horizon;
        let series: Vec<Series> = Experiment::PredictionStep
            .rows(p)
            .iter()
            .filter_map(|r| {
                let c = mean_curve(res, &r.spec, t0, |m| m.steps.cumulative())?;
                Some(Series {
                    label: format!("ps = {}", r.spec.prediction_steps),
                    points: c
                        .iter()
                        .take(h)
                        .enumerate()
                        .map(|(i, &v)| ((i + 1) as f64, v))
                        .collect(),
                })
            })
            .collect();
        let path = dir.join("fig6_6.svg");
        out.push(("fig6_6".into(), if series.is_empty() {
            Err("unsupervised NRI-rnn not run".into())
        } else {
            figures::line_chart(&path, &format!("Fig. 6.6 — NRI-rnn trained with different ps: cumulative MSE over {h} steps"), "predicted step", "cumulative MSE (normalised)", &series)?;
            Ok(path)
        }));
    }
    Ok(out)
}

/// The tables and figures of experiment `e`, in the report's order (a table's files are
/// `tables/<id>.{csv,json}`; a figure is `figures/<id>.svg` and its data the table of its id).
pub fn artifact_ids(e: Experiment) -> &'static [&'static str] {
    match e {
        Experiment::Baseline => &["table6_1", "fig6_3"],
        Experiment::Ablation => &["fig6_4"],
        Experiment::Connectivity => &["table6_2", "fig6_5"],
        Experiment::PredictionStep => &["fig6_6"],
        Experiment::EdgeTypes => &["table6_3"],
    }
}

/// Every table a report can write (`tables/<id>.csv` and `.json`).
pub const TABLE_IDS: [&str; 6] = [
    "table6_1", "fig6_3", "fig6_4", "table6_2", "fig6_6", "table6_3",
];

/// Every figure a report can draw (`figures/<id>.svg`).
pub const FIGURE_IDS: [&str; 4] = ["fig6_3", "fig6_4", "fig6_5", "fig6_6"];

/// Removes the table and figure files of `dir` that this report did not write: those of
/// experiments not in the run (`--only`) and figures not drawn this time. They were an earlier
/// run's, beside a `report.md` and `results.json` that no longer describe them. Only the
/// names a report writes ([`TABLE_IDS`], [`FIGURE_IDS`]) are touched; the cells' records, from
/// which any report is drawn again (`--report-only`), stay.
fn remove_stale(dir: &Path, written: &[PathBuf]) -> Result<()> {
    let tables = TABLE_IDS
        .iter()
        .flat_map(|id| ["csv", "json"].map(|ext| dir.join("tables").join(format!("{id}.{ext}"))));
    let figures = FIGURE_IDS
        .iter()
        .map(|id| dir.join("figures").join(format!("{id}.svg")));
    for f in tables.chain(figures).filter(|f| !written.contains(f)) {
        match std::fs::remove_file(&f) {
            Ok(()) => {}
            Err(err) if err.kind() == std::io::ErrorKind::NotFound => {}
            Err(err) => return Err(crate::error::ExpError::io("remove stale", &f, err)),
        }
    }
    Ok(())
}

/// Writes `report.md`, `tables/*.{csv,json}`, `figures/*.svg`, `results.json` and
/// `config.json` into `dir`. Returns the report path. Table and figure files that an earlier
/// report left in `dir` and this one does not write (another `--only` selection, a figure not
/// drawn this time) are removed, so that every file there belongs to this report.
pub fn write(res: &RunResults, dir: &Path) -> Result<PathBuf> {
    let tables = tables(res);
    let tdir = dir.join("tables");
    let mut written = Vec::new();
    for t in &tables {
        let (csv, json) = (
            tdir.join(format!("{}.csv", t.id)),
            tdir.join(format!("{}.json", t.id)),
        );
        store::write_atomic(&csv, t.csv().as_bytes())?;
        store::write_json(&json, t)?;
        written.extend([csv, json]);
    }
    let figs = figures(res, &dir.join("figures"))?;
    for (id, f) in &figs {
        if figure_written(f) {
            written.push(dir.join("figures").join(format!("{id}.svg")));
        }
    }
    remove_stale(dir, &written)?;
    store::write_json(&dir.join("results.json"), res)?;
    let profile_toml = res.profile.to_toml()?;
    store::write_json(
        &dir.join("config.json"),
        &serde_json::json!({
            "revision": res.revision,
            "code": res.code,
            "data_key": res.data_key,
            "experiments": res.experiments,
            "profile": res.profile,
        }),
    )?;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# smg experiment report — profile `{}`\n",
        res.profile.name
    );
    let _ = writeln!(md, "{}\n", res.profile.description);
    let _ = writeln!(md, "- git revision: `{}`", res.revision);
    let _ = writeln!(
        md,
        "- seeds per trained model: {} (seed_base {})",
        res.profile.seeds, res.profile.seed_base
    );
    let _ = writeln!(
        md,
        "- data key: `{}` (built-in beam-FE simulator, thesis suite layout)",
        res.data_key
    );
    let _ = writeln!(
        md,
        "- experiments: {}",
        res.experiments
            .iter()
            .map(|e| e.name())
            .collect::<Vec<_>>()
            .join(", ")
    );
    let w = &res.work;
    let _ = writeln!(
        md,
        "- this run: {} trained, {} loaded from cache, {} evaluations computed, {} reused, {} cells not run, {} failed\n",
        w.trained, w.loaded, w.evaluated, w.reused, w.not_run, w.failed
    );
    let finished = res
        .cells
        .iter()
        .filter(|c| c.status == CellStatus::Done)
        .count();
    if finished < res.cells.len() {
        let _ = writeln!(
            md,
            "**Partial report: {finished} of {} cells finished.** Each mean ± std is over the seeds of its row that finished (the `… seeds` columns of `tables/*.csv` and `n` in `tables/*.json` give that number; below, a single seed is marked `(1 seed)`).\n",
            res.cells.len()
        );
    }
    // One line per row and reason, in plan order, with the seeds it concerns.
    let mut not_run: Vec<(String, String, Vec<usize>)> = Vec::new();
    for c in &res.cells {
        if let CellStatus::NotRun { reason } = &c.status {
            let label = c.spec.label();
            match not_run
                .iter_mut()
                .find(|(l, r, _)| *l == label && r == reason)
            {
                Some(entry) => entry.2.push(c.seed_index),
                None => not_run.push((label, reason.clone(), vec![c.seed_index])),
            }
        }
    }
    if !not_run.is_empty() {
        let _ = writeln!(md, "## Rows not run\n");
        let _ = writeln!(
            md,
            "These rows appear in the tables as `— (not run)`, for the reasons below. No numbers were produced or substituted for them.\n"
        );
        for (label, reason, seeds) in &not_run {
            let seeds: Vec<String> = seeds.iter().map(ToString::to_string).collect();
            let _ = writeln!(md, "- **{label}** (seed {}): {reason}", seeds.join(", "));
        }
        md.push('\n');
    }
    let failed: Vec<String> = res
        .cells
        .iter()
        .filter_map(|c| match &c.status {
            CellStatus::Failed { message } => Some(format!(
                "- **{}** seed {}: {message}",
                c.spec.label(),
                c.seed_index
            )),
            _ => None,
        })
        .collect();
    if !failed.is_empty() {
        let _ = writeln!(md, "## Failed cells\n\n{}\n", failed.join("\n"));
    }
    for e in &res.experiments {
        let _ = writeln!(md, "## {}\n", e.title());
        for id in artifact_ids(*e) {
            if let Some(t) = tables.iter().find(|t| t.id == *id) {
                let _ = writeln!(md, "{}\n", t.markdown());
                let _ = writeln!(md, "(data: `tables/{id}.csv`, `tables/{id}.json`)\n");
            }
            if let Some((_, f)) = figs.iter().find(|(fid, _)| fid == id) {
                match f {
                    Ok(_) => {
                        let _ = writeln!(md, "![{id}](figures/{id}.svg)\n");
                    }
                    Err(why) => {
                        if figure_written(f) {
                            let _ = writeln!(md, "![{id}](figures/{id}.svg)\n");
                        }
                        let _ = writeln!(md, "_Figure {id}: {why}._\n");
                    }
                }
            }
        }
    }
    let _ = writeln!(md, "## The thesis' qualitative claims\n");
    let _ = writeln!(
        md,
        "Checked on this run's means. *Asserted* claims make `cargo xtask regress` fail when they do not hold.\n\n| claim | asserted | status | numbers |\n|---|---|---|---|"
    );
    for c in crate::regress::claims(res) {
        let _ = writeln!(
            md,
            "| {} | {} | {:?} | {} |",
            c.claim,
            if c.asserted { "yes" } else { "no" },
            c.status,
            c.detail
        );
    }
    md.push('\n');
    let _ = writeln!(md, "## Per-cell training\n");
    let _ = writeln!(
        md,
        "| model | seed | parameters | epochs | best epoch | best valid loss | train time [s] |\n|---|---|---|---|---|---|---|"
    );
    let mut per_cell = 0;
    for c in &res.cells {
        if let (CellStatus::Done, Some(f)) = (&c.status, &c.fit) {
            per_cell += 1;
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} | {:.1} |",
                c.spec.label(),
                seed_shown(c.seed_index, c.seed),
                c.params.unwrap_or(0),
                f.epochs_done,
                f.best_epoch.map_or("—".into(), |e| (e + 1).to_string()),
                f.best_valid.map_or("—".into(), sci),
                f.seconds
            );
        }
    }
    if per_cell > 0 {
        let _ = writeln!(
            md,
            "\nEpochs are counted from 1 (the best epoch is the one whose weights were kept). The \
             train time is the wall time of all the training's epochs, summed over every process \
             that ran them (a training resumed from a checkpoint, after an interruption or on \
             another machine, counts its earlier epochs too; checkpoints of format 1, written by \
             revisions before checkpoint format 2, did not record it, so their epochs count 0 s)."
        );
    }
    let _ = writeln!(
        md,
        "\n## Configuration\n\nThe exact profile of this run (also in `config.json`):\n\n```toml\n{profile_toml}```"
    );
    let path = dir.join("report.md");
    store::write_atomic(&path, md.as_bytes())?;
    Ok(path)
}

/// Whether a kind appears in finished cells (for summaries).
pub fn ran(res: &RunResults, kind: ModelKind) -> bool {
    res.cells
        .iter()
        .any(|c| c.spec.kind == kind && c.status == CellStatus::Done)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_values_keep_their_status_in_markdown_and_csv() {
        let missing = |r: &str| Entry::Missing { reason: r.into() };
        let t = Table {
            id: "t".into(),
            title: "T".into(),
            columns: vec!["model".into(), "MSE_10".into()],
            rows: vec![
                vec![
                    Entry::text("a"),
                    Entry::Stat {
                        mean: 1.5e-4,
                        std: Some(1e-5),
                        n: 2,
                        planned: 2,
                    },
                ],
                vec![Entry::text("b"), missing("not run: not started yet")],
                vec![
                    Entry::text("c"),
                    missing("failed: out of memory, at epoch 3"),
                ],
                vec![Entry::text("d"), missing("not defined")],
                vec![Entry::text("e"), missing("not planned")],
            ],
            notes: Vec::new(),
        };
        let csv = t.csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], "model,MSE_10,MSE_10 std,MSE_10 seeds");
        assert_eq!(lines[1], "a,1.5e-4,1e-5,2");
        assert_eq!(
            &lines[2..],
            [
                "b,not run,,",
                "c,failed,,",
                "d,not defined,,",
                "e,not planned,,"
            ]
        );
        let md = t.markdown();
        for s in [
            "— (not run)",
            "— (failed)",
            "— (not defined)",
            "— (not planned)",
        ] {
            assert!(md.contains(s), "{md}");
        }
        assert!(!md.contains("out of memory"), "{md}");
    }

    #[test]
    fn a_row_over_fewer_seeds_than_planned_says_so() {
        let stat = |std, n, planned| Entry::Stat {
            mean: 2.5e-4,
            std,
            n,
            planned,
        };
        assert_eq!(stat(Some(1e-5), 3, 3).markdown(), "2.500e-4 ± 1.0e-5");
        assert_eq!(
            stat(Some(1e-5), 2, 3).markdown(),
            "2.500e-4 ± 1.0e-5 (2 of 3 seeds)"
        );
        assert_eq!(stat(None, 1, 3).markdown(), "2.500e-4 (1 of 3 seeds)");
        assert_eq!(stat(None, 1, 1).markdown(), "2.500e-4 (1 seed)");
        // Tables written before `planned` existed read back as "unknown".
        let old: Entry =
            serde_json::from_str(r#"{"kind": "stat", "mean": 1.0, "std": null, "n": 2}"#).unwrap();
        assert_eq!(old, stat_of(1.0, None, 2, 0));
    }

    fn stat_of(mean: f64, std: Option<f64>, n: usize, planned: usize) -> Entry {
        Entry::Stat {
            mean,
            std,
            n,
            planned,
        }
    }

    #[test]
    fn seeds_are_named_by_index_with_the_training_seed_when_offset() {
        assert_eq!(seed_shown(2, 2), "2");
        assert_eq!(seed_shown(0, 100), "0 (training seed 100)");
    }
}

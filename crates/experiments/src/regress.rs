//! CI regression of reported metrics: flatten a run's metrics, compare them with a committed
//! fixture (`fixtures/regression/metrics.json`) within stated tolerances, and check the
//! thesis' qualitative claims that hold at the regression size.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::data::TEST_SETS;
use crate::error::{ExpError, Result};
use crate::registry::{ModelKind, ModelSpec};
use crate::runner::{CellStatus, RunResults};
use crate::store;

/// Tolerances of the comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerances {
    /// Relative tolerance of error metrics of trained models (training amplifies round-off
    /// differences between CPUs; on one machine runs are bit-identical).
    pub trained_relative: f64,
    /// Relative tolerance of error metrics of untrained models (data + metric code only).
    pub untrained_relative: f64,
    /// Absolute tolerance of edge accuracy / F1.
    pub edge_absolute: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Self {
            trained_relative: 0.10,
            untrained_relative: 1e-6,
            edge_absolute: 0.05,
        }
    }
}

/// The committed fixture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fixture {
    /// Profile the fixture was blessed with.
    pub profile: String,
    /// Git revision it was blessed at.
    pub revision: String,
    /// Tolerances.
    pub tolerances: Tolerances,
    /// Metric name → value.
    pub metrics: BTreeMap<String, f64>,
}

impl Fixture {
    /// Reads a fixture file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| ExpError::io("read", path, e))?;
        serde_json::from_str(&text).map_err(|e| ExpError::Corrupt {
            path: path.to_path_buf(),
            message: format!("not a regression fixture: {e}"),
        })
    }

    /// Writes the fixture atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        store::write_json(path, self)
    }
}

/// Every reported number of finished cells, named `<model-slug>/seed<k>/<set>/<metric>`.
pub fn collect(res: &RunResults) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    for c in &res.cells {
        if c.status != CellStatus::Done {
            continue;
        }
        for (set, m) in &c.evals {
            let base = format!("{}/seed{}/{set}", c.spec.slug(), c.seed_index);
            for k in [1, 5, 10, 25] {
                if k <= m.horizon
                    && let Ok(v) = m.mse_k(k)
                {
                    out.insert(format!("{base}/mse_{k}"), v);
                }
            }
            if let Ok(Some(v)) = m.mse_dist_k(10.min(m.horizon)) {
                out.insert(format!("{base}/mse_dist_{}", 10.min(m.horizon)), v);
            }
            if let Some(e) = &m.edges {
                for (name, v) in [
                    ("edge_accuracy", e.edge_accuracy),
                    ("edge_f1", e.edge_f1),
                    ("edge_accuracy_perm", e.edge_accuracy_perm),
                    ("edge_f1_perm", e.edge_f1_perm),
                ] {
                    if let Some(v) = v {
                        out.insert(format!("{base}/{name}"), v);
                    }
                }
            }
        }
    }
    out
}

/// Compares `metrics` with the fixture; returns one message per violation (empty = pass).
pub fn compare(fixture: &Fixture, metrics: &BTreeMap<String, f64>) -> Vec<String> {
    let t = &fixture.tolerances;
    let mut bad = Vec::new();
    for (name, &want) in &fixture.metrics {
        let Some(&got) = metrics.get(name) else {
            bad.push(format!(
                "{name}: in the fixture ({want:e}) but not produced by this run"
            ));
            continue;
        };
        let edge = name.contains("/edge_");
        let untrained = name.starts_with(ModelKind::HoldLast.name());
        let (ok, tol) = if edge {
            (
                (got - want).abs() <= t.edge_absolute,
                format!("±{} absolute", t.edge_absolute),
            )
        } else {
            let rel = if untrained {
                t.untrained_relative
            } else {
                t.trained_relative
            };
            (
                (got - want).abs() <= rel * want.abs().max(f64::MIN_POSITIVE),
                format!("±{:.0e} relative", rel),
            )
        };
        if !ok || !got.is_finite() {
            bad.push(format!(
                "{name}: got {got:e}, fixture {want:e} (tolerance {tol})"
            ));
        }
    }
    for name in metrics.keys() {
        if !fixture.metrics.contains_key(name) {
            bad.push(format!(
                "{name}: produced by this run but not in the fixture (bless deliberately with `cargo xtask regress --bless`)"
            ));
        }
    }
    bad
}

/// Outcome of a qualitative claim.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClaimStatus {
    /// Holds.
    Pass,
    /// Does not hold.
    Fail,
    /// Cannot be checked (a model it needs was not run).
    Skipped,
}

/// A qualitative claim and its check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Claim {
    /// The claim.
    pub claim: String,
    /// Outcome.
    pub status: ClaimStatus,
    /// The numbers behind it, or why it was skipped.
    pub detail: String,
}

fn mean_of(
    res: &RunResults,
    spec: &ModelSpec,
    set: &str,
    f: impl Fn(&crate::eval::EvalMetrics) -> Option<f64>,
) -> Option<f64> {
    let v: Vec<f64> = res
        .cells_of(spec)
        .iter()
        .filter(|c| c.status == CellStatus::Done)
        .filter_map(|c| c.evals.get(set).and_then(&f))
        .collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Checks the qualitative claims that hold at the regression size.
pub fn claims(res: &RunResults) -> Vec<Claim> {
    let ps = res.profile.protocol.prediction_steps;
    let h = res.profile.protocol.eval_horizon;
    let t0 = TEST_SETS[0];
    let mse = |k: usize| move |m: &crate::eval::EvalMetrics| m.mse_k(k.min(m.horizon)).ok();
    let hold = ModelSpec::new(ModelKind::HoldLast, false, 0, 0);
    let mut out = Vec::new();
    let mut push = |claim: String, check: Option<(bool, String)>, missing: &str| {
        out.push(match check {
            Some((ok, detail)) => Claim {
                claim,
                status: if ok {
                    ClaimStatus::Pass
                } else {
                    ClaimStatus::Fail
                },
                detail,
            },
            None => Claim {
                claim,
                status: ClaimStatus::Skipped,
                detail: missing.to_string(),
            },
        });
    };
    // Data/metric sanity: persistence error grows with the horizon.
    let (a, b, c) = (
        mean_of(res, &hold, t0, mse(5)),
        mean_of(res, &hold, t0, mse(10.min(h))),
        mean_of(res, &hold, t0, mse(h)),
    );
    push(
        format!("hold-last error grows with the horizon on Testset 0 (MSE_5 < MSE_10 < MSE_{h})"),
        a.zip(b)
            .zip(c)
            .map(|((a, b), c)| (a < b && b < c, format!("{a:.3e} < {b:.3e} < {c:.3e}"))),
        "hold-last not run",
    );
    // Every trained model of Table 6.1 beats persistence.
    let hold10 = mean_of(res, &hold, t0, mse(ps));
    for kind in [
        ModelKind::Linear,
        ModelKind::Mlp,
        ModelKind::Lstm,
        ModelKind::NriRnn,
    ] {
        let spec = ModelSpec::new(kind, false, 2, ps);
        let m = mean_of(res, &spec, t0, mse(ps));
        push(
            format!("{} beats hold-last on MSE_{ps} (Testset 0)", spec.label()),
            m.zip(hold10)
                .map(|(m, r)| (m < r, format!("{m:.3e} vs hold-last {r:.3e}"))),
            &format!("{} not run", kind.name()),
        );
    }
    let lin = mean_of(
        res,
        &ModelSpec::new(ModelKind::Linear, false, 0, ps),
        t0,
        mse(ps),
    );
    let rnn = mean_of(
        res,
        &ModelSpec::new(ModelKind::NriRnn, false, 2, ps),
        t0,
        mse(ps),
    );
    push(
        format!("unsupervised NRI-rnn beats LINEAR on MSE_{ps} (Testset 0; thesis Table 6.1)"),
        rnn.zip(lin)
            .map(|(r, l)| (r < l, format!("{r:.3e} vs {l:.3e}"))),
        "NRI-rnn or LINEAR not run",
    );
    let f1 = mean_of(
        res,
        &ModelSpec::new(ModelKind::NriRnn, true, 2, ps),
        t0,
        |m| m.edges.as_ref().and_then(|e| e.edge_f1),
    );
    push(
        "supervised NRI-rnn encoder recovers the graph: edge F1 ≥ 0.95 (thesis Table 6.2)".into(),
        f1.map(|f| (f >= 0.95, format!("F1 {f:.3}"))),
        "supervised NRI-rnn not run",
    );
    out
}

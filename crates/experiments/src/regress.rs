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
        let f: Self = serde_json::from_str(&text).map_err(|e| ExpError::Corrupt {
            path: path.to_path_buf(),
            message: format!("not a regression fixture: {e}"),
        })?;
        // A negative or NaN tolerance failed every metric with "±-1e-1"
        let t = &f.tolerances;
        for (field, v) in [
            ("tolerances.trained_relative", t.trained_relative),
            ("tolerances.untrained_relative", t.untrained_relative),
            ("tolerances.edge_absolute", t.edge_absolute),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(ExpError::Corrupt {
                    path: path.to_path_buf(),
                    message: format!("`{field}` is {v}: expected a finite tolerance >= 0"),
                });
            }
        }
        Ok(f)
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
                    ("edge_f1_sample_mean", e.edge_f1_sample_mean),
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
    /// Whether `cargo xtask regress` fails when it does not hold (claims that hold robustly
    /// at the regression size); the others are reported only.
    pub asserted: bool,
    /// Outcome.
    pub status: ClaimStatus,
    /// The numbers behind it, or why it was skipped.
    pub detail: String,
}

type Metric = fn(&crate::eval::EvalMetrics, usize) -> Option<f64>;

fn mean_of(res: &RunResults, spec: &ModelSpec, set: &str, k: usize, f: Metric) -> Option<f64> {
    let v: Vec<f64> = res
        .cells_of(spec)
        .iter()
        .filter(|c| c.status == CellStatus::Done)
        .filter_map(|c| c.evals.get(set).and_then(|m| f(m, k)))
        .collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// `MSE_k`; `None` (the claim is skipped) when the evaluation rolled out fewer than `k` steps,
/// rather than a shorter horizon's value compared under this name.
fn mse(m: &crate::eval::EvalMetrics, k: usize) -> Option<f64> {
    (k <= m.horizon).then(|| m.mse_k(k).ok()).flatten()
}

/// `C_k`, `None` beyond the evaluated horizon (as [`mse`]).
fn cumulative(m: &crate::eval::EvalMetrics, k: usize) -> Option<f64> {
    if k > m.horizon {
        return None;
    }
    m.steps.cumulative().get(k.checked_sub(1)?).copied()
}

fn sup_f1(m: &crate::eval::EvalMetrics, _k: usize) -> Option<f64> {
    m.edges.as_ref().and_then(|e| e.edge_f1)
}

/// Checks the thesis' qualitative claims. `asserted` claims hold robustly at the regression
/// size (checked on the `tiny` profile); the others (e.g. NRI-rnn beating LINEAR, which our
/// simulator's near-linear small-amplitude dynamics do not reproduce) are reported only.
pub fn claims(res: &RunResults) -> Vec<Claim> {
    let ps = res.profile.protocol.prediction_steps;
    let h = res.profile.protocol.eval_horizon;
    let (t0, t4) = (TEST_SETS[0], TEST_SETS[4]);
    let spec = ModelSpec::new;
    let hold = spec(ModelKind::HoldLast, false, 0, 0);
    let lin = spec(ModelKind::Linear, false, 0, ps);
    let mlp = spec(ModelKind::Mlp, false, 0, ps);
    let rnn = |sup| spec(ModelKind::NriRnn, sup, 2, ps);
    let nmlp = |sup| spec(ModelKind::NriMlp, sup, 2, ps);
    let get = |s: &ModelSpec, set: &str, k: usize, f: Metric| mean_of(res, s, set, k, f);
    let mut out = Vec::new();
    let mut push = |claim: String, asserted: bool, check: Option<(bool, String)>| {
        out.push(match check {
            Some((ok, detail)) => Claim {
                claim,
                asserted,
                status: if ok {
                    ClaimStatus::Pass
                } else {
                    ClaimStatus::Fail
                },
                detail,
            },
            None => Claim {
                claim,
                asserted,
                status: ClaimStatus::Skipped,
                detail: "a model it needs was not run".into(),
            },
        });
    };
    // MSE_5, MSE_10 and MSE_h, each once (h = 10 is one of them; an h below 10 leaves the
    // claim without its MSE_10, so it is skipped).
    let mut ks = vec![5, 10];
    if h > 10 {
        ks.push(h);
    }
    let names: Vec<String> = ks.iter().map(|k| format!("MSE_{k}")).collect();
    let values: Option<Vec<f64>> = ks.iter().map(|&k| get(&hold, t0, k, mse)).collect();
    push(
        format!(
            "data/metric sanity: hold-last error grows with the horizon on Testset 0 ({})",
            names.join(" < ")
        ),
        true,
        values.map(|v| {
            let shown: Vec<String> = v.iter().map(|x| format!("{x:.3e}")).collect();
            (v.windows(2).all(|w| w[0] < w[1]), shown.join(" < "))
        }),
    );
    let f1 = get(&rnn(true), t0, ps, sup_f1);
    push(
        "supervised NRI-rnn encoder recovers the graph: edge F1 ≥ 0.95 (Table 6.2)".into(),
        true,
        f1.map(|f| (f >= 0.95, format!("F1 {f:.3}"))),
    );
    for sup in [true, false] {
        let (r, m) = (get(&rnn(sup), t0, ps, mse), get(&nmlp(sup), t0, ps, mse));
        push(
            format!(
                "{} NRI-rnn beats NRI-mlp on MSE_{ps} (Table 6.1)",
                if sup { "supervised" } else { "unsupervised" }
            ),
            true,
            r.zip(m)
                .map(|(r, m)| (r < m, format!("{r:.3e} vs {m:.3e}"))),
        );
    }
    let (m0, m4) = (get(&mlp, t0, h, mse), get(&mlp, t4, h, mse));
    let (r0, r4) = (get(&rnn(false), t0, h, mse), get(&rnn(false), t4, h, mse));
    push(
        format!(
            "order invariance (Fig. 6.4, Testset 4): shuffling the points multiplies the MLP's MSE_{h} by more than 5, NRI-rnn's by less than 2"
        ),
        true,
        m0.zip(m4).zip(r0.zip(r4)).map(|((m0, m4), (r0, r4))| {
            (
                m4 > 5.0 * m0 && r4 < 2.0 * r0,
                format!("MLP ×{:.1}, NRI-rnn ×{:.2}", m4 / m0, r4 / r0),
            )
        }),
    );
    let (l, hl) = (get(&lin, t0, ps, mse), get(&hold, t0, ps, mse));
    push(
        format!("LINEAR beats hold-last on MSE_{ps} (Testset 0)"),
        true,
        l.zip(hl)
            .map(|(l, r)| (l < r, format!("{l:.3e} vs {r:.3e}"))),
    );
    let r = get(&rnn(false), t0, ps, mse);
    push(
        format!("unsupervised NRI-rnn beats LINEAR on MSE_{ps} (Table 6.1)"),
        false,
        r.zip(l)
            .map(|(r, l)| (r < l, format!("{r:.3e} vs {l:.3e}"))),
    );
    push(
        format!("unsupervised NRI-rnn beats hold-last on MSE_{ps}"),
        false,
        r.zip(hl)
            .map(|(r, l)| (r < l, format!("{r:.3e} vs {l:.3e}"))),
    );
    let sweep = &res.profile.protocol.prediction_step_sweep;
    if let (Some(&lo), Some(&hi)) = (sweep.iter().min(), sweep.iter().max()) {
        let c = |p| get(&spec(ModelKind::NriRnn, false, 2, p), t0, h, cumulative);
        push(
            format!(
                "training with ps = {hi} gives a smaller cumulative error after {h} steps than ps = {lo} (Fig. 6.6)"
            ),
            false,
            c(hi)
                .zip(c(lo))
                .map(|(a, b)| (a < b, format!("{a:.3e} vs {b:.3e}"))),
        );
    }
    // Both from the edge-type experiment's rows (with its encoder width and patience).
    let pr = &res.profile.protocol;
    let et = |k| {
        spec(ModelKind::NriRnn, true, k, ps)
            .with_overrides(pr.edge_type_encoder_hidden, pr.edge_type_patience)
    };
    let (d3, d2) = (get(&et(3), t0, ps, mse), get(&et(2), t0, ps, mse));
    push(
        format!("supervised NRI-rnn: d = 3 beats d = 2 on MSE_{ps} (Table 6.3)"),
        false,
        d3.zip(d2)
            .map(|(a, b)| (a < b, format!("{a:.3e} vs {b:.3e}"))),
    );
    out
}

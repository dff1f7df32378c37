//! Run profiles: plain TOML files (`xtask/profiles/{tiny,quick,paper}.toml`) holding every
//! setting of a run — data, windows, per-family training settings, seeds.
//!
//! Unknown fields are rejected (a typo is an error naming the field, not a silently ignored
//! setting) and [`Profile::validate`] checks every value against the data layout.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{ExpError, Result};
use crate::registry::ModelKind;

/// A complete run configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    /// Name; results go to `<out>/<name>/`.
    pub name: String,
    /// One line on what the profile is for.
    #[serde(default)]
    pub description: String,
    /// Default number of seeds per cell (`--seeds` overrides).
    pub seeds: usize,
    /// Added to the seed index: cell `k` trains with seed `seed_base + k`.
    #[serde(default)]
    pub seed_base: u64,
    /// The data sets.
    pub data: DataProfile,
    /// Windows and evaluation.
    pub protocol: Protocol,
    /// Training settings per model family (`linear`, `mlp`, `lstm`, `nri-mlp`, `nri-rnn`).
    pub models: BTreeMap<String, FamilySettings>,
}

/// Which data the run uses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataProfile {
    /// Seed of the simulated suite.
    #[serde(default)]
    pub suite_seed: u64,
    /// Use this many Trainset samples (stratified by condition and configuration, see
    /// [`crate::data::stratified`]; `None` = all 300).
    #[serde(default)]
    pub train_samples: Option<usize>,
    /// Use at most this many samples of each test set (stratified as the Trainset's;
    /// `None` = all).
    #[serde(default)]
    pub test_samples: Option<usize>,
    /// ⌊kept / `valid_every`⌋ of the kept Trainset samples, stratified by condition and
    /// configuration ([`crate::data::validation_positions`]), go to the validation split
    /// (early stopping / model selection), the rest is trained on (≥ 1).
    pub valid_every: usize,
}

/// The forecast windows shared by every model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Protocol {
    /// Context (burn-in) frames given to each model; models use as many trailing frames as
    /// they need (LSTM: 50 in the thesis, MLP/LINEAR: 5).
    pub context: usize,
    /// The NRI encoder sees frames `0 .. encoder_frames` of each sample (never a predicted
    /// frame: windows start at frame ≥ 0, so predictions start at frame ≥ `context` ≥ this).
    pub encoder_frames: usize,
    /// Distance between training window starts.
    pub train_stride: usize,
    /// At most this many training windows per sample.
    #[serde(default)]
    pub train_windows_per_sample: Option<usize>,
    /// Distance between evaluation window starts.
    pub eval_stride: usize,
    /// At most this many evaluation windows per sample.
    #[serde(default)]
    pub eval_windows_per_sample: Option<usize>,
    /// Every model is rolled out this many steps on every test window; `MSE_k` for k ≤ this
    /// is read off the same roll-out (thesis: 25).
    pub eval_horizon: usize,
    /// Windows per evaluation batch.
    pub eval_batch: usize,
    /// Prediction step of the baseline, ablation, connectivity and edge-type experiments
    /// (thesis: 10).
    pub prediction_steps: usize,
    /// Prediction steps of the prediction-step experiment (thesis Fig. 6.6: 5, 10, 15, 20, 25).
    pub prediction_step_sweep: Vec<usize>,
    /// Edge types of the edge-type experiment (thesis Table 6.3: 2 and 3).
    pub edge_type_sweep: Vec<usize>,
    /// NRI encoder hidden width in the edge-type experiment (thesis §6.3.2: "we increase the
    /// size of the hidden layers of the encoder from 256 to 400"; `None`: the family's).
    #[serde(default)]
    pub edge_type_encoder_hidden: Option<usize>,
    /// Early-stopping patience in the edge-type experiment (the thesis reduces it "to avoid
    /// overfitting" without stating the value; `None`: the family's).
    #[serde(default)]
    pub edge_type_patience: Option<usize>,
}

/// Training settings of one model family. `extra` is handed to the family's own serde config
/// (fields it does not know are an error of that family).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FamilySettings {
    /// Hidden width.
    pub hidden: usize,
    /// Maximum epochs.
    pub epochs: usize,
    /// Mini-batch size.
    pub batch_size: usize,
    /// Learning rate.
    pub lr: f64,
    /// Early-stopping patience in epochs (`None`: train all epochs, keep the best).
    #[serde(default)]
    pub patience: Option<usize>,
    /// NRI families only: encoder dropout of the *supervised* rows (thesis §5.3.3: "In the
    /// supervised approach, we will include dropout rate of 0.5"). The unsupervised rows of
    /// the same family keep the family's dropout (`extra.model.dropout`, default 0); `None`:
    /// the supervised rows do too.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub supervised_encoder_dropout: Option<f64>,
    /// Family-specific settings.
    #[serde(default)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// Frames of every simulated sample.
pub const FRAMES: usize = 100;

/// The most seeds a run may ask for (the plan holds one cell per model and seed; the thesis
/// uses 3).
pub const MAX_SEEDS: usize = 1000;

impl Profile {
    /// Parses a profile from TOML text; `path` is only used in messages.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self> {
        let p: Profile = toml::from_str(text).map_err(|e| ExpError::Profile {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        p.validate().map_err(|e| ExpError::Profile {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(p)
    }

    /// Reads and validates a profile file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| ExpError::Profile {
            path: path.to_path_buf(),
            message: format!("cannot read: {e}"),
        })?;
        Self::from_toml(&text, path)
    }

    /// The profile as TOML (printed at the start of a run and stored with its results).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| ExpError::config("profile", "a serialisable profile", e))
    }

    /// The settings of `kind`'s family.
    pub fn family(&self, kind: ModelKind) -> Result<&FamilySettings> {
        self.models.get(kind.name()).ok_or_else(|| {
            ExpError::config(
                format!("models.{}", kind.name()),
                "a [models.<family>] table with hidden, epochs, batch_size, lr",
                "nothing",
            )
        })
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<()> {
        let pos = |field: &str, v: usize| {
            if v == 0 {
                Err(ExpError::config(field, "at least 1", v))
            } else {
                Ok(())
            }
        };
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(ExpError::config(
                "name",
                "a non-empty name of letters, digits, '-' and '_'",
                format!("{:?}", self.name),
            ));
        }
        pos("seeds", self.seeds)?;
        if self.seeds > MAX_SEEDS {
            // The plan holds a cell per model and seed: 2^40 seeds would fill the memory.
            return Err(ExpError::config(
                "seeds",
                format!("at most {MAX_SEEDS}"),
                self.seeds,
            ));
        }
        if self.seed_base.checked_add(self.seeds as u64).is_none() {
            return Err(ExpError::config(
                "seed_base",
                format!(
                    "at most {} (seed_base + seeds must fit in 64 bits)",
                    u64::MAX - self.seeds as u64
                ),
                self.seed_base,
            ));
        }
        pos("data.valid_every", self.data.valid_every)?;
        if self.data.valid_every == 1 {
            return Err(ExpError::config(
                "data.valid_every",
                "at least 2 (1 would leave nothing to train on)",
                1,
            ));
        }
        let all = smg_softhand::SetName::Trainset.samples();
        if self.data.train_samples.is_none() && self.data.valid_every > all {
            // every sample would be a training one: no validation split (the error named
            // data.train_samples, which the profile does not set)
            return Err(ExpError::config(
                "data.valid_every",
                format!("at most the Trainset's {all} samples"),
                self.data.valid_every,
            ));
        }
        if let Some(n) = self.data.train_samples {
            pos("data.train_samples", n)?;
            if n > all {
                // more than the set has was silently all of it
                return Err(ExpError::config(
                    "data.train_samples",
                    format!("at most the Trainset's {all} samples"),
                    n,
                ));
            }
            if n < self.data.valid_every {
                return Err(ExpError::config(
                    "data.train_samples",
                    format!("at least valid_every = {}", self.data.valid_every),
                    n,
                ));
            }
        }
        if let Some(n) = self.data.test_samples {
            pos("data.test_samples", n)?;
        }
        let p = &self.protocol;
        pos("protocol.context", p.context)?;
        pos("protocol.encoder_frames", p.encoder_frames)?;
        pos("protocol.train_stride", p.train_stride)?;
        pos("protocol.eval_stride", p.eval_stride)?;
        pos("protocol.eval_horizon", p.eval_horizon)?;
        pos("protocol.eval_batch", p.eval_batch)?;
        pos("protocol.prediction_steps", p.prediction_steps)?;
        for (field, n) in [
            (
                "protocol.train_windows_per_sample",
                p.train_windows_per_sample,
            ),
            (
                "protocol.eval_windows_per_sample",
                p.eval_windows_per_sample,
            ),
        ] {
            if let Some(n) = n {
                // 0 windows per sample would leave every cell nothing to train or evaluate on.
                pos(field, n)?;
            }
        }
        if let Some(h) = p.edge_type_encoder_hidden {
            pos("protocol.edge_type_encoder_hidden", h)?;
        }
        if let Some(n) = p.edge_type_patience {
            pos("protocol.edge_type_patience", n)?;
        }
        if p.encoder_frames > p.context {
            return Err(ExpError::config(
                "protocol.encoder_frames",
                format!(
                    "at most context = {} (the encoder must not see predicted frames)",
                    p.context
                ),
                p.encoder_frames,
            ));
        }
        let max_ps = p
            .prediction_step_sweep
            .iter()
            .copied()
            .chain([p.prediction_steps])
            .max()
            .unwrap_or(0);
        if p.context.saturating_add(p.eval_horizon.max(max_ps)) > FRAMES {
            return Err(ExpError::config(
                "protocol",
                format!("context + max(eval_horizon, prediction steps) ≤ {FRAMES} frames"),
                format!(
                    "context {} + {} = {}",
                    p.context,
                    p.eval_horizon.max(max_ps),
                    p.context.saturating_add(p.eval_horizon.max(max_ps))
                ),
            ));
        }
        if p.prediction_steps > p.eval_horizon {
            return Err(ExpError::config(
                "protocol.prediction_steps",
                format!("at most eval_horizon = {}", p.eval_horizon),
                p.prediction_steps,
            ));
        }
        // An empty sweep ran nothing and said nothing; a repeated value drew the same curve or
        // row twice.
        for (field, values) in [
            ("protocol.prediction_step_sweep", &p.prediction_step_sweep),
            ("protocol.edge_type_sweep", &p.edge_type_sweep),
        ] {
            if values.is_empty() {
                return Err(ExpError::config(field, "at least one value", "[]"));
            }
            if let Some(i) = (1..values.len()).find(|&i| values[..i].contains(&values[i])) {
                return Err(ExpError::config(
                    format!("{field}[{i}]"),
                    "distinct values",
                    format!("{} again (in {values:?})", values[i]),
                ));
            }
        }
        for (i, &ps) in p.prediction_step_sweep.iter().enumerate() {
            pos(&format!("protocol.prediction_step_sweep[{i}]"), ps)?;
        }
        for (i, &k) in p.edge_type_sweep.iter().enumerate() {
            if !(2..=4).contains(&k) {
                return Err(ExpError::config(
                    format!("protocol.edge_type_sweep[{i}]"),
                    "2, 3 or 4 edge types",
                    k,
                ));
            }
        }
        for (name, f) in &self.models {
            if ModelKind::parse(name).is_none_or(|k| k == ModelKind::HoldLast) {
                return Err(ExpError::config(
                    format!("models.{name}"),
                    "one of linear, mlp, lstm, nri-mlp, nri-rnn",
                    name,
                ));
            }
            pos(&format!("models.{name}.hidden"), f.hidden)?;
            pos(&format!("models.{name}.epochs"), f.epochs)?;
            pos(&format!("models.{name}.batch_size"), f.batch_size)?;
            if let Some(n) = f.patience {
                pos(&format!("models.{name}.patience"), n)?;
            }
            if let Some(p) = f.supervised_encoder_dropout {
                let field = format!("models.{name}.supervised_encoder_dropout");
                if !ModelKind::parse(name).is_some_and(ModelKind::is_nri) {
                    return Err(ExpError::config(
                        field,
                        "only in an NRI family (nri-mlp, nri-rnn)",
                        p,
                    ));
                }
                if !(0.0..1.0).contains(&p) {
                    return Err(ExpError::config(field, "a probability in [0, 1)", p));
                }
                let in_extra = f
                    .extra
                    .get("model")
                    .and_then(|m| m.get("encoder_dropout"))
                    .is_some();
                if in_extra {
                    return Err(ExpError::config(
                        field,
                        "not together with extra.model.encoder_dropout (which sets every row's; \
                         set one of the two)",
                        p,
                    ));
                }
            }
            if !(f.lr.is_finite() && f.lr > 0.0) {
                return Err(ExpError::config(
                    format!("models.{name}.lr"),
                    "a positive finite learning rate",
                    f.lr,
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn tiny_toml() -> String {
        r#"
name = "unit"
seeds = 2
[data]
train_samples = 20
test_samples = 6
valid_every = 5
[protocol]
context = 10
encoder_frames = 10
train_stride = 20
eval_stride = 20
eval_horizon = 12
eval_batch = 16
prediction_steps = 5
prediction_step_sweep = [5, 10]
edge_type_sweep = [2, 3]
[models.mlp]
hidden = 8
epochs = 1
batch_size = 8
lr = 1e-3
"#
        .to_string()
    }

    #[test]
    fn parses_and_rejects_bad_values_naming_the_field() {
        let p = Profile::from_toml(&tiny_toml(), Path::new("unit.toml")).unwrap();
        assert_eq!(p.protocol.context, 10);
        assert_eq!(p.family(ModelKind::Mlp).unwrap().hidden, 8);
        let round = Profile::from_toml(&p.to_toml().unwrap(), Path::new("x")).unwrap();
        assert_eq!(round, p);

        let typo = tiny_toml().replace("eval_batch", "eval_bacth");
        let e = Profile::from_toml(&typo, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.toml") && e.contains("eval_bacth"), "{e}");

        let bad = tiny_toml().replace("encoder_frames = 10", "encoder_frames = 11");
        let e = Profile::from_toml(&bad, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("protocol.encoder_frames"), "{e}");

        let bad = tiny_toml().replace("[models.mlp]", "[models.mpl]");
        let e = Profile::from_toml(&bad, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("models.mpl"), "{e}");

        let bad = tiny_toml().replace("eval_horizon = 12", "eval_horizon = 95");
        let e = Profile::from_toml(&bad, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("protocol"), "{e}");

        // Patience 0 would stop at the first epoch that does not improve — the same as 1;
        // it is rejected rather than silently reinterpreted.
        let bad = tiny_toml().replace("edge_type_sweep", "edge_type_patience = 0\nedge_type_sweep");
        let e = Profile::from_toml(&bad, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("protocol.edge_type_patience"), "{e}");

        // Accepted before and silently wrong: a sweep that runs nothing, one that draws the
        // same row twice, more Trainset samples than the set has (it used all 300).
        for (from, to, field) in [
            (
                "prediction_step_sweep = [5, 10]",
                "prediction_step_sweep = []",
                "`protocol.prediction_step_sweep`",
            ),
            (
                "edge_type_sweep = [2, 3]",
                "edge_type_sweep = [3, 2, 3]",
                "`protocol.edge_type_sweep[2]`",
            ),
            (
                "prediction_step_sweep = [5, 10]",
                "prediction_step_sweep = [10, 10]",
                "`protocol.prediction_step_sweep[1]`",
            ),
            (
                "train_samples = 20",
                "train_samples = 1000",
                "`data.train_samples`",
            ),
            // Without train_samples, a valid_every beyond the whole Trainset (no validation
            // split) was reported later against data.train_samples, a field not set.
            (
                "train_samples = 20\ntest_samples = 6\nvalid_every = 5",
                "test_samples = 6\nvalid_every = 400",
                "`data.valid_every`",
            ),
        ] {
            let bad = tiny_toml().replace(from, to);
            let e = Profile::from_toml(&bad, Path::new("t.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{to}: {e}");
        }
    }

    #[test]
    fn supervised_encoder_dropout_is_checked_naming_the_field() {
        let nri =
            tiny_toml() + "[models.nri-rnn]\nhidden = 8\nepochs = 1\nbatch_size = 8\nlr = 1e-3\n";
        let ok = nri.clone() + "supervised_encoder_dropout = 0.5\n";
        let p = Profile::from_toml(&ok, Path::new("unit.toml")).unwrap();
        let f = p.family(ModelKind::NriRnn).unwrap();
        assert_eq!(f.supervised_encoder_dropout, Some(0.5));
        assert_eq!(
            Profile::from_toml(&p.to_toml().unwrap(), Path::new("x")).unwrap(),
            p
        );
        for (text, want) in [
            (nri.clone() + "supervised_encoder_dropout = 1.0\n", "[0, 1)"),
            (
                tiny_toml().replace("lr = 1e-3", "lr = 1e-3\nsupervised_encoder_dropout = 0.5"),
                "only in an NRI family",
            ),
            (
                ok.clone() + "[models.nri-rnn.extra.model]\nencoder_dropout = 0.1\n",
                "not together with extra.model.encoder_dropout",
            ),
        ] {
            let e = Profile::from_toml(&text, Path::new("t.toml"))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("supervised_encoder_dropout") && e.contains(want),
                "{e}"
            );
        }
    }

    #[test]
    fn huge_seed_counts_and_frame_sums_are_refused() {
        let base = tiny_toml();
        let bad = |text: String, field: &str| {
            let e = Profile::from_toml(&text, Path::new("t.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{e}");
        };
        assert!(
            Profile::from_toml(&base.replace("seeds = 2", "seeds = 1000"), Path::new("t")).is_ok()
        );
        bad(base.replace("seeds = 2", "seeds = 1001"), "seeds");
        bad(base.replace("seeds = 2", "seeds = 1099511627776"), "seeds");
        bad(
            base.replace("[protocol]", "[protocol]\ntrain_windows_per_sample = 0"),
            "protocol.train_windows_per_sample",
        );
        // A profile built in code (TOML's integers stop at 2^63 − 1).
        let mut p = Profile::from_toml(&base, Path::new("t.toml")).unwrap();
        p.seed_base = u64::MAX - 1;
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("seed_base"), "{e}");
        // context + horizon beyond 64 bits: refused, not an overflow.
        bad(
            base.replace("context = 10", "context = 9223372036854775807")
                .replace("encoder_frames = 10", "encoder_frames = 1"),
            "protocol",
        );
    }

    #[test]
    fn edge_type_overrides_reach_only_the_edge_type_rows() {
        use crate::experiments::Experiment;
        let text = tiny_toml().replace(
            "edge_type_sweep = [2, 3]",
            "edge_type_sweep = [2, 3]\nedge_type_encoder_hidden = 400\nedge_type_patience = 7",
        );
        let p = Profile::from_toml(&text, Path::new("unit.toml")).unwrap();
        let rows = Experiment::EdgeTypes.rows(&p.protocol);
        assert_eq!(rows.len(), 4);
        for r in &rows {
            assert_eq!(r.spec.encoder_hidden, Some(400), "{}", r.spec.label());
            assert_eq!(r.spec.patience, Some(7));
            assert!(r.spec.slug().ends_with("-enc400-pat7"), "{}", r.spec.slug());
        }
        for e in [Experiment::Connectivity, Experiment::Baseline] {
            for r in e.rows(&p.protocol) {
                assert_eq!((r.spec.encoder_hidden, r.spec.patience), (None, None));
            }
        }
        // Without the settings the edge-type rows are the connectivity experiment's cells.
        let plain = Profile::from_toml(&tiny_toml(), Path::new("unit.toml")).unwrap();
        let conn = Experiment::Connectivity.rows(&plain.protocol);
        let et = Experiment::EdgeTypes.rows(&plain.protocol);
        assert!(conn.iter().all(|c| et.iter().any(|e| e.spec == c.spec)));
        let bad = text.replace(
            "edge_type_encoder_hidden = 400",
            "edge_type_encoder_hidden = 0",
        );
        let e = Profile::from_toml(&bad, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("edge_type_encoder_hidden"), "{e}");
    }
}

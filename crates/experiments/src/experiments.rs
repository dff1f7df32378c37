//! The five experiments of the thesis (§5.3, chapter 6) as lists of model rows.

use serde::{Deserialize, Serialize};

use crate::data::TEST_SETS;
use crate::profile::Protocol;
use crate::registry::{ModelKind, ModelSpec};

/// An experiment of the thesis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Experiment {
    /// §5.3.1 / Table 6.1, Fig. 6.3: every model, Testset 0, ps = 10.
    Baseline,
    /// §5.3.2 / Fig. 6.4: NRI-rnn, MLP, LSTM after 25 steps on Testsets 0–4.
    Ablation,
    /// §5.3.3 / Table 6.2, Fig. 6.5: NRI-rnn supervised vs unsupervised, edge accuracy and F1.
    Connectivity,
    /// §5.3.4 / Fig. 6.6: NRI-rnn trained with ps = 5 … 25, error over 25 steps.
    PredictionStep,
    /// §6.3.2 / Table 6.3: d = 2 and 3 edge types, supervised and unsupervised.
    EdgeTypes,
}

/// All experiments in thesis order.
pub const ALL_EXPERIMENTS: [Experiment; 5] = [
    Experiment::Baseline,
    Experiment::Ablation,
    Experiment::Connectivity,
    Experiment::PredictionStep,
    Experiment::EdgeTypes,
];

/// One model of an experiment and the test sets it is evaluated on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Row {
    /// The model.
    pub spec: ModelSpec,
    /// Test-set names.
    pub sets: Vec<&'static str>,
}

impl Experiment {
    /// CLI name: `baseline`, `ablation`, `connectivity`, `prediction-step`, `edge-types`.
    pub fn name(self) -> &'static str {
        match self {
            Experiment::Baseline => "baseline",
            Experiment::Ablation => "ablation",
            Experiment::Connectivity => "connectivity",
            Experiment::PredictionStep => "prediction-step",
            Experiment::EdgeTypes => "edge-types",
        }
    }

    /// Parses [`Experiment::name`].
    pub fn parse(name: &str) -> Option<Self> {
        ALL_EXPERIMENTS.into_iter().find(|e| e.name() == name)
    }

    /// The thesis section and title.
    pub fn title(self) -> &'static str {
        match self {
            Experiment::Baseline => "Baseline prediction (§5.3.1; Table 6.1, Fig. 6.3)",
            Experiment::Ablation => "Ablation study (§5.3.2; Fig. 6.4)",
            Experiment::Connectivity => "Connectivity (§5.3.3; Table 6.2, Fig. 6.5)",
            Experiment::PredictionStep => "Prediction step (§5.3.4; Fig. 6.6)",
            Experiment::EdgeTypes => "Types of edges (§6.3.2; Table 6.3)",
        }
    }

    /// The models of the experiment.
    pub fn rows(self, p: &Protocol) -> Vec<Row> {
        let ps = p.prediction_steps;
        let t0 = vec![TEST_SETS[0]];
        let row = |kind, sup, k, ps, sets: &Vec<&'static str>| Row {
            spec: ModelSpec::new(kind, sup, k, ps),
            sets: sets.clone(),
        };
        match self {
            Experiment::Baseline => vec![
                row(ModelKind::HoldLast, false, 0, 0, &t0),
                row(ModelKind::Linear, false, 0, ps, &t0),
                row(ModelKind::Mlp, false, 0, ps, &t0),
                row(ModelKind::Lstm, false, 0, ps, &t0),
                row(ModelKind::NriMlp, true, 2, ps, &t0),
                row(ModelKind::NriRnn, true, 2, ps, &t0),
                row(ModelKind::NriMlp, false, 2, ps, &t0),
                row(ModelKind::NriRnn, false, 2, ps, &t0),
            ],
            Experiment::Ablation => {
                let all = TEST_SETS.to_vec();
                vec![
                    row(ModelKind::HoldLast, false, 0, 0, &all),
                    row(ModelKind::NriRnn, false, 2, ps, &all),
                    row(ModelKind::Mlp, false, 0, ps, &all),
                    row(ModelKind::Lstm, false, 0, ps, &all),
                ]
            }
            Experiment::Connectivity => vec![
                row(ModelKind::NriRnn, true, 2, ps, &t0),
                row(ModelKind::NriRnn, false, 2, ps, &t0),
            ],
            Experiment::PredictionStep => p
                .prediction_step_sweep
                .iter()
                .map(|&s| row(ModelKind::NriRnn, false, 2, s, &t0))
                .collect(),
            Experiment::EdgeTypes => p
                .edge_type_sweep
                .iter()
                .flat_map(|&k| {
                    [true, false].map(|sup| {
                        let mut r = row(ModelKind::NriRnn, sup, k, ps, &t0);
                        r.spec = r
                            .spec
                            .with_overrides(p.edge_type_encoder_hidden, p.edge_type_patience);
                        r
                    })
                })
                .collect(),
        }
    }
}

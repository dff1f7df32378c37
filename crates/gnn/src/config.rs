//! Model configuration.

use serde::{Deserialize, Serialize};

use crate::error::GnnError;

/// Which decoder predicts the dynamics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DecoderKind {
    /// NRI's Markovian MLP decoder (`nri-mlp`).
    Mlp,
    /// NRI's GRU decoder with message-gated updates and burn-in (`nri-rnn`).
    Rnn,
}

/// How the RNN decoder normalises aggregated messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AggNorm {
    /// As the NRI reference: divide by the node feature dimension `D = Ds + F`.
    FeatureDim,
    /// As dNRI: divide by the number of possible senders `N − 1`.
    NMinus1,
}

/// Where the decoder's graph comes from, and what trains the encoder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Supervision {
    /// The VAE: the decoder runs on Gumbel-softmax samples of the encoder's edge
    /// distribution; loss = Gaussian NLL + KL to the prior.
    Unsupervised,
    /// The decoder runs on the ground-truth graph and the encoder is trained with
    /// cross-entropy on the ground-truth edges (loss = NLL + CE), as the thesis' supervised SMG.
    Supervised,
    /// Only the encoder, trained with cross-entropy on ground-truth edges (the thesis'
    /// supervised encoder). The model has no decoder: it infers graphs but does not predict.
    EncoderOnly,
}

/// The complete configuration of an NRI model. Defaults follow the thesis' SMG settings
/// where they exist (encoder hidden 256, τ 0.5, σ² 5e−5, K 2); the thesis does not state the
/// decoders' width, which defaults to 256 as in the NRI reference (docs/model.md, "Width").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NriConfig {
    /// Edge types K, 2 to [`MAX_EDGE_TYPES`]. Ground-truth labels (supervised variants, and
    /// the scores of any model) are read as: for K = 2, any non-zero label is type 1 (an
    /// edge); for K ≥ 3, labels are taken as they are (at most K − 1), so undirected 0/1 labels
    /// must first become the thesis' directed types with [`crate::directed_edge_types`] —
    /// otherwise type 2 never occurs in training.
    pub edge_types: usize,
    /// Encoder hidden size.
    pub encoder_hidden: usize,
    /// Decoder hidden size (message and output MLPs; GRU state for the RNN decoder).
    pub decoder_hidden: usize,
    /// The decoder.
    pub decoder: DecoderKind,
    /// Use the encoder's factor-graph path (edge → node → edge).
    pub factor: bool,
    /// Edge type 0 sends no messages ("no edge"). Off by default, as in the thesis' SMG
    /// models; unsupervised NRI on the springs benchmark needs it on (without it the encoder
    /// has no reason to tell edges from non-edges: chance-level accuracy in the reference
    /// notes), as `smg check springs` sets.
    pub skip_first: bool,
    /// Gumbel-softmax temperature τ.
    pub tau: f64,
    /// Hard (straight-through one-hot) samples in training; evaluation always uses the
    /// argmax (hard) graph.
    pub hard: bool,
    /// Output variance σ² of the Gaussian likelihood.
    pub variance: f64,
    /// Prior edge-type probabilities for the KL term (`None` = uniform).
    pub prior: Option<Vec<f64>>,
    /// Dropout of encoder and decoder (the reference's `do_prob`), unless
    /// [`encoder_dropout`](Self::encoder_dropout) sets the encoder's own.
    pub dropout: f64,
    /// Dropout of the encoder when it differs from the decoder's (`None`: [`dropout`](Self::dropout)).
    /// The thesis trains its supervised encoder with dropout 0.5 (§5.3.3); with
    /// [`Supervision::Supervised`] the decoder runs on the ground-truth graph, so encoder dropout
    /// only regularises the edge classifier and leaves the decoder's training untouched.
    /// Left out of the serialised configuration when `None`, so that models saved before the
    /// field existed keep their architecture hash and load.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub encoder_dropout: Option<f64>,
    /// What trains what.
    pub supervision: Supervision,
    /// RNN message normalisation.
    pub agg_norm: AggNorm,
    /// Seed of the parameter initialisation.
    pub init_seed: u64,
    /// Training mini-batches are split into this many shards computed in parallel (one tape
    /// per shard, gradients combined in shard order). `1` is the reference behaviour; with more
    /// shards BatchNorm uses per-shard statistics, as PyTorch's `DataParallel`, and the loss
    /// is the item-weighted mean of the shards' losses, each normalised by its own present
    /// nodes (edges for the supervised encoder's cross-entropy): the same as the whole batch's
    /// when every item has the same number of present nodes (one hand), slightly reweighted
    /// when hands of different finger counts share a batch. Results depend on this number,
    /// never on the thread count.
    pub batch_shards: usize,
}

/// The most edge types a model may have: the edge metrics' search for the best label
/// permutation (smg-metrics) is exhaustive over the `K!` permutations and stops at 8.
pub const MAX_EDGE_TYPES: usize = 8;

impl Default for NriConfig {
    fn default() -> Self {
        Self {
            edge_types: 2,
            encoder_hidden: 256,
            decoder_hidden: 256,
            decoder: DecoderKind::Rnn,
            factor: true,
            skip_first: false,
            tau: 0.5,
            hard: false,
            variance: 5e-5,
            prior: None,
            dropout: 0.0,
            encoder_dropout: None,
            supervision: Supervision::Unsupervised,
            agg_norm: AggNorm::FeatureDim,
            init_seed: 0,
            batch_shards: 1,
        }
    }
}

impl NriConfig {
    /// Checks every field, naming the first invalid one.
    ///
    /// # Errors
    /// [`GnnError::Config`] with the field, its value and what is expected.
    pub fn validate(&self) -> Result<(), GnnError> {
        let bad = |field: &'static str, value: String, expected: &'static str| {
            Err(GnnError::Config {
                field,
                value,
                expected,
            })
        };
        if !(2..=MAX_EDGE_TYPES).contains(&self.edge_types) {
            // The edge metrics' permutation search stops at 8 types: a model with more could
            // be trained but not evaluated.
            return bad("edge_types", self.edge_types.to_string(), "2 to 8");
        }
        for (field, v) in [
            ("encoder_hidden", self.encoder_hidden),
            ("decoder_hidden", self.decoder_hidden),
        ] {
            if v > smg_nn::MAX_DIM {
                return bad(field, v.to_string(), "at most 2^20 (smg_nn::MAX_DIM)");
            }
        }
        if self.encoder_hidden == 0 || self.decoder_hidden == 0 {
            return bad(
                "encoder_hidden/decoder_hidden",
                format!("{}/{}", self.encoder_hidden, self.decoder_hidden),
                "positive sizes",
            );
        }
        // The model divides by both in f32: their reciprocals must be finite there too
        // (1e-320 passed as positive and made every logit or loss infinite).
        let invertible = |x: f64| x > 0.0 && x.is_finite() && ((1.0 / x) as f32).is_finite();
        if !invertible(self.tau) {
            return bad(
                "tau",
                self.tau.to_string(),
                "a positive temperature whose reciprocal is finite in f32",
            );
        }
        if !invertible(self.variance) {
            return bad(
                "variance",
                self.variance.to_string(),
                "a positive variance whose reciprocal is finite in f32",
            );
        }
        if self.batch_shards == 0 {
            return bad("batch_shards", "0".into(), "at least 1");
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return bad(
                "dropout",
                self.dropout.to_string(),
                "a probability in [0, 1)",
            );
        }
        if let Some(p) = self.encoder_dropout
            && !(0.0..1.0).contains(&p)
        {
            return bad("encoder_dropout", p.to_string(), "a probability in [0, 1)");
        }
        if let Some(p) = &self.prior {
            let sum: f64 = p.iter().sum();
            if p.len() != self.edge_types
                || p.iter().any(|&x| x.is_nan() || x <= 0.0)
                || (sum - 1.0).abs() > 1e-6
            {
                return bad(
                    "prior",
                    format!("{p:?}"),
                    "edge_types positive probabilities summing to 1",
                );
            }
        }
        Ok(())
    }

    /// The encoder's dropout probability: [`encoder_dropout`](Self::encoder_dropout) if set,
    /// else [`dropout`](Self::dropout).
    pub fn encoder_dropout_p(&self) -> f64 {
        self.encoder_dropout.unwrap_or(self.dropout)
    }

    /// The model's report name: `nri-mlp` or `nri-rnn` after its decoder, `nri-encoder` for
    /// [`Supervision::EncoderOnly`] (which has none).
    pub fn name(&self) -> &'static str {
        match (self.supervision, self.decoder) {
            (Supervision::EncoderOnly, _) => "nri-encoder",
            (_, DecoderKind::Mlp) => "nri-mlp",
            (_, DecoderKind::Rnn) => "nri-rnn",
        }
    }

    /// The edge types that send messages (`1..K` with `skip_first`, else `0..K`).
    pub fn message_types(&self) -> std::ops::Range<usize> {
        (self.skip_first as usize)..self.edge_types
    }
}

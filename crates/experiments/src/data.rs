//! The data of a run: the thesis' six sets from the built-in simulator, cached on disk,
//! subsampled as the profile says, split into train/validation and normalised with statistics
//! fitted on the training split only.

use std::collections::BTreeMap;
use std::path::Path;

use indicatif::ProgressBar;
use serde::Serialize;
use smg_data::{Dataset, Normalisation};
use smg_softhand::{ALL_SETS, SetName, SuiteConfig};

use crate::error::{ExpError, Result};
use crate::profile::DataProfile;
use crate::store;

/// The prepared data of a run, in normalised units.
#[derive(Debug, Clone)]
pub struct SuiteData {
    /// Hash of everything that determines the data (suite configuration, subsampling, code).
    pub key: String,
    /// Training split.
    pub train: Dataset,
    /// Validation split.
    pub valid: Dataset,
    /// Test sets by name (`testset0` … `testset4`).
    pub tests: BTreeMap<String, Dataset>,
    /// The normalisation fitted on `train`.
    pub normalisation: Normalisation,
}

/// Names of the test sets in report order.
pub const TEST_SETS: [&str; 5] = ["testset0", "testset1", "testset2", "testset3", "testset4"];

/// `n` indices spread evenly over `0..total` (all of them if `n ≥ total`).
pub fn spread(total: usize, n: Option<usize>) -> Vec<usize> {
    match n {
        Some(n) if n < total => (0..n).map(|i| i * total / n).collect(),
        _ => (0..total).collect(),
    }
}

#[derive(Serialize)]
struct DataKey<'a> {
    suite: &'a SuiteConfig,
    profile: &'a DataProfile,
    code: &'a BTreeMap<String, String>,
}

impl SuiteData {
    /// Generates (or loads from `cache_dir`) the six sets and prepares them. `code` holds
    /// versions of the code that produces the data (e.g. git tree hashes of `crates/softhand`
    /// and `crates/data`); it is part of the cache key, so changed simulator code regenerates.
    pub fn prepare(
        profile: &DataProfile,
        cache_dir: &Path,
        code: &BTreeMap<String, String>,
        progress: &ProgressBar,
    ) -> Result<Self> {
        Self::prepare_impl(profile, cache_dir, code, progress, true)
    }

    /// As [`SuiteData::prepare`], but only loads: if the cache under `cache_dir` lacks any of
    /// the six sets for this configuration, fails with [`ExpError::NoData`] instead of
    /// simulating them (for `--report-only`, which must not start work).
    pub fn load_cached(
        profile: &DataProfile,
        cache_dir: &Path,
        code: &BTreeMap<String, String>,
        progress: &ProgressBar,
    ) -> Result<Self> {
        Self::prepare_impl(profile, cache_dir, code, progress, false)
    }

    fn prepare_impl(
        profile: &DataProfile,
        cache_dir: &Path,
        code: &BTreeMap<String, String>,
        progress: &ProgressBar,
        generate: bool,
    ) -> Result<Self> {
        let suite = SuiteConfig {
            seed: profile.suite_seed,
            ..SuiteConfig::default()
        };
        let key = store::config_key(&DataKey {
            suite: &suite,
            profile,
            code,
        })?;
        let dir = cache_dir.join(&key);
        let mut sets: BTreeMap<SetName, Dataset> = BTreeMap::new();
        progress.set_length(ALL_SETS.iter().map(|s| s.samples() as u64).sum());
        progress.set_position(0);
        for set in ALL_SETS {
            let path = dir.join(format!("{}.smg", set.file_stem()));
            let ds = if path.exists() {
                progress.inc(set.samples() as u64);
                Dataset::load(&path)?
            } else if !generate {
                return Err(ExpError::NoData { path });
            } else {
                progress.set_message(format!("simulating {}", set.file_stem()));
                let before = progress.position();
                let ds = smg_softhand::generate_set(&suite, set, &|done| {
                    progress.set_position(before + done as u64)
                })
                .map_err(|e| ExpError::Simulator(e.to_string()))?;
                std::fs::create_dir_all(&dir)
                    .map_err(|e| ExpError::io("create directory", &dir, e))?;
                ds.save(&path)?;
                ds
            };
            sets.insert(set, ds);
        }
        if generate {
            store::write_json(&dir.join("suite.json"), &suite)?;
        }
        let mut named: BTreeMap<String, Dataset> = sets
            .into_iter()
            .map(|(s, d)| (s.file_stem().to_string(), d))
            .collect();
        let train_all = named
            .remove("trainset")
            .ok_or_else(|| ExpError::Simulator("the suite has no trainset".into()))?;
        Self::from_sets(key, profile, train_all, named)
    }

    /// Prepares already generated sets (original units): subsamples, splits off validation
    /// samples, fits the normalisation on the training split and normalises everything.
    pub fn from_sets(
        key: String,
        profile: &DataProfile,
        trainset: Dataset,
        tests: BTreeMap<String, Dataset>,
    ) -> Result<Self> {
        if let Some(n) = profile.train_samples
            && n > trainset.samples()
        {
            return Err(ExpError::config(
                "data.train_samples",
                format!("at most the training set's {} samples", trainset.samples()),
                n,
            ));
        }
        let kept = spread(trainset.samples(), profile.train_samples);
        let is_valid = |i: usize| i % profile.valid_every == profile.valid_every - 1;
        let valid_idx: Vec<usize> = (0..kept.len())
            .filter(|&i| is_valid(i))
            .map(|i| kept[i])
            .collect();
        let train_idx: Vec<usize> = (0..kept.len())
            .filter(|&i| !is_valid(i))
            .map(|i| kept[i])
            .collect();
        if valid_idx.is_empty() || train_idx.is_empty() {
            return Err(ExpError::config(
                "data.train_samples",
                "enough samples for both a training and a validation split",
                kept.len(),
            ));
        }
        let mut train = trainset.select(&train_idx)?;
        let normalisation = train.fit_normalisation()?.clone();
        let norm = |mut d: Dataset| -> Result<Dataset> {
            d.set_normalisation(Some(normalisation.clone()))?;
            Ok(d.to_normalised()?)
        };
        let valid = norm(trainset.select(&valid_idx)?)?;
        let train = train.to_normalised()?;
        let mut out = BTreeMap::new();
        for (name, ds) in tests {
            let idx = spread(ds.samples(), profile.test_samples);
            out.insert(name, norm(ds.select(&idx)?)?);
        }
        Ok(Self {
            key,
            train,
            valid,
            tests: out,
            normalisation,
        })
    }

    /// A test set by name.
    pub fn test(&self, name: &str) -> Result<&Dataset> {
        self.tests.get(name).ok_or_else(|| {
            ExpError::config(
                "test set",
                format!(
                    "one of {}",
                    self.tests.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
                name,
            )
        })
    }

    /// mm² per normalised squared-error unit of positions (quantity 0).
    pub fn mm2_factor(&self) -> Option<f64> {
        self.normalisation.squared_error_factor(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_is_even_and_complete() {
        assert_eq!(spread(10, Some(5)), vec![0, 2, 4, 6, 8]);
        assert_eq!(spread(3, Some(5)), vec![0, 1, 2]);
        assert_eq!(spread(4, None), vec![0, 1, 2, 3]);
    }
}

//! The data of a run: the thesis' six sets from the built-in simulator, cached on disk,
//! subsampled as the profile says, split into train/validation and normalised with statistics
//! fitted on the training split only.

use std::collections::BTreeMap;
use std::path::Path;

use indicatif::ProgressBar;
use serde::Serialize;
use smg_data::{Dataset, Normalisation, SampleMeta};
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

/// Indices of `n` of the items (all of them if `n` is `None` or at least the item count),
/// stratified by `keys`: the groups of equal keys share the `n` picks as evenly as their sizes
/// allow (the groups in order of first appearance take the remainder), and each group's picks
/// are spread evenly over its members in index order. Returned in ascending order.
///
/// The suite's sets interleave their conditions (a Trainset sample's motion family and
/// material cycle with the index, Testset 0 alternates held-out combinations and the unseen
/// family), so a plain stride through a set aligned with that cycle and dropped whole
/// conditions: 40 of Testset 0's 180 samples never held the combination it exists to test.
///
/// ```
/// use smg_experiments::data::stratified;
/// // Two conditions alternating: a stride of 2 would keep only "a".
/// let keys = ["a", "b", "a", "b", "a", "b", "a", "b"];
/// assert_eq!(stratified(&keys, Some(4)), vec![0, 1, 4, 5]);
/// assert_eq!(stratified(&keys, None), (0..8).collect::<Vec<_>>());
/// ```
pub fn stratified<K: Ord>(keys: &[K], n: Option<usize>) -> Vec<usize> {
    let total = keys.len();
    let n = match n {
        Some(n) if n < total => n,
        _ => return (0..total).collect(),
    };
    // Groups in order of first appearance, each with its members in index order.
    let mut group_of: BTreeMap<&K, usize> = BTreeMap::new();
    let mut members: Vec<Vec<usize>> = Vec::new();
    for (i, k) in keys.iter().enumerate() {
        let g = *group_of.entry(k).or_insert_with(|| {
            members.push(Vec::new());
            members.len() - 1
        });
        members[g].push(i);
    }
    // Water-filling: one pick per group with members left, round after round. Ends because
    // `n < total` picks are available.
    let mut counts = vec![0usize; members.len()];
    let mut left = n;
    while left > 0 {
        for (c, m) in counts.iter_mut().zip(&members) {
            if left > 0 && *c < m.len() {
                *c += 1;
                left -= 1;
            }
        }
    }
    let mut out: Vec<usize> = members
        .iter()
        .zip(&counts)
        .flat_map(|(m, &c)| (0..c).map(move |i| m[i * m.len() / c]))
        .collect();
    out.sort_unstable();
    out
}

/// The stratification key of a sample: its motion family and material (the conditions the
/// test sets are built from), as in its metadata.
fn condition(meta: &SampleMeta) -> (&str, &str) {
    (meta.motion.as_str(), meta.material.as_str())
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
        if profile.valid_every == 0 {
            return Err(ExpError::config("data.valid_every", "at least 1", 0));
        }
        let train_keys: Vec<_> = trainset.meta().iter().map(condition).collect();
        let kept = stratified(&train_keys, profile.train_samples);
        // Validation: ⌊kept / valid_every⌋ samples, stratified in the same way (every
        // `valid_every`-th kept sample aligned with the conditions' cycle as well: with 9
        // conditions and valid_every = 6 it held 3 of them).
        let kept_keys: Vec<_> = kept.iter().map(|&i| train_keys[i]).collect();
        let is_valid = {
            let mut v = vec![false; kept.len()];
            for p in stratified(&kept_keys, Some(kept.len() / profile.valid_every)) {
                v[p] = true;
            }
            v
        };
        let valid_idx: Vec<usize> = (0..kept.len())
            .filter(|&i| is_valid[i])
            .map(|i| kept[i])
            .collect();
        let train_idx: Vec<usize> = (0..kept.len())
            .filter(|&i| !is_valid[i])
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
            let keys: Vec<_> = ds.meta().iter().map(condition).collect();
            let idx = stratified(&keys, profile.test_samples);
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
    fn stratified_is_even_and_complete() {
        // One group: an even spread.
        assert_eq!(stratified(&[0; 10], Some(5)), vec![0, 2, 4, 6, 8]);
        assert_eq!(stratified(&[0; 3], Some(5)), vec![0, 1, 2]);
        assert_eq!(stratified(&[0; 4], None), vec![0, 1, 2, 3]);
        assert_eq!(stratified(&[0; 4], Some(0)), Vec::<usize>::new());
        // A small group gives its unused share to the others.
        let keys = [1, 2, 2, 2, 2, 2, 2, 2];
        assert_eq!(stratified(&keys, Some(4)), vec![0, 1, 3, 5]);
        // The remainder goes to the groups that appear first.
        assert_eq!(stratified(&[7, 3, 5, 7, 3, 5], Some(2)), vec![0, 1]);
    }

    /// Every (motion family, material) condition of each suite set survives the subsampling
    /// of the `quick` and `tiny` profiles, in the test sets, the training subset and its
    /// validation split. (A stride through the sets dropped Testset 0's sincoscube × M2 at 40
    /// and 24 samples, left Testset 2 with one material at 40 and tiny's validation split
    /// with 3 of the 9 training conditions.)
    #[test]
    fn subsampling_keeps_every_condition_of_the_suite() {
        use smg_softhand::suite::plan;
        use std::collections::BTreeSet;
        let conditions = |set: SetName| -> Vec<(&'static str, usize)> {
            plan(set)
                .iter()
                .map(|p| (p.family.name(), p.material))
                .collect()
        };
        let distinct = |keys: &[(&'static str, usize)], idx: &[usize]| -> BTreeSet<_> {
            idx.iter().map(|&i| keys[i]).collect()
        };
        for set in ALL_SETS {
            let keys = conditions(set);
            let all = distinct(&keys, &(0..keys.len()).collect::<Vec<_>>());
            let sizes: &[usize] = if set == SetName::Trainset {
                &[120, 60]
            } else {
                &[40, 24]
            };
            for &n in sizes {
                let kept = stratified(&keys, Some(n));
                assert_eq!(kept.len(), n.min(keys.len()));
                assert_eq!(distinct(&keys, &kept), all, "{set:?} at {n} samples");
                // No condition holds more than one pick above another's (all are large).
                let mut per = BTreeMap::new();
                for &i in &kept {
                    *per.entry(keys[i]).or_insert(0usize) += 1;
                }
                let (lo, hi) = (per.values().min(), per.values().max());
                assert!(
                    hi.zip(lo).is_some_and(|(h, l)| h - l <= 1),
                    "{set:?}: {per:?}"
                );
                if set == SetName::Trainset {
                    for valid_every in [6, 10] {
                        let kept_keys: Vec<_> = kept.iter().map(|&i| keys[i]).collect();
                        let count = kept.len() / valid_every;
                        let v = stratified(&kept_keys, Some(count));
                        let v: Vec<usize> = v.iter().map(|&p| kept[p]).collect();
                        let got = distinct(&keys, &v);
                        // Every condition, or as many as there are validation samples.
                        if count >= all.len() {
                            assert_eq!(got, all, "validation of {n}/{valid_every}");
                        } else {
                            assert_eq!(got.len(), count, "validation of {n}/{valid_every}");
                        }
                    }
                }
            }
        }
    }
}

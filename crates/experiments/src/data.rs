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
/// stratified two ways. Each item is a `(condition, block)` pair — in the suite the motion
/// family × material and the gripper configuration. The conditions share the `n` picks as
/// evenly as their sizes allow (those that appear first take the remainder); the picks are
/// made round by round, one per condition, each taking the condition's member whose block has
/// been picked least so far, then the one nearest an evenly spaced position in the
/// condition (staggered between conditions), then the first. So both conditions and blocks
/// are as balanced as the set allows. Returned in ascending order; deterministic.
///
/// The suite's sets interleave their conditions with the index and hold each configuration in
/// a block of indices, so a plain stride lined up with one or the other: 40 of Testset 0's 180
/// samples never held the combination it exists to test, and spreading each condition alone
/// from its first member left tiny's Testset 3 with 4 of its 19 configurations.
///
/// ```
/// use smg_experiments::data::stratified;
/// // Two conditions alternating, two blocks of four: a stride of 2 would keep only "a", a
/// // stride within each condition only block 0.
/// let items = [("a", 0), ("b", 0), ("a", 0), ("b", 0), ("a", 1), ("b", 1), ("a", 1), ("b", 1)];
/// assert_eq!(stratified(&items, Some(4)), vec![0, 3, 4, 5]);
/// assert_eq!(stratified(&items, Some(2)), vec![0, 5]);
/// assert_eq!(stratified(&items, None), (0..8).collect::<Vec<_>>());
/// ```
pub fn stratified<K: Ord, C: Ord>(items: &[(K, C)], n: Option<usize>) -> Vec<usize> {
    let total = items.len();
    let n = match n {
        Some(n) if n < total => n,
        _ => return (0..total).collect(),
    };
    // Conditions in order of first appearance, each with its members in index order.
    let mut group_of: BTreeMap<&K, usize> = BTreeMap::new();
    let mut members: Vec<Vec<usize>> = Vec::new();
    for (i, (k, _)) in items.iter().enumerate() {
        let g = *group_of.entry(k).or_insert_with(|| {
            members.push(Vec::new());
            members.len() - 1
        });
        members[g].push(i);
    }
    // Water-filling: one pick per condition with members left, round after round. Ends
    // because `n < total` picks are available.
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
    let groups = members.len();
    let mut used: BTreeMap<&C, usize> = BTreeMap::new();
    let mut taken: Vec<Vec<bool>> = members.iter().map(|m| vec![false; m.len()]).collect();
    let mut out = Vec::with_capacity(n);
    let rounds = counts.iter().copied().max().unwrap_or(0);
    for j in 0..rounds {
        for (r, (m, &c)) in members.iter().zip(&counts).enumerate() {
            if j >= c {
                continue;
            }
            // The evenly spaced target (j + r/G)·len/c, in units of 1/(G·c): integers only.
            let target = ((j * groups + r) * m.len()) as u128;
            let best = m
                .iter()
                .enumerate()
                .filter(|(p, _)| !taken[r][*p])
                .min_by_key(|&(p, &i)| {
                    let at = (p * groups * c) as u128;
                    let block = used.get(&items[i].1).copied().unwrap_or(0);
                    (block, at.abs_diff(target), p)
                })
                .map(|(p, &i)| (p, i));
            if let Some((p, i)) = best {
                taken[r][p] = true;
                *used.entry(&items[i].1).or_insert(0) += 1;
                out.push(i);
            }
        }
    }
    out.sort_unstable();
    out
}

/// Positions (into `kept`) of the validation split: ⌊`kept.len()` / `valid_every`⌋ of the kept
/// samples, stratified as [`stratified`]. `valid_every` must be at least 1.
pub fn validation_positions<K: Ord, C: Ord>(kept: &[(K, C)], valid_every: usize) -> Vec<usize> {
    stratified(kept, Some(kept.len() / valid_every.max(1)))
}

/// The stratification of a sample: its condition (motion family, material — what the test
/// sets are built from) and its block (the gripper configuration), as in its metadata.
fn strata(meta: &SampleMeta) -> ((&str, &str), &str) {
    (
        (meta.motion.as_str(), meta.material.as_str()),
        meta.configuration.as_str(),
    )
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
        let train_items: Vec<_> = trainset.meta().iter().map(strata).collect();
        let kept = stratified(&train_items, profile.train_samples);
        let kept_items: Vec<_> = kept.iter().map(|&i| train_items[i]).collect();
        let is_valid = {
            let mut v = vec![false; kept.len()];
            for p in validation_positions(&kept_items, profile.valid_every) {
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
            let items: Vec<_> = ds.meta().iter().map(strata).collect();
            let idx = stratified(&items, profile.test_samples);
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
        let one = |n: usize| vec![((), ()); n];
        // One condition and one block: an even spread.
        assert_eq!(stratified(&one(10), Some(5)), vec![0, 2, 4, 6, 8]);
        assert_eq!(stratified(&one(3), Some(5)), vec![0, 1, 2]);
        assert_eq!(stratified(&one(4), None), vec![0, 1, 2, 3]);
        assert_eq!(stratified(&one(4), Some(0)), Vec::<usize>::new());
        // A small condition gives its unused share to the others.
        let items: Vec<_> = [1, 2, 2, 2, 2, 2, 2, 2].iter().map(|&k| (k, ())).collect();
        assert_eq!(stratified(&items, Some(4)), vec![0, 2, 4, 7]);
        // The remainder goes to the conditions that appear first.
        let items: Vec<_> = [7, 3, 5, 7, 3, 5].iter().map(|&k| (k, ())).collect();
        assert_eq!(stratified(&items, Some(2)), vec![0, 4]); // conditions 7 and 3
        // Within a condition the least used block wins over the evenly spaced position.
        let items = [(0, 'x'), (0, 'x'), (0, 'y'), (1, 'x'), (1, 'x'), (1, 'z')];
        assert_eq!(stratified(&items, Some(2)), vec![0, 5]);
        assert_eq!(stratified(&items, Some(4)), vec![0, 2, 4, 5]);
    }

    /// Every (motion family, material) condition of each suite set, and as many of its
    /// configurations as there are picks, survive the subsampling of the `quick` and `tiny`
    /// profiles — in the test sets, the training subset and its validation split (computed by
    /// the function `from_sets` uses). A stride through the sets dropped Testset 0's
    /// sincoscube × M2 at 40 and 24 samples and left Testset 2 with one material at 40;
    /// spreading each condition alone from its first member kept 4 of tiny's 19 Testset 3
    /// configurations and put 9 of quick's 12 validation samples in one configuration.
    #[test]
    fn subsampling_keeps_every_condition_and_configuration_of_the_suite() {
        use smg_softhand::suite::plan;
        use std::collections::BTreeSet;
        type Item = ((&'static str, usize), u16);
        let items = |set: SetName| -> Vec<Item> {
            plan(set)
                .iter()
                .map(|p| ((p.family.name(), p.material), p.configuration.mask()))
                .collect()
        };
        let conditions = |xs: &[Item]| xs.iter().map(|x| x.0).collect::<BTreeSet<_>>();
        let blocks = |xs: &[Item]| xs.iter().map(|x| x.1).collect::<BTreeSet<_>>();
        for set in ALL_SETS {
            let all = items(set);
            let (all_c, all_b) = (conditions(&all), blocks(&all));
            let sizes: &[usize] = if set == SetName::Trainset {
                &[120, 60]
            } else {
                &[40, 24]
            };
            for &n in sizes {
                let kept: Vec<Item> = stratified(&all, Some(n)).iter().map(|&i| all[i]).collect();
                assert_eq!(kept.len(), n.min(all.len()));
                assert_eq!(conditions(&kept), all_c, "{set:?} at {n}: conditions");
                assert_eq!(
                    blocks(&kept).len(),
                    all_b.len().min(n),
                    "{set:?} at {n}: configurations"
                );
                // No condition holds more than one pick above another's (all are large).
                let mut per = BTreeMap::new();
                for x in &kept {
                    *per.entry(x.0).or_insert(0usize) += 1;
                }
                let (lo, hi) = (per.values().min(), per.values().max());
                assert!(
                    hi.zip(lo).is_some_and(|(h, l)| h - l <= 1),
                    "{set:?}: {per:?}"
                );
                if set == SetName::Trainset {
                    for valid_every in [6, 10] {
                        let v: Vec<Item> = validation_positions(&kept, valid_every)
                            .iter()
                            .map(|&p| kept[p])
                            .collect();
                        let count = kept.len() / valid_every;
                        assert_eq!(v.len(), count);
                        let what = format!("validation of {n}/{valid_every}");
                        // Every condition, or as many as there are validation samples.
                        assert_eq!(conditions(&v).len(), all_c.len().min(count), "{what}");
                        assert_eq!(blocks(&v).len(), all_b.len().min(count), "{what}");
                    }
                }
            }
        }
        // The paper profile keeps every sample; its 30 validation samples cover every
        // condition and all 30 training configurations.
        let all = items(SetName::Trainset);
        let v: Vec<Item> = validation_positions(&all, 10)
            .iter()
            .map(|&p| all[p])
            .collect();
        assert_eq!(
            (conditions(&v).len(), blocks(&v).len(), v.len()),
            (9, 30, 30)
        );
    }
}

//! Min–max normalisation to [−1, 1], fitted on the training set only.
//!
//! One scalar range per state [`Quantity`] (all dims and nodes of a quantity share it, as in
//! NRI, which normalises positions and velocities separately) and one for the actions:
//!
//! ```text
//! x_norm = 2 · (x − min) / (max − min) − 1        x = (x_norm + 1) · (max − min) / 2 + min
//! ```
//!
//! A squared error in normalised units converts to original units² (mm² for soft-hand
//! positions) by multiplying with `((max − min) / 2)²`: see [`MinMax::squared_error_factor`].

use serde::{Deserialize, Serialize};

use crate::dataset::{Dataset, DatasetParts, Quantity, Units, describe_quantities};
use crate::error::{DataError, Result};

/// A fitted range `[min, max]` mapped to `[−1, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MinMax {
    /// Smallest value seen in the training set.
    pub min: f64,
    /// Largest value seen in the training set.
    pub max: f64,
}

impl MinMax {
    /// A range; fails unless `min < max`, both finite, and the width `max − min` finite too
    /// (`−1e308 .. 1e308` normalised every value to NaN).
    pub fn new(quantity: &str, min: f64, max: f64) -> Result<Self> {
        if min.is_finite() && max.is_finite() && min < max && (max - min).is_finite() {
            Ok(Self { min, max })
        } else {
            Err(DataError::DegenerateRange {
                quantity: quantity.to_string(),
                min,
                max,
            })
        }
    }
    /// Maps an original value to normalised units.
    pub fn normalise(&self, x: f64) -> f64 {
        2.0 * (x - self.min) / (self.max - self.min) - 1.0
    }
    /// Maps a normalised value back to original units (inverse of [`MinMax::normalise`]).
    pub fn denormalise(&self, y: f64) -> f64 {
        (y + 1.0) * (self.max - self.min) / 2.0 + self.min
    }
    /// Original units per normalised unit, `(max − min) / 2`: converts a difference (error).
    pub fn scale(&self) -> f64 {
        (self.max - self.min) / 2.0
    }
    /// The factor that converts a squared error (e.g. an MSE) in normalised units into original
    /// units squared (mm² for positions in mm): `scale()²`.
    pub fn squared_error_factor(&self) -> f64 {
        self.scale() * self.scale()
    }
}

/// The range of one state quantity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuantityRange {
    /// The quantity's name (matches [`Quantity::name`]).
    pub name: String,
    /// Number of state dimensions it covers.
    pub dims: usize,
    /// The fitted range.
    pub range: MinMax,
}

/// Normalisation statistics of a data set: one range per state quantity and one for the actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// Ranges of the state quantities, in state-dimension order.
    pub state: Vec<QuantityRange>,
    /// Range of the actions, if the data set has actions.
    pub actions: Option<MinMax>,
}

impl Normalisation {
    /// Fits the ranges on a (training) data set in original units. Absent nodes are ignored;
    /// all frames of all samples count.
    ///
    /// # Errors
    /// If the set is not in original units, or a quantity (all its dims and present nodes
    /// together) or the actions take a single value throughout ([`DataError::DegenerateRange`]:
    /// min = max leaves no range to map onto [−1, 1]; one constant coordinate inside a
    /// quantity is fine).
    pub fn fit(train: &Dataset) -> Result<Self> {
        if train.units() != Units::Original {
            return Err(DataError::WrongUnits {
                expected: Units::Original.as_str(),
                found: train.units().as_str(),
            });
        }
        let d = train.dims();
        let qs = train.quantities();
        let mut lo = vec![f64::INFINITY; qs.len()];
        let mut hi = vec![f64::NEG_INFINITY; qs.len()];
        let dim_to_q = dim_to_quantity(qs);
        for s in 0..d.samples {
            let mask = train.sample_mask(s);
            for t in 0..d.frames {
                for (n, &present) in mask.iter().enumerate() {
                    if !present {
                        continue;
                    }
                    for (k, &v) in train.state_at(s, t, n).iter().enumerate() {
                        let q = dim_to_q[k];
                        lo[q] = lo[q].min(v as f64);
                        hi[q] = hi[q].max(v as f64);
                    }
                }
            }
        }
        let mut state = Vec::with_capacity(qs.len());
        for (q, quantity) in qs.iter().enumerate() {
            if lo[q] > hi[q] {
                return Err(DataError::NothingToFit {
                    quantity: quantity.name.clone(),
                });
            }
            state.push(QuantityRange {
                name: quantity.name.clone(),
                dims: quantity.dims,
                range: MinMax::new(&quantity.name, lo[q], hi[q])?,
            });
        }
        let actions = if d.action_dims > 0 {
            let mut a_lo = f64::INFINITY;
            let mut a_hi = f64::NEG_INFINITY;
            for &v in train.actions() {
                a_lo = a_lo.min(v as f64);
                a_hi = a_hi.max(v as f64);
            }
            if a_lo > a_hi {
                return Err(DataError::NothingToFit {
                    quantity: "actions".into(),
                });
            }
            Some(MinMax::new("actions", a_lo, a_hi)?)
        } else {
            None
        };
        Ok(Self { state, actions })
    }

    /// Checks that these statistics fit a data set with `quantities` and `action_dims`.
    pub fn check_matches(&self, quantities: &[Quantity], action_dims: usize) -> Result<()> {
        let same = self.state.len() == quantities.len()
            && self
                .state
                .iter()
                .zip(quantities)
                .all(|(r, q)| r.name == q.name && r.dims == q.dims);
        if !same {
            let mine: Vec<Quantity> = self
                .state
                .iter()
                .map(|r| Quantity::new(r.name.clone(), r.dims, ""))
                .collect();
            return Err(DataError::NormalisationMismatch {
                reason: format!(
                    "statistics are for state quantities {}, data set has {}",
                    describe_quantities(&mine),
                    describe_quantities(quantities)
                ),
            });
        }
        for r in &self.state {
            MinMax::new(&r.name, r.range.min, r.range.max)?;
        }
        match (&self.actions, action_dims > 0) {
            (Some(a), true) => {
                MinMax::new("actions", a.min, a.max)?;
            }
            (None, false) => {}
            (Some(_), false) => {
                return Err(DataError::NormalisationMismatch {
                    reason: "statistics have an action range, data set has no actions".into(),
                });
            }
            (None, true) => {
                return Err(DataError::NormalisationMismatch {
                    reason: format!(
                        "statistics have no action range, data set has {action_dims} action dims"
                    ),
                });
            }
        }
        Ok(())
    }

    /// The range applying to each state dimension (length Ds).
    pub fn per_dim(&self) -> Vec<MinMax> {
        self.state
            .iter()
            .flat_map(|r| std::iter::repeat_n(r.range, r.dims))
            .collect()
    }

    /// Normalises a state buffer in place; its length must be a multiple of Ds and its last
    /// axis the state dimension (any `[…, Ds]` layout). Every value is mapped, those of
    /// absent nodes too (a 0 becomes whatever 0 maps to; [`Dataset::to_normalised`] keeps
    /// absent nodes at 0).
    ///
    /// # Errors
    /// [`DataError::InvalidArgument`] (nothing changed) if the length is not a multiple of
    /// Ds: a trailing partial vector was normalised by the first dimensions' ranges.
    pub fn normalise_state(&self, values: &mut [f32]) -> Result<()> {
        self.map_state(values, MinMax::normalise)
    }

    /// Inverse of [`Normalisation::normalise_state`] (the same errors).
    pub fn denormalise_state(&self, values: &mut [f32]) -> Result<()> {
        self.map_state(values, MinMax::denormalise)
    }

    fn map_state(&self, values: &mut [f32], f: fn(&MinMax, f64) -> f64) -> Result<()> {
        let per = self.per_dim();
        if values.is_empty() {
            return Ok(());
        }
        if per.is_empty() || !values.len().is_multiple_of(per.len()) {
            return Err(DataError::InvalidArgument {
                field: "state values",
                expected: format!("a multiple of the {} state dims", per.len()),
                found: format!("{} values", values.len()),
            });
        }
        for chunk in values.chunks_mut(per.len()) {
            for (v, r) in chunk.iter_mut().zip(&per) {
                *v = f(r, *v as f64) as f32;
            }
        }
        Ok(())
    }

    /// Normalises an actions buffer in place (no-op without an action range).
    pub fn normalise_actions(&self, values: &mut [f32]) {
        if let Some(r) = &self.actions {
            for v in values {
                *v = r.normalise(*v as f64) as f32;
            }
        }
    }

    /// Inverse of [`Normalisation::normalise_actions`].
    pub fn denormalise_actions(&self, values: &mut [f32]) {
        if let Some(r) = &self.actions {
            for v in values {
                *v = r.denormalise(*v as f64) as f32;
            }
        }
    }

    /// The factor converting squared errors of state quantity `quantity` from normalised units
    /// to original units² (mm² for soft-hand positions in mm); `None` if out of range.
    pub fn squared_error_factor(&self, quantity: usize) -> Option<f64> {
        self.state
            .get(quantity)
            .map(|r| r.range.squared_error_factor())
    }

    /// The factor of the quantity called `name` (e.g. `"position"`).
    pub fn squared_error_factor_of(&self, name: &str) -> Option<f64> {
        self.state
            .iter()
            .find(|r| r.name == name)
            .map(|r| r.range.squared_error_factor())
    }
}

/// For each state dimension, the index of its quantity.
pub(crate) fn dim_to_quantity(qs: &[Quantity]) -> Vec<usize> {
    qs.iter()
        .enumerate()
        .flat_map(|(q, quantity)| std::iter::repeat_n(q, quantity.dims))
        .collect()
}

impl Dataset {
    /// Fits a [`Normalisation`] on this (training) set and attaches it.
    pub fn fit_normalisation(&mut self) -> Result<&Normalisation> {
        let n = Normalisation::fit(self)?;
        self.set_normalisation(Some(n))?;
        self.normalisation().ok_or(DataError::NoNormalisation)
    }

    /// A copy in normalised units, using the attached normalisation. Absent nodes stay exactly
    /// zero (they carry no data).
    pub fn to_normalised(&self) -> Result<Dataset> {
        if self.units() != Units::Original {
            return Err(DataError::WrongUnits {
                expected: Units::Original.as_str(),
                found: self.units().as_str(),
            });
        }
        let norm = self.normalisation().ok_or(DataError::NoNormalisation)?;
        let mut parts: DatasetParts = self.clone().into_parts();
        norm.normalise_state(&mut parts.state)?;
        norm.normalise_actions(&mut parts.actions);
        zero_absent(&mut parts);
        parts.units = Units::Normalised;
        Dataset::from_parts(parts)
    }

    /// A copy in original units (inverse of [`Dataset::to_normalised`]); absent nodes stay zero.
    pub fn to_original(&self) -> Result<Dataset> {
        if self.units() != Units::Normalised {
            return Err(DataError::WrongUnits {
                expected: Units::Normalised.as_str(),
                found: self.units().as_str(),
            });
        }
        let norm = self.normalisation().ok_or(DataError::NoNormalisation)?;
        let mut parts: DatasetParts = self.clone().into_parts();
        norm.denormalise_state(&mut parts.state)?;
        norm.denormalise_actions(&mut parts.actions);
        zero_absent(&mut parts);
        parts.units = Units::Original;
        Dataset::from_parts(parts)
    }
}

fn zero_absent(parts: &mut DatasetParts) {
    let d = parts.dims;
    let Some(mask) = &parts.mask else { return };
    for s in 0..d.samples {
        for n in 0..d.nodes {
            if !mask[s * d.nodes + n] {
                for t in 0..d.frames {
                    let i = ((s * d.frames + t) * d.nodes + n) * d.state_dims;
                    parts.state[i..i + d.state_dims].fill(0.0);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Dims;

    fn two_quantities() -> Dataset {
        let dims = Dims {
            samples: 2,
            frames: 4,
            nodes: 2,
            state_dims: 3,
            action_dims: 2,
        };
        let state = (0..dims.state_len())
            .map(|i| {
                if i % 3 == 2 {
                    -(i as f32)
                } else {
                    i as f32 * 0.25
                }
            })
            .collect();
        Dataset::from_parts(DatasetParts {
            dims,
            quantities: vec![
                Quantity::new("position", 2, "mm"),
                Quantity::new("velocity", 1, ""),
            ],
            state,
            actions: (0..dims.actions_len()).map(|i| i as f32 - 3.0).collect(),
            ..DatasetParts::default()
        })
        .unwrap()
    }

    #[test]
    fn fit_maps_to_unit_interval_and_inverts() {
        let mut ds = two_quantities();
        let n = ds.fit_normalisation().unwrap().clone();
        assert_eq!(n.state.len(), 2);
        assert_eq!(
            n.state[0].range,
            MinMax {
                min: 0.0,
                max: 11.5
            }
        );
        assert_eq!(
            n.actions,
            Some(MinMax {
                min: -3.0,
                max: 12.0
            })
        );
        let norm = ds.to_normalised().unwrap();
        assert_eq!(norm.units(), Units::Normalised);
        let lo = norm.state().iter().cloned().fold(f32::INFINITY, f32::min);
        let hi = norm
            .state()
            .iter()
            .cloned()
            .fold(f32::NEG_INFINITY, f32::max);
        assert!((lo + 1.0).abs() < 1e-6 && (hi - 1.0).abs() < 1e-6);
        assert!(norm.actions().iter().all(|a| (-1.0..=1.0).contains(a)));
        let back = norm.to_original().unwrap();
        for (a, b) in back.state().iter().zip(ds.state()) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        for (a, b) in back.actions().iter().zip(ds.actions()) {
            assert!((a - b).abs() < 1e-5);
        }
        assert!(matches!(
            norm.to_normalised(),
            Err(DataError::WrongUnits { .. })
        ));
        // Normalised values keep their statistics: other ones would reinterpret them (and
        // to_original map them back with the wrong ranges). The same ones are fine.
        let mut renorm = norm.clone();
        let mut other = n.clone();
        other.state[0].range.max = 23.0;
        assert!(matches!(
            renorm.set_normalisation(Some(other.clone())),
            Err(DataError::NormalisationMismatch { .. })
        ));
        assert_eq!(renorm.normalisation(), Some(&n));
        renorm.set_normalisation(Some(n.clone())).unwrap();
        let mut original = back.clone();
        original.set_normalisation(Some(other)).unwrap();
    }

    #[test]
    fn squared_error_factor_converts_to_original_units() {
        let r = MinMax::new("position", 10.0, 30.0).unwrap();
        // One normalised unit = 10 mm, so an error of 0.1 normalised = 1 mm.
        let (a, b) = (r.normalise(20.0), r.normalise(21.0));
        let sq_norm = (a - b).powi(2);
        assert!((sq_norm * r.squared_error_factor() - 1.0).abs() < 1e-12);
        assert_eq!(r.denormalise(r.normalise(12.5)), 12.5);
    }

    #[test]
    fn a_state_buffer_of_a_partial_vector_is_refused_unchanged() {
        let n = Normalisation::fit(&two_quantities()).unwrap();
        let d = n.per_dim().len();
        let mut v = vec![0.5f32; d + 1];
        assert!(n.normalise_state(&mut v).is_err());
        assert!(n.denormalise_state(&mut v).is_err());
        assert!(v.iter().all(|&x| x == 0.5));
        let mut ok = vec![0.5f32; 2 * d];
        n.normalise_state(&mut ok).unwrap();
        n.denormalise_state(&mut ok).unwrap();
        assert!(ok.iter().all(|&x| (x - 0.5).abs() < 1e-4), "{ok:?}");
        n.normalise_state(&mut []).unwrap();
    }

    #[test]
    fn degenerate_and_mismatched_ranges_fail() {
        assert!(matches!(
            MinMax::new("x", 1.0, 1.0),
            Err(DataError::DegenerateRange { .. })
        ));
        // finite ends whose width overflows: every value would normalise to NaN
        assert!(matches!(
            MinMax::new("x", -1e308, 1e308),
            Err(DataError::DegenerateRange { .. })
        ));
        let dims = Dims {
            samples: 1,
            frames: 2,
            nodes: 1,
            state_dims: 1,
            action_dims: 0,
        };
        let ds = Dataset::new(dims, vec![5.0, 5.0]).unwrap();
        assert!(matches!(
            Normalisation::fit(&ds),
            Err(DataError::DegenerateRange { .. })
        ));
        let mut other = two_quantities();
        let n = Normalisation::fit(&other).unwrap();
        let mut ds = Dataset::new(dims, vec![1.0, 2.0]).unwrap();
        assert!(matches!(
            ds.set_normalisation(Some(n.clone())),
            Err(DataError::NormalisationMismatch { .. })
        ));
        other.set_normalisation(Some(n)).unwrap();
    }

    #[test]
    fn nothing_to_fit_and_missing_statistics_are_errors() {
        let dims = Dims {
            samples: 1,
            frames: 2,
            nodes: 1,
            state_dims: 1,
            action_dims: 0,
        };
        let absent = Dataset::from_parts(DatasetParts {
            dims,
            state: vec![0.0, 0.0],
            mask: Some(vec![false]),
            ..DatasetParts::default()
        })
        .unwrap();
        assert!(matches!(
            Normalisation::fit(&absent),
            Err(DataError::NothingToFit { .. })
        ));
        assert!(matches!(
            absent.to_normalised(),
            Err(DataError::NoNormalisation)
        ));
        let mut parts = absent.into_parts();
        parts.units = Units::Normalised;
        assert!(matches!(
            Dataset::from_parts(parts),
            Err(DataError::NormalisationMismatch { .. })
        ));
    }

    #[test]
    fn fit_ignores_absent_nodes() {
        let dims = Dims {
            samples: 1,
            frames: 2,
            nodes: 2,
            state_dims: 1,
            action_dims: 0,
        };
        let mut ds = Dataset::from_parts(DatasetParts {
            dims,
            // (the absent node's 0 would set the minimum if it counted)
            state: vec![1.0, 0.0, 3.0, 0.0],
            mask: Some(vec![true, false]),
            ..DatasetParts::default()
        })
        .unwrap();
        let n = ds.fit_normalisation().unwrap();
        assert_eq!(n.state[0].range, MinMax { min: 1.0, max: 3.0 });
        let norm = ds.to_normalised().unwrap();
        assert_eq!(norm.state(), &[-1.0, 0.0, 1.0, 0.0]);
    }
}

//! Gripper configurations: sets of occupied dodecagon slots up to rotation (binary necklaces).
//!
//! Two configurations that differ by a rotation of the hand are the same for a model that only
//! sees relative positions, so the configurations with k fingers are the binary necklaces of
//! length 12 with k ones. Their numbers are the coefficients of the Pólya cycle-index polynomial
//! of the cyclic group C₁₂ (thesis Eq. 5.2): 1, 1, 6, 19, 43, 66, 80, 66, 43, 19, 6, 1, 1.

use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid};

/// Number of slots on the palm (a dodecagon).
pub const SLOTS: usize = 12;

/// A gripper configuration: the occupied slots in canonical form.
///
/// The canonical form is the rotation whose 12-bit occupancy mask (bit k = slot k) is smallest;
/// `slots` lists its occupied slots in increasing order.
///
/// Read from JSON (`{"mask": m}`), the mask must be a canonical 12-bit one: a bit above slot
/// 11 (0xF000 read as 4 fingers on no slot) or another rotation (unequal to its own
/// canonical form) is an error naming the canonical mask.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "RawConfiguration")]
pub struct Configuration {
    mask: u16,
}

/// [`Configuration`] as read, before its checks.
#[derive(Deserialize)]
struct RawConfiguration {
    mask: u16,
}

impl TryFrom<RawConfiguration> for Configuration {
    type Error = String;
    fn try_from(raw: RawConfiguration) -> std::result::Result<Self, String> {
        let m = raw.mask;
        if m > 0x0fff {
            return Err(format!(
                "configuration mask {m:#06x} has bits above slot 11 (12 slots: at most 0x0fff)"
            ));
        }
        let canonical = canonical_mask(m);
        if canonical != m {
            return Err(format!(
                "configuration mask {m:#06x} is not in canonical form (the smallest rotation, \
                 {canonical:#06x})"
            ));
        }
        Ok(Self { mask: m })
    }
}

/// Rotates a 12-bit mask by `r` slots.
fn rotate(mask: u16, r: usize) -> u16 {
    let m = mask as u32;
    let r = r % SLOTS;
    (((m << r) | (m >> (SLOTS - r))) & 0x0fff) as u16
}

fn canonical_mask(mask: u16) -> u16 {
    (0..SLOTS).map(|r| rotate(mask, r)).min().unwrap_or(mask)
}

impl Configuration {
    /// The configuration of a set of occupied slots (any rotation; duplicates rejected).
    pub fn from_slots(slots: &[usize]) -> Result<Self> {
        let mut mask = 0u16;
        for &s in slots {
            if s >= SLOTS {
                return Err(invalid("configuration.slots", "slot indices 0..12", s));
            }
            if mask & (1 << s) != 0 {
                return Err(invalid("configuration.slots", "distinct slots", s));
            }
            mask |= 1 << s;
        }
        Ok(Self {
            mask: canonical_mask(mask),
        })
    }

    /// The canonical 12-bit mask.
    pub fn mask(&self) -> u16 {
        self.mask
    }

    /// Occupied slots of the canonical rotation, increasing.
    pub fn slots(&self) -> Vec<usize> {
        (0..SLOTS).filter(|s| self.mask & (1 << s) != 0).collect()
    }

    /// Number of fingers.
    pub fn fingers(&self) -> usize {
        self.mask.count_ones() as usize
    }

    /// Gaps (in slots) between consecutive fingers around the palm, starting at the first
    /// occupied slot; they sum to 12. A rotation-invariant description, e.g. `[1, 3, 3, 5]`.
    pub fn gaps(&self) -> Vec<usize> {
        let s = self.slots();
        (0..s.len())
            .map(|i| (s[(i + 1) % s.len()] + SLOTS - s[i] - 1) % SLOTS + 1)
            .collect()
    }

    /// A short label such as `4f-1335` (finger count and gap sequence; `0f` for the empty hand).
    pub fn label(&self) -> String {
        let g: String = self.gaps().iter().map(|g| format!("{g:x}")).collect();
        format!("{}f-{g}", self.fingers())
    }
}

/// All configurations with `fingers` fingers, sorted by canonical mask.
pub fn configurations(fingers: usize) -> Vec<Configuration> {
    let mut out: Vec<Configuration> = (0u16..(1 << SLOTS))
        .filter(|m| m.count_ones() as usize == fingers && canonical_mask(*m) == *m)
        .map(|mask| Configuration { mask })
        .collect();
    out.sort();
    out
}

/// Number of configurations with k fingers for k = 0..=12.
pub fn necklace_counts() -> [usize; SLOTS + 1] {
    let mut c = [0; SLOTS + 1];
    for (k, v) in c.iter_mut().enumerate() {
        *v = configurations(k).len();
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A configuration read from JSON keeps the invariants `from_slots` establishes: a mask
    /// with bits above slot 11 (read as 4 fingers on no slot) or a non-canonical rotation
    /// (unequal to itself rotated) is refused.
    #[test]
    fn deserialised_masks_must_be_canonical_12_bit_ones() {
        let c = Configuration::from_slots(&[1, 4, 7]).unwrap();
        let json = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<Configuration>(&json).unwrap(), c);
        let e = serde_json::from_str::<Configuration>(r#"{"mask": 61440}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("above slot 11"), "{e}");
        let rotated = rotate(c.mask(), 1);
        assert_ne!(rotated, c.mask());
        let e = serde_json::from_str::<Configuration>(&format!(r#"{{"mask": {rotated}}}"#))
            .unwrap_err()
            .to_string();
        assert!(e.contains("canonical"), "{e}");
    }

    #[test]
    fn counts_match_thesis_eq_5_2() {
        assert_eq!(
            necklace_counts(),
            [1, 1, 6, 19, 43, 66, 80, 66, 43, 19, 6, 1, 1]
        );
        assert_eq!(necklace_counts().iter().sum::<usize>(), 352);
    }

    #[test]
    fn rotations_are_identified() {
        let a = Configuration::from_slots(&[0, 1, 3, 7]).unwrap();
        for r in 0..SLOTS {
            let rot: Vec<usize> = [0, 1, 3, 7].iter().map(|s| (s + r) % SLOTS).collect();
            assert_eq!(Configuration::from_slots(&rot).unwrap(), a);
        }
        // a mirror image is a different necklace here (rotations only, as in Eq. 5.2)
        let m = Configuration::from_slots(&[0, 11, 9, 5]).unwrap();
        assert_ne!(a, m);
        assert_eq!(a.gaps().iter().sum::<usize>(), 12);
        assert!(Configuration::from_slots(&[0, 0]).is_err());
        assert!(Configuration::from_slots(&[12]).is_err());
        assert_eq!(a.fingers(), 4);
        assert!(a.label().starts_with("4f-"));
    }
}

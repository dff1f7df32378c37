//! Linear elastic material of the finger (silicone).
//!
//! Units are millimetres, kilograms and seconds throughout the crate, so a stress (and Young's
//! modulus) is in kg/(mm·s²) = kPa, a force in kg·mm/s² = mN and a moment in mN·mm.

use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid};

/// Silicone density, 1070 kg/m³, in kg/mm³.
pub const SILICONE_DENSITY: f64 = 1.07e-6;

/// Isotropic linear elastic material.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Material {
    /// Young's modulus E in kPa.
    pub young_kpa: f64,
    /// Poisson ratio ν (0 ≤ ν < 0.5).
    pub poisson: f64,
    /// Density in kg/mm³.
    pub density: f64,
}

impl Default for Material {
    /// E = 500 kPa, ν = 0.45, silicone density.
    fn default() -> Self {
        Self::new(500.0, 0.45)
    }
}

impl Material {
    /// A silicone with the given E (kPa) and ν and the default density.
    pub fn new(young_kpa: f64, poisson: f64) -> Self {
        Self {
            young_kpa,
            poisson,
            density: SILICONE_DENSITY,
        }
    }

    /// Checks the ranges: E > 0, 0 ≤ ν < 0.5, density > 0, all finite.
    pub fn validate(&self) -> Result<()> {
        if !(self.young_kpa.is_finite() && self.young_kpa > 0.0) {
            return Err(invalid(
                "material.young_kpa",
                "a positive finite modulus",
                self.young_kpa,
            ));
        }
        if !(self.poisson.is_finite() && (0.0..0.5).contains(&self.poisson)) {
            return Err(invalid("material.poisson", "0 <= nu < 0.5", self.poisson));
        }
        if !(self.density.is_finite() && self.density > 0.0) {
            return Err(invalid(
                "material.density",
                "a positive finite density",
                self.density,
            ));
        }
        Ok(())
    }

    /// Shear modulus G = E / (2(1+ν)) in kPa.
    pub fn shear_modulus(&self) -> f64 {
        self.young_kpa / (2.0 * (1.0 + self.poisson))
    }

    /// Constrained (P-wave) modulus E(1−ν)/((1+ν)(1−2ν)) in kPa (thesis Eq. 5.3).
    ///
    /// A derived quantity: it grows without bound as ν → 0.5, while the beam model only uses E
    /// and G, so ν = 0.499 stays well conditioned.
    pub fn constrained_modulus(&self) -> f64 {
        let nu = self.poisson;
        self.young_kpa * (1.0 - nu) / ((1.0 + nu) * (1.0 - 2.0 * nu))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constrained_modulus_values() {
        let m = Material::new(600.0, 0.45);
        let expect = 600.0 * 0.55 / (1.45 * 0.1);
        assert!((m.constrained_modulus() - expect).abs() < 1e-9);
        assert!((Material::new(100.0, 0.0).constrained_modulus() - 100.0).abs() < 1e-12);
        assert!(Material::new(100.0, 0.5).validate().is_err());
        assert!(Material::new(-1.0, 0.3).validate().is_err());
        assert!((Material::new(260.0, 0.3).shear_modulus() - 100.0).abs() < 1e-12);
    }
}

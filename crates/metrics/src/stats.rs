//! Aggregation of one metric across training seeds: mean, sample standard deviation and a 95 %
//! confidence interval for the mean.
//!
//! For values `x_1..x_n` (one per seed):
//!
//! * `mean = (1/n) Σ x_i`;
//! * `std = sqrt( Σ (x_i − mean)² / (n − 1) )` — the sample (Bessel-corrected) standard
//!   deviation, defined for `n ≥ 2`;
//! * 95 % interval `mean ± t_{0.975, n−1} · std / √n`, Student's t with `n − 1` degrees of
//!   freedom, defined for `n ≥ 2`.
//!
//! The two-sided 95 % quantiles `t_{0.975, df}` for `df = 1..=30` are tabulated in
//! [`T_975`]; beyond 30 the normal quantile [`Z_975`] = 1.959964 is used. That makes intervals
//! with 31 or more degrees of freedom slightly too narrow (at df = 31 the true quantile is
//! 2.0395, 4 % wider; at df = 100, 1.984, 1.2 % wider). With the handful of seeds experiments use
//! (typically 3–10), the table is exact to the 9 digits shown.

use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};

/// Two-sided 95 % quantiles of Student's t, `t_{0.975, df}`, for `df = 1..=30` (index `df − 1`).
pub const T_975: [f64; 30] = [
    12.706204736,
    4.302652730,
    3.182446305,
    2.776445105,
    2.570581836,
    2.446911851,
    2.364624252,
    2.306004135,
    2.262157163,
    2.228138852,
    2.200985160,
    2.178812830,
    2.160368656,
    2.144786688,
    2.131449546,
    2.119905299,
    2.109815578,
    2.100922040,
    2.093024054,
    2.085963447,
    2.079613845,
    2.073873068,
    2.068657610,
    2.063898562,
    2.059538553,
    2.055529439,
    2.051830516,
    2.048407142,
    2.045229642,
    2.042272456,
];

/// The standard normal 0.975 quantile, used for more than 30 degrees of freedom.
pub const Z_975: f64 = 1.959_963_984_540_054;

/// `t_{0.975, df}`: [`T_975`] for `df = 1..=30`, [`Z_975`] beyond, `None` for `df = 0`.
pub fn t_quantile_975(df: usize) -> Option<f64> {
    match df {
        0 => None,
        1..=30 => T_975.get(df - 1).copied(),
        _ => Some(Z_975),
    }
}

/// Mean, sample standard deviation and 95 % interval of one metric across seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedSummary {
    /// Number of values (seeds).
    pub n: usize,
    /// Arithmetic mean.
    pub mean: f64,
    /// Sample standard deviation (`n − 1` denominator); `None` for `n = 1`.
    pub std: Option<f64>,
    /// Half width of the 95 % interval, `t_{0.975, n−1} · std / √n`; `None` for `n = 1`.
    pub ci95_half_width: Option<f64>,
    /// Lower end of the 95 % interval; `None` for `n = 1`.
    pub ci95_low: Option<f64>,
    /// Upper end of the 95 % interval; `None` for `n = 1`.
    pub ci95_high: Option<f64>,
}

impl SeedSummary {
    /// Summarises `values` (one per seed). Fails on an empty slice or a non-finite value.
    pub fn of(values: &[f64]) -> Result<Self> {
        if values.is_empty() {
            return Err(MetricsError::EmptyAggregate);
        }
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(MetricsError::NonFinite {
                field: "values",
                index,
                value: values[index],
            });
        }
        let n = values.len();
        // Near f64::MAX the plain sums overflow (a mean of 1e308 and 1e308 was inf): then
        // the same formulas on values scaled by the largest magnitude.
        let scale = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let mean = match values.iter().sum::<f64>() / n as f64 {
            m if m.is_finite() => m,
            _ => scale * (values.iter().map(|v| v / scale).sum::<f64>() / n as f64),
        };
        let (std, half) = match t_quantile_975(n - 1) {
            None => (None, None),
            Some(t) => {
                let ss: f64 = values.iter().map(|v| (v - mean) * (v - mean)).sum();
                let std = match (ss / (n - 1) as f64).sqrt() {
                    sd if sd.is_finite() => sd,
                    _ => {
                        let m = mean / scale;
                        let ss: f64 = values.iter().map(|v| (v / scale - m).powi(2)).sum();
                        scale * (ss / (n - 1) as f64).sqrt()
                    }
                };
                (Some(std), Some(t * std / (n as f64).sqrt()))
            }
        };
        let bounds = half.map(|h| (mean - h, mean + h));
        if !std.is_none_or(f64::is_finite)
            || !bounds.is_none_or(|(lo, hi)| lo.is_finite() && hi.is_finite())
        {
            // a spread beyond f64 even so
            return Err(MetricsError::NonFinite {
                field: "standard deviation or confidence interval",
                index: 0,
                value: std.unwrap_or(f64::INFINITY),
            });
        }
        Ok(Self {
            n,
            mean,
            std,
            ci95_half_width: half,
            ci95_low: bounds.map(|b| b.0),
            ci95_high: bounds.map(|b| b.1),
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn values_near_the_largest_float_do_not_overflow() {
        let s = SeedSummary::of(&[1e308, 1e308]).unwrap();
        assert_eq!((s.mean, s.std), (1e308, Some(0.0)));
        assert_eq!(s.ci95_low, Some(1e308));
        let s = SeedSummary::of(&[1.0e308, 1.2e308, 1.1e308]).unwrap();
        assert!((s.mean - 1.1e308).abs() < 1e294, "{}", s.mean);
        assert!(s.std.is_some_and(|sd| (sd - 1e307).abs() < 1e293));
        // a spread (or an interval) beyond f64
        assert!(SeedSummary::of(&[-1.7e308, 1.7e308]).is_err());
        assert!(SeedSummary::of(&[1.5e308, 1.7e308, 1.6e308]).is_err());
    }

    #[test]
    fn hand_computed_summary() {
        // mean 4, deviations −2, 0, 2 → ss = 8, std = 2, half = 4.302652730 · 2 / √3.
        let s = SeedSummary::of(&[2.0, 4.0, 6.0]).unwrap();
        assert_eq!(s.n, 3);
        assert_eq!(s.mean, 4.0);
        assert_eq!(s.std, Some(2.0));
        let h = 4.302652730 * 2.0 / 3f64.sqrt();
        assert!((s.ci95_half_width.unwrap() - h).abs() < 1e-12);
        assert!((s.ci95_low.unwrap() - (4.0 - h)).abs() < 1e-12);
        assert!((s.ci95_high.unwrap() - (4.0 + h)).abs() < 1e-12);
    }

    #[test]
    fn single_seed_has_no_spread() {
        let s = SeedSummary::of(&[1.5]).unwrap();
        assert_eq!(s.mean, 1.5);
        assert_eq!((s.std, s.ci95_half_width, s.ci95_low), (None, None, None));
        assert_eq!(SeedSummary::of(&[]), Err(MetricsError::EmptyAggregate));
        assert!(matches!(
            SeedSummary::of(&[1.0, f64::INFINITY]),
            Err(MetricsError::NonFinite { index: 1, .. })
        ));
    }

    #[test]
    fn quantile_lookup() {
        assert_eq!(t_quantile_975(0), None);
        assert_eq!(t_quantile_975(1), Some(12.706204736));
        assert_eq!(t_quantile_975(30), Some(2.042272456));
        assert_eq!(t_quantile_975(31), Some(Z_975));
        assert!(T_975.windows(2).all(|w| w[0] > w[1] && w[1] > Z_975));
    }

    /// `Γ((ν+1)/2) / (√(νπ) Γ(ν/2))`, from `c(1) = 1/√π`, `c(2) = √π/2`,
    /// `c(ν+2) = c(ν)·(ν+1)/ν` for `c(ν) = Γ((ν+1)/2)/Γ(ν/2)`.
    fn t_density_constant(nu: usize) -> f64 {
        let pi = std::f64::consts::PI;
        let mut c = if nu % 2 == 1 {
            1.0 / pi.sqrt()
        } else {
            pi.sqrt() / 2.0
        };
        let mut v = if nu % 2 == 1 { 1 } else { 2 };
        while v < nu {
            c *= (v + 1) as f64 / v as f64;
            v += 2;
        }
        c / (nu as f64 * pi).sqrt()
    }

    fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
        let h = (b - a) / n as f64;
        let mut s = f(a) + f(b);
        for i in 1..n {
            let w = if i % 2 == 1 { 4.0 } else { 2.0 };
            s += w * f(a + i as f64 * h);
        }
        s * h / 3.0
    }

    /// Independent check of every table entry: `P(0 < T_df < t) = 0.475` by quadrature of the
    /// t density (a wrong digit down to ~1e-6 in a quantile fails this).
    #[test]
    fn table_matches_t_distribution() {
        for df in 1..=30usize {
            let q = T_975[df - 1];
            let c = t_density_constant(df);
            let nu = df as f64;
            let f = |x: f64| c * (1.0 + x * x / nu).powf(-(nu + 1.0) / 2.0);
            let p = simpson(f, 0.0, q, 4000);
            assert!((p - 0.475).abs() < 2e-9, "df = {df}: P = {p}");
        }
        // df = 1 is Cauchy: CDF(q) = 1/2 + atan(q)/π.
        let p = 0.5 + T_975[0].atan() / std::f64::consts::PI;
        assert!((p - 0.975).abs() < 1e-10);
        let phi = |x: f64| (-x * x / 2.0).exp() / (2.0 * std::f64::consts::PI).sqrt();
        assert!((simpson(phi, 0.0, Z_975, 4000) - 0.475).abs() < 1e-12);
    }
}

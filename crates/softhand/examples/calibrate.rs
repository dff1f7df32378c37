//! Prints the geometry/motion statistics that the reference figures of the thesis' SOFA data
//! describe (base motion, spacing, tip excursion, speed), for the default finger and motions.
//!
//! `cargo run -p smg-softhand --release --example calibrate`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use smg_softhand::{
    ALL_FAMILIES, FingerGeometry, FingerParams, Material, MotionSpec, PreparedFinger, Timing,
};

fn main() {
    let spec = MotionSpec::default();
    let timing = Timing::default();
    for e in [50.0, 150.0, 300.0, 500.0, 1000.0] {
        let params = FingerParams {
            material: Material::new(e, 0.45),
            ..FingerParams::default()
        };
        let finger = PreparedFinger::new(&FingerGeometry::thesis(), params).unwrap();
        let (mut base_sq, mut base_n) = (0.0, 0.0);
        let (mut rad_sum, mut rad_max, mut rad_n) = (0.0, f64::MIN, 0.0);
        let (mut sp_sum, mut sp_tip, mut sp_max, mut sp_n) = (0.0, 0.0, 0.0f64, 0.0);
        let (mut chord_min, mut chord_max) = (f64::MAX, f64::MIN);
        let mut tmax = 0.0f64;
        let mut tspan = 0.0;
        let mut fallbacks = 0;
        for (k, fam) in ALL_FAMILIES.into_iter().enumerate() {
            for rep in 0..4 {
                let mut rng = ChaCha8Rng::seed_from_u64((k * 10 + rep) as u64);
                let (_, cmd) = spec.command(fam, timing.frames, &mut rng);
                let tr = finger.simulate(&cmd, timing).unwrap();
                let b0 = tr.points[0][2];
                let (mut lo, mut hi) = (f64::MAX, f64::MIN);
                for t in 0..timing.frames {
                    let p = tr.points[t];
                    base_sq += (p[2][0] - b0[0]).powi(2) + (p[2][1] - b0[1]).powi(2);
                    base_n += 1.0;
                    let rad = p[0][1] - p[2][1];
                    rad_sum += rad;
                    rad_n += 1.0;
                    rad_max = rad_max.max(rad);
                    lo = lo.min(p[0][1]);
                    hi = hi.max(p[0][1]);
                    let chord = ((p[0][0] - p[2][0]).powi(2) + (p[0][1] - p[2][1]).powi(2)).sqrt();
                    chord_min = chord_min.min(chord);
                    chord_max = chord_max.max(chord);
                    if t > 0 {
                        let q = tr.points[t - 1];
                        for j in 0..3 {
                            let s =
                                ((p[j][0] - q[j][0]).powi(2) + (p[j][1] - q[j][1]).powi(2)).sqrt();
                            sp_sum += s;
                            sp_n += 1.0;
                            sp_max = sp_max.max(s);
                            if j == 0 {
                                sp_tip += s;
                            }
                        }
                    }
                    tmax = tmax.max(tr.tension[t]);
                }
                tspan += hi - lo;
            }
            let _ = &mut fallbacks;
            if e == 500.0 {
                println!("  after {:12}: max speed so far {sp_max:.2}", fam.name());
            }
        }
        println!(
            "E={e:6.0} kPa: base rms {:.2} mm | tip radial mean {:+.1} max {:+.1} mm | chord {:.1}–{:.1} | speed mean {:.2} tip {:.2} max {:.2} mm/frame | tip span {:.1} mm | T max {:.0} mN",
            (base_sq / base_n).sqrt(),
            rad_sum / rad_n,
            rad_max,
            chord_min,
            chord_max,
            sp_sum / sp_n,
            sp_tip / (sp_n / 3.0),
            sp_max,
            tspan / 24.0,
            tmax
        );
    }
}

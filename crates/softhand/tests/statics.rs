//! Static validation: cantilever (Euler–Bernoulli and Timoshenko), elastica, tendon arc.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use smg_softhand::{FingerGeometry, FingerModel, FingerParams, Material, StaticLoad};

fn params(timoshenko: bool) -> FingerParams {
    FingerParams {
        material: Material::new(500.0, 0.3),
        timoshenko,
        gravity: 0.0,
        ..FingerParams::default()
    }
}

const L: f64 = 100.0;
const H: f64 = 10.0;
const B: f64 = 15.0;

fn ei() -> f64 {
    500.0 * B * H.powi(3) / 12.0
}

fn tip_deflection(timoshenko: bool, load: f64, elements: usize, steps: usize) -> (f64, f64) {
    let model = FingerModel::new(
        &FingerGeometry::uniform(L, H, B, elements, 5.0),
        params(timoshenko),
    )
    .unwrap();
    let mut st = model.rest_state();
    let tip = model.num_nodes() - 1;
    model
        .solve_static(
            &mut st,
            &StaticLoad {
                point_loads: vec![(tip, [0.0, load, 0.0])],
                ..Default::default()
            },
            steps,
        )
        .unwrap();
    let p = model.node_position(&st, tip);
    (p[0], p[1])
}

#[test]
fn small_load_cantilever_matches_euler_bernoulli_and_timoshenko() {
    let p = 0.01875; // mN: tip deflection ≈ 0.01 mm
    let eb = p * L.powi(3) / (3.0 * ei());
    let (_, y_eb) = tip_deflection(false, p, 10, 1);
    let ratio_eb = y_eb / eb;
    println!("Euler–Bernoulli tip ratio: {ratio_eb:.6}");
    assert!((ratio_eb - 1.0).abs() < 0.005, "{ratio_eb}");
    let m = Material::new(500.0, 0.3);
    let kga = 5.0 / 6.0 * m.shear_modulus() * B * H;
    let expect_t = 1.0 + 3.0 * ei() / (kga * L * L);
    let (_, y_t) = tip_deflection(true, p, 10, 1);
    let ratio_t = y_t / eb;
    println!("Timoshenko tip ratio: {ratio_t:.6} (expected {expect_t:.6})");
    assert!(
        (ratio_t - expect_t).abs() < 0.005 * expect_t,
        "{ratio_t} vs {expect_t}"
    );
    assert!(ratio_t > ratio_eb);
}

#[test]
fn large_deflection_elastica() {
    // PL²/EI = 1: tip deflection / L = 0.3017 (classical elastica)
    let p = ei() / (L * L);
    let (x, y) = tip_deflection(false, p, 20, 10);
    let ratio = y / L;
    println!(
        "elastica: vertical tip deflection / L = {ratio:.5}, horizontal = {:.5}",
        x / L
    );
    assert!((ratio - 0.3017).abs() < 0.01 * 0.3017, "{ratio}");
}

#[test]
fn tendon_moment_gives_constant_curvature_arc() {
    let d = 8.0;
    let target = std::f64::consts::FRAC_PI_2; // tip angle κL
    let kappa = target / L;
    let t = kappa * ei() / d;
    let model = FingerModel::new(&FingerGeometry::uniform(L, H, B, 20, d), params(false)).unwrap();
    let mut st = model.rest_state();
    model
        .solve_static(
            &mut st,
            &StaticLoad {
                tension: t,
                ..Default::default()
            },
            10,
        )
        .unwrap();
    let tip = model.num_nodes() - 1;
    let ang = st.q[3 * tip + 2];
    let p = model.node_position(&st, tip);
    let (xe, ye) = ((kappa * L).sin() / kappa, (1.0 - (kappa * L).cos()) / kappa);
    let err = ((p[0] - xe).powi(2) + (p[1] - ye).powi(2)).sqrt();
    println!(
        "tendon arc: tip angle {:.3}° (expected {:.3}°), tip position error {:.3} mm = {:.3}% of L",
        ang.to_degrees(),
        target.to_degrees(),
        err,
        100.0 * err / L
    );
    assert!((ang - target).abs().to_degrees() < 1.0);
    assert!(err < 0.02 * L);
    // the cable also compresses the beam by N = −T: against the arc of the shortened axis the
    // agreement is much tighter
    let lc = L * (1.0 - t / (500.0 * B * H));
    let kc = target / lc;
    let (xc, yc) = ((kc * lc).sin() / kc, (1.0 - (kc * lc).cos()) / kc);
    let err_c = ((p[0] - xc).powi(2) + (p[1] - yc).powi(2)).sqrt();
    println!("tendon arc: error against the axially compressed arc {err_c:.4} mm");
    assert!(err_c < 0.003 * L, "{err_c}");
    // curvature is uniform: every element turns by the same angle
    let turns: Vec<f64> = (1..model.num_nodes())
        .map(|i| st.q[3 * i + 2] - st.q[3 * (i - 1) + 2])
        .collect();
    let mean = turns.iter().sum::<f64>() / turns.len() as f64;
    for tr in &turns {
        assert!((tr - mean).abs() < 0.02 * mean, "{tr} vs {mean}");
    }
}

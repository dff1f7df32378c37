//! Dynamic validation: invariance, energy, damping, monotonicity, symmetry, stability and
//! convergence of the beam-FE finger.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use smg_softhand::gripper::FingerTrajectory;
use smg_softhand::{
    Actuation, FingerGeometry, FingerModel, FingerParams, HandSpec, Material, Placement,
    PreparedFinger, StaticLoad, Stepper, Timing,
};

fn thesis_params(e: f64, nu: f64) -> FingerParams {
    FingerParams {
        material: Material::new(e, nu),
        ..FingerParams::default()
    }
}

/// A smooth test command: ramp to 10 mm and oscillate.
fn smooth_command(frames: usize) -> Vec<f64> {
    (0..frames)
        .map(|t| {
            let x = (t as f64 / 25.0).min(1.0);
            let ramp = x * x * (3.0 - 2.0 * x);
            ramp * (10.0 + 5.0 * (t as f64 / 9.0).sin())
        })
        .collect()
}

#[test]
fn rigid_motion_gives_no_internal_or_damping_force() {
    let model = FingerModel::new(&FingerGeometry::thesis(), thesis_params(500.0, 0.45)).unwrap();
    let rest = model.rest_state();
    let n = model.num_nodes();
    for psi in [0.3, 2.5, 4.0, -5.0, 9.0] {
        let (s, c) = f64::sin_cos(psi);
        let (tx, ty) = (12.0, -7.0);
        let (omega, vx, vy) = (1.7, 3.0, -2.0);
        let mut q = vec![0.0; 3 * n];
        let mut v = vec![0.0; 3 * n];
        for i in 0..n {
            let (x, y) = (rest.q[3 * i], rest.q[3 * i + 1]);
            q[3 * i] = c * x - s * y + tx;
            q[3 * i + 1] = s * x + c * y + ty;
            q[3 * i + 2] = psi;
            v[3 * i] = vx - omega * (q[3 * i + 1] - ty);
            v[3 * i + 1] = vy + omega * (q[3 * i] - tx);
            v[3 * i + 2] = omega;
        }
        let mut f = vec![0.0; 3 * n];
        let energy = model.internal_force(&q, &mut f);
        let fmax = f.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        assert!(fmax < 1e-6, "psi {psi}: internal force {fmax}");
        assert!(energy.abs() < 1e-9, "psi {psi}: energy {energy}");
        model.damping_force(&q, &v, &mut f);
        let dmax = f.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        assert!(dmax < 1e-6, "psi {psi}: damping force {dmax}");
    }
    // a deformed state rotated rigidly keeps its strain energy and rotates its forces
    let mut bent = model.rest_state();
    let tip = n - 1;
    model
        .solve_static(
            &mut bent,
            &StaticLoad {
                point_loads: vec![(tip, [0.0, 40.0, 0.0])],
                ..Default::default()
            },
            4,
        )
        .unwrap();
    let mut f0 = vec![0.0; 3 * n];
    let e0 = model.internal_force(&bent.q, &mut f0);
    let psi = 3.9;
    let (s, c) = f64::sin_cos(psi);
    let mut q = bent.q.clone();
    for i in 0..n {
        let (x, y) = (bent.q[3 * i], bent.q[3 * i + 1]);
        q[3 * i] = c * x - s * y;
        q[3 * i + 1] = s * x + c * y;
        q[3 * i + 2] += psi;
    }
    let mut f1 = vec![0.0; 3 * n];
    let e1 = model.internal_force(&q, &mut f1);
    assert!((e1 - e0).abs() < 1e-9 * e0.abs().max(1.0));
    for i in 0..n {
        let (fx, fy) = (
            c * f0[3 * i] - s * f0[3 * i + 1],
            s * f0[3 * i] + c * f0[3 * i + 1],
        );
        assert!((f1[3 * i] - fx).abs() < 1e-7 && (f1[3 * i + 1] - fy).abs() < 1e-7);
        assert!((f1[3 * i + 2] - f0[3 * i + 2]).abs() < 1e-7);
    }
}

#[test]
fn undamped_free_motion_never_gains_energy() {
    let params = FingerParams {
        damping_stiffness: 0.0,
        damping_mass: 0.0,
        ..thesis_params(500.0, 0.45)
    };
    let model = FingerModel::new(&FingerGeometry::thesis(), params).unwrap();
    let mut st = model.rest_state();
    let tip = model.num_nodes() - 1;
    let load = StaticLoad {
        gravity: true,
        point_loads: vec![(tip, [0.0, 60.0, 0.0])],
        ..Default::default()
    };
    model.solve_static(&mut st, &load, 4).unwrap();
    println!("initial tip offset {:.1} mm", st.q[3 * tip + 1]);
    let mut stepper = Stepper::new(&model, &st);
    let mut e_prev = model.energy(&st);
    let e0 = e_prev;
    let mut max_rise = 0.0f64;
    for _ in 0..400 {
        stepper.step(&model, &mut st, Actuation::Free).unwrap();
        let e = model.energy(&st);
        max_rise = max_rise.max(e - e_prev);
        e_prev = e;
    }
    println!("energy {e0:.3} -> {e_prev:.3} mN·mm, largest one-step rise {max_rise:.3e}");
    assert!(
        max_rise <= 1e-9 * e0.abs().max(1.0),
        "energy rose by {max_rise}"
    );
    assert!(e_prev < e0);
}

/// Tip deflection history of a uniform cantilever released from a small static deflection.
fn free_vibration(beta: f64, h: f64, steps: usize) -> Vec<f64> {
    let params = FingerParams {
        material: Material::new(500.0, 0.3),
        timoshenko: false,
        damping_stiffness: beta,
        damping_mass: 0.0,
        gravity: 0.0,
        dt: h,
    };
    let model =
        FingerModel::new(&FingerGeometry::uniform(100.0, 10.0, 15.0, 10, 5.0), params).unwrap();
    let tip = model.num_nodes() - 1;
    let mut st = model.rest_state();
    model
        .solve_static(
            &mut st,
            &StaticLoad {
                point_loads: vec![(tip, [0.0, 1.0, 0.0])],
                ..Default::default()
            },
            1,
        )
        .unwrap();
    let mut stepper = Stepper::new(&model, &st);
    let mut ys = Vec::with_capacity(steps);
    for _ in 0..steps {
        stepper.step(&model, &mut st, Actuation::Free).unwrap();
        ys.push(st.q[3 * tip + 1]);
    }
    ys
}

fn peaks(ys: &[f64]) -> Vec<(usize, f64)> {
    (1..ys.len() - 1)
        .filter(|&i| ys[i] > ys[i - 1] && ys[i] >= ys[i + 1] && ys[i] > 0.0)
        .map(|i| (i, ys[i]))
        .collect()
}

#[test]
fn rayleigh_damping_log_decrement() {
    let (beta, h) = (0.002, 1e-4);
    let ys = free_vibration(beta, h, 16000);
    let pk = peaks(&ys);
    assert!(pk.len() >= 4, "{} peaks", pk.len());
    let period = (pk[3].0 - pk[0].0) as f64 * h / 3.0;
    let omega = std::f64::consts::TAU / period;
    let logdec = (pk[0].1 / pk[3].1).ln() / 3.0;
    let zeta = beta * omega / 2.0;
    let expect = std::f64::consts::TAU * zeta;
    // Euler–Bernoulli first mode of the 100×15×10 mm cantilever
    let ei: f64 = 500.0 * 15.0 * 1000.0 / 12.0;
    let rho_a = 1.07e-6 * 150.0;
    let omega_eb = 1.875104f64.powi(2) * (ei / (rho_a * 1e8)).sqrt();
    println!(
        "first mode ω = {omega:.2} rad/s (Euler–Bernoulli {omega_eb:.2}), log-decrement {logdec:.4} vs 2πζ = {expect:.4} (ratio {:.3})",
        logdec / expect
    );
    assert!((logdec / expect - 1.0).abs() < 0.2);
    assert!((omega / omega_eb - 1.0).abs() < 0.03);
    // without damping the amplitude is kept up to the scheme's small numerical dissipation
    let ys0 = free_vibration(0.0, h, 16000);
    let pk0 = peaks(&ys0);
    let logdec0 = (pk0[0].1 / pk0[3].1).ln() / 3.0;
    assert!(logdec0 < 0.15 * logdec, "{logdec0}");
}

/// Steady state after 3 s: (tip point offset, tension, end-node angle).
fn steady_tip(model_params: FingerParams, act: &dyn Fn(usize) -> Actuation) -> (f64, f64, f64) {
    let finger = PreparedFinger::new(&FingerGeometry::thesis(), model_params).unwrap();
    let model = &finger.model;
    let mut st = finger.equilibrium.clone();
    let mut stepper = Stepper::new(model, &finger.equilibrium);
    for k in 0..600 {
        stepper.step(model, &mut st, act(k)).unwrap();
    }
    let tip = model.sampled[0];
    let end = model.num_nodes() - 1;
    (st.q[3 * tip + 1], st.tension, st.q[3 * end + 2])
}

fn ramp(target: f64) -> impl Fn(usize) -> f64 {
    move |k| target * (k as f64 / 100.0).min(1.0)
}

#[test]
fn monotonicity_and_signs() {
    // displacement mode: larger δ → more bend
    let p = thesis_params(500.0, 0.45);
    let bends: Vec<f64> = [4.0, 8.0, 12.0, 16.0]
        .iter()
        .map(|d| {
            let r = ramp(*d);
            steady_tip(p, &|k| Actuation::Displacement(r(k))).0
        })
        .collect();
    println!("tip offset for δ = 4/8/12/16 mm: {bends:.2?}");
    assert!(bends.windows(2).all(|w| w[1] > w[0] + 1.0) && bends[0] > 0.0);
    // force mode: larger E → less bend
    let force_bends: Vec<f64> = [100.0, 300.0, 1000.0]
        .iter()
        .map(|e| {
            let r = ramp(100.0);
            steady_tip(thesis_params(*e, 0.45), &|k| Actuation::Force(r(k))).2
        })
        .collect();
    // (the end angle: under gravity a soft finger curls distally first)
    println!("end-node angle at T = 100 mN for E = 100/300/1000 kPa: {force_bends:.3?} rad");
    assert!(force_bends.windows(2).all(|w| w[1] < w[0]) && force_bends[2] > 0.0);
    // displacement mode: larger E → more tension
    let tensions: Vec<f64> = [50.0, 100.0, 500.0, 1000.0]
        .iter()
        .map(|e| {
            let r = ramp(8.0);
            steady_tip(thesis_params(*e, 0.45), &|k| Actuation::Displacement(r(k))).1
        })
        .collect();
    println!(
        "tension at δ = 8 mm for E = 50/100/500/1000 kPa: {:.3?} N",
        tensions.iter().map(|t| t / 1000.0).collect::<Vec<_>>()
    );
    assert!(tensions.windows(2).all(|w| w[1] > w[0]) && tensions[0] > 0.0);
    // tension is never negative, and a slack cable (δ < 0) carries none
    let finger = PreparedFinger::new(&FingerGeometry::thesis(), p).unwrap();
    let tr = finger
        .simulate(&smooth_command(100), Timing::default())
        .unwrap();
    assert!(tr.tension.iter().all(|t| *t >= 0.0));
    let slack = finger
        .simulate(&vec![-3.0; 100], Timing::default())
        .unwrap();
    assert!(slack.tension.iter().all(|t| *t == 0.0));
}

#[test]
fn step_response_lags_and_overshoots() {
    for beta in [0.005, 0.01] {
        let p = FingerParams {
            damping_stiffness: beta,
            ..thesis_params(500.0, 0.45)
        };
        let finger = PreparedFinger::new(&FingerGeometry::thesis(), p).unwrap();
        // a 6 mm step, rate-limited over one frame, held for 2 s
        let mut cmd = vec![6.0; 100];
        cmd[0] = 0.0;
        let tr = finger.simulate(&cmd, Timing::default()).unwrap();
        let y: Vec<f64> = tr.points.iter().map(|p| p[0][1]).collect();
        let y0 = y[0];
        let final_y = y[99];
        let peak = y.iter().cloned().fold(f64::MIN, f64::max);
        let overshoot = (peak - final_y) / (final_y - y0);
        let settle = (0..100)
            .rev()
            .find(|&t| ((y[t] - final_y) / (final_y - y0)).abs() > 0.05)
            .unwrap_or(0);
        // the tip lags the command: after one frame it has covered only part of its travel
        let lag = (y[2] - y0) / (final_y - y0);
        println!(
            "6 mm step, β_R = {} ms: {:.0} % of the travel after one frame, overshoot {:.0} %, within 5 % after frame {settle} ({:.2} s)",
            beta * 1000.0,
            100.0 * lag,
            100.0 * overshoot,
            settle as f64 * 0.02
        );
        assert!(overshoot > 0.05, "{overshoot}");
        assert!(lag < 0.9, "{lag}");
        assert!((y[98] - y[99]).abs() < 0.05 * (final_y - y0));
    }
}

/// The fingers of a hand are simulated independently, each in its own frame, so mirrored
/// slots with the same commands share one local trajectory by construction: this checks the
/// placement in the world frame (`Placement::world`), not the physics.
#[test]
fn mirror_slots_give_mirror_points() {
    let spec = HandSpec {
        slots: vec![1, 11, 4, 8],
        geometry: FingerGeometry::thesis(),
        params: thesis_params(400.0, 0.47),
        placement: Placement::default(),
        timing: Timing {
            frames: 60,
            substeps: 4,
        },
    };
    let c = smooth_command(60);
    let d: Vec<f64> = c.iter().map(|x| 0.7 * x).collect();
    let tr = spec.simulate(&[c.clone(), c, d.clone(), d]).unwrap();
    let mut worst = 0.0f64;
    for frame in &tr.positions {
        for k in 0..3 {
            let (a, b) = (frame[k], frame[3 + k]);
            worst = worst
                .max((a[0] - b[0]).abs())
                .max((a[1] - b[1]).abs())
                .max((a[2] + b[2]).abs());
            let (a, b) = (frame[6 + k], frame[9 + k]);
            worst = worst
                .max((a[0] - b[0]).abs())
                .max((a[1] - b[1]).abs())
                .max((a[2] + b[2]).abs());
        }
    }
    println!("mirror asymmetry {worst:.2e} mm");
    assert!(worst < 1e-12);
}

#[test]
fn nearly_incompressible_material_is_stable() {
    let finger =
        PreparedFinger::new(&FingerGeometry::thesis(), thesis_params(300.0, 0.499)).unwrap();
    let tr = finger
        .simulate(&smooth_command(100), Timing::default())
        .unwrap();
    assert_eq!(tr.fallbacks, 0);
    assert!(tr.points.iter().flatten().flatten().all(|x| x.is_finite()));
    let m = Material::new(300.0, 0.499);
    println!(
        "ν = 0.499: constrained modulus {:.0} kPa = {:.0} E",
        m.constrained_modulus(),
        m.constrained_modulus() / 300.0
    );
    assert!(m.constrained_modulus() > 100.0 * 300.0);
}

fn tip_error(a: &FingerTrajectory, b: &FingerTrajectory) -> f64 {
    a.points
        .iter()
        .zip(&b.points)
        .map(|(p, q)| {
            (0..3)
                .map(|k| ((p[k][0] - q[k][0]).powi(2) + (p[k][1] - q[k][1]).powi(2)).sqrt())
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max)
}

#[test]
fn time_step_convergence_is_first_order() {
    let cmd = smooth_command(100);
    let run = |substeps: usize| {
        let p = FingerParams {
            dt: 0.02 / substeps as f64,
            ..thesis_params(500.0, 0.45)
        };
        PreparedFinger::new(&FingerGeometry::thesis(), p)
            .unwrap()
            .simulate(
                &cmd,
                Timing {
                    frames: 100,
                    substeps,
                },
            )
            .unwrap()
    };
    let reference = run(128);
    let errs: Vec<f64> = [4, 8, 16]
        .iter()
        .map(|s| tip_error(&run(*s), &reference))
        .collect();
    println!("max point error vs h = 0.156 ms for h = 5 / 2.5 / 1.25 ms: {errs:.3?} mm");
    for w in errs.windows(2) {
        let ratio = w[0] / w[1];
        assert!((1.5..3.0).contains(&ratio), "error ratio {ratio}");
    }
}

#[test]
fn mesh_convergence() {
    let cmd = smooth_command(100);
    let run = |factor: usize| {
        PreparedFinger::new(
            &FingerGeometry::thesis().refined(factor),
            thesis_params(500.0, 0.45),
        )
        .unwrap()
        .simulate(&cmd, Timing::default())
        .unwrap()
    };
    let (t10, t20, t40) = (run(1), run(2), run(4));
    let (e1, e2) = (tip_error(&t10, &t40), tip_error(&t20, &t40));
    println!("10 vs 40 elements: {e1:.3} mm, 20 vs 40: {e2:.3} mm");
    assert!(e1 < 0.5 && e2 < e1);
}

/// The first step starts from the equilibrium's δ = 0: a series that starts at `a` is
/// ramped to it over the first step's internal steps (it jumped to `a` within one, whipping
/// the finger) — so it is the series `[0, a, a, …]` one frame earlier, to the solver's
/// tolerance (the extra step from the equilibrium at δ = 0 stays there).
#[test]
fn the_first_command_is_ramped_to_from_the_equilibrium() {
    let finger =
        PreparedFinger::new(&FingerGeometry::thesis(), thesis_params(500.0, 0.45)).unwrap();
    let timing = Timing {
        frames: 8,
        substeps: 4,
    };
    let a = 12.0;
    let direct = finger.simulate(&[a; 8], timing).unwrap();
    let mut later = vec![a; 9];
    later[0] = 0.0;
    let shifted = finger
        .simulate(
            &later,
            Timing {
                frames: 9,
                ..timing
            },
        )
        .unwrap();
    for t in 0..8 {
        for k in 0..3 {
            for d in 0..2 {
                let (x, y) = (direct.points[t][k][d], shifted.points[t + 1][k][d]);
                assert!((x - y).abs() < 1e-6, "frame {t}, point {k}: {x} vs {y}");
            }
        }
    }
    // The finger does bend (the comparison is not of two resting fingers).
    let tip = |tr: &FingerTrajectory, t: usize| tr.points[t][0];
    assert!((tip(&direct, 7)[1] - tip(&direct, 0)[1]).abs() > 1.0);
}

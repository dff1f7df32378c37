//! Bad user input is an error, never a panic.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use smg_softhand::finger::{Segment, SegmentKind};
use smg_softhand::{
    FingerGeometry, FingerModel, FingerParams, HandSpec, Material, MotionSpec, Placement,
    PreparedFinger, SoftHandError, StaticLoad, Timing,
};

#[test]
fn invalid_models_are_rejected_with_named_fields() {
    let g = FingerGeometry::thesis();
    let bad_dt = FingerParams {
        dt: 0.01,
        ..FingerParams::default()
    };
    let err = FingerModel::new(&g, bad_dt).unwrap_err();
    assert!(err.to_string().contains("params.dt"), "{err}");
    let bad_mat = FingerParams {
        material: Material::new(500.0, 0.5),
        ..FingerParams::default()
    };
    assert!(matches!(
        FingerModel::new(&g, bad_mat),
        Err(SoftHandError::InvalidParameter { .. })
    ));
    let mut off_node = g.clone();
    off_node.sampled_arc = [64.0, 35.0, 5.0];
    let err = FingerModel::new(&off_node, FingerParams::default()).unwrap_err();
    assert!(err.to_string().contains("sampled_arc[0]"), "{err}");
    let mut zero = g.clone();
    zero.segments[1] = Segment {
        kind: SegmentKind::Block,
        length: 0.0,
        thickness: 15.0,
        width: 15.0,
        elements: 1,
    };
    assert!(FingerModel::new(&zero, FingerParams::default()).is_err());
    let mut no_elems = g.clone();
    no_elems.segments[0].elements = 0;
    assert!(FingerModel::new(&no_elems, FingerParams::default()).is_err());
    let empty = FingerGeometry {
        segments: vec![],
        ..g.clone()
    };
    assert!(FingerModel::new(&empty, FingerParams::default()).is_err());
    let model = FingerModel::new(&g, FingerParams::default()).unwrap();
    let mut st = model.rest_state();
    let load = StaticLoad {
        point_loads: vec![(99, [0.0, 1.0, 0.0])],
        ..Default::default()
    };
    assert!(model.solve_static(&mut st, &load, 1).is_err());
}

#[test]
fn invalid_commands_and_hands_are_rejected() {
    let finger = PreparedFinger::new(&FingerGeometry::thesis(), FingerParams::default()).unwrap();
    assert!(
        finger
            .simulate(
                &[1.0; 10],
                Timing {
                    frames: 20,
                    substeps: 4
                }
            )
            .is_err()
    );
    assert!(
        finger
            .simulate(
                &[f64::NAN; 20],
                Timing {
                    frames: 20,
                    substeps: 4
                }
            )
            .is_err()
    );
    assert!(
        finger
            .simulate(
                &[1.0; 20],
                Timing {
                    frames: 20,
                    substeps: 0
                }
            )
            .is_err()
    );
    // Unbounded step and element counts (a hand description's 10^7 substeps simulated for
    // ever, 10^5 elements asked for 720 GB): refused, naming the field.
    let e = finger
        .simulate(
            &[1.0; 20],
            Timing {
                frames: 20,
                substeps: smg_softhand::MAX_SUBSTEPS + 1,
            },
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("timing.substeps"), "{e}");
    // A cable cannot push: negative tensions in force mode are refused (slack displacements,
    // δ < 0, remain valid in displacement mode).
    let timing = Timing {
        frames: 5,
        substeps: 4,
    };
    let e = finger
        .simulate_with(&[10.0, 5.0, -1.0, 0.0, 0.0], timing, true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("cannot push") && e.contains("-1"), "{e}");
    assert!(
        finger
            .simulate_with(&[10.0, 5.0, 0.0, 0.0, 0.0], timing, true)
            .is_ok()
    );
    assert!(finger.simulate_with(&[-1.0; 5], timing, false).is_ok());
    let model = FingerModel::new(&FingerGeometry::thesis(), FingerParams::default()).unwrap();
    let mut state = model.rest_state();
    let pushing = StaticLoad {
        gravity: true,
        point_loads: vec![],
        tension: -50.0,
    };
    let e = model
        .solve_static(&mut state, &pushing, 4)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("load.tension") && e.contains("cannot push"),
        "{e}"
    );
    let mut g = FingerGeometry::thesis();
    g.segments[0].elements = smg_softhand::MAX_ELEMENTS;
    let e = PreparedFinger::new(&g, FingerParams::default())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("elements"), "{e}");
    g.segments[0].elements = usize::MAX;
    assert!(PreparedFinger::new(&g, FingerParams::default()).is_err());
    // Within the element cap, one long unguided hinge fills the band (every factorisation
    // dense): refused by the band work, naming the product. The same count in a block, whose
    // nodes all guide the cable, stays banded and is accepted.
    let mut g = FingerGeometry::thesis();
    g.segments[0].elements = 900;
    let e = FingerModel::new(&g, FingerParams::default())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("half-bandwidth") && e.contains("2727 dofs"),
        "{e}"
    );
    let mut g = FingerGeometry::thesis();
    g.segments[1].elements = 900;
    assert!(FingerModel::new(&g, FingerParams::default()).is_ok());
    let hand = HandSpec {
        slots: vec![0, 0],
        geometry: FingerGeometry::thesis(),
        params: FingerParams::default(),
        placement: Placement::default(),
        timing: Timing {
            frames: 5,
            substeps: 4,
        },
    };
    assert!(hand.simulate(&[vec![0.0; 5], vec![0.0; 5]]).is_err());
    let hand = HandSpec {
        slots: vec![0, 12],
        ..hand
    };
    assert!(hand.simulate(&[vec![0.0; 5], vec![0.0; 5]]).is_err());
    let hand = HandSpec {
        slots: vec![0, 6],
        ..hand
    };
    assert!(hand.simulate(&[vec![0.0; 5]]).is_err());
    assert_eq!(
        hand.simulate(&[vec![0.0; 5], vec![1.0; 5]])
            .unwrap()
            .positions
            .len(),
        5
    );
    let bad = MotionSpec {
        delta_min: 5.0,
        delta_max: 1.0,
        ..MotionSpec::default()
    };
    assert!(bad.validate().is_err());
    let bad = MotionSpec {
        amplitude: (0.0, 0.5),
        ..MotionSpec::default()
    };
    assert!(bad.validate().is_err());
}

#[test]
fn a_misspelt_hand_file_names_the_file_and_the_field() {
    let path = std::env::temp_dir().join(format!("smg-hand-typo-{}.json", std::process::id()));
    std::fs::write(&path, r#"{"slots": [0, 4, 8], "youngs_kpa": 50}"#).unwrap();
    let err = smg_softhand::suite::HandRun::from_json_file(&path).unwrap_err();
    std::fs::remove_file(&path).unwrap();
    let msg = err.to_string();
    assert!(matches!(err, SoftHandError::BadConfig { .. }), "{msg}");
    assert!(
        msg.contains("smg-hand-typo") && msg.contains("unknown field `youngs_kpa`"),
        "{msg}"
    );
}

#[test]
fn a_frame_count_that_overflows_the_buffers_is_an_error() {
    let mut run = smg_softhand::suite::HandRun::default();
    run.suite.timing.frames = usize::MAX;
    let err = run.generate(&|_| ()).unwrap_err();
    assert!(
        matches!(&err, SoftHandError::InvalidParameter { name, .. } if name == "suite.timing.frames"),
        "{err}"
    );
}

/// Every field of a hand description that the simulator cannot use is refused under its own
/// path, before anything is simulated; a solver failure names the sample, the finger and the
/// physical parameters.
#[test]
fn hand_descriptions_name_the_refused_field() {
    use smg_softhand::suite::HandRun;
    let cases: &[(&str, &str)] = &[
        (r#"{"young_kpa": -3}"#, "`young_kpa`"),
        (r#"{"poisson": 0.5}"#, "`poisson`"),
        (
            r#"{"suite": {"params": {"dt": 0.01}}}"#,
            "`suite.params.dt`",
        ),
        (
            r#"{"suite": {"params": {"damping_mass": -1}}}"#,
            "`suite.params.damping_mass`",
        ),
        (
            r#"{"suite": {"params": {"material": {"young_kpa": 5}}}}"#,
            "`suite.params.material`",
        ),
        (
            r#"{"suite": {"placement": {"palm_radius": -5}}}"#,
            "`suite.placement.palm_radius`",
        ),
        (
            r#"{"suite": {"placement": {"palm_radius": 1e308}}}"#,
            "found 1e308",
        ),
        (
            r#"{"suite": {"placement": {"palm_y": 1e7}}}"#,
            "`suite.placement.palm_y`",
        ),
        (
            r#"{"suite": {"timing": {"frames": 0}}}"#,
            "`suite.timing.frames`",
        ),
        (
            r#"{"suite": {"timing": {"substeps": 0}}}"#,
            "`suite.timing.substeps`",
        ),
        (r#"{"suite": {"noise_std_mm": -1}}"#, "`suite.noise_std_mm`"),
        (
            r#"{"suite": {"noise_std_mm": 0.5}}"#,
            "`suite.noise_std_mm`",
        ),
        (
            r#"{"suite": {"materials": [{"young_kpa": 1, "poisson": 0.3, "density": 1e-6},
                {"young_kpa": 1, "poisson": 0.3, "density": 1e-6},
                {"young_kpa": 1, "poisson": 0.3, "density": 1e-6},
                {"young_kpa": 1, "poisson": 0.3, "density": 1e-6}]}}"#,
            "`suite.materials`",
        ),
        (
            r#"{"suite": {"geometry": {"cable_offset": -1}}}"#,
            "`suite.geometry.cable_offset`",
        ),
        (
            r#"{"suite": {"motion": {"delta_max": 1e6}}}"#,
            "`suite.motion.delta_max`: expected less than the cable's rest length",
        ),
        (
            r#"{"suite": {"motion": {"ramp_frames": -1}}}"#,
            "`suite.motion.ramp_frames`",
        ),
    ];
    for (json, want) in cases {
        let run: HandRun = serde_json::from_str(json).unwrap();
        let err = run.generate(&|_| ()).unwrap_err().to_string();
        assert!(err.contains(want), "{json}: {err}");
    }
}

#[test]
fn a_failed_simulation_names_the_sample_and_the_physics() {
    use smg_softhand::suite::HandRun;
    for (json, stage, value) in [
        (
            r#"{"young_kpa": 1e-300, "samples": 2}"#,
            "the gravity equilibrium",
            "E 1e-300 kPa",
        ),
        (
            r#"{"suite": {"params": {"gravity": 1e300}}}"#,
            "the gravity equilibrium",
            "gravity 1e300 mm/s²",
        ),
        (
            r#"{"suite": {"params": {"dt": 1e-300}}}"#,
            "the finger on slot 0",
            "dt 1e-300 s",
        ),
    ] {
        let run: HandRun = serde_json::from_str(json).unwrap();
        let err = run.generate(&|_| ()).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, SoftHandError::Simulation { .. }), "{msg}");
        // The lowest failing sample, whatever the scheduling (either of the first two
        // could be named before).
        assert!(msg.starts_with("sample 0: "), "{msg}");
        assert!(msg.contains(stage) && msg.contains(value), "{json}: {msg}");
        assert!(msg.contains("suite.params.dt"), "{msg}");
    }
}

#[test]
fn a_suite_configuration_names_the_refused_field() {
    use smg_softhand::SuiteConfig;
    use smg_softhand::suite::{SetName, generate_sample, write_suite};
    let mut cfg = SuiteConfig::default();
    cfg.materials[3].young_kpa = f64::NAN;
    let e = generate_sample(&cfg, SetName::Testset0, 0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("`suite.materials[3].young_kpa`"), "{e}");
    let mut cfg = SuiteConfig::default();
    cfg.params.dt = 0.0;
    let dir = std::env::temp_dir().join(format!("smg-bad-suite-{}", std::process::id()));
    let e = write_suite(&cfg, &dir, Default::default(), &|_, _, _| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("`suite.params.dt`"), "{e}");
    // refused before anything is written
    assert!(!dir.exists());
    // A sampled point that is not a node is found by the checks, named from the suite's
    // root (it was found when the first sample was simulated, without the prefix).
    let mut cfg = SuiteConfig::default();
    cfg.geometry.sampled_arc[0] = 64.0;
    let e = cfg.validate().unwrap_err().to_string();
    assert!(e.contains("`suite.geometry.sampled_arc[0]`"), "{e}");
    // The band work of a long hinge is a geometry check: refused before any simulation,
    // named from the suite's root.
    let mut cfg = SuiteConfig::default();
    cfg.geometry.segments[0].elements = 900;
    let e = cfg.validate().unwrap_err().to_string();
    assert!(
        e.contains("`suite.geometry.segments[*].elements`") && e.contains("half-bandwidth"),
        "{e}"
    );
    // A cable travel beyond the cable's length fails in the first sample's simulation: no
    // file is written either (suite.json was, before the sets were generated).
    let mut cfg = SuiteConfig::default();
    cfg.motion.delta_max = 200.0;
    cfg.validate().unwrap();
    let e = write_suite(&cfg, &dir, Default::default(), &|_, _, _| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("`suite.motion.delta_max`"), "{e}");
    assert!(!dir.exists());
}

/// A hand whose frame count cannot be allocated: the short commands are named (the
/// per-frame buffers were allocated first, and the allocation overflowed).
#[test]
fn a_hand_checks_its_commands_before_allocating_frames() {
    let spec = HandSpec {
        slots: vec![0, 6],
        geometry: FingerGeometry::thesis(),
        params: FingerParams::default(),
        placement: Placement::default(),
        timing: Timing {
            frames: usize::MAX,
            substeps: 4,
        },
    };
    let e = spec
        .simulate(&[vec![0.0; 5], vec![0.0; 5]])
        .unwrap_err()
        .to_string();
    assert!(e.contains("commands"), "{e}");
}

//! The thesis suite: sizes, the documented disjointness, data layout and determinism.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;

use smg_softhand::suite::{
    ALL_SETS, HandRun, SetName, SuiteConfig, TESTSET0_FAMILY, TRAIN_FAMILIES, UNSEEN_FAMILIES,
    four_finger_split, generate_sample, generate_set, plan,
};
use smg_softhand::{Configuration, Timing, configurations};

fn configs(set: SetName) -> BTreeSet<Configuration> {
    plan(set).into_iter().map(|p| p.configuration).collect()
}

#[test]
fn plans_have_the_thesis_sizes_and_documented_disjointness() {
    let sizes: Vec<usize> = ALL_SETS.iter().map(|s| plan(*s).len()).collect();
    assert_eq!(sizes, [300, 180, 360, 120, 228, 300]);
    let (train, held) = four_finger_split();
    assert_eq!((train.len(), held.len()), (30, 13));
    let train_set: BTreeSet<_> = train.iter().cloned().collect();
    // configurations
    assert_eq!(configs(SetName::Trainset), train_set);
    assert_eq!(configs(SetName::Testset4), train_set);
    assert_eq!(configs(SetName::Testset1), train_set);
    let t0 = configs(SetName::Testset0);
    let t2 = configs(SetName::Testset2);
    assert_eq!(t0.len(), 13);
    assert_eq!(t2.len(), 10);
    assert!(t0.is_disjoint(&train_set) && t2.is_disjoint(&train_set));
    assert!(t2.is_subset(&t0));
    let t3 = configs(SetName::Testset3);
    assert_eq!(t3, configurations(3).into_iter().collect());
    assert!(
        plan(SetName::Testset3)
            .iter()
            .all(|p| p.configuration.fingers() == 3)
    );
    // motions and materials
    let train_plan = plan(SetName::Trainset);
    let train_combos: BTreeSet<_> = train_plan.iter().map(|p| (p.family, p.material)).collect();
    assert_eq!(train_combos.len(), 9);
    assert!(
        train_plan
            .iter()
            .all(|p| TRAIN_FAMILIES.contains(&p.family))
    );
    assert_eq!(
        train_plan
            .iter()
            .map(|p| p.material)
            .collect::<BTreeSet<_>>()
            .len(),
        4
    );
    for p in plan(SetName::Testset0) {
        if p.family == TESTSET0_FAMILY {
            assert!(!TRAIN_FAMILIES.contains(&p.family));
        } else {
            assert!(
                !train_combos.contains(&(p.family, p.material)),
                "{p:?} is a training combination"
            );
        }
    }
    assert_eq!(
        plan(SetName::Testset0)
            .iter()
            .filter(|p| p.family == TESTSET0_FAMILY)
            .count(),
        90
    );
    let t1 = plan(SetName::Testset1);
    assert!(t1.iter().all(|p| UNSEEN_FAMILIES.contains(&p.family)));
    assert_eq!(
        t1.iter()
            .map(|p| (p.family, p.material))
            .collect::<BTreeSet<_>>()
            .len(),
        12
    );
    for set in [SetName::Testset2, SetName::Testset3, SetName::Testset4] {
        assert!(
            plan(set)
                .iter()
                .all(|p| train_combos.contains(&(p.family, p.material))),
            "{set:?}"
        );
    }
    // every trajectory has its own stream
    let streams: BTreeSet<u64> = ALL_SETS
        .iter()
        .flat_map(|s| plan(*s))
        .map(|p| p.stream)
        .collect();
    assert_eq!(streams.len(), 1488);
}

const FRAMES: usize = 12;

fn short_config(seed: u64) -> SuiteConfig {
    SuiteConfig {
        seed,
        timing: Timing {
            frames: FRAMES,
            substeps: 4,
        },
        ..SuiteConfig::default()
    }
}

#[test]
fn data_layout_edges_masks_actions() {
    let cfg = short_config(3);
    let ds = generate_set(&cfg, SetName::Testset2, &|_| {}).unwrap();
    let d = ds.dims();
    assert_eq!(
        (d.samples, d.frames, d.nodes, d.state_dims, d.action_dims),
        (120, FRAMES, 12, 3, 4)
    );
    for s in 0..d.samples {
        assert_eq!(ds.edge_count(s), Some(16));
        let e = ds.sample_edges(s).unwrap();
        // finger 1: tip 3 – middle 4 – base 5, both directions, nothing else
        assert_eq!(
            (
                e[3 * 12 + 4],
                e[4 * 12 + 3],
                e[4 * 12 + 5],
                e[5 * 12 + 4],
                e[3 * 12 + 5]
            ),
            (1, 1, 1, 1, 0)
        );
        assert_eq!(ds.present_nodes(s), 12);
        // the base hangs below the palm on the slot circle; the tip is ~60 mm lower at rest
        let base = ds.state_at(s, 0, 2);
        let tip = ds.state_at(s, 0, 0);
        let r = (base[0].powi(2) + base[2].powi(2)).sqrt();
        assert!(
            (r - 32.0).abs() < 1.0 && (base[1] + 29.0).abs() < 1.0,
            "{base:?}"
        );
        assert!((base[1] - tip[1] - 60.0).abs() < 1.0, "{tip:?}");
        assert_eq!(ds.action_at(s, 0), &[0.0; 4]);
        assert!(ds.meta()[s].configuration.starts_with("4f-"));
    }
    let t3 = generate_set(&cfg, SetName::Testset3, &|_| {}).unwrap();
    for s in 0..t3.samples() {
        assert_eq!(t3.present_nodes(s), 9);
        assert_eq!(t3.edge_count(s), Some(12));
        assert!(!t3.sample_mask(s)[9..].iter().any(|m| *m));
        for t in 0..FRAMES {
            assert_eq!(t3.action_at(s, t)[3], 0.0);
            assert_eq!(t3.state_at(s, t, 10), &[0.0; 3]);
        }
    }
}

#[test]
fn noise_and_shuffling() {
    let cfg = short_config(5);
    let t1 = generate_set(&cfg, SetName::Testset1, &|_| {}).unwrap();
    let clean = generate_set(
        &SuiteConfig {
            noise_std_mm: 0.0,
            ..cfg.clone()
        },
        SetName::Testset1,
        &|_| {},
    )
    .unwrap();
    let diffs: Vec<f64> = t1
        .state()
        .iter()
        .zip(clean.state())
        .map(|(a, b)| (a - b) as f64)
        .collect();
    let std = (diffs.iter().map(|x| x * x).sum::<f64>() / diffs.len() as f64).sqrt();
    assert!((std - 0.2).abs() < 0.01, "noise std {std}");
    assert_eq!(t1.actions(), clean.actions());

    let t4 = generate_set(&cfg, SetName::Testset4, &|_| {}).unwrap();
    let mut moved = 0;
    for s in 0..t4.samples() {
        assert_eq!(t4.edge_count(s), Some(16));
        let order: Vec<usize> = t4.meta()[s].extra["node_order"]
            .split(',')
            .map(|x| x.parse().unwrap())
            .collect();
        if order != (0..12).collect::<Vec<_>>() {
            moved += 1;
        }
        // the edges still join the points of one finger: old tip(3f)–middle(3f+1)–base(3f+2)
        let e = t4.sample_edges(s).unwrap();
        for i in 0..12 {
            for j in 0..12 {
                let (a, b) = (order[i], order[j]);
                let chain = a / 3 == b / 3 && a.abs_diff(b) == 1;
                assert_eq!(e[i * 12 + j] == 1, chain);
            }
        }
    }
    assert!(moved > 290);
}

#[test]
fn bit_identical_for_one_and_two_threads_and_seed_dependent() {
    let cfg = short_config(11);
    let run = |threads: usize, cfg: &SuiteConfig| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            [SetName::Testset0, SetName::Testset4]
                .iter()
                .map(|s| generate_set(cfg, *s, &|_| {}).unwrap())
                .collect::<Vec<_>>()
        })
    };
    let one = run(1, &cfg);
    let two = run(2, &cfg);
    for (a, b) in one.iter().zip(&two) {
        let bits =
            |d: &smg_data::Dataset| d.state().iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
        assert_eq!(bits(a), bits(b));
        assert_eq!(a, b);
    }
    let other = run(2, &short_config(12));
    assert_ne!(one[0].state(), other[0].state());
    // a single sample regenerated alone is the same trajectory
    let alone = generate_sample(&cfg, SetName::Testset0, 7).unwrap();
    assert_eq!(alone.sample_state(0), one[0].sample_state(7));
    assert_eq!(alone.sample_actions(0), one[0].sample_actions(7));
    assert!(generate_sample(&cfg, SetName::Testset0, 180).is_err());
}

#[test]
fn custom_hand_run() {
    let run: HandRun = serde_json::from_str(
        r#"{"slots": [2, 5, 9], "young_kpa": 250, "poisson": 0.49, "motion": "tri+random", "samples": 3,
            "suite": {"seed": 4, "timing": {"frames": 15, "substeps": 4}}}"#,
    )
    .unwrap();
    assert_eq!(run.suite.motion, SuiteConfig::default().motion);
    let ds = run.generate(&|_| {}).unwrap();
    assert_eq!(
        (ds.samples(), ds.dims().frames, ds.dims().nodes),
        (3, 15, 12)
    );
    assert_eq!(ds.present_nodes(0), 9);
    assert_eq!(ds.meta()[0].motion, "tri+random");
    // The time base and the solver's health are recorded with every sample.
    let extra = &ds.meta()[0].extra;
    assert_eq!(extra["dt_s"], "0.005");
    assert_eq!(extra["frame_period_s"], "0.02");
    assert_eq!(extra["solver_fallbacks"], "0");
    assert_ne!(ds.sample_state(0), ds.sample_state(1));
    let five: HandRun = serde_json::from_str(
        r#"{"slots": [0, 2, 4, 6, 8], "suite": {"timing": {"frames": 6, "substeps": 4}}}"#,
    )
    .unwrap();
    let ds5 = five.generate(&|_| {}).unwrap();
    assert_eq!((ds5.dims().nodes, ds5.dims().action_dims), (15, 5));
    assert_eq!(ds5.edge_count(0), Some(20));
    // A custom hand draws its motions from streams of its own: with the Trainset's family
    // and seed, sample k no longer replays Trainset sample k's cable commands.
    let same_family: HandRun = serde_json::from_str(&format!(
        r#"{{"motion": "{}", "samples": 1, "suite": {{"timing": {{"frames": 8, "substeps": 4}}}}}}"#,
        TRAIN_FAMILIES[0].name()
    ))
    .unwrap();
    let custom = same_family.generate(&|_| {}).unwrap();
    let train0 = generate_sample(&same_family.suite, SetName::Trainset, 0).unwrap();
    assert_eq!(train0.meta()[0].motion, custom.meta()[0].motion);
    assert_eq!(
        custom.sample_actions(0).len(),
        train0.sample_actions(0).len()
    );
    assert_ne!(custom.sample_actions(0), train0.sample_actions(0));
    let bad: HandRun = serde_json::from_str(r#"{"slots": [0, 0]}"#).unwrap();
    assert!(bad.generate(&|_| {}).is_err());
    let bad: HandRun = serde_json::from_str(r#"{"motion": "square"}"#).unwrap();
    assert!(bad.generate(&|_| {}).is_err());
    let bad: HandRun = serde_json::from_str(r#"{"poisson": 0.5}"#).unwrap();
    assert!(bad.generate(&|_| {}).is_err());
    // A sample count whose set no machine holds is refused before the first simulation
    // (it used to simulate for ever, then abort on the allocation).
    if smg_data::memory::total_mib().is_some() {
        let huge: HandRun = serde_json::from_str(r#"{"samples": 1099511627776}"#).unwrap();
        let e = huge.generate(&|_| {}).unwrap_err().to_string();
        assert!(e.contains("samples") && e.contains("MiB"), "{e}");
    }
}

/// The held-out configurations are distinct from the training ones up to rotation (thesis
/// Eq. 5.2), but 7 of the 13 (5 of Testset 2's 10) are mirror images of training
/// configurations, as docs/datasets-thesis-suite.md states: the fingers are simulated
/// independently, so such a configuration differs from a training one only by a reflected
/// placement. The count pins that statement to the split.
#[test]
fn mirror_images_among_the_held_out_configurations() {
    let (train, held) = four_finger_split();
    let mirror = |c: &Configuration| {
        let slots: Vec<usize> = c.slots().iter().map(|&s| (12 - s) % 12).collect();
        Configuration::from_slots(&slots).unwrap()
    };
    let mirrored: Vec<bool> = held.iter().map(|c| train.contains(&mirror(c))).collect();
    assert_eq!(held.len(), 13);
    assert_eq!(mirrored.iter().filter(|&&m| m).count(), 7);
    // Testset 2 uses the first 10 held-out configurations.
    assert_eq!(mirrored[..10].iter().filter(|&&m| m).count(), 5);
}

/// `write_suite` writes `suite.json` last (a directory with one holds a complete suite) and
/// refuses to leave NumPy exports of an earlier suite beside new sets written without them.
#[test]
fn write_suite_keeps_the_directory_consistent() {
    use smg_softhand::suite::{WriteOptions, write_suite};
    let dir = std::env::temp_dir().join(format!("smg-write-suite-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = short_config(3);
    let written = write_suite(&cfg, &dir, WriteOptions { npy: true }, &|_, _, _| ()).unwrap();
    assert_eq!(written.last(), Some(&dir.join("suite.json")));
    assert_eq!(written.len(), 1 + 6 + 6 * 3);
    let before = std::fs::read(dir.join("trainset.smg")).unwrap();
    // Without --npy the earlier exports would no longer match: refused, nothing touched.
    let e = write_suite(
        &short_config(4),
        &dir,
        WriteOptions::default(),
        &|_, _, _| (),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("loc_trainset_softhand.npy") && e.contains("--npy"),
        "{e}"
    );
    assert_eq!(std::fs::read(dir.join("trainset.smg")).unwrap(), before);
    assert!(dir.join("suite.json").exists());
    // With the exports removed the new suite replaces the old one, suite.json included.
    for set in ALL_SETS {
        for q in ["loc", "vel", "edges"] {
            let _ = std::fs::remove_file(dir.join(format!("{q}_{}_softhand.npy", set.file_stem())));
        }
    }
    write_suite(
        &short_config(4),
        &dir,
        WriteOptions::default(),
        &|_, _, _| (),
    )
    .unwrap();
    assert_ne!(std::fs::read(dir.join("trainset.smg")).unwrap(), before);
    let json = std::fs::read_to_string(dir.join("suite.json")).unwrap();
    let back: SuiteConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back.seed, 4);
    let _ = std::fs::remove_dir_all(&dir);
}

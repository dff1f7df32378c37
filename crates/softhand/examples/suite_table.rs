//! Prints the tables of `docs/datasets-thesis-suite.md`: every 4- and 3-finger configuration
//! with its role, the combinations and the per-set counts, straight from `smg_softhand::suite`.
//!
//! `cargo run -p smg-softhand --example suite_table`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use smg_softhand::configurations;
use smg_softhand::suite::{
    ALL_SETS, SuiteConfig, TRAIN_FAMILIES, four_finger_split, plan, seen_combos, unseen_combos,
};

fn main() {
    let cfg = SuiteConfig::default();
    let (train, held) = four_finger_split();
    let t2: Vec<_> = held[..10].to_vec();
    println!("### Four-finger configurations (43)\n");
    println!("| index | label | slots | role |\n|---|---|---|---|");
    for (i, c) in configurations(4).iter().enumerate() {
        let role = if train.contains(c) {
            "training (Trainset, Testset 1, Testset 4)"
        } else if t2.contains(c) {
            "held out (Testset 0, Testset 2)"
        } else {
            "held out (Testset 0 only)"
        };
        println!("| {i} | `{}` | {:?} | {role} |", c.label(), c.slots());
    }
    println!("\n### Three-finger configurations (19, Testset 3)\n");
    println!("| index | label | slots |\n|---|---|---|");
    for (i, c) in configurations(3).iter().enumerate() {
        println!("| {i} | `{}` | {:?} |", c.label(), c.slots());
    }
    println!(
        "\n### Materials\n\n| id | E (kPa) | ν | constrained modulus (kPa) |\n|---|---|---|---|"
    );
    for (i, m) in cfg.materials.iter().enumerate() {
        println!(
            "| M{i} | {} | {} | {:.0} |",
            m.young_kpa,
            m.poisson,
            m.constrained_modulus()
        );
    }
    let name = |(f, m): (usize, usize)| format!("{} × M{m}", TRAIN_FAMILIES[f].name());
    println!(
        "\nSeen combinations: {}",
        seen_combos()
            .into_iter()
            .map(name)
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "\nHeld-out combinations: {}",
        unseen_combos()
            .into_iter()
            .map(name)
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!("\n### Samples per (motion family, material) in each set\n");
    for set in ALL_SETS {
        let mut counts: BTreeMap<(String, usize), usize> = BTreeMap::new();
        for p in plan(set) {
            *counts
                .entry((p.family.name().to_string(), p.material))
                .or_default() += 1;
        }
        let cells: Vec<String> = counts
            .iter()
            .map(|((f, m), n)| format!("{f} × M{m}: {n}"))
            .collect();
        println!(
            "- **{}** ({}): {}",
            set.file_stem(),
            set.samples(),
            cells.join(", ")
        );
    }
}

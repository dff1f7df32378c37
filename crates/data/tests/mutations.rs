//! Seeded mutation tests of the file readers: thousands of damaged and crafted variants of valid
//! `.smg` and `.npy` files must each load or fail with an error — never panic, never abort.
//!
//! The `.smg` mutations re-seal the header (payload length and checksum) after changing the
//! payload, so they reach the decoder and the data set's validation instead of stopping at the
//! checksum, as a crafted file would.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::fs;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smg_data::native::{HEADER_LEN, fnv1a64};

#[path = "common/mutate.rs"]
mod mutate;
use mutate::mutate;
use smg_data::{
    Dataset, NpyExport, NpyImport, SampleMeta, SpringsConfig, SpringsSplit, VelMeaning, export_npy,
    generate_springs, import_npy,
};

/// A small springs set with metadata strings, edges and normalisation.
fn sample_set() -> Dataset {
    let cfg = SpringsConfig {
        balls: 3,
        ..SpringsConfig::default()
    };
    let mut ds = generate_springs(&cfg, SpringsSplit::Train, 3, 200, 11, None).unwrap();
    let mut meta = ds.meta().to_vec();
    meta[1] = SampleMeta {
        configuration: "4f-c07".into(),
        material: "silicone".into(),
        motion: "sine".into(),
        seed: Some(42),
        extra: BTreeMap::from([("note".to_string(), "ü ✓".to_string())]),
    };
    ds.set_meta(meta).unwrap();
    ds.fit_normalisation().unwrap();
    ds
}

/// Header of `original` with the payload length and checksum of `payload`, then `payload`.
fn sealed(original: &[u8], payload: &[u8]) -> Vec<u8> {
    let mut out = original[..HEADER_LEN].to_vec();
    out[60..68].copy_from_slice(&(payload.len() as u64).to_le_bytes());
    out[68..76].copy_from_slice(&fnv1a64(payload).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

#[test]
fn mutated_smg_files_load_or_fail_cleanly() {
    let ds = sample_set();
    let bytes = ds.to_bytes().unwrap();
    let path = Path::new("mutant.smg");
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed);
    let (mut loaded, mut refused) = (0, 0);
    for case in 0..3000 {
        let mut payload = bytes[HEADER_LEN..].to_vec();
        for _ in 0..rng.random_range(1..4) {
            mutate(&mut payload, &mut rng);
        }
        let mut file = sealed(&bytes, &payload);
        if case % 5 == 0 {
            // Now and then the header's shape fields too (they must agree with the payload).
            let at = rng.random_range(12..60);
            file[at] ^= 1 << rng.random_range(0..8);
        }
        let result = catch_unwind(AssertUnwindSafe(|| Dataset::from_bytes(&file, path)));
        match result {
            Err(_) => panic!("case {case}: Dataset::from_bytes panicked"),
            Ok(Ok(back)) => {
                // A mutant that decodes is a valid data set: it saves and loads unchanged.
                let again = back.to_bytes().unwrap();
                assert_eq!(
                    Dataset::from_bytes(&again, path).unwrap(),
                    back,
                    "case {case}"
                );
                loaded += 1;
            }
            Ok(Err(e)) => {
                assert!(e.to_string().contains("mutant.smg"), "case {case}: {e}");
                refused += 1;
            }
        }
    }
    // Both outcomes occur, so the mutations reach past the first check.
    assert!(
        loaded > 0 && refused > 0,
        "{loaded} loaded, {refused} refused"
    );
}

/// A shape tuple's text: up to 4 dimensions, zeros, small numbers and full-range `u64`s.
fn random_shape(rng: &mut ChaCha8Rng) -> String {
    let dims: Vec<String> = (0..rng.random_range(0..5))
        .map(|_| match rng.random_range(0..3) {
            0 => "0".to_string(),
            1 => rng.random_range(1..10u64).to_string(),
            _ => rng.random::<u64>().to_string(),
        })
        .collect();
    format!("({},)", dims.join(", "))
}

/// A format-1.0 `.npy` file (as npyz writes them) with its shape replaced by `shape` and the
/// header re-padded, so that only the shape is wrong.
fn with_shape(file: &[u8], shape: &str) -> Vec<u8> {
    let len = u16::from_le_bytes([file[8], file[9]]) as usize;
    let dict = String::from_utf8(file[10..10 + len].to_vec()).unwrap();
    let (open, close) = (dict.find("'shape': (").unwrap(), dict.find("), }").unwrap());
    let mut header = format!("{}'shape': {shape}{}", &dict[..open], &dict[close + 1..]);
    header.truncate(header.trim_end().len());
    while !(10 + header.len() + 1).is_multiple_of(64) {
        header.push(' ');
    }
    header.push('\n');
    let mut out = file[..8].to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&file[10 + len..]);
    out
}

#[test]
fn mutated_npy_files_import_or_fail_cleanly() {
    let ds = sample_set();
    let dir = tempfile::tempdir().unwrap();
    let export = NpyExport::default();
    export_npy(&ds, dir.path(), "train", "", &export).unwrap();
    let names = ["loc_train.npy", "vel_train.npy", "edges_train.npy"];
    let originals: Vec<Vec<u8>> = names
        .iter()
        .map(|n| fs::read(dir.path().join(n)).unwrap())
        .collect();
    let opts = NpyImport {
        vel: VelMeaning::Velocities,
        ..NpyImport::default()
    };
    assert!(import_npy(dir.path(), "train", "", &opts).is_ok());
    // Re-writing a file's own shape leaves it importable.
    let loc = dir.path().join(names[0]);
    let head = String::from_utf8_lossy(&originals[0][10..128]).into_owned();
    let own = &head[head.find("'shape': ").unwrap() + 9..=head.find("), }").unwrap()];
    fs::write(&loc, with_shape(&originals[0], own)).unwrap();
    assert!(import_npy(dir.path(), "train", "", &opts).is_ok());
    fs::write(&loc, &originals[0]).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0x9e37);
    let (mut imported, mut refused) = (0, 0);
    for case in 0..1500 {
        let k = rng.random_range(0..names.len());
        let mut b = originals[k].clone();
        // Mostly the header (magic, lengths, the dictionary), sometimes the data.
        let header_end = 128.min(b.len());
        for _ in 0..rng.random_range(1..3) {
            if rng.random_bool(0.75) {
                let mut head = b[..header_end].to_vec();
                mutate(&mut head, &mut rng);
                b.splice(..header_end, head);
            } else {
                mutate(&mut b, &mut rng);
            }
        }
        if rng.random_bool(0.2) {
            // An undamaged file whose shape is written in digits of its own.
            b = with_shape(&originals[k], &random_shape(&mut rng));
        }
        let file = dir.path().join(names[k]);
        fs::write(&file, &b).unwrap();
        let result = catch_unwind(AssertUnwindSafe(|| {
            import_npy(dir.path(), "train", "", &opts)
        }));
        match result {
            Err(_) => panic!("case {case}: import_npy panicked on a mutated {}", names[k]),
            Ok(Ok(_)) => imported += 1,
            Ok(Err(e)) => {
                let msg = e.to_string();
                assert!(msg.contains("_train.npy"), "case {case}: {msg}");
                refused += 1;
            }
        }
        fs::write(&file, &originals[k]).unwrap();
    }
    assert!(
        imported > 0 && refused > 0,
        "{imported} imported, {refused} refused"
    );
}

//! A saved model's `model.json` edited by hand or damaged: every number of it set to telling
//! values (0, 1, 2⁴⁰, 2⁶², …) must load or fail with an error — never panic, never abort on a
//! failed allocation. (Found by this test: widths, layer counts and dimensions from the file
//! reached the allocator unchecked; see `smg_nn::MAX_DIM` and `MAX_STORE_ELEMENTS`.)

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use serde_json::Value;
use smg_baselines::{
    Baseline, LinearConfig, LinearModel, LstmConfig, LstmModel, MlpConfig, MlpModel, ModelDims,
};
use smg_data::Units;
use smg_gnn::{DecoderKind, Nri, NriConfig, NriDims};

/// Paths of every number (and `null`) in `v`.
fn number_paths(v: &Value, path: &mut Vec<Value>, out: &mut Vec<Vec<Value>>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                path.push(Value::String(k.clone()));
                number_paths(x, path, out);
                path.pop();
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                path.push(Value::from(i));
                number_paths(x, path, out);
                path.pop();
            }
        }
        Value::Number(_) | Value::Null => out.push(path.clone()),
        _ => {}
    }
}

fn at<'a>(v: &'a mut Value, path: &[Value]) -> &'a mut Value {
    path.iter().fold(v, |v, k| match k {
        Value::String(s) => &mut v[s.as_str()],
        Value::Number(i) => &mut v[i.as_u64().unwrap() as usize],
        _ => unreachable!(),
    })
}

/// Saves with `save`, then loads every variant of its `model.json` with `load`.
fn mutate_and_load(name: &str, save: impl Fn(&Path), load: impl Fn(&Path) -> Result<(), String>) {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join(name);
    save(&model);
    let file = model.join("model.json");
    let original: Value = serde_json::from_slice(&std::fs::read(&file).unwrap()).unwrap();
    assert_eq!(load(&model), Ok(()), "{name}: the saved model loads");
    let mut paths = Vec::new();
    number_paths(&original, &mut Vec::new(), &mut paths);
    assert!(paths.len() >= 5, "{name}: {paths:?}");
    let values = [
        Value::from(0),
        Value::from(1),
        Value::from(3),
        Value::from(1u64 << 40),
        Value::from(1u64 << 62),
        Value::from(u64::MAX),
        Value::from(1e300),
        Value::from(-1),
        Value::from(0.5),
        Value::Null,
    ];
    let (mut loaded, mut refused) = (0, 0);
    for path in &paths {
        for v in &values {
            let mut m = original.clone();
            *at(&mut m, path) = v.clone();
            std::fs::write(&file, serde_json::to_vec(&m).unwrap()).unwrap();
            match catch_unwind(AssertUnwindSafe(|| load(&model))) {
                Err(_) => panic!("{name}: loading with {path:?} = {v} panicked"),
                Ok(Ok(())) => loaded += 1,
                Ok(Err(_)) => refused += 1,
            }
        }
    }
    assert!(
        loaded > 0 && refused > 0,
        "{name}: {loaded} loaded, {refused} refused"
    );
}

#[test]
fn edited_model_files_load_or_fail_cleanly() {
    let dims = ModelDims {
        nodes: 3,
        state_dims: 4,
        action_dims: 2,
    };
    let err = |e: &dyn std::fmt::Display| e.to_string();
    for decoder in [DecoderKind::Mlp, DecoderKind::Rnn] {
        let config = NriConfig {
            encoder_hidden: 8,
            decoder_hidden: 8,
            decoder,
            ..NriConfig::default()
        };
        let nri_dims = NriDims {
            state_dims: 4,
            action_dims: 2,
            encoder_frames: 6,
        };
        mutate_and_load(
            &format!("nri-{decoder:?}"),
            |d| Nri::new(config.clone(), nri_dims).unwrap().save(d).unwrap(),
            |d| Nri::load(d).map(|_| ()).map_err(|e| err(&e)),
        );
    }
    let load = |d: &Path| Baseline::load(d).map(|_| ()).map_err(|e| err(&e));
    let mlp = MlpConfig {
        hidden: vec![8, 8],
        ..MlpConfig::default()
    };
    mutate_and_load(
        "mlp",
        |d| {
            MlpModel::new(&mlp, dims, Units::Original)
                .unwrap()
                .save(d)
                .unwrap()
        },
        load,
    );
    let lstm = LstmConfig {
        hidden: 8,
        ..LstmConfig::default()
    };
    mutate_and_load(
        "lstm",
        |d| {
            LstmModel::new(&lstm, dims, Units::Original)
                .unwrap()
                .save(d)
                .unwrap()
        },
        load,
    );
    mutate_and_load(
        "linear",
        |d| {
            LinearModel::new(&LinearConfig::default(), dims, Units::Original, 0)
                .unwrap()
                .save(d)
                .unwrap()
        },
        load,
    );
}

//! Measures fitting speed at the thesis' sizes on a simulated soft-hand set:
//! `cargo run --release -p smg-baselines --example speed [samples]`.

use std::time::Instant;

use smg_baselines::{
    FitOptions, LinearConfig, LinearModel, LstmConfig, LstmModel, MlpConfig, MlpModel,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let samples: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    let t = Instant::now();
    let run = smg_softhand::suite::HandRun {
        samples,
        ..Default::default()
    };
    let mut data = run.generate(&|_| {})?;
    data.fit_normalisation()?;
    let data = data.to_normalised()?;
    println!("data {} in {:.2?}", data.dims().describe(), t.elapsed());
    let opts = FitOptions::default();

    let lin = LinearModel::fit(&data, &data, &LinearConfig::default(), &opts)?;
    println!(
        "linear: {} params, {} rows, 10 ridges incl. validation roll-outs: {:.3} s",
        lin.report.num_params, lin.report.train_windows, lin.report.seconds
    );

    let mut mlp = MlpConfig::default();
    mlp.train.epochs = 2;
    let m = MlpModel::fit(&data, &data, &mlp, &opts)?;
    let batches = m.report.train_windows.div_ceil(mlp.train.batch_size);
    println!(
        "mlp: {} params, {} windows ({} batches of 32, 10-step roll-out), 2 epochs incl. validation: {:.3} s",
        m.report.num_params, m.report.train_windows, batches, m.report.seconds
    );

    for shards in [1, 2] {
        let mut lstm = LstmConfig::default();
        lstm.train.epochs = 1;
        lstm.train.shards = shards;
        let l = LstmModel::fit(&data, &data, &lstm, &opts)?;
        let batches = l.report.train_windows.div_ceil(lstm.train.batch_size);
        println!(
            "lstm: {} params, {} windows ({} batches of 32, 50 burn-in + 10 steps), {shards} shard(s), 1 epoch incl. validation: {:.3} s",
            l.report.num_params, l.report.train_windows, batches, l.report.seconds
        );
    }
    Ok(())
}

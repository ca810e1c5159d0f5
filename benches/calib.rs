//! Calibration: the relative-distance fit by Levenberg-Marquardt on the paper's full sweep
//! (three spheres x 625 poses, less the unreachable ones), and one Jacobian evaluation.
//!
//! `cargo bench --bench calib`

use criterion::{Criterion, criterion_group, criterion_main};
use selfcal::calib::fit::{FitOptions, Loss, Problem, fit};
use selfcal::calib::ideal_sweep;
use selfcal::config::Config;
use selfcal::model::{IIWA7_PAPER_TABLE6, MdhChain};

fn calibration(c: &mut Criterion) {
    let config = Config::paper_default().expect("the built-in configuration parses");
    let nominal = config.nominal_model();
    let truth = nominal.with_chain(MdhChain::new(IIWA7_PAPER_TABLE6));
    let set = ideal_sweep(&config, &truth, None).expect("the paper's sweep is reachable");
    println!("pose set: {} poses", set.poses.len());
    let mut group = c.benchmark_group("calib");
    group.sample_size(10);
    let squared = FitOptions {
        loss: Loss::Squared,
        ..FitOptions::default()
    };
    group.bench_function("levenberg_marquardt_all_poses", |b| {
        b.iter(|| fit(&nominal, &set, &squared).expect("the fit converges"))
    });
    group.bench_function("levenberg_marquardt_all_poses_huber", |b| {
        b.iter(|| fit(&nominal, &set, &FitOptions::default()).expect("the fit converges"))
    });
    let problem = Problem::new(&nominal, &set, &FitOptions::default().columns)
        .expect("the problem is well posed");
    let x = problem.start_point();
    group.bench_function("jacobian_all_poses", |b| b.iter(|| problem.jacobian(&x)));
    group.finish();
}

criterion_group!(benches, calibration);
criterion_main!(benches);

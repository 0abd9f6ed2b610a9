//! One IMU step plus one four-foot kinematics update, block-structured against the naive
//! dense algebra of the same filter, measured in the same run.

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use estimation::synthetic::{SyntheticConfig, SyntheticRun, generate};
use estimation::{EkfParams, InitialSigmas, LeggedEkf, NominalState};
use nalgebra::Vector3;

/// All four feet down (duty 1) so every update fuses four feet.
fn data() -> SyntheticRun {
    generate(&SyntheticConfig {
        duration_s: 5.0,
        duty: 1.0,
        speed_mps: 0.0,
        turn_rate: 0.0,
        ..SyntheticConfig::default()
    })
}

fn filter(run: &SyntheticRun, dense: bool) -> LeggedEkf {
    let t = &run.truth[0];
    let state = NominalState {
        position: t.imu_position,
        velocity: t.imu_velocity,
        orientation: t.imu_orientation,
        accel_bias: Vector3::zeros(),
        gyro_bias: Vector3::zeros(),
        footholds: [Vector3::zeros(); 4],
    };
    let params = EkfParams {
        body_from_imu: run.config.body_from_imu,
        slip_gate_chi2: f64::INFINITY,
        ..EkfParams::default()
    };
    let mut ekf = LeggedEkf::new(params, state, InitialSigmas::default(), 0.0);
    ekf.set_dense_reference(dense);
    ekf
}

/// This process's CPU time, ns (from the scheduler, so that a loaded machine does not
/// count other jobs' time slices).
fn cpu_ns() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// Runs steps cyclically over the log (a filter restarted each pass) and returns
/// (wall, CPU) µs per step.
fn per_step_us(run: &SyntheticRun, dense: bool, steps: usize) -> (f64, f64) {
    let mut ekf = filter(run, dense);
    let cpu0 = cpu_ns();
    let start = Instant::now();
    let n = run.imu.len() - 1;
    for s in 0..steps {
        let k = 1 + s % n;
        if k == 1 {
            ekf = filter(run, dense);
        }
        ekf.add_imu(black_box(&run.imu[k])).expect("imu");
        black_box(
            ekf.update_kinematics(black_box(&run.kinematics[k]))
                .expect("kin"),
        );
    }
    let wall = start.elapsed().as_secs_f64() * 1e6 / steps as f64;
    let cpu = match (cpu0, cpu_ns()) {
        (Some(a), Some(b)) => (b - a) * 1e-3 / steps as f64,
        _ => f64::NAN,
    };
    (wall, cpu)
}

fn bench(c: &mut Criterion) {
    let run = data();
    for (name, dense) in [
        ("ekf_step_block", false),
        ("ekf_step_dense_reference", true),
    ] {
        c.bench_function(name, |b| {
            let mut ekf = filter(&run, dense);
            let mut k = 0;
            b.iter(|| {
                k = 1 + k % (run.imu.len() - 1);
                if k == 1 {
                    ekf = filter(&run, dense);
                }
                ekf.add_imu(&run.imu[k]).expect("imu");
                black_box(ekf.update_kinematics(&run.kinematics[k]).expect("kin"));
            })
        });
    }
    let steps = 40_000;
    let (fast, fast_cpu) = per_step_us(&run, false, steps);
    let (dense, dense_cpu) = per_step_us(&run, true, steps / 4);
    println!(
        "EKF step (IMU + 4-foot kinematics): block {fast:.2} µs wall / {fast_cpu:.2} µs CPU, \
         dense reference {dense:.2} µs wall / {dense_cpu:.2} µs CPU, ratio {:.1}x (CPU {:.1}x), \
         {:.0} steps/s of CPU",
        dense / fast,
        dense_cpu / fast_cpu,
        1e6 / fast_cpu
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);

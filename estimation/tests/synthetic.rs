//! The EKF and the map alignment against the exact truth of seeded synthetic walks.

use estimation::synthetic::{SyntheticConfig, SyntheticRun, TruthSample, generate};
use estimation::{
    EkfParams, InitialSigmas, LeggedEkf, MapAlignment, MapAlignmentParams, MapPose, NominalState,
};
use nalgebra::{Isometry3, Matrix6, SVector, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const SEEDS: u64 = 30;

fn params(cfg: &SyntheticConfig) -> EkfParams {
    EkfParams {
        gravity: cfg.gravity,
        body_from_imu: cfg.body_from_imu,
        gyro_noise: cfg.gyro_noise,
        accel_noise: cfg.accel_noise,
        gyro_bias_walk: cfg.gyro_bias_walk,
        accel_bias_walk: cfg.accel_bias_walk,
        foothold_walk: 1e-4,
        kinematics_sigma: Vector3::repeat(cfg.kinematics_sigma),
        // The textbook filter: a pinned yaw gauge re-defines the frame the truth is
        // compared in (see `gauge_fixed_filter_matches_textbook_relative_motion`).
        fix_yaw_gauge: false,
        ..EkfParams::default()
    }
}

fn sigmas(cfg: &SyntheticConfig) -> InitialSigmas {
    InitialSigmas {
        accel_bias: cfg.accel_bias_sigma,
        gyro_bias: cfg.gyro_bias_sigma,
        ..InitialSigmas::default()
    }
}

fn n3(rng: &mut ChaCha8Rng, s: [f64; 3]) -> Vector3<f64> {
    Vector3::from_fn(|i, _| {
        s[i] * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
    })
}

/// A filter started from the truth perturbed by a draw from its own prior, so that the
/// initial error is consistent with the initial covariance (biases start at zero, and the
/// truth's biases are drawn from the same prior by the generator).
fn filter(run: &SyntheticRun, seed: u64) -> LeggedEkf {
    let cfg = &run.config;
    let sig = sigmas(cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let t0 = &run.truth[0];
    // The prior is over right-invariant errors: truth = Exp(θ)·estimate + δ.
    let inv =
        UnitQuaternion::from_scaled_axis(-n3(&mut rng, [sig.roll_pitch, sig.roll_pitch, sig.yaw]));
    let state = NominalState {
        position: inv * (t0.imu_position - n3(&mut rng, [sig.position; 3])),
        velocity: inv * (t0.imu_velocity - n3(&mut rng, [sig.velocity; 3])),
        orientation: inv * t0.imu_orientation,
        accel_bias: Vector3::zeros(),
        gyro_bias: Vector3::zeros(),
        footholds: [Vector3::zeros(); 4],
    };
    LeggedEkf::new(params(cfg), state, sig, 0.0)
}

fn pvt_error(ekf: &LeggedEkf, truth: &TruthSample) -> SVector<f64, 9> {
    let s = ekf.state();
    let mut e = SVector::<f64, 9>::zeros();
    e.fixed_rows_mut::<3>(0)
        .copy_from(&(truth.imu_position - s.position));
    e.fixed_rows_mut::<3>(3)
        .copy_from(&(truth.imu_velocity - s.velocity));
    e.fixed_rows_mut::<3>(6)
        .copy_from(&(truth.imu_orientation * s.orientation.inverse()).scaled_axis());
    e
}

/// Wilson–Hilferty chi-square quantile.
fn chi2_quantile(dof: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * dof);
    dof * (1.0 - a + z * a.sqrt()).powi(3)
}

/// NEES of (p, v, θ) and of each 3-D block, averaged over 30 seeds at 20 checkpoints of a
/// 10 s walk. Bounds: the two-sided 95 % band of the average of 30 chi-square samples,
/// `[χ²(0.025; 30·d)/30, χ²(0.975; 30·d)/30]`; the mean over checkpoints must lie inside
/// and at least 90 % of checkpoints too.
#[test]
fn nees_is_within_chi_square_bounds() {
    let checkpoints: Vec<usize> = (1..=20).map(|i| i * 200).collect();
    let mut sums = vec![[0.0; 4]; checkpoints.len()];
    for seed in 0..SEEDS {
        let run = generate(&SyntheticConfig {
            seed,
            ..SyntheticConfig::default()
        });
        let mut ekf = filter(&run, seed);
        let mut c = 0;
        for k in 0..run.imu.len() {
            ekf.add_imu(&run.imu[k]).expect("imu");
            ekf.update_kinematics(&run.kinematics[k])
                .expect("kinematics");
            if c < checkpoints.len() && k == checkpoints[c] {
                let e = pvt_error(&ekf, &run.truth[k]);
                let cov = ekf.standard_pvt_covariance();
                let inv = cov.try_inverse().expect("invertible");
                sums[c][0] += e.dot(&(inv * e));
                for b in 0..3 {
                    let eb = e.fixed_rows::<3>(3 * b).into_owned();
                    let cb = cov
                        .fixed_view::<3, 3>(3 * b, 3 * b)
                        .try_inverse()
                        .expect("block");
                    sums[c][1 + b] += eb.dot(&(cb * eb));
                }
                c += 1;
            }
        }
    }
    let n = SEEDS as f64;
    for (b, (name, dof)) in [
        ("p,v,θ", 9.0),
        ("position", 3.0),
        ("velocity", 3.0),
        ("orientation", 3.0),
    ]
    .iter()
    .enumerate()
    {
        let lo = chi2_quantile(n * dof, -1.959964) / n;
        let hi = chi2_quantile(n * dof, 1.959964) / n;
        let avg: Vec<f64> = sums.iter().map(|s| s[b] / n).collect();
        let mean = avg.iter().sum::<f64>() / avg.len() as f64;
        let inside = avg.iter().filter(|&&a| a >= lo && a <= hi).count();
        println!(
            "{name}: ANEES mean {mean:.2} (dof {dof}), band [{lo:.2}, {hi:.2}], {inside}/{} checkpoints inside; {avg:.2?}",
            avg.len()
        );
        assert!(
            mean >= lo && mean <= hi,
            "{name}: mean ANEES {mean:.2} outside [{lo:.2}, {hi:.2}]"
        );
        assert!(
            inside * 10 >= avg.len() * 9,
            "{name}: only {inside} checkpoints inside"
        );
    }
}

/// Map poses from the truth through a fixed odom→map offset unknown to the filter, 5 Hz.
struct MapSource {
    offset: Isometry3<f64>,
    rng: ChaCha8Rng,
    sigma_p: f64,
    sigma_r: f64,
}

impl MapSource {
    fn pose(&mut self, truth: &TruthSample) -> MapPose {
        let dp = n3(&mut self.rng, [self.sigma_p; 3]);
        let dr = n3(&mut self.rng, [self.sigma_r; 3]);
        let exact = self.offset * truth.odom_from_body;
        let map_from_body = Isometry3::from_parts(
            Translation3::from(exact.translation.vector + dp),
            UnitQuaternion::from_scaled_axis(dr) * exact.rotation,
        );
        let d = [
            self.sigma_p.powi(2),
            self.sigma_p.powi(2),
            self.sigma_p.powi(2),
            self.sigma_r.powi(2),
            self.sigma_r.powi(2),
            self.sigma_r.powi(2),
        ];
        MapPose {
            time_s: truth.time_s,
            map_from_body,
            covariance: Matrix6::from_diagonal(&d.into()),
        }
    }
}

fn offset(x: f64, y: f64, z: f64, yaw_deg: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
    )
}

fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().2
}

struct Errors {
    odom_pos: Vec<f64>,
    odom_yaw: Vec<f64>,
    map_pos: Vec<f64>,
    max_control_step: f64,
    rejected: usize,
}

/// Runs the filter and, when `source` is given, the map alignment at 5 Hz; `switch`
/// replaces the source's offset at that step. Errors per second of walk.
fn run_with_map(
    run: &SyntheticRun,
    mut source: Option<MapSource>,
    switch: Option<(usize, Isometry3<f64>)>,
) -> Errors {
    let mut ekf = filter(run, run.config.seed);
    let mut align = MapAlignment::new(MapAlignmentParams::default());
    let mut out = Errors {
        odom_pos: vec![],
        odom_yaw: vec![],
        map_pos: vec![],
        max_control_step: 0.0,
        rejected: 0,
    };
    let mut last = ekf.odom_from_body().translation.vector;
    for k in 0..run.imu.len() {
        ekf.add_imu(&run.imu[k]).expect("imu");
        ekf.update_kinematics(&run.kinematics[k])
            .expect("kinematics");
        let now = ekf.odom_from_body();
        if k > 0 {
            out.max_control_step = out
                .max_control_step
                .max((now.translation.vector - last).norm());
        }
        last = now.translation.vector;
        if let (Some((at, new)), Some(src)) = (switch, source.as_mut())
            && k == at
        {
            src.offset = new;
        }
        let truth = &run.truth[k];
        if let Some(src) = source.as_mut()
            && k % 80 == 0
        {
            let m = src.pose(truth);
            align.update(&m, &ekf.odom_pose()).expect("map pose");
        }
        if k % 400 == 0 && k > 0 {
            out.odom_pos
                .push((truth.odom_from_body.translation.vector - now.translation.vector).norm());
            let dyaw = yaw_of(&(truth.odom_from_body.rotation * now.rotation.inverse()));
            out.odom_yaw.push(dyaw.abs().to_degrees());
            if let (Some(src), Some((pose, _))) =
                (source.as_ref(), align.map_from_body(&ekf.odom_pose()))
            {
                let exact = src.offset * truth.odom_from_body;
                out.map_pos
                    .push((exact.translation.vector - pose.translation.vector).norm());
            }
        }
    }
    out.rejected = align.stats().rejected;
    out
}

fn long_walk(seed: u64) -> SyntheticRun {
    generate(&SyntheticConfig {
        seed,
        duration_s: 60.0,
        ..SyntheticConfig::default()
    })
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Without map poses the odometry drifts (error at 60 s well above that at 10 s, averaged
/// over seeds); with them the map-frame error stays small and does not grow.
#[test]
fn drift_grows_without_map_poses_and_stays_bounded_with_them() {
    let (mut early, mut late, mut yaw_early, mut yaw_late, mut map_late, mut map_max) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0f64);
    let seeds = 6;
    for seed in 0..seeds {
        let run = long_walk(100 + seed);
        let odo = run_with_map(&run, None, None);
        early += odo.odom_pos[9];
        late += odo.odom_pos[59];
        yaw_early += odo.odom_yaw[9];
        yaw_late += odo.odom_yaw[59];
        let src = MapSource {
            offset: offset(3.0, -2.0, 0.5, 40.0),
            rng: ChaCha8Rng::seed_from_u64(seed),
            sigma_p: 0.02,
            sigma_r: 0.005,
        };
        let map = run_with_map(&run, Some(src), None);
        map_late += mean(&map.map_pos[40..]);
        map_max = map_max.max(map.map_pos[5..].iter().cloned().fold(0.0, f64::max));
    }
    let s = seeds as f64;
    let (early, late, yaw_early, yaw_late, map_late) = (
        early / s,
        late / s,
        yaw_early / s,
        yaw_late / s,
        map_late / s,
    );
    println!(
        "odometry position error: {early:.3} m at 10 s, {late:.3} m at 60 s; yaw {yaw_early:.3}° → {yaw_late:.3}°"
    );
    println!(
        "map-frame position error over 40-60 s: mean {map_late:.3} m; max after 5 s {map_max:.3} m"
    );
    assert!(
        late > 2.0 * early,
        "position drift does not grow: {early} → {late}"
    );
    assert!(
        yaw_late > 2.0 * yaw_early,
        "yaw drift does not grow: {yaw_early} → {yaw_late}"
    );
    assert!(
        map_late < 0.03 && map_max < 0.08,
        "map-frame error {map_late} / {map_max}"
    );
    assert!(map_late < late / 3.0);
}

/// The map jumps by 1 m and 10° at once: the control-frame pose stays continuous, the
/// map-frame estimate converges to the new transform.
#[test]
fn map_jump_leaves_control_pose_continuous() {
    let run = generate(&SyntheticConfig {
        seed: 7,
        duration_s: 20.0,
        ..SyntheticConfig::default()
    });
    let before = offset(1.0, 2.0, 0.0, -30.0);
    let after = offset(1.0, 0.0, 0.0, 10.0) * before;
    let src = MapSource {
        offset: before,
        rng: ChaCha8Rng::seed_from_u64(3),
        sigma_p: 0.02,
        sigma_r: 0.005,
    };
    let out = run_with_map(&run, Some(src), Some((4000, after)));
    let max_free_step = {
        let free = run_with_map(&run, None, None);
        free.max_control_step
    };
    println!(
        "max control step {:.4} m (no map: {max_free_step:.4} m); map-frame error per second {:.3?}",
        out.max_control_step, out.map_pos
    );
    assert!(
        out.max_control_step < 0.01,
        "control-frame jump {}",
        out.max_control_step
    );
    assert!(
        (out.max_control_step - max_free_step).abs() < 1e-12,
        "map poses moved the control pose"
    );
    assert!(out.map_pos[8] < 0.05, "converged before the jump");
    assert!(
        out.map_pos[9..].iter().any(|&e| e > 0.5) || out.rejected > 0,
        "the jump was seen"
    );
    assert!(
        out.map_pos[13..].iter().all(|&e| e < 0.05),
        "converged after the jump: {:?}",
        &out.map_pos[13..]
    );
}

/// Single outliers are gated out and do not disturb the map-frame estimate.
#[test]
fn outlier_map_poses_are_rejected() {
    let run = generate(&SyntheticConfig {
        seed: 11,
        duration_s: 20.0,
        ..SyntheticConfig::default()
    });
    let mut ekf = filter(&run, 11);
    let mut align = MapAlignment::new(MapAlignmentParams::default());
    let mut src = MapSource {
        offset: offset(-1.0, 0.5, 0.2, 75.0),
        rng: ChaCha8Rng::seed_from_u64(5),
        sigma_p: 0.02,
        sigma_r: 0.005,
    };
    let mut worst: f64 = 0.0;
    for k in 0..run.imu.len() {
        ekf.add_imu(&run.imu[k]).expect("imu");
        ekf.update_kinematics(&run.kinematics[k])
            .expect("kinematics");
        if k % 80 == 0 {
            let mut m = src.pose(&run.truth[k]);
            if k % 800 == 400 {
                m.map_from_body.translation.vector += Vector3::new(0.6, -0.4, 0.0);
            }
            align.update(&m, &ekf.odom_pose()).expect("map pose");
        }
        if k > 800 && k % 80 == 1 {
            let (pose, _) = align.map_from_body(&ekf.odom_pose()).expect("initialised");
            let exact = src.offset * run.truth[k].odom_from_body;
            worst = worst.max((exact.translation.vector - pose.translation.vector).norm());
        }
    }
    let stats = align.stats();
    println!("{stats:?}, worst map-frame error {worst:.3} m");
    assert!(
        stats.rejected >= 9 && stats.relocalizations == 0,
        "{stats:?}"
    );
    assert!(worst < 0.08, "worst {worst}");
}

/// The block-structured covariance algebra equals the naive dense one.
#[test]
fn block_propagation_matches_dense_reference() {
    let run = generate(&SyntheticConfig {
        seed: 2,
        duration_s: 2.0,
        ..SyntheticConfig::default()
    });
    let mut fast = filter(&run, 2);
    let mut dense = filter(&run, 2);
    dense.set_dense_reference(true);
    for k in 0..run.imu.len() {
        for f in [&mut fast, &mut dense] {
            f.add_imu(&run.imu[k]).expect("imu");
            f.update_kinematics(&run.kinematics[k]).expect("kinematics");
        }
    }
    let dc = (fast.covariance() - dense.covariance()).abs().max();
    let dp = (fast.state().position - dense.state().position).norm();
    println!("max covariance difference {dc:.2e}, position difference {dp:.2e}");
    assert!(dc < 1e-9 && dp < 1e-9);
}

/// The body velocity (transferred from the IMU through the lever arm) matches the truth.
#[test]
fn body_velocity_matches_truth() {
    let run = generate(&SyntheticConfig {
        seed: 4,
        duration_s: 5.0,
        ..SyntheticConfig::default()
    });
    let mut ekf = filter(&run, 4);
    let dt = 1.0 / run.config.rate_hz;
    let mut worst: f64 = 0.0;
    for k in 0..run.imu.len() - 1 {
        ekf.add_imu(&run.imu[k]).expect("imu");
        ekf.update_kinematics(&run.kinematics[k])
            .expect("kinematics");
        if k > 400 {
            let (a, b) = (
                &run.truth[k - 1].odom_from_body,
                &run.truth[k + 1].odom_from_body,
            );
            let truth = (b.translation.vector - a.translation.vector) / (2.0 * dt);
            worst = worst.max((ekf.body_velocity() - truth).norm());
        }
    }
    println!("worst body velocity error {worst:.4} m/s");
    assert!(worst < 0.06, "{worst}");
}

/// Observability as [17] states it: the filter's yaw and position variances keep growing,
/// roll and pitch settle.
#[test]
fn yaw_and_position_drift_roll_and_pitch_are_observable() {
    let run = long_walk(42);
    let mut ekf = filter(&run, 42);
    let mut at = Vec::new();
    for k in 0..run.imu.len() {
        ekf.add_imu(&run.imu[k]).expect("imu");
        ekf.update_kinematics(&run.kinematics[k])
            .expect("kinematics");
        if k == 4000 || k == 24000 {
            at.push(ekf.body_pose_covariance());
        }
    }
    let sd = |m: &Matrix6<f64>, i: usize| m[(i, i)].sqrt();
    println!(
        "σ at 10 s → 60 s: x {:.4} → {:.4} m, yaw {:.3} → {:.3}°, roll {:.3} → {:.3}°, pitch {:.3} → {:.3}°",
        sd(&at[0], 0),
        sd(&at[1], 0),
        sd(&at[0], 5).to_degrees(),
        sd(&at[1], 5).to_degrees(),
        sd(&at[0], 3).to_degrees(),
        sd(&at[1], 3).to_degrees(),
        sd(&at[0], 4).to_degrees(),
        sd(&at[1], 4).to_degrees()
    );
    assert!(sd(&at[1], 0) > 1.5 * sd(&at[0], 0) && sd(&at[1], 5) > 1.5 * sd(&at[0], 5));
    for i in [3, 4] {
        assert!(sd(&at[1], i) < 1.2 * sd(&at[0], i) && sd(&at[1], i).to_degrees() < 0.3);
    }
}

//! The EKF on a real quadruped climbing stairs (gtsam's staircase log), against gtsam's own
//! legged estimators run on the same files in the same test.

use std::path::PathBuf;
use std::process::Command;

use estimation::replay::{ReplayConfig, read_contacts, read_imu, replay_with_trace};

fn data_dir() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/legged"
    ))
}

fn gtsam_peer() -> serde_json::Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/peers/gtsam_legged.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(data_dir())
        .output()
        .expect("python3 on PATH");
    assert!(
        out.status.success(),
        "gtsam peer failed (install it with `pip install gtsam`): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("peer prints JSON")
}

fn vec3(v: &serde_json::Value) -> [f64; 3] {
    let a = v.as_array().expect("array");
    [0, 1, 2].map(|i| a[i].as_f64().expect("number"))
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f64; 3]) -> f64 {
    a.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// gtsam's estimators hold their state until the first four-foot contact; displacements
/// from that instant compare the same motion. Tolerance: 0.5 m against *each* estimator.
#[test]
fn staircase_agrees_with_gtsam_legged_estimators() {
    let imu = read_imu(&data_dir().join("staircase_imu.csv")).expect("IMU file");
    let contacts =
        read_contacts(&data_dir().join("staircase_contacts.csv")).expect("contacts file");
    let (summary, trace) =
        replay_with_trace(&ReplayConfig::default(), &imu, &contacts).expect("replay");
    let peer = gtsam_peer();
    let init_time = peer["init_time_s"].as_f64().expect("init time");
    let ours_init = trace
        .iter()
        .find(|(t, _)| *t >= init_time)
        .expect("trace covers init")
        .1;
    let ours = sub(summary.final_position_m, ours_init);
    let estimators = peer["estimators"].as_object().expect("estimators");
    assert_eq!(estimators.len(), 3, "three gtsam estimators");
    for (name, est) in estimators {
        let theirs = sub(
            vec3(&est["final_body_position_m"]),
            vec3(&est["init_body_position_m"]),
        );
        let gap = norm(sub(ours, theirs));
        println!("{name}: ours {ours:.3?} theirs {theirs:.3?} gap {gap:.3} m");
        assert!(gap < 0.5, "{name}: displacement gap {gap:.3} m");
    }
    // Upright: the stairs pitch the body by about 35°; a diverged filter tumbles.
    assert!(summary.max_tilt_deg < 45.0, "tilt {}", summary.max_tilt_deg);
    assert!(summary.final_rpy_deg[0].abs() < 10.0 && summary.final_rpy_deg[1].abs() < 10.0);
    // Bounded: the path is at least the net displacement and not wildly longer.
    let net = norm(sub(summary.final_position_m, summary.initial_position_m));
    assert!(
        net > 10.0 && summary.path_length_m >= net && summary.path_length_m < 2.0 * net,
        "net {net:.2} m, path {:.2} m",
        summary.path_length_m
    );
    println!("{}", serde_json::to_string(&summary).expect("json"));
}

/// Errors name the file and the line.
#[test]
fn bad_rows_are_reported_with_file_and_line() {
    let dir = std::env::temp_dir().join(format!("estimation-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("staircase_imu.csv");
    std::fs::write(&path, "sample_index,timestamp_s,omega_x,omega_y,omega_z,acc_x,acc_y,acc_z\n0,0.0,0,0,0,0,0,9.81\n1,0.01,0,zero,0,0,0,9.81\n")
        .expect("write");
    let err = read_imu(&path).expect_err("bad number").to_string();
    assert!(
        err.contains("staircase_imu.csv:3") && err.contains("omega_y"),
        "{err}"
    );
    let missing = estimation::replay_dir(&dir.join("nowhere"))
        .expect_err("missing")
        .to_string();
    assert!(missing.contains("staircase_imu.csv"), "{missing}");
    std::fs::remove_dir_all(&dir).ok();
}

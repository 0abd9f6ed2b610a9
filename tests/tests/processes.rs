//! The programs as a user runs them: separate processes over real sockets.

use std::path::PathBuf;
use std::process::Command;

use tandem::{MissionOptions, run_as_processes};
use walker_agent::{MissionReport, Mode};

/// The directory holding the workspace's binaries (beside this test's `deps/`).
fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target profile directory")
        .to_path_buf();
    for bin in ["map-server", "drone-agent", "walker-agent", "mission"] {
        assert!(
            dir.join(bin).exists(),
            "{} missing: run `cargo build --release --workspace` first",
            dir.join(bin).display()
        );
    }
    dir
}

#[test]
fn scaffold_as_three_processes_over_tcp() {
    let out = tempfile::tempdir().expect("temp dir");
    let opts = MissionOptions {
        seed: 3,
        mode: Mode::Concurrent,
        out: Some(out.path().to_path_buf()),
        ..Default::default()
    };
    let status = run_as_processes(&opts, &bin_dir()).expect("team runs");
    let report: MissionReport = serde_json::from_slice(
        &std::fs::read(out.path().join("report.json")).expect("report written"),
    )
    .expect("report parses");
    assert!(status.success(), "walker-agent exited {status}: {report:?}");
    assert!(report.success);
    for picture in [
        "elevation.png",
        "traversability.png",
        "drone_trajectory.png",
    ] {
        assert!(out.path().join(picture).exists(), "{picture} missing");
    }
}

#[test]
fn a_malformed_scenario_exits_2_naming_the_field() {
    let dir = tempfile::tempdir().expect("temp dir");
    let bundled = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/scaffold.toml");
    let text = std::fs::read_to_string(bundled)
        .expect("bundled scaffold")
        .replacen("map_resolution_m = 0.04", "map_resolution_m = -0.04", 1);
    let path = dir.path().join("broken.toml");
    std::fs::write(&path, text).expect("write scenario");
    let output = Command::new(bin_dir().join("mission"))
        .args([
            "--scenario",
            path.to_str().expect("utf-8 path"),
            "--out",
            dir.path().to_str().expect("utf-8 path"),
        ])
        .output()
        .expect("mission runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("broken.toml") && stderr.contains("map_resolution_m"),
        "{stderr}"
    );
}

#[test]
fn bad_arguments_exit_2() {
    let output = Command::new(bin_dir().join("mission"))
        .args(["--mode", "sideways"])
        .output()
        .expect("mission runs");
    assert_eq!(output.status.code(), Some(2));
}

//! A docker compose team (map-server, drone and walker containers on one network) with
//! faults injected from the host through `docker/faults.sh`, run from another directory
//! than the project's: random loss on both robots, then the walker cut off the network.
//! The mission must succeed. Skipped, saying why, where Docker cannot run it.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use tandem::Program;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// Why Docker cannot run the team here, if it cannot.
fn docker_unavailable() -> Option<String> {
    let info = Command::new("docker")
        .args(["info", "--format", "{{.ServerVersion}}"])
        .output();
    match info {
        Err(e) => return Some(format!("no docker client ({e})")),
        Ok(out) if !out.status.success() => {
            return Some(format!(
                "the docker daemon does not answer: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        Ok(_) => {}
    }
    let compose_v2 = Command::new("docker")
        .args(["compose", "version"])
        .output()
        .is_ok_and(|o| o.status.success());
    let compose_v1 = Command::new("docker-compose")
        .arg("version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !compose_v1 && !compose_v2 {
        return Some("neither docker-compose nor the compose plugin is installed".into());
    }
    let root = Command::new("id").arg("-u").output().ok();
    if root.is_none_or(|o| String::from_utf8_lossy(&o.stdout).trim() != "0") {
        return Some("faults are injected with nsenter, which needs root".into());
    }
    None
}

/// Runs `docker/faults.sh` from `/`, as a user would from anywhere.
fn fault(project: &str, args: &[&str]) {
    let status = Command::new("bash")
        .arg(repo_root().join("docker/faults.sh"))
        .arg(project)
        .args(args)
        .current_dir("/")
        .status()
        .expect("faults.sh runs");
    assert!(status.success(), "faults.sh {args:?} failed: {status}");
}

/// The id of `service`'s running container in `project`, once there is one.
fn container(project: &str, service: &str) -> Option<String> {
    let out = Command::new("docker")
        .args([
            "ps",
            "-q",
            "--filter",
            &format!("label=com.docker.compose.project={project}"),
            "--filter",
            &format!("label=com.docker.compose.service={service}"),
        ])
        .output()
        .ok()?;
    let id = String::from_utf8_lossy(&out.stdout).trim().to_owned();
    (!id.is_empty()).then_some(id)
}

fn container_log_has(id: &str, needle: &str) -> bool {
    Command::new("docker")
        .args(["logs", id])
        .output()
        .is_ok_and(|o| {
            String::from_utf8_lossy(&o.stdout).contains(needle)
                || String::from_utf8_lossy(&o.stderr).contains(needle)
        })
}

#[test]
fn a_compose_team_rides_out_loss_and_a_partition_injected_by_faults_sh() {
    if let Some(why) = docker_unavailable() {
        eprintln!("skipped: {why}");
        return;
    }
    let root = repo_root();
    let built = Command::new("bash")
        .arg(root.join("docker/build-image.sh"))
        .status()
        .expect("build-image.sh runs");
    assert!(built.success(), "docker/build-image.sh failed");
    let out = tempfile::tempdir().expect("temp dir");
    let project = format!("tandem-test-{}", std::process::id());
    let mut team = Program::spawn(
        "team",
        Command::new("bash")
            .arg(root.join("docker/run-team.sh"))
            .arg(out.path())
            .env("TANDEM_PROJECT", &project)
            .env("TANDEM_RATE", "2")
            .env("TANDEM_SEED", "2")
            .current_dir("/tmp"),
    )
    .expect("run-team.sh starts");
    let deadline = Instant::now() + Duration::from_secs(180);
    let walker = loop {
        if let Some(id) = container(&project, "walker")
            && container_log_has(&id, "walker_started")
        {
            break id;
        }
        assert!(Instant::now() < deadline, "the walker never started");
        std::thread::sleep(Duration::from_millis(500));
    };
    eprintln!("walker container {walker} walking: injecting faults");
    fault(&project, &["drop", "walker", "20"]);
    fault(&project, &["drop", "drone", "20"]);
    std::thread::sleep(Duration::from_secs(10));
    fault(&project, &["heal", "drone"]);
    fault(&project, &["heal", "walker"]);
    // Blocks for the partition's length, then reconnects the walker.
    fault(&project, &["partition", "walker", "15"]);
    let status = team
        .wait_timeout(Duration::from_secs(400))
        .expect("the team ends");
    let report: walker_agent::MissionReport = serde_json::from_slice(
        &std::fs::read(out.path().join("report.json")).expect("the walker wrote its report"),
    )
    .expect("report.json parses");
    eprintln!(
        "FIGURES docker: success {} sim {:.1} s wall {:.1} s path {:.2} m batches {} fetched {}",
        report.success,
        report.sim_time_s,
        report.wall_time_s,
        report.walker.path_length_m,
        report.walker.batches_received,
        report.walker.batches_fetched
    );
    assert!(status.success() && report.success, "{status}: {report:?}");
}

//! The fault matrix ([`tandem::matrix`]): one test per row, each a scaffold mission across
//! network namespaces with the row's fault, asserting that the mission succeeded, every
//! input each robot sent is in the server's database exactly once, nothing was given up
//! and the team caught up after the fault. Needs root; run with `--no-capture` to see the
//! figures. `cargo run --release --bin faults` prints them all as a table.

use tandem::matrix::{MatrixConfig, Row, RowResult, run_row, table};

fn config() -> MatrixConfig {
    let exe = std::env::current_exe().expect("test executable path");
    MatrixConfig {
        bins: tandem::matrix::bin_dir_of(&exe).unwrap_or_else(|e| panic!("{e:#}")),
        seed: 2,
        rate: 2.0,
    }
}

fn run(row: Row) -> RowResult {
    let result = run_row(row, &config()).unwrap_or_else(|e| panic!("{e:#}"));
    eprintln!("FIGURES\n{}", table(std::slice::from_ref(&result)));
    eprintln!("{}", serde_json::to_string(&result).unwrap_or_default());
    assert!(
        result.passed(),
        "row {} failed: {}",
        result.row,
        serde_json::to_string_pretty(&result).unwrap_or_default()
    );
    result
}

/// Neither robot's loop ever waited on the network: handing data to the link (encoding
/// and the outbox's commit, 12–38 ms measured, the longer on a loaded machine) stayed
/// under one camera frame period, where a wait on the link would last as long as the
/// fault (the loops lag only by their own work and the machine's load, which the
/// figures report).
fn assert_loops_never_waited(result: &RowResult) {
    assert!(
        result.max_network_wait_s < 0.2,
        "{}: a loop spent {:.3} s in a network hand-off",
        result.row,
        result.max_network_wait_s
    );
    // Every frame of the flight was taken (and sent or thinned), none skipped behind
    // the link.
    assert!(
        result.drone_frames + 1 >= result.drone_frames_of_flight,
        "{}: the drone took {} of its flight's {} frames",
        result.row,
        result.drone_frames,
        result.drone_frames_of_flight
    );
}

/// A fault that ends (heal, restart) is followed by a catch-up the robots report.
fn assert_caught_up(result: &RowResult) {
    assert!(
        result.heal_to_caught_up_s.is_some(),
        "{}: no catch-up logged after the fault ended",
        result.row
    );
}

#[test]
fn loss_30_percent_both_ways_on_every_robot_link() {
    let result = run(Row::Loss30);
    assert!(result.packets_dropped > 0, "the rules dropped nothing");
}

#[test]
fn walker_link_at_50_percent_loss_for_30_s_mid_walk() {
    let result = run(Row::WalkerLoss50For30s);
    assert!(result.packets_dropped > 0, "the rule dropped nothing");
}

#[test]
fn drone_partitioned_for_60_s_during_its_flight() {
    let result = run(Row::DronePartition60s);
    assert_caught_up(&result);
    assert_loops_never_waited(&result);
}

#[test]
fn walker_partitioned_for_60_s_mid_walk() {
    let result = run(Row::WalkerPartition60s);
    assert_caught_up(&result);
    assert_loops_never_waited(&result);
}

#[test]
fn drone_link_at_1_mbit_without_pacing() {
    let result = run(Row::Drone1Mbit);
    // The flight kept its frame rate; the window kept resends from flooding the link.
    assert_loops_never_waited(&result);
    // No flood: what went on the wire stays near what there was to send (a flood put
    // 327 MB on the wire for 17.6 MB of data; timeouts from the round trip alone, blind to
    // the bytes ahead of a message, put 21.2 MB for 14.1 MB; 14.8 MB with 6 resends now).
    assert!(result.drone_payload_bytes > 0);
    assert!(
        result.drone_bytes as f64 <= 1.5 * result.drone_payload_bytes as f64,
        "{} bytes on the wire ({} resends) for {} bytes of messages",
        result.drone_bytes,
        result.drone_resends,
        result.drone_payload_bytes
    );
}

#[test]
fn map_server_killed_three_times() {
    let result = run(Row::ServerKilled3x);
    assert_caught_up(&result);
}

#[test]
fn drone_killed_and_restarted_mid_flight() {
    let result = run(Row::DroneRestart);
    assert_caught_up(&result);
}

#[test]
fn walker_killed_and_restarted_mid_walk() {
    run(Row::WalkerRestart);
}

#[test]
fn walker_link_with_200_ms_added_latency() {
    run(Row::WalkerLatency200ms);
}

/// A thin map never makes the walker unsafe: with the drone's link at 256 kbit/s the map
/// arrives far slower than the walker walks, and over five seeds the walker never falls
/// or collides (it may arrive late, or not in time). The seeds run side by side, each in
/// a lab of its own, which also loads the machine: the verdict must not care.
#[test]
fn a_drone_link_at_256_kbit_never_makes_the_walker_fall() {
    let base = config();
    let runs: Vec<_> = (1..=5u64)
        .map(|seed| {
            let config = MatrixConfig {
                seed,
                ..base.clone()
            };
            std::thread::spawn(move || run_row(Row::Drone256kbit, &config))
        })
        .collect();
    let results: Vec<RowResult> = runs
        .into_iter()
        .map(|r| r.join().expect("run").unwrap_or_else(|e| panic!("{e:#}")))
        .collect();
    eprintln!("FIGURES\n{}", table(&results));
    for (seed, r) in (1..).zip(&results) {
        eprintln!(
            "seed {seed}: outcome {} falls {} collisions {} path {:.2} m, drone thinned {} of {} frames",
            r.outcome,
            r.falls,
            r.collisions,
            r.path_length_m,
            r.drone_frames_thinned,
            r.drone_frames
        );
        assert_eq!((r.falls, r.collisions), (0, 0), "seed {seed}: {r:?}");
        // The drone is stopped once the walker is done: what it had not delivered is
        // still in its outbox, and nothing is in the database twice.
        assert!(r.nothing_lost() && r.given_up == 0, "seed {seed}: {r:?}");
    }
}

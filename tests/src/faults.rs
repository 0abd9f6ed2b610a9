//! Fault injection from inside the team: a misbehaving peer that publishes garbage.

use std::time::Duration;

use protocol::{RobotId, StreamKind, TeamId, keys};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::sync::watch;
use zenoh::Session;

/// Every key a Tandem program of team `team` listens on.
pub fn team_keys(team: &TeamId) -> Vec<String> {
    let robots = ["drone1", "walker1"]
        .into_iter()
        .filter_map(|r| RobotId::new(r).ok());
    let mut all = Vec::new();
    for robot in &robots.collect::<Vec<_>>() {
        for stream in [
            StreamKind::Depth,
            StreamKind::TerrainPatch,
            StreamKind::Telemetry,
        ] {
            all.push(keys::robot_stream(team, robot, stream));
            all.push(keys::ack(team, robot, stream));
        }
    }
    all.push(keys::server_stream(team, StreamKind::MapBatch));
    all.push(keys::server_stream(team, StreamKind::BatchAnnounce));
    all
}

/// Publishes random bytes (random lengths, sometimes a valid-looking header) on every
/// team key every 20 ms until `shutdown`.
pub async fn spray_garbage(
    session: Session,
    team: TeamId,
    seed: u64,
    mut shutdown: watch::Receiver<bool>,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6a7b);
    let keys = team_keys(&team);
    loop {
        for key in &keys {
            let len = rng.random_range(0..2048);
            let mut bytes: Vec<u8> = (0..len).map(|_| rng.random()).collect();
            if rng.random_bool(0.5) && bytes.len() >= protocol::HEADER_LEN {
                bytes[..protocol::MAGIC.len()].copy_from_slice(&protocol::MAGIC);
            }
            if let Err(e) = session.put(key.as_str(), bytes).await {
                tracing::debug!("garbage put failed: {e}");
            }
        }
        tokio::select! {
            _ = shutdown.changed() => return,
            _ = tokio::time::sleep(Duration::from_millis(20)) => {}
        }
    }
}

//! The Tandem key-expression space, documented in one place.
//!
//! Every key starts with `tandem/<team>`; robot ids are part of every robot key, so
//! several drones and walkers share a team without colliding. Ids are checked
//! ([`RobotId::new`]) to hold no `/`, `*`, `$` or uppercase, and never equal the fixed
//! segments `server` and `ack`.
//!
//! | key expression | payload | direction, QoS |
//! |---|---|---|
//! | `tandem/<team>/<drone>/depth` | [`crate::Chunk`]s of a [`crate::DepthBatch`] | drone → server, reliable stream |
//! | `tandem/<team>/<walker>/terrain_patch` | [`crate::Chunk`]s of a [`crate::TerrainPatch`] | walker → server, reliable stream |
//! | `tandem/<team>/<robot>/<stream>/ack` | [`crate::Ack`] | receiver → sender of `<stream>` |
//! | `tandem/<team>/<robot>/telemetry` | [`crate::WalkerTelemetry`] | robot → anyone, droppable, express |
//! | `tandem/<team>/server/map_batch` | [`crate::Chunk`]s of a [`crate::MapBatch`] | server → walkers, blocking, low priority |
//! | `tandem/<team>/server/batch_announce` | [`crate::BatchAnnounce`] | server → walkers, small, express, repeated |
//! | `tandem/<team>/server/batches/<id>` | query; replies are [`crate::Chunk`]s of a [`crate::MapBatch`] | walker → server (queryable on `batches/*`) |
//! | `tandem/<team>/server/batches/latest` | query for the newest batch | walker → server |
//! | `tandem/<team>/server/batches/snapshot` | query for the whole served map as one batch (no base, the newest id) | walker → server |
//!
//! Subscribers for "every robot of a team" use `*` in the robot segment
//! ([`robot_stream_all`]); [`parse_robot_stream`] recovers team, robot and stream from
//! the key of a received sample.

use crate::ids::{BatchId, RobotId, StreamKind, TeamId};

/// First segment of every Tandem key.
pub const ROOT: &str = "tandem";
/// Robot-position segment used by the map-server's own streams.
pub const SERVER: &str = "server";
/// Last segment of an acknowledgement key.
pub const ACK: &str = "ack";
/// Segment under which the server answers batch queries.
pub const BATCHES: &str = "batches";
/// Query suffix asking for the newest batch.
pub const LATEST: &str = "latest";
/// Query suffix asking for the whole served map as one batch.
pub const SNAPSHOT: &str = "snapshot";

/// `tandem/<team>/<robot>/<stream>`: a robot's data stream.
pub fn robot_stream(team: &TeamId, robot: &RobotId, stream: StreamKind) -> String {
    format!("{ROOT}/{team}/{robot}/{stream}")
}

/// `tandem/<team>/*/<stream>`: the same stream from every robot of the team.
pub fn robot_stream_all(team: &TeamId, stream: StreamKind) -> String {
    format!("{ROOT}/{team}/*/{stream}")
}

/// `tandem/<team>/<robot>/<stream>/ack`: where the receiver acknowledges `<stream>`.
pub fn ack(team: &TeamId, robot: &RobotId, stream: StreamKind) -> String {
    format!("{ROOT}/{team}/{robot}/{stream}/{ACK}")
}

/// `tandem/<team>/server/<stream>`: a stream published by the map-server.
pub fn server_stream(team: &TeamId, stream: StreamKind) -> String {
    format!("{ROOT}/{team}/{SERVER}/{stream}")
}

/// `tandem/<team>/server/batches/*`: the key the batch queryable is declared on.
pub fn batches_queryable(team: &TeamId) -> String {
    format!("{ROOT}/{team}/{SERVER}/{BATCHES}/*")
}

/// What a batch query asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchQuery {
    Id(BatchId),
    Latest,
    Snapshot,
}

/// `tandem/<team>/server/batches/<id>`, `.../batches/latest` or `.../batches/snapshot`.
pub fn batch_query(team: &TeamId, query: BatchQuery) -> String {
    match query {
        BatchQuery::Id(id) => format!("{ROOT}/{team}/{SERVER}/{BATCHES}/{}", id.0),
        BatchQuery::Latest => format!("{ROOT}/{team}/{SERVER}/{BATCHES}/{LATEST}"),
        BatchQuery::Snapshot => format!("{ROOT}/{team}/{SERVER}/{BATCHES}/{SNAPSHOT}"),
    }
}

/// Parses the key of a batch query; `None` if it is not one.
pub fn parse_batch_query(key: &str) -> Option<BatchQuery> {
    let mut parts = key.split('/');
    let (root, team, server, batches, what) = (
        parts.next()?,
        parts.next()?,
        parts.next()?,
        parts.next()?,
        parts.next()?,
    );
    if parts.next().is_some() || root != ROOT || server != SERVER || batches != BATCHES {
        return None;
    }
    TeamId::new(team).ok()?;
    if what == LATEST {
        return Some(BatchQuery::Latest);
    }
    if what == SNAPSHOT {
        return Some(BatchQuery::Snapshot);
    }
    // Canonical decimal only, so one batch has one key.
    if what.is_empty() || (what.len() > 1 && what.starts_with('0')) {
        return None;
    }
    what.parse().ok().map(|id| BatchQuery::Id(BatchId(id)))
}

/// Splits `tandem/<team>/<robot>/<stream>` into typed parts; `None` for any other key
/// (including ack keys and server keys).
pub fn parse_robot_stream(key: &str) -> Option<(TeamId, RobotId, StreamKind)> {
    let mut parts = key.split('/');
    let (root, team, robot, stream) = (parts.next()?, parts.next()?, parts.next()?, parts.next()?);
    if parts.next().is_some() || root != ROOT {
        return None;
    }
    Some((
        TeamId::new(team).ok()?,
        RobotId::new(robot).ok()?,
        StreamKind::from_segment(stream)?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn team() -> TeamId {
        TeamId::new("alpha").unwrap()
    }

    #[test]
    fn keys_have_the_documented_shape() {
        let drone = RobotId::new("drone1").unwrap();
        assert_eq!(
            robot_stream(&team(), &drone, StreamKind::Depth),
            "tandem/alpha/drone1/depth"
        );
        assert_eq!(
            ack(&team(), &drone, StreamKind::Depth),
            "tandem/alpha/drone1/depth/ack"
        );
        assert_eq!(
            robot_stream_all(&team(), StreamKind::TerrainPatch),
            "tandem/alpha/*/terrain_patch"
        );
        assert_eq!(
            server_stream(&team(), StreamKind::MapBatch),
            "tandem/alpha/server/map_batch"
        );
        assert_eq!(batches_queryable(&team()), "tandem/alpha/server/batches/*");
    }

    #[test]
    fn robot_stream_keys_parse_back() {
        let walker = RobotId::new("walker-2").unwrap();
        for kind in StreamKind::ALL {
            let key = robot_stream(&team(), &walker, kind);
            assert_eq!(
                parse_robot_stream(&key),
                Some((team(), walker.clone(), kind))
            );
        }
        assert_eq!(parse_robot_stream("tandem/alpha/walker-2/depth/ack"), None);
        assert_eq!(parse_robot_stream("tandem/alpha/server/map_batch"), None);
        assert_eq!(parse_robot_stream("other/alpha/w/depth"), None);
        assert_eq!(parse_robot_stream("tandem/alpha/w/unknown"), None);
    }

    #[test]
    fn batch_queries_parse_back() {
        for query in [
            BatchQuery::Latest,
            BatchQuery::Snapshot,
            BatchQuery::Id(BatchId(0)),
            BatchQuery::Id(BatchId(u64::MAX)),
        ] {
            assert_eq!(parse_batch_query(&batch_query(&team(), query)), Some(query));
        }
        for bad in [
            "tandem/alpha/server/batches/",
            "tandem/alpha/server/batches/007",
            "tandem/alpha/server/batches/-1",
            "tandem/alpha/server/batches/1/2",
            "tandem/alpha/drone/batches/1",
            "tandem/alpha/server/batches/18446744073709551616",
        ] {
            assert_eq!(parse_batch_query(bad), None, "{bad}");
        }
    }
}

//! Opening a Zenoh session on explicit endpoints.
//!
//! Multicast scouting is off (unreliable on WLAN); endpoints are explicit, for example
//! `tcp/127.0.0.1:7447`. Since zenoh 1.9 peers no longer relay for each other, so a team
//! is a hub: the map-server opens its session in [`Mode::Router`] (in-process, no
//! `zenohd` needed) listening on a known endpoint, and robots open [`Mode::Client`]
//! sessions connecting to it. A client that cannot reach the router at start keeps
//! retrying in the background (every 0.25 s rising to 2 s), so start order does not
//! matter, and it reconnects by itself after a partition.
//!
//! A WLAN dropout should not tear the session down: after a few seconds of silence TCP
//! backs its retransmissions off, so the link stays quiet for up to twice the dropout
//! after it ends. The lease ([`LEASE_MS`]) outlasts that, and a message that blocks on a
//! full queue waits as long as the lease before zenoh gives up on the transport (its
//! default, 5 s, closed the transport mid-dropout). Closing on one side only, then
//! reconnecting before the other side has let go, can leave a transport that carries
//! nothing (zenoh issue #1886); a lease that both sides run out together avoids that.

use crate::LinkError;
use serde::{Deserialize, Serialize};
use zenoh::{Config, Session};

/// How long a connection attempt at open may take before the session opens anyway and
/// keeps retrying in the background.
const CONNECT_TIMEOUT_MS: u64 = 3_000;
/// Silence after which a peer counts as gone (zenoh's default is 10 s).
pub const LEASE_MS: u64 = 30_000;
/// Keep-alives per lease: one every 5 s.
const KEEP_ALIVES_PER_LEASE: u64 = 6;

/// Zenoh node role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Peer,
    Client,
    Router,
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// The Zenoh section of a program's configuration.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    pub mode: Mode,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`. Nothing is listened on
    /// implicitly.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
}

impl LinkConfig {
    /// A router (the map-server's hub) listening on `endpoint`.
    pub fn router(endpoint: impl Into<String>) -> Self {
        Self {
            mode: Mode::Router,
            listen: vec![endpoint.into()],
            connect: Vec::new(),
        }
    }

    /// A client (a robot) connecting to the router at `endpoint`.
    pub fn client(endpoint: impl Into<String>) -> Self {
        Self {
            mode: Mode::Client,
            listen: Vec::new(),
            connect: vec![endpoint.into()],
        }
    }

    /// The Zenoh configuration this describes.
    ///
    /// Errors: a client or peer with nothing to connect to or listen on (with scouting
    /// off it would never find anyone), or an endpoint Zenoh does not accept.
    pub fn zenoh_config(&self) -> Result<Config, LinkError> {
        if self.listen.is_empty() && self.connect.is_empty() {
            return Err(LinkError::Config(
                "no endpoints to listen on or connect to".into(),
            ));
        }
        if self.mode == Mode::Client && self.connect.is_empty() {
            return Err(LinkError::Config(
                "a client needs a connect endpoint".into(),
            ));
        }
        let to_json =
            |v: &[String]| serde_json::to_string(v).map_err(|e| LinkError::Config(e.to_string()));
        let mut config = Config::default();
        let entries = [
            ("mode", format!("\"{}\"", self.mode.as_str())),
            ("scouting/multicast/enabled", "false".to_owned()),
            ("listen/endpoints", to_json(&self.listen)?),
            ("connect/endpoints", to_json(&self.connect)?),
            ("connect/timeout_ms", CONNECT_TIMEOUT_MS.to_string()),
            ("connect/exit_on_failure", "false".to_owned()),
            ("transport/link/tx/lease", LEASE_MS.to_string()),
            (
                "transport/link/tx/keep_alive",
                KEEP_ALIVES_PER_LEASE.to_string(),
            ),
            (
                "transport/link/tx/queue/congestion_control/block/wait_before_close",
                (LEASE_MS * 1_000).to_string(),
            ),
            (
                "connect/retry",
                "{ period_init_ms: 250, period_max_ms: 2000, period_increase_factor: 2.0 }"
                    .to_owned(),
            ),
        ];
        for (key, value) in entries {
            config
                .insert_json5(key, &value)
                .map_err(|e| LinkError::Config(format!("{key} = {value}: {e}")))?;
        }
        Ok(config)
    }
}

/// Opens a session for `config` (see [`LinkConfig::zenoh_config`] for the errors).
pub async fn open_session(config: &LinkConfig) -> Result<Session, LinkError> {
    let session = zenoh::open(config.zenoh_config()?).await?;
    tracing::info!(mode = config.mode.as_str(), listen = ?config.listen, connect = ?config.connect, zid = %session.zid(), "zenoh session open");
    Ok(session)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configs_are_checked() {
        assert!(
            LinkConfig::router("tcp/127.0.0.1:7447")
                .zenoh_config()
                .is_ok()
        );
        assert!(
            LinkConfig::client("tcp/127.0.0.1:7447")
                .zenoh_config()
                .is_ok()
        );
        let lonely = LinkConfig {
            mode: Mode::Client,
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![],
        };
        assert!(matches!(lonely.zenoh_config(), Err(LinkError::Config(_))));
        let nothing = LinkConfig {
            mode: Mode::Peer,
            listen: vec![],
            connect: vec![],
        };
        assert!(matches!(nothing.zenoh_config(), Err(LinkError::Config(_))));
        assert!(matches!(
            LinkConfig::client("nonsense").zenoh_config(),
            Err(LinkError::Config(_))
        ));
    }

    #[test]
    fn config_parses_from_json_and_rejects_unknown_fields() {
        let config: LinkConfig = serde_json::from_str(
            r#"{"mode":"router","listen":["tcp/127.0.0.1:7447"],"connect":[]}"#,
        )
        .unwrap();
        assert_eq!(config, LinkConfig::router("tcp/127.0.0.1:7447"));
        assert!(
            serde_json::from_str::<LinkConfig>(
                r#"{"mode":"router","listen":[],"connect":[],"x":1}"#
            )
            .is_err()
        );
    }
}

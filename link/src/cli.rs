//! Flags every Tandem program shares: how it joins the team (Zenoh endpoints, team id)
//! and which clock it runs on. Each program flattens [`TeamArgs`] into its own flags.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use protocol::TeamId;

use crate::{Clock, LinkConfig, LinkError, Mode};

/// A switch flag's value (`--walker-laser off`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OnOff {
    On,
    Off,
}

/// Where the robots' poses come from, team-wide (`--poses`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum PoseSource {
    /// Each robot's own estimate: the drone's visual-inertial odometry with its depth
    /// anchored to keyframes; the walker's EKF with visual localization in the map.
    Estimated,
    /// The simulator's true poses: isolates mapping and navigation from estimation.
    GroundTruth,
}

impl PoseSource {
    pub fn as_str(self) -> &'static str {
        match self {
            PoseSource::Estimated => "estimated",
            PoseSource::GroundTruth => "ground-truth",
        }
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct TeamArgs {
    /// Zenoh endpoints to connect to, e.g. `tcp/192.168.1.10:7447` (repeatable).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Team name: the first level of every key, so several teams can share a network.
    #[arg(long, default_value = "demo")]
    pub team: String,
    /// Simulated seconds per wall second; 1 on real robots.
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// UNIX time (s) at which simulated time is 0; processes given the same value share
    /// one simulated time. Default: when this process starts.
    #[arg(long = "epoch-unix-s")]
    pub epoch_unix_s: Option<f64>,
    /// Longest wall time any wait may take without progress (for the map, a first
    /// localization, acknowledgements, a first peer) before the program gives up on it,
    /// says what never came and exits 1.
    #[arg(long = "wait-limit-s", default_value_t = 300.0)]
    pub wait_limit_s: f64,
}

/// Where a robot keeps what it has not had acknowledged.
#[derive(Debug, Clone, clap::Args)]
pub struct OutboxArgs {
    /// The robot's outbox (a redb file): every message not yet acknowledged, resent by
    /// the next start with the same file. Default: `<state>/<team>/<robot>/outbox.redb`,
    /// where `<state>` is `$TANDEM_STATE_DIR`, else `$XDG_STATE_HOME/tandem`, else
    /// `~/.local/state/tandem`.
    #[arg(long, value_name = "FILE")]
    pub outbox: Option<std::path::PathBuf>,
}

impl OutboxArgs {
    /// The outbox file for `robot` of `team`.
    pub fn path(&self, team: &str, robot: &str) -> std::path::PathBuf {
        self.outbox
            .clone()
            .unwrap_or_else(|| crate::outbox::default_outbox_path(team, robot))
    }
}

impl TeamArgs {
    pub fn team_id(&self) -> Result<TeamId, LinkError> {
        TeamId::new(self.team.clone()).map_err(|e| LinkError::Config(format!("--team: {e}")))
    }

    /// The Zenoh section for a program whose natural role is `mode`.
    pub fn link_config(&self, mode: Mode) -> LinkConfig {
        LinkConfig {
            mode,
            listen: self.listen.clone(),
            connect: self.connect.clone(),
        }
    }

    /// `--wait-limit-s` as a duration.
    pub fn wait_limit(&self) -> Result<Duration, LinkError> {
        if self.wait_limit_s.is_finite() && self.wait_limit_s > 0.0 {
            Ok(Duration::from_secs_f64(self.wait_limit_s))
        } else {
            Err(LinkError::Config(format!(
                "--wait-limit-s {} is not a positive number of seconds",
                self.wait_limit_s
            )))
        }
    }

    /// The scaled clock these flags describe.
    pub fn clock(&self) -> Result<Clock, LinkError> {
        let epoch = match self.epoch_unix_s {
            Some(s) if s.is_finite() && s >= 0.0 => UNIX_EPOCH + Duration::from_secs_f64(s),
            Some(s) => {
                return Err(LinkError::Config(format!(
                    "--epoch-unix-s {s} is not a time"
                )));
            }
            None => SystemTime::now(),
        };
        Clock::scaled(epoch, self.rate)
    }
}

/// Logs to stderr, filtered by `RUST_LOG` (default `info`, zenoh's own chatter at `warn`),
/// in colour only on a terminal (a test runner's or a file's copy stays plain text).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new("info,zenoh=warn,zenoh_transport=warn")
    });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr)
        .try_init();
}

/// The exit status every Tandem program uses: 0 when the run succeeded, 1 when it ran and
/// failed (or broke), 2 when its input was bad (`input` failed: a bad scenario, say).
/// Errors are printed once, here, with their causes.
pub fn exit_status<I, E: std::fmt::Display, R: std::fmt::Display>(
    input: Result<I, E>,
    run: impl FnOnce(I) -> Result<bool, R>,
) -> std::process::ExitCode {
    use std::process::ExitCode;
    let input = match input {
        Ok(input) => input,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    match run(input) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

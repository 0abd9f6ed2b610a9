//! Replay of a real quadruped log (IMU and foot contacts as CSV) through the EKF: the
//! same filter the walker runs, on data nobody here made.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::ekf::{EkfError, EkfParams, InitialSigmas, LeggedEkf};
use crate::sensors::{FOOT_COUNT, FootInStance, ImuSample, LegKinematics};

const IMU_FILE: &str = "staircase_imu.csv";
const CONTACTS_FILE: &str = "staircase_contacts.csv";
const IMU_HEADER: [&str; 8] = [
    "sample_index",
    "timestamp_s",
    "omega_x",
    "omega_y",
    "omega_z",
    "acc_x",
    "acc_y",
    "acc_z",
];
const CONTACTS_HEADER: [&str; 8] = [
    "event_index",
    "timestamp_s",
    "foot_index",
    "foot_name",
    "is_new_contact",
    "body_x",
    "body_y",
    "body_z",
];
/// Accelerometer samples averaged for the initial gravity direction (about half a second,
/// a full gait cycle, so the trot's accelerations average out).
const GRAVITY_ALIGNMENT_SAMPLES: usize = 50;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: no data rows")]
    Empty { path: PathBuf },
    #[error("filter rejected input: {0}")]
    Filter(#[from] EkfError),
}

/// How the log was recorded: the quadruped of gtsam's staircase example by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayConfig {
    pub ekf: EkfParams,
    pub sigmas: InitialSigmas,
    /// Body height above the ground at the start, m (the odometry origin is below it).
    pub initial_body_height_m: f64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            // gtsam's noise for this robot; no slip gate: on the stairs the kinematics err
            // by more than their noise model says, and resetting those footholds loses more
            // than it saves (gtsam runs this log without robust contact noise too).
            ekf: EkfParams {
                body_from_imu: Isometry3::translation(0.30, 0.0, 0.15),
                slip_gate_chi2: f64::INFINITY,
                ..EkfParams::default()
            },
            // A calibrated IMU: 24 s on two feet cannot tell a large gyro bias from yaw.
            sigmas: InitialSigmas {
                accel_bias: 0.1,
                gyro_bias: 3e-4,
                ..InitialSigmas::default()
            },
            initial_body_height_m: 0.76,
        }
    }
}

/// Time (s) and body position (m) after one IMU sample.
pub type TracePoint = (f64, [f64; 3]);

/// What a replay produced; positions are the body's in the odometry frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplaySummary {
    pub initial_position_m: [f64; 3],
    pub final_position_m: [f64; 3],
    pub final_imu_position_m: [f64; 3],
    /// Final roll, pitch, yaw of the body, degrees.
    pub final_rpy_deg: [f64; 3],
    /// Sum of body displacements between consecutive IMU samples.
    pub path_length_m: f64,
    pub max_tilt_deg: f64,
    pub duration_s: f64,
    pub imu_samples: usize,
    pub contact_events: usize,
    pub touchdowns: usize,
    pub slips: usize,
}

/// Reads `staircase_{imu,contacts}.csv` from `dir` and replays them with the defaults.
pub fn replay_dir(dir: &Path) -> Result<ReplaySummary, ReplayError> {
    let imu = read_imu(&dir.join(IMU_FILE))?;
    let contacts = read_contacts(&dir.join(CONTACTS_FILE))?;
    replay(&ReplayConfig::default(), &imu, &contacts)
}

/// Runs the EKF over the two streams in time order.
pub fn replay(
    config: &ReplayConfig,
    imu: &[ImuSample],
    contacts: &[LegKinematics],
) -> Result<ReplaySummary, ReplayError> {
    replay_with_trace(config, imu, contacts).map(|(summary, _)| summary)
}

/// As [`replay`], also returning the body position after every IMU sample, for
/// comparisons at a given instant.
pub fn replay_with_trace(
    config: &ReplayConfig,
    imu: &[ImuSample],
    contacts: &[LegKinematics],
) -> Result<(ReplaySummary, Vec<TracePoint>), ReplayError> {
    let first = imu.first().ok_or_else(|| ReplayError::Empty {
        path: PathBuf::from(IMU_FILE),
    })?;
    let start = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, config.initial_body_height_m),
        gravity_aligned(imu, &config.ekf),
    );
    let mut ekf = LeggedEkf::from_body_pose(config.ekf.clone(), start, config.sigmas, first.time_s);
    let mut summary = Tracker::new(&ekf);
    let mut trace = Vec::with_capacity(imu.len());
    let (mut i, mut k) = (0, 0);
    while i < imu.len() || k < contacts.len() {
        let take_imu =
            k >= contacts.len() || (i < imu.len() && imu[i].time_s <= contacts[k].time_s);
        if take_imu {
            ekf.add_imu(&imu[i])?;
            summary.observe(&ekf);
            trace.push((ekf.time_s(), ekf.odom_from_body().translation.vector.into()));
            i += 1;
        } else {
            let outcome = ekf.update_kinematics(&contacts[k])?;
            summary.touchdowns += outcome.touchdowns;
            summary.slips += outcome.slips;
            k += 1;
        }
    }
    Ok((
        summary.finish(&ekf, imu.len(), contacts.len(), first.time_s),
        trace,
    ))
}

/// Roll and pitch from the mean specific force of the first samples; yaw zero.
fn gravity_aligned(imu: &[ImuSample], params: &EkfParams) -> UnitQuaternion<f64> {
    let n = imu.len().min(GRAVITY_ALIGNMENT_SAMPLES);
    let mean: Vector3<f64> = imu[..n]
        .iter()
        .map(|s| s.specific_force)
        .sum::<Vector3<f64>>()
        / n as f64;
    let up_body = params.body_from_imu.rotation * mean;
    UnitQuaternion::rotation_between(&up_body, &Vector3::z())
        .unwrap_or_else(UnitQuaternion::identity)
}

struct Tracker {
    initial: Vector3<f64>,
    last: Vector3<f64>,
    path: f64,
    max_tilt: f64,
    touchdowns: usize,
    slips: usize,
}

impl Tracker {
    fn new(ekf: &LeggedEkf) -> Self {
        let p = ekf.odom_from_body().translation.vector;
        Self {
            initial: p,
            last: p,
            path: 0.0,
            max_tilt: 0.0,
            touchdowns: 0,
            slips: 0,
        }
    }

    fn observe(&mut self, ekf: &LeggedEkf) {
        let pose = ekf.odom_from_body();
        let p = pose.translation.vector;
        self.path += (p - self.last).norm();
        self.last = p;
        let up = pose.rotation * Vector3::z();
        self.max_tilt = self.max_tilt.max(up.z.clamp(-1.0, 1.0).acos().to_degrees());
    }

    fn finish(self, ekf: &LeggedEkf, imu: usize, events: usize, t0: f64) -> ReplaySummary {
        let pose = ekf.odom_from_body();
        let (r, p, y) = pose.rotation.euler_angles();
        ReplaySummary {
            initial_position_m: self.initial.into(),
            final_position_m: pose.translation.vector.into(),
            final_imu_position_m: ekf.state().position.into(),
            final_rpy_deg: [r.to_degrees(), p.to_degrees(), y.to_degrees()],
            path_length_m: self.path,
            max_tilt_deg: self.max_tilt,
            duration_s: ekf.time_s() - t0,
            imu_samples: imu,
            contact_events: events,
            touchdowns: self.touchdowns,
            slips: self.slips,
        }
    }
}

/// Data rows of a CSV file with the expected header, as (line number, fields).
fn read_rows(path: &Path, header: &[&str]) -> Result<Vec<(usize, Vec<String>)>, ReplayError> {
    let text = std::fs::read_to_string(path).map_err(|source| ReplayError::Io {
        path: path.into(),
        source,
    })?;
    let parse_err = |line: usize, message: String| ReplayError::Parse {
        path: path.into(),
        line,
        message,
    };
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
    let (_, first) = lines
        .next()
        .ok_or_else(|| ReplayError::Empty { path: path.into() })?;
    let got: Vec<&str> = first.split(',').map(str::trim).collect();
    if got != header {
        return Err(parse_err(1, format!("header {got:?}, expected {header:?}")));
    }
    let mut rows = Vec::new();
    for (n, line) in lines.filter(|(_, l)| !l.is_empty()) {
        let fields: Vec<String> = line.split(',').map(|f| f.trim().to_owned()).collect();
        if fields.len() != header.len() {
            return Err(parse_err(
                n,
                format!("{} fields, expected {}", fields.len(), header.len()),
            ));
        }
        rows.push((n, fields));
    }
    if rows.is_empty() {
        return Err(ReplayError::Empty { path: path.into() });
    }
    Ok(rows)
}

fn number(
    path: &Path,
    line: usize,
    fields: &[String],
    header: &[&str],
    col: usize,
) -> Result<f64, ReplayError> {
    fields[col]
        .parse::<f64>()
        .ok()
        .filter(|x| x.is_finite())
        .ok_or_else(|| ReplayError::Parse {
            path: path.into(),
            line,
            message: format!("{} = {:?} is not a finite number", header[col], fields[col]),
        })
}

/// Reads an IMU CSV (`sample_index,timestamp_s,omega_x..z,acc_x..z`), in time order.
pub fn read_imu(path: &Path) -> Result<Vec<ImuSample>, ReplayError> {
    let mut out: Vec<ImuSample> = Vec::new();
    for (line, f) in read_rows(path, &IMU_HEADER)? {
        let v = |c| number(path, line, &f, &IMU_HEADER, c);
        let sample = ImuSample {
            time_s: v(1)?,
            angular_velocity: Vector3::new(v(2)?, v(3)?, v(4)?),
            specific_force: Vector3::new(v(5)?, v(6)?, v(7)?),
        };
        if out.last().is_some_and(|p| sample.time_s < p.time_s) {
            return Err(ReplayError::Parse {
                path: path.into(),
                line,
                message: "timestamp goes back".into(),
            });
        }
        out.push(sample);
    }
    Ok(out)
}

/// Reads a contacts CSV; rows sharing an `event_index` are the stance feet of one instant.
pub fn read_contacts(path: &Path) -> Result<Vec<LegKinematics>, ReplayError> {
    let mut out: Vec<LegKinematics> = Vec::new();
    let mut current: Option<String> = None;
    for (line, f) in read_rows(path, &CONTACTS_HEADER)? {
        let v = |c| number(path, line, &f, &CONTACTS_HEADER, c);
        let err = |message: String| ReplayError::Parse {
            path: path.into(),
            line,
            message,
        };
        let foot = f[2]
            .parse::<usize>()
            .ok()
            .filter(|&i| i < FOOT_COUNT)
            .ok_or_else(|| err(format!("foot_index = {:?} is not in 0..{FOOT_COUNT}", f[2])))?;
        let new_contact = match f[4].as_str() {
            "0" => false,
            "1" => true,
            other => return Err(err(format!("is_new_contact = {other:?} is not 0 or 1"))),
        };
        let time_s = v(1)?;
        if current.as_deref() != Some(f[0].as_str()) {
            if out.last().is_some_and(|e| time_s < e.time_s) {
                return Err(err("timestamp goes back".into()));
            }
            out.push(LegKinematics {
                time_s,
                stance: Vec::new(),
            });
            current = Some(f[0].clone());
        }
        let event = out.last_mut().ok_or_else(|| err("no event".into()))?;
        if event.stance.iter().any(|s| s.foot == foot) {
            return Err(err(format!("foot {foot} listed twice in one event")));
        }
        let position_body = Vector3::new(v(5)?, v(6)?, v(7)?);
        event.stance.push(FootInStance {
            foot,
            new_contact,
            position_body,
        });
    }
    Ok(out)
}

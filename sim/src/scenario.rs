//! Scenario files: the TOML format of `sim/SCENARIO.md`, parsed into checked types.
//!
//! Parsing runs in two stages so every error names the file and the field: serde (with
//! `serde_path_to_error`) turns the text into loosely typed `Raw*` structs, then
//! [`Check`] converts them into the public types and rejects what is physically
//! meaningless (non-finite numbers, sizes ≤ 0, start outside the area, unknown ids…).

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::Deserialize;

use crate::heightfield::HeightSamples;
use crate::rubble::{self, RubbleGenerator};

/// Where the bundled scenarios' relative `file`s are resolved from: the repository's
/// `scenarios/` directory this crate was built in (the crater's DEM lies outside the
/// repository, at `../shared/data/terrain/volcano.csv` from its root).
const BUILTIN_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios");

/// A bundled scenario: its name, the origin used in error messages, and its text.
const BUILTINS: [(&str, &str, &str); 3] = [
    (
        "scaffold",
        "scenarios/scaffold.toml",
        include_str!("../../scenarios/scaffold.toml"),
    ),
    (
        "rubble",
        "scenarios/rubble.toml",
        include_str!("../../scenarios/rubble.toml"),
    ),
    (
        "crater",
        "scenarios/crater.toml",
        include_str!("../../scenarios/crater.toml"),
    ),
];

/// Why a scenario could not be loaded. Display reads like
/// `scenarios/x.toml: solids[2].size_m: must be positive, got -1`.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{origin}: cannot read: {source}")]
    Io {
        origin: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{origin}: {path}: {message}")]
    Invalid {
        origin: String,
        path: String,
        message: String,
    },
    /// A heightfield's height file is missing or malformed; `source` names its line.
    #[error("{origin}: {path}: {source}")]
    Dem {
        origin: String,
        path: String,
        #[source]
        source: crate::heightfield::DemError,
    },
    #[error(
        "unknown builtin scenario `{name}` and no such file (builtins: scaffold, rubble, crater)"
    )]
    UnknownBuiltin { name: String },
}

/// An axis-aligned rectangle in the map frame, `[min, max]` per axis, metres.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rect {
    pub x_m: [f64; 2],
    pub y_m: [f64; 2],
}

impl Rect {
    pub fn contains(&self, x_m: f64, y_m: f64) -> bool {
        x_m >= self.x_m[0] && x_m <= self.x_m[1] && y_m >= self.y_m[0] && y_m <= self.y_m[1]
    }

    pub fn center(&self) -> [f64; 2] {
        [
            0.5 * (self.x_m[0] + self.x_m[1]),
            0.5 * (self.y_m[0] + self.y_m[1]),
        ]
    }

    pub fn size(&self) -> [f64; 2] {
        [self.x_m[1] - self.x_m[0], self.y_m[1] - self.y_m[0]]
    }
}

/// The axis-aligned direction in which a ramp or a flight of stairs goes up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum Direction {
    #[serde(rename = "+x")]
    PlusX,
    #[serde(rename = "-x")]
    MinusX,
    #[serde(rename = "+y")]
    PlusY,
    #[serde(rename = "-y")]
    MinusY,
}

/// Geometry of one solid; all z values are absolute map-frame heights in metres.
#[derive(Debug, Clone, PartialEq)]
pub enum SolidShape {
    /// A cuboid standing on `base_z_m`, rotated by `yaw_rad` about its vertical axis.
    Box {
        center_xy_m: [f64; 2],
        base_z_m: f64,
        size_m: [f64; 3],
        yaw_rad: f64,
    },
    /// A wedge over `footprint` whose top rises linearly from `low_z_m` to `high_z_m`
    /// along `rise`; its bottom is at `base_z_m`.
    Ramp {
        footprint: Rect,
        rise: Direction,
        base_z_m: f64,
        low_z_m: f64,
        high_z_m: f64,
    },
    /// `steps` equal steps over `footprint` going up along `rise` to `base_z_m + height_m`.
    Stairs {
        footprint: Rect,
        rise: Direction,
        base_z_m: f64,
        steps: u32,
        height_m: f64,
    },
    /// An upright cylinder standing on `base_z_m`.
    Cylinder {
        center_xy_m: [f64; 2],
        base_z_m: f64,
        radius_m: f64,
        height_m: f64,
    },
    /// Smooth random bumps up to `amplitude_m` above `base_z_m`, built as square columns
    /// of side `cell_m`; the same `seed` always gives the same bumps.
    RoughPatch {
        footprint: Rect,
        base_z_m: f64,
        amplitude_m: f64,
        cell_m: f64,
        seed: u64,
    },
    /// Terrain from a height file: the solid between `base_z_m` and the surface
    /// `base_z_m + scale_z · height`, bilinear between samples; sample (row i, column j)
    /// lies at `origin_xy_m + (j, i) · cell_m`.
    Heightfield {
        /// The file as resolved (relative paths against the scenario file's directory).
        file: PathBuf,
        origin_xy_m: [f64; 2],
        cell_m: f64,
        scale_z: f64,
        base_z_m: f64,
        samples: Arc<HeightSamples>,
    },
}

/// A solid with its visual texture density (landmarks per m², 0 = textureless).
#[derive(Debug, Clone, PartialEq)]
pub struct Solid {
    pub id: Option<String>,
    pub texture_per_m2: f64,
    pub shape: SolidShape,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Floor {
    pub height_m: f64,
    pub texture_per_m2: f64,
}

/// Where the walker starts and where it must go, map frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WalkerTask {
    pub start_xy_m: [f64; 2],
    pub start_yaw_rad: f64,
    pub goal_xy_m: [f64; 2],
}

#[derive(Debug, Clone, PartialEq)]
pub enum DroneRoute {
    /// Back-and-forth lines along x over `area`, at most `line_spacing_m` apart.
    Lawnmower { area: Rect, line_spacing_m: f64 },
    /// Explicit (x, y) waypoints in metres, flown in order.
    Waypoints(Vec<[f64; 2]>),
}

/// The drone's flight: constant speed along the route, turning in place at corners.
#[derive(Debug, Clone, PartialEq)]
pub struct DronePlan {
    /// Height above the floor, metres.
    pub altitude_m: f64,
    pub speed_mps: f64,
    pub yaw_rate_radps: f64,
    /// Forward tilt of the down-looking camera, radians (0 = straight down).
    pub camera_pitch_rad: f64,
    pub route: DroneRoute,
}

#[derive(Debug, Clone, PartialEq)]
pub enum EventAction {
    Add(Solid),
    Remove(String),
}

#[derive(Debug, Clone, PartialEq)]
pub struct TimedEvent {
    pub at_s: f64,
    pub action: EventAction,
}

/// How the solids of a generated scenario came about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Generated {
    pub seed: u64,
    /// Sub-seed attempts until the layout was connected (1 = first try).
    pub attempts: u32,
}

/// A checked world description. Build a [`crate::World`] from it to query geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    /// File path or bundled name it came from, as used in error messages.
    pub origin: String,
    pub area: Rect,
    pub floor: Floor,
    pub map_resolution_m: f64,
    pub solids: Vec<Solid>,
    pub walker: WalkerTask,
    pub drone: Option<DronePlan>,
    /// Sorted by `at_s` (stable for equal times).
    pub events: Vec<TimedEvent>,
    pub generated: Option<Generated>,
}

impl Scenario {
    /// Reads and checks a scenario file; a `[generator]` uses the file's own seed.
    pub fn load(path: impl AsRef<Path>) -> Result<Scenario, ScenarioError> {
        Self::load_with_seed(path, None)
    }

    /// As [`load`](Self::load), with `seed` overriding a generator's seed when given.
    pub fn load_with_seed(
        path: impl AsRef<Path>,
        seed: Option<u64>,
    ) -> Result<Scenario, ScenarioError> {
        let origin = path.as_ref().display().to_string();
        let text = std::fs::read_to_string(path.as_ref()).map_err(|source| ScenarioError::Io {
            origin: origin.clone(),
            source,
        })?;
        let dir = path.as_ref().parent().unwrap_or(Path::new(""));
        Self::from_toml_str_in(&text, &origin, dir, seed)
    }

    /// Parses and checks scenario text; `origin_name` prefixes every error message.
    pub fn from_toml_str(text: &str, origin_name: &str) -> Result<Scenario, ScenarioError> {
        Self::from_toml_str_with_seed(text, origin_name, None)
    }

    /// As [`from_toml_str`](Self::from_toml_str), with a generator seed override.
    /// Generation builds a world and flood-fills it per attempt (about 0.5 s for rubble).
    /// Relative heightfield files resolve against the current directory.
    pub fn from_toml_str_with_seed(
        text: &str,
        origin_name: &str,
        seed: Option<u64>,
    ) -> Result<Scenario, ScenarioError> {
        Self::from_toml_str_in(text, origin_name, Path::new(""), seed)
    }

    /// As [`from_toml_str_with_seed`](Self::from_toml_str_with_seed), with relative
    /// heightfield files resolved against `dir` (the scenario file's directory).
    pub fn from_toml_str_in(
        text: &str,
        origin_name: &str,
        dir: &Path,
        seed: Option<u64>,
    ) -> Result<Scenario, ScenarioError> {
        let check = Check {
            origin: origin_name,
            dir,
        };
        let raw = check.parse(text)?;
        let (mut scenario, generator) = check.scenario(raw)?;
        if let Some(generator) = generator {
            let seed = seed.unwrap_or(generator.seed);
            rubble::generate(&mut scenario, &generator, seed)?;
        }
        Ok(scenario)
    }

    /// A bundled scenario: "scaffold" and "crater" (seed unused) or "rubble" (solids from
    /// `seed`). The crater reads its DEM relative to the repository's `scenarios/`.
    pub fn builtin(name: &str, seed: u64) -> Result<Scenario, ScenarioError> {
        let (_, origin, text) = BUILTINS
            .iter()
            .find(|(n, _, _)| *n == name)
            .ok_or_else(|| ScenarioError::UnknownBuiltin {
                name: name.to_owned(),
            })?;
        Self::from_toml_str_in(text, origin, Path::new(BUILTIN_DIR), Some(seed))
    }

    /// A builtin name, or else a path to a scenario file.
    pub fn resolve(name_or_path: &str, seed: u64) -> Result<Scenario, ScenarioError> {
        if BUILTINS.iter().any(|(n, _, _)| *n == name_or_path) {
            return Self::builtin(name_or_path, seed);
        }
        if !Path::new(name_or_path).exists() {
            return Err(ScenarioError::UnknownBuiltin {
                name: name_or_path.to_owned(),
            });
        }
        Self::load_with_seed(name_or_path, Some(seed))
    }

    /// The mission map's grid: the scenario's area at its map resolution. Every program
    /// of a team derives the same grid from the same scenario.
    pub fn map_geometry(&self) -> terrain::GridGeometry {
        let (x, y) = (self.area.x_m, self.area.y_m);
        terrain::GridGeometry::covering(
            nalgebra::Point2::new(x[0], y[0]),
            nalgebra::Point2::new(x[1], y[1]),
            self.map_resolution_m,
        )
    }

    /// Names of the bundled scenarios.
    pub fn builtin_names() -> impl Iterator<Item = &'static str> {
        BUILTINS.iter().map(|(n, _, _)| *n)
    }
}

// ---------------------------------------------------------------------------------------
// Raw, loosely typed file contents.

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: String,
    #[serde(default = "default_resolution")]
    map_resolution_m: f64,
    area: Rect,
    #[serde(default)]
    floor: RawFloor,
    walker: RawWalker,
    drone: Option<RawDrone>,
    #[serde(default)]
    solids: Vec<RawSolid>,
    #[serde(default)]
    events: Vec<RawEvent>,
    generator: Option<RubbleGenerator>,
}

fn default_resolution() -> f64 {
    0.04
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFloor {
    #[serde(default)]
    height_m: f64,
    #[serde(default)]
    texture: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWalker {
    start_xy_m: [f64; 2],
    #[serde(default)]
    start_yaw_rad: f64,
    goal_xy_m: [f64; 2],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDrone {
    altitude_m: f64,
    speed_mps: f64,
    #[serde(default = "default_yaw_rate")]
    yaw_rate_radps: f64,
    #[serde(default)]
    camera_pitch_rad: f64,
    lawnmower: Option<RawLawnmower>,
    waypoints_xy_m: Option<Vec<[f64; 2]>>,
}

fn default_yaw_rate() -> f64 {
    0.6
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLawnmower {
    x_m: [f64; 2],
    y_m: [f64; 2],
    line_spacing_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
enum SolidKind {
    Box,
    Ramp,
    Stairs,
    Cylinder,
    RoughPatch,
    Heightfield,
}

/// Every field any solid may have; [`Check::solid`] enforces which belong to which type.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawSolid {
    #[serde(rename = "type")]
    kind: SolidKind,
    id: Option<String>,
    texture: Option<f64>,
    base_z_m: Option<f64>,
    center_xy_m: Option<[f64; 2]>,
    size_m: Option<[f64; 3]>,
    yaw_rad: Option<f64>,
    footprint: Option<Rect>,
    rise: Option<Direction>,
    low_z_m: Option<f64>,
    high_z_m: Option<f64>,
    steps: Option<u32>,
    height_m: Option<f64>,
    radius_m: Option<f64>,
    amplitude_m: Option<f64>,
    cell_m: Option<f64>,
    seed: Option<u64>,
    file: Option<String>,
    origin_xy_m: Option<[f64; 2]>,
    scale_z: Option<f64>,
}

impl RawSolid {
    fn present_fields(&self) -> Vec<&'static str> {
        let flags = [
            ("center_xy_m", self.center_xy_m.is_some()),
            ("size_m", self.size_m.is_some()),
            ("yaw_rad", self.yaw_rad.is_some()),
            ("footprint", self.footprint.is_some()),
            ("rise", self.rise.is_some()),
            ("low_z_m", self.low_z_m.is_some()),
            ("high_z_m", self.high_z_m.is_some()),
            ("steps", self.steps.is_some()),
            ("height_m", self.height_m.is_some()),
            ("radius_m", self.radius_m.is_some()),
            ("amplitude_m", self.amplitude_m.is_some()),
            ("cell_m", self.cell_m.is_some()),
            ("seed", self.seed.is_some()),
            ("file", self.file.is_some()),
            ("origin_xy_m", self.origin_xy_m.is_some()),
            ("scale_z", self.scale_z.is_some()),
        ];
        flags
            .iter()
            .filter(|(_, set)| *set)
            .map(|(name, _)| *name)
            .collect()
    }
}

fn allowed_fields(kind: SolidKind) -> &'static [&'static str] {
    match kind {
        SolidKind::Box => &["center_xy_m", "size_m", "yaw_rad"],
        SolidKind::Ramp => &["footprint", "rise", "low_z_m", "high_z_m"],
        SolidKind::Stairs => &["footprint", "rise", "steps", "height_m"],
        SolidKind::Cylinder => &["center_xy_m", "radius_m", "height_m"],
        SolidKind::RoughPatch => &["footprint", "amplitude_m", "cell_m", "seed"],
        SolidKind::Heightfield => &["file", "origin_xy_m", "cell_m", "scale_z"],
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEvent {
    at_s: f64,
    add: Option<RawSolid>,
    remove: Option<String>,
}

// ---------------------------------------------------------------------------------------
// Checks.

/// Converts raw contents to checked types; every error carries the origin and a path.
#[derive(Clone, Copy)]
pub(crate) struct Check<'a> {
    pub(crate) origin: &'a str,
    /// Directory relative heightfield files are resolved against.
    pub(crate) dir: &'a Path,
}

impl Check<'_> {
    pub(crate) fn err(&self, path: impl Into<String>, message: impl Into<String>) -> ScenarioError {
        ScenarioError::Invalid {
            origin: self.origin.to_owned(),
            path: path.into(),
            message: message.into(),
        }
    }

    fn parse(&self, text: &str) -> Result<RawScenario, ScenarioError> {
        let line_of = |span: Option<std::ops::Range<usize>>| {
            span.map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
        };
        let de = toml::Deserializer::parse(text).map_err(|e| {
            let at = line_of(e.span()).map_or("syntax".to_owned(), |l| format!("line {l}"));
            self.err(at, e.message().trim().to_owned())
        })?;
        serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.inner();
            let line = line_of(inner.span()).map_or(String::new(), |l| format!(" (line {l})"));
            let path = if path == "." {
                "(top level)".to_owned()
            } else {
                path
            };
            self.err(path, format!("{}{line}", inner.message().trim()))
        })
    }

    pub(crate) fn finite(&self, path: &str, v: f64) -> Result<f64, ScenarioError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(path, format!("must be a finite number, got {v}")))
        }
    }

    pub(crate) fn positive(&self, path: &str, v: f64) -> Result<f64, ScenarioError> {
        self.finite(path, v)?;
        if v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(path, format!("must be positive, got {v}")))
        }
    }

    fn non_negative(&self, path: &str, v: f64) -> Result<f64, ScenarioError> {
        self.finite(path, v)?;
        if v >= 0.0 {
            Ok(v)
        } else {
            Err(self.err(path, format!("must not be negative, got {v}")))
        }
    }

    /// A `[min, max]` pair with finite values and `min <= max` (`min < max` if `strict`).
    pub(crate) fn range(
        &self,
        path: &str,
        r: [f64; 2],
        strict: bool,
    ) -> Result<[f64; 2], ScenarioError> {
        self.finite(path, r[0])?;
        self.finite(path, r[1])?;
        let ok = if strict { r[0] < r[1] } else { r[0] <= r[1] };
        if ok {
            Ok(r)
        } else {
            Err(self.err(
                path,
                format!(
                    "must be [min, max] with min < max, got [{}, {}]",
                    r[0], r[1]
                ),
            ))
        }
    }

    fn rect(&self, path: &str, r: Rect) -> Result<Rect, ScenarioError> {
        self.range(&format!("{path}.x_m"), r.x_m, true)?;
        self.range(&format!("{path}.y_m"), r.y_m, true)?;
        Ok(r)
    }

    fn inside(&self, path: &str, area: &Rect, p: [f64; 2]) -> Result<[f64; 2], ScenarioError> {
        self.finite(path, p[0])?;
        self.finite(path, p[1])?;
        if area.contains(p[0], p[1]) {
            Ok(p)
        } else {
            Err(self.err(
                path,
                format!(
                    "({}, {}) lies outside the area x [{}, {}], y [{}, {}]",
                    p[0], p[1], area.x_m[0], area.x_m[1], area.y_m[0], area.y_m[1]
                ),
            ))
        }
    }

    fn scenario(
        &self,
        raw: RawScenario,
    ) -> Result<(Scenario, Option<RubbleGenerator>), ScenarioError> {
        if raw.name.trim().is_empty() {
            return Err(self.err("name", "must not be empty"));
        }
        let area = self.rect("area", raw.area)?;
        let map_resolution_m = self.positive("map_resolution_m", raw.map_resolution_m)?;
        let floor = Floor {
            height_m: self.finite("floor.height_m", raw.floor.height_m)?,
            texture_per_m2: self.non_negative("floor.texture", raw.floor.texture)?,
        };
        let walker = WalkerTask {
            start_xy_m: self.inside("walker.start_xy_m", &area, raw.walker.start_xy_m)?,
            start_yaw_rad: self.finite("walker.start_yaw_rad", raw.walker.start_yaw_rad)?,
            goal_xy_m: self.inside("walker.goal_xy_m", &area, raw.walker.goal_xy_m)?,
        };
        let drone = raw.drone.map(|d| self.drone(d, &area)).transpose()?;
        let solids = raw
            .solids
            .into_iter()
            .enumerate()
            .map(|(i, s)| self.solid(&format!("solids[{i}]"), s, &area, floor.height_m))
            .collect::<Result<Vec<_>, _>>()?;
        let events = self.events(raw.events, &solids, &area, floor.height_m)?;
        let generator = raw.generator.map(|g| g.checked(self)).transpose()?;
        let scenario = Scenario {
            name: raw.name,
            origin: self.origin.to_owned(),
            area,
            floor,
            map_resolution_m,
            solids,
            walker,
            drone,
            events,
            generated: None,
        };
        Ok((scenario, generator))
    }

    fn drone(&self, d: RawDrone, area: &Rect) -> Result<DronePlan, ScenarioError> {
        let route = match (d.lawnmower, d.waypoints_xy_m) {
            (Some(l), None) => DroneRoute::Lawnmower {
                area: self.rect(
                    "drone.lawnmower",
                    Rect {
                        x_m: l.x_m,
                        y_m: l.y_m,
                    },
                )?,
                line_spacing_m: self
                    .positive("drone.lawnmower.line_spacing_m", l.line_spacing_m)?,
            },
            (None, Some(w)) => {
                if w.len() < 2 {
                    return Err(self.err(
                        "drone.waypoints_xy_m",
                        format!("needs at least 2 waypoints, got {}", w.len()),
                    ));
                }
                for (i, p) in w.iter().enumerate() {
                    self.inside(&format!("drone.waypoints_xy_m[{i}]"), area, *p)?;
                }
                DroneRoute::Waypoints(w)
            }
            _ => {
                return Err(self.err(
                    "drone",
                    "give exactly one of `lawnmower` or `waypoints_xy_m`",
                ));
            }
        };
        let camera_pitch_rad = self.finite("drone.camera_pitch_rad", d.camera_pitch_rad)?;
        if camera_pitch_rad.abs() >= std::f64::consts::FRAC_PI_2 {
            return Err(self.err(
                "drone.camera_pitch_rad",
                format!("must be within ±π/2, got {camera_pitch_rad}"),
            ));
        }
        Ok(DronePlan {
            altitude_m: self.positive("drone.altitude_m", d.altitude_m)?,
            speed_mps: self.positive("drone.speed_mps", d.speed_mps)?,
            yaw_rate_radps: self.positive("drone.yaw_rate_radps", d.yaw_rate_radps)?,
            camera_pitch_rad,
            route,
        })
    }

    pub(crate) fn solid(
        &self,
        path: &str,
        s: RawSolid,
        area: &Rect,
        floor_m: f64,
    ) -> Result<Solid, ScenarioError> {
        let allowed = allowed_fields(s.kind);
        if let Some(extra) = s
            .present_fields()
            .into_iter()
            .find(|f| !allowed.contains(f))
        {
            return Err(self.err(
                format!("{path}.{extra}"),
                format!(
                    "not a field of a {:?} solid (its fields: {})",
                    s.kind,
                    allowed.join(", ")
                ),
            ));
        }
        let need = |name: &str| {
            self.err(
                format!("{path}.{name}"),
                format!("required for a {:?} solid", s.kind),
            )
        };
        let p = |name: &str| format!("{path}.{name}");
        let base_z_m = self.finite(&p("base_z_m"), s.base_z_m.unwrap_or(floor_m))?;
        let texture = s.texture.ok_or_else(|| need("texture"))?;
        let texture_per_m2 = self.non_negative(&p("texture"), texture)?;
        if let Some(id) = &s.id
            && id.trim().is_empty()
        {
            return Err(self.err(p("id"), "must not be empty"));
        }
        let footprint = |s: &RawSolid| -> Result<Rect, ScenarioError> {
            let r = self.rect(
                &p("footprint"),
                s.footprint.ok_or_else(|| need("footprint"))?,
            )?;
            self.inside(&p("footprint"), area, r.center())?;
            Ok(r)
        };
        let center = |s: &RawSolid| {
            self.inside(
                &p("center_xy_m"),
                area,
                s.center_xy_m.ok_or_else(|| need("center_xy_m"))?,
            )
        };
        let shape = match s.kind {
            SolidKind::Box => {
                let size_m = s.size_m.ok_or_else(|| need("size_m"))?;
                for v in size_m {
                    self.positive(&p("size_m"), v)?;
                }
                SolidShape::Box {
                    center_xy_m: center(&s)?,
                    base_z_m,
                    size_m,
                    yaw_rad: self.finite(&p("yaw_rad"), s.yaw_rad.unwrap_or(0.0))?,
                }
            }
            SolidKind::Ramp => {
                let low_z_m =
                    self.finite(&p("low_z_m"), s.low_z_m.ok_or_else(|| need("low_z_m"))?)?;
                let high_z_m =
                    self.finite(&p("high_z_m"), s.high_z_m.ok_or_else(|| need("high_z_m"))?)?;
                if low_z_m < base_z_m {
                    return Err(self.err(
                        p("low_z_m"),
                        format!("must not be below the base {base_z_m}, got {low_z_m}"),
                    ));
                }
                if high_z_m <= low_z_m {
                    return Err(self.err(
                        p("high_z_m"),
                        format!("must be above low_z_m {low_z_m}, got {high_z_m}"),
                    ));
                }
                SolidShape::Ramp {
                    footprint: footprint(&s)?,
                    rise: s.rise.ok_or_else(|| need("rise"))?,
                    base_z_m,
                    low_z_m,
                    high_z_m,
                }
            }
            SolidKind::Stairs => {
                let steps = s.steps.ok_or_else(|| need("steps"))?;
                if steps == 0 {
                    return Err(self.err(p("steps"), "must be at least 1, got 0"));
                }
                SolidShape::Stairs {
                    footprint: footprint(&s)?,
                    rise: s.rise.ok_or_else(|| need("rise"))?,
                    base_z_m,
                    steps,
                    height_m: self
                        .positive(&p("height_m"), s.height_m.ok_or_else(|| need("height_m"))?)?,
                }
            }
            SolidKind::Cylinder => SolidShape::Cylinder {
                center_xy_m: center(&s)?,
                base_z_m,
                radius_m: self
                    .positive(&p("radius_m"), s.radius_m.ok_or_else(|| need("radius_m"))?)?,
                height_m: self
                    .positive(&p("height_m"), s.height_m.ok_or_else(|| need("height_m"))?)?,
            },
            SolidKind::RoughPatch => {
                let rect = footprint(&s)?;
                let cell_m = self.positive(&p("cell_m"), s.cell_m.unwrap_or(0.1))?;
                if rect.size()[0] < cell_m || rect.size()[1] < cell_m {
                    return Err(self.err(
                        p("cell_m"),
                        format!("must not exceed the footprint's sides, got {cell_m}"),
                    ));
                }
                SolidShape::RoughPatch {
                    footprint: rect,
                    base_z_m,
                    amplitude_m: self.positive(
                        &p("amplitude_m"),
                        s.amplitude_m.ok_or_else(|| need("amplitude_m"))?,
                    )?,
                    cell_m,
                    seed: s.seed.unwrap_or(0),
                }
            }
            SolidKind::Heightfield => self.heightfield(path, &s, area, base_z_m)?,
        };
        Ok(Solid {
            id: s.id,
            texture_per_m2,
            shape,
        })
    }

    /// Reads the height file and checks the grid: the centre of the sampled rectangle
    /// inside the area, every surface value finite and not below the base.
    fn heightfield(
        &self,
        path: &str,
        s: &RawSolid,
        area: &Rect,
        base_z_m: f64,
    ) -> Result<SolidShape, ScenarioError> {
        let p = |name: &str| format!("{path}.{name}");
        let need = |name: &str| self.err(p(name), "required for a Heightfield solid");
        let file = s.file.as_ref().ok_or_else(|| need("file"))?;
        if file.trim().is_empty() {
            return Err(self.err(p("file"), "must not be empty"));
        }
        let origin_xy_m = s.origin_xy_m.ok_or_else(|| need("origin_xy_m"))?;
        self.finite(&p("origin_xy_m"), origin_xy_m[0])?;
        self.finite(&p("origin_xy_m"), origin_xy_m[1])?;
        let cell_m = self.positive(&p("cell_m"), s.cell_m.ok_or_else(|| need("cell_m"))?)?;
        let scale_z = self.finite(&p("scale_z"), s.scale_z.unwrap_or(1.0))?;
        let resolved = self.dir.join(file);
        let dem = |source| ScenarioError::Dem {
            origin: self.origin.to_owned(),
            path: p("file"),
            source,
        };
        let samples = HeightSamples::read(&resolved).map_err(dem)?;
        for (i, &line) in samples.lines.iter().enumerate() {
            for j in 0..samples.cols {
                let z = base_z_m + scale_z * samples.get(i, j);
                if !(z.is_finite() && z >= base_z_m) {
                    return Err(dem(crate::heightfield::DemError {
                        file: resolved.display().to_string(),
                        line,
                        message: format!(
                            "height {} of row {} gives a surface at {z} m, below base_z_m {base_z_m} m",
                            j + 1,
                            i + 1
                        ),
                    }));
                }
            }
        }
        let centre = [
            origin_xy_m[0] + 0.5 * (samples.cols - 1) as f64 * cell_m,
            origin_xy_m[1] + 0.5 * (samples.rows - 1) as f64 * cell_m,
        ];
        self.inside(&p("origin_xy_m"), area, centre)?;
        Ok(SolidShape::Heightfield {
            file: resolved,
            origin_xy_m,
            cell_m,
            scale_z,
            base_z_m,
            samples: Arc::new(samples),
        })
    }

    /// Events sorted by time; ids are unique over solids and added solids, and a removal
    /// names a solid that exists at that time.
    fn events(
        &self,
        raw: Vec<RawEvent>,
        solids: &[Solid],
        area: &Rect,
        floor_m: f64,
    ) -> Result<Vec<TimedEvent>, ScenarioError> {
        let mut ids: HashSet<String> = HashSet::new();
        for (i, s) in solids.iter().enumerate() {
            if let Some(id) = &s.id
                && !ids.insert(id.clone())
            {
                return Err(self.err(format!("solids[{i}].id"), format!("duplicate id `{id}`")));
            }
        }
        let mut events = Vec::with_capacity(raw.len());
        for (i, e) in raw.into_iter().enumerate() {
            let path = format!("events[{i}]");
            let at_s = self.non_negative(&format!("{path}.at_s"), e.at_s)?;
            let action = match (e.add, e.remove) {
                (Some(add), None) => {
                    let solid = self.solid(&format!("{path}.add"), add, area, floor_m)?;
                    if let Some(id) = &solid.id
                        && !ids.insert(id.clone())
                    {
                        return Err(
                            self.err(format!("{path}.add.id"), format!("duplicate id `{id}`"))
                        );
                    }
                    EventAction::Add(solid)
                }
                (None, Some(id)) => EventAction::Remove(id),
                _ => return Err(self.err(path, "give exactly one of `add` or `remove`")),
            };
            events.push((i, TimedEvent { at_s, action }));
        }
        events.sort_by(|a, b| a.1.at_s.total_cmp(&b.1.at_s));
        self.check_removals(&events, solids)?;
        Ok(events.into_iter().map(|(_, e)| e).collect())
    }

    fn check_removals(
        &self,
        events: &[(usize, TimedEvent)],
        solids: &[Solid],
    ) -> Result<(), ScenarioError> {
        let mut live: HashSet<&str> = solids.iter().filter_map(|s| s.id.as_deref()).collect();
        for (i, e) in events {
            match &e.action {
                EventAction::Add(s) => {
                    if let Some(id) = s.id.as_deref() {
                        live.insert(id);
                    }
                }
                EventAction::Remove(id) => {
                    if !live.remove(id.as_str()) {
                        return Err(self.err(
                            format!("events[{i}].remove"),
                            format!("no solid with id `{id}` exists at {} s", e.at_s),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

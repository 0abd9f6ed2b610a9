//! Vision for Tandem: the camera model both robots share, 256-bit binary descriptors, and
//! the geometry that turns keypoint observations into poses and landmarks: a
//! multi-index-hashing descriptor index, P3P, RANSAC PnP with refinement and covariance,
//! no-prior localization against a landmark map, and keyframe selection.

pub mod camera;
pub mod descriptor;
pub mod index;
pub mod keyframes;
pub mod localize;
pub mod p3p;
pub mod pnp;
pub mod synthetic;

pub use camera::{Camera, Distortion, Intrinsics};
pub use descriptor::Descriptor;
pub use keyframes::{InverseDepth, KeyframePolicy, KeyframeSelector, TrackedKeypoint};
pub use localize::{
    Keypoint, LocalizationError, LocalizationParams, Localizer, MapLandmark, PoseEstimate,
};

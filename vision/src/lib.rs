//! Vision for Tandem: the camera model both robots share, 256-bit binary descriptors, and
//! the geometry that turns keypoint observations into poses and landmarks.

pub mod camera;
pub mod descriptor;

pub use camera::{Camera, Distortion, Intrinsics};
pub use descriptor::Descriptor;

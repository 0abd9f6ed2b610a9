//! Conversions between wire types and the domain types of `terrain` and `nalgebra`, so
//! that programs never hand-copy fields across the boundary. Wire data reaching these
//! functions has passed [`crate::Validate`], so they cannot fail.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use terrain::{CellUpdate, GridGeometry, QuadraticSigma, RangeNoiseModel};

use crate::{CellWire, GridGeometryWire, NoiseParams, PoseWithCovariance};

/// The pose part of a pose with covariance (`map_from_x`).
pub fn isometry(pose: &PoseWithCovariance) -> Isometry3<f64> {
    rigid(pose.translation_m, pose.rotation)
}

/// A pose with a 6×6 covariance over `(x, y, z, roll, pitch, yaw)`, row-major.
pub fn pose_with_covariance(pose: &Isometry3<f64>, covariance: [f64; 36]) -> PoseWithCovariance {
    let (translation_m, rotation) = rigid_to_wire(pose);
    PoseWithCovariance {
        translation_m,
        rotation,
        covariance,
    }
}

pub fn noise_model(noise: &NoiseParams) -> RangeNoiseModel {
    let sigma = |c: [f32; 3]| QuadraticSigma {
        c0_m: c[0],
        c1: c[1],
        c2_per_m: c[2],
    };
    RangeNoiseModel {
        along_ray: sigma(noise.along),
        lateral: sigma(noise.lateral),
    }
}

pub fn noise_params(model: &RangeNoiseModel) -> NoiseParams {
    let coeffs = |s: QuadraticSigma| [s.c0_m, s.c1, s.c2_per_m];
    NoiseParams {
        along: coeffs(model.along_ray),
        lateral: coeffs(model.lateral),
    }
}

pub fn geometry(wire: &GridGeometryWire) -> GridGeometry {
    GridGeometry {
        resolution_m: wire.resolution_m,
        origin_m: wire.origin_m,
        cols: wire.cols,
        rows: wire.rows,
    }
}

pub fn geometry_to_wire(g: &GridGeometry) -> GridGeometryWire {
    GridGeometryWire {
        resolution_m: g.resolution_m,
        origin_m: g.origin_m,
        cols: g.cols,
        rows: g.rows,
    }
}

/// Wire cells (validated: in range of `g`) as terrain cell updates.
pub fn cell_updates(g: &GridGeometry, cells: &[CellWire]) -> Vec<CellUpdate> {
    cells
        .iter()
        .map(|c| CellUpdate {
            cell: g.from_linear(c.index as usize),
            height_m: c.height_m,
            variance_m2: c.variance_m2,
        })
        .collect()
}

/// Terrain cell updates as wire cells, sorted by index without duplicates.
pub fn cells_to_wire(g: &GridGeometry, cells: &[CellUpdate]) -> Vec<CellWire> {
    let mut wire: Vec<CellWire> = cells
        .iter()
        .map(|c| CellWire {
            index: g.linear(c.cell) as u32,
            height_m: c.height_m,
            variance_m2: c.variance_m2,
        })
        .collect();
    crate::normalize_cells(&mut wire);
    wire
}

/// The wire form of a camera calibration.
pub fn camera_to_wire(camera: &vision::Camera) -> crate::CameraWire {
    let k = &camera.intrinsics;
    let d = &camera.distortion;
    crate::CameraWire {
        width_px: k.width_px,
        height_px: k.height_px,
        projection: [k.fx_px, k.fy_px, k.cx_px, k.cy_px],
        distortion: [d.k1, d.k2, d.p1, d.p2],
        max_radius: camera.max_radius,
    }
}

/// The camera a validated calibration describes.
pub fn camera(wire: &crate::CameraWire) -> vision::Camera {
    let [fx_px, fy_px, cx_px, cy_px] = wire.projection;
    let [k1, k2, p1, p2] = wire.distortion;
    vision::Camera {
        intrinsics: vision::Intrinsics {
            width_px: wire.width_px,
            height_px: wire.height_px,
            fx_px,
            fy_px,
            cx_px,
            cy_px,
        },
        distortion: vision::Distortion { k1, k2, p1, p2 },
        max_radius: wire.max_radius,
    }
}

/// `(translation, quaternion w x y z)` of a rigid transform.
pub fn rigid_to_wire(pose: &Isometry3<f64>) -> ([f64; 3], [f64; 4]) {
    let q = pose.rotation.quaternion();
    let t = pose.translation.vector;
    ([t.x, t.y, t.z], [q.w, q.i, q.j, q.k])
}

/// Inverse of [`rigid_to_wire`] for validated data.
pub fn rigid(translation_m: [f64; 3], rotation: [f64; 4]) -> Isometry3<f64> {
    let [w, x, y, z] = rotation;
    let [tx, ty, tz] = translation_m;
    Isometry3::from_parts(
        Translation3::new(tx, ty, tz),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    )
}

/// A 6×6 covariance as the wire's row-major array.
pub fn covariance_to_wire(covariance: &nalgebra::Matrix6<f64>) -> [f64; 36] {
    let mut out = [0.0; 36];
    for r in 0..6 {
        for c in 0..6 {
            out[r * 6 + c] = 0.5 * (covariance[(r, c)] + covariance[(c, r)]);
        }
    }
    out
}

/// The wire's row-major covariance as a matrix.
pub fn covariance(values: &[f64; 36]) -> nalgebra::Matrix6<f64> {
    nalgebra::Matrix6::from_row_slice(values)
}

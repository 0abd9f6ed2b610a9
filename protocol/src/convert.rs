//! Conversions between wire types and the domain types of `terrain` and `nalgebra`, so
//! that programs never hand-copy fields across the boundary. Wire data reaching these
//! functions has passed [`crate::Validate`], so they cannot fail.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use terrain::{CellUpdate, GridGeometry, QuadraticSigma, RangeNoiseModel};

use crate::{CellWire, GridGeometryWire, NoiseParams, PoseWithCovariance};

/// The pose part of a pose with covariance (`map_from_x`).
pub fn isometry(pose: &PoseWithCovariance) -> Isometry3<f64> {
    let [w, x, y, z] = pose.rotation;
    let [tx, ty, tz] = pose.translation_m;
    Isometry3::from_parts(
        Translation3::new(tx, ty, tz),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    )
}

/// A pose with a 6×6 covariance over `(x, y, z, roll, pitch, yaw)`, row-major.
pub fn pose_with_covariance(pose: &Isometry3<f64>, covariance: [f64; 36]) -> PoseWithCovariance {
    let q = pose.rotation.quaternion();
    let t = pose.translation.vector;
    PoseWithCovariance {
        translation_m: [t.x, t.y, t.z],
        rotation: [q.w, q.i, q.j, q.k],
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

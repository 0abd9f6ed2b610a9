//! Errors of figure validation and PNG output.

use std::path::PathBuf;

/// Why a figure or chart was not written.
#[derive(Debug, thiserror::Error)]
pub enum PictureError {
    #[error("raster has {len} values for {cols} x {rows} cells")]
    RasterSize { cols: u32, rows: u32, len: usize },
    #[error(
        "raster resolution {resolution_m} m or origin {origin_m:?} m is not finite and positive"
    )]
    RasterGeometry {
        resolution_m: f64,
        origin_m: [f64; 2],
    },
    #[error("value range ({lo}, {hi}) is not finite and increasing")]
    ValueRange { lo: f32, hi: f32 },
    #[error("scale {px_per_m} px/m is not finite and positive")]
    Scale { px_per_m: f64 },
    #[error("image side of {side_px} px is outside 1..={max_px} px")]
    Size { side_px: f64, max_px: u32 },
    #[error("writing {path}: {source}")]
    Write {
        path: PathBuf,
        source: image::ImageError,
    },
}

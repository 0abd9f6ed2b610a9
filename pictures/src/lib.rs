//! PNG pictures a Tandem mission leaves behind: top-view maps (elevation,
//! traversability) with paths, markers, colour bar, scale bar and legend, like the
//! paper's Fig. 6-8, and line charts over time like its Fig. 9.
//!
//! Text uses a built-in bitmap font: `image` has no text rendering and no font file can
//! be assumed on the machine.
#![deny(clippy::unwrap_used)]

mod canvas;
mod colormap;
mod error;
mod figure;
mod font;
mod legend;
mod series;
mod ticks;

pub use colormap::Colormap;
pub use error::PictureError;
pub use figure::{
    DEFAULT_PX_PER_M, Figure, MAX_MAP_SIDE_PX, Marker, MarkerKind, Polyline, Raster, render,
    save_png, save_png_with_scale,
};
pub use series::{
    MAX_PLOT_SIDE_PX, MIN_PLOT_SIDE_PX, Series, SeriesPlot, render_series_plot, save_series_png,
};

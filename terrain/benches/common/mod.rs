//! Shared setup of the terrain benches: the scaffold geometry and a plain timer.

use std::time::{Duration, Instant};

use nalgebra::Point2;
use terrain::GridGeometry;

/// The scaffold mission area: 9 × 5 m at 4 cm (225 × 125 cells).
pub fn scaffold_geometry() -> GridGeometry {
    GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(9.0, 5.0), 0.04)
}

/// Fastest single run of `f` within `budget` (at least 3 runs): on a shared machine the
/// minimum is the estimate least disturbed by other processes.
pub fn min_time(budget: Duration, mut f: impl FnMut()) -> Duration {
    f();
    let start = Instant::now();
    let mut best = Duration::MAX;
    let mut runs = 0_u32;
    while start.elapsed() < budget || runs < 3 {
        let t = Instant::now();
        f();
        best = best.min(t.elapsed());
        runs += 1;
    }
    best
}

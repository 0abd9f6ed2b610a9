use super::*;
use crate::canvas::is_blank;

const PX_PER_M: f64 = 100.0;

fn pixel(image: &RgbImage, p: [f64; 2]) -> [u8; 3] {
    image.get_pixel(p[0] as u32, p[1] as u32).0
}

/// A 4 x 3 grid of 0.5 m cells with its south-west corner at (10, 20) m.
fn raster(values: &[f32]) -> Raster<'_> {
    Raster {
        cols: 4,
        rows: 3,
        resolution_m: 0.5,
        origin_m: [10.0, 20.0],
        values,
    }
}

fn figure<'a>(raster: Option<Raster<'a>>, colormap: Colormap) -> Figure<'a> {
    Figure {
        title: "test".into(),
        raster,
        colormap,
        value_range: Some((0.0, 1.0)),
        scale_label: "value".into(),
        polylines: Vec::new(),
        markers: Vec::new(),
    }
}

/// The image position of the centre of cell (`col`, `row`) of [`raster`], worked out
/// by hand: 0.5 m cells at 100 px/m are 50 px, and rows count from the south.
fn cell_centre_px(layout: &Layout, col: u32, row: u32) -> [f64; 2] {
    [
        layout.map.x0 as f64 + 50.0 * f64::from(col) + 25.0,
        layout.map.y0 as f64 + 50.0 * f64::from(3 - 1 - row) + 25.0,
    ]
}

#[test]
fn a_known_cell_shows_its_colormap_colour_at_its_pixels() {
    let mut values = vec![0.0; 12];
    values[4 + 2] = 0.8; // col 2, row 1
    let fig = figure(Some(raster(&values)), Colormap::Viridis);
    let layout = Layout::new(&fig, PX_PER_M);
    assert_eq!((layout.map.width(), layout.map.height()), (200, 150));
    let image = render(&fig, PX_PER_M);
    let centre = cell_centre_px(&layout, 2, 1);
    assert_eq!(pixel(&image, centre), Colormap::Viridis.colour(0.8));
    // The whole 50 x 50 px block is the cell's colour; the neighbours are not.
    for d in [-24.0, 24.0] {
        assert_eq!(
            pixel(&image, [centre[0] + d, centre[1] + d]),
            Colormap::Viridis.colour(0.8)
        );
        assert_eq!(
            pixel(&image, [centre[0] + 2.0 * d, centre[1]]),
            Colormap::Viridis.colour(0.0)
        );
    }
    // The layout's own world-to-pixel map agrees: cell (2, 1) is centred at (11.25, 20.75) m.
    assert_eq!(layout.to_px([11.25, 20.75]), centre);
}

#[test]
fn north_is_up_row_zero_is_drawn_at_the_bottom() {
    let mut values = vec![0.0; 12];
    values[..4].fill(1.0); // row 0, the south edge
    let fig = figure(Some(raster(&values)), Colormap::RedYellowGreen);
    let layout = Layout::new(&fig, PX_PER_M);
    let image = render(&fig, PX_PER_M);
    let bottom = layout.map.y1 - 1;
    let top = layout.map.y0;
    for x in layout.map.x0..layout.map.x1 {
        assert_eq!(
            pixel(&image, [x as f64, bottom as f64]),
            Colormap::RedYellowGreen.colour(1.0)
        );
        assert_eq!(
            pixel(&image, [x as f64, top as f64]),
            Colormap::RedYellowGreen.colour(0.0)
        );
    }
}

#[test]
fn nan_and_missing_cells_are_light_grey() {
    let mut values = vec![0.5; 11]; // one value short of 4 x 3
    values[0] = f32::NAN;
    let mut fig = figure(Some(raster(&values)), Colormap::Viridis);
    fig.value_range = None;
    let layout = Layout::new(&fig, PX_PER_M);
    let image = render(&fig, PX_PER_M);
    assert_eq!(pixel(&image, cell_centre_px(&layout, 0, 0)), UNKNOWN);
    assert_eq!(pixel(&image, cell_centre_px(&layout, 3, 2)), UNKNOWN);
    // All known values are 0.5: the automatic range is widened around it.
    assert_eq!(
        pixel(&image, cell_centre_px(&layout, 1, 0)),
        Colormap::Viridis.colour(0.5)
    );
    assert!(matches!(
        fig.validate(PX_PER_M),
        Err(PictureError::RasterSize {
            cols: 4,
            rows: 3,
            len: 11
        })
    ));
}

#[test]
fn automatic_range_maps_the_extremes_to_the_colormap_ends() {
    let values: Vec<f32> = (0..12).map(|i| -2.0 + 0.5 * i as f32).collect();
    let mut fig = figure(Some(raster(&values)), Colormap::Viridis);
    fig.value_range = None;
    let layout = Layout::new(&fig, PX_PER_M);
    let image = render(&fig, PX_PER_M);
    assert_eq!(
        pixel(&image, cell_centre_px(&layout, 0, 0)),
        Colormap::Viridis.colour(0.0)
    );
    assert_eq!(
        pixel(&image, cell_centre_px(&layout, 3, 2)),
        Colormap::Viridis.colour(1.0)
    );
    let bar = layout.bar.as_ref().map(|b| b.labels.clone());
    assert_eq!(
        bar,
        Some(["3.50".to_string(), "0.75".to_string(), "-2.00".to_string()])
    );
}

#[test]
fn colour_bar_ends_show_the_colormap_ends() {
    for colormap in [Colormap::Viridis, Colormap::RedYellowGreen] {
        let values = vec![0.0; 12];
        let fig = figure(Some(raster(&values)), colormap);
        let layout = Layout::new(&fig, PX_PER_M);
        let Some(bar) = &layout.bar else {
            panic!("a raster figure has a colour bar")
        };
        let image = render(&fig, PX_PER_M);
        let x = ((bar.rect.x0 + bar.rect.x1) / 2) as f64;
        assert_eq!(pixel(&image, [x, bar.rect.y0 as f64]), colormap.colour(1.0));
        assert_eq!(
            pixel(&image, [x, (bar.rect.y1 - 1) as f64]),
            colormap.colour(0.0)
        );
        assert_eq!(
            pixel(&image, [x, bar.row_of(0.5) as f64]),
            colormap.colour(0.5)
        );
        // The bar sits right of the map, at least as tall as the minimum.
        assert!(bar.rect.x0 > layout.map.x1 && bar.rect.height() >= MIN_BAR_H);
        // Tick labels are drawn right of each tick.
        let tick_label = PxRect::new(bar.rect.x1 + TICK_LEN + 6, bar.row_of(0.5) - 8, 40, 16);
        assert!(!is_blank(&image, tick_label, BACKGROUND));
    }
}

#[test]
fn polyline_passes_through_the_pixels_of_its_map_points() {
    let values = vec![0.0; 12];
    let mut fig = figure(Some(raster(&values)), Colormap::Viridis);
    let colour = [255, 0, 255];
    let (a, b) = ([10.2, 20.3], [11.8, 21.2]);
    fig.polylines.push(Polyline {
        points_m: vec![a, b],
        colour,
        width_px: 3,
        label: "path".into(),
    });
    let layout = Layout::new(&fig, PX_PER_M);
    let image = render(&fig, PX_PER_M);
    // By hand: x 10.2 m is 20 px east of the west edge, y 20.3 m is 120 px below the
    // north edge (21.5 m); (11.8, 21.2) is at (180, 30).
    let (pa, pb) = ([20.0, 120.0], [180.0, 30.0]);
    for i in 0..=16 {
        let t = f64::from(i) / 16.0;
        let p = [
            layout.map.x0 as f64 + pa[0] + (pb[0] - pa[0]) * t,
            layout.map.y0 as f64 + pa[1] + (pb[1] - pa[1]) * t,
        ];
        assert_eq!(pixel(&image, p), colour, "t = {t}");
    }
    // A map pixel well off the line keeps the raster colour.
    let off = [layout.map.x0 as f64 + 20.0, layout.map.y0 as f64 + 30.0];
    assert_eq!(pixel(&image, off), Colormap::Viridis.colour(0.0));
}

#[test]
fn markers_are_drawn_at_their_positions_and_listed_in_the_legend() {
    let values = vec![0.0; 12];
    let mut fig = figure(Some(raster(&values)), Colormap::Viridis);
    let kinds = [MarkerKind::Start, MarkerKind::Goal, MarkerKind::Event];
    let colours = [[250, 0, 0], [0, 250, 0], [0, 0, 250]];
    for (i, (kind, colour)) in kinds.into_iter().zip(colours).enumerate() {
        let at_m = [10.5 + 0.5 * i as f64, 20.5];
        fig.markers.push(Marker {
            at_m,
            kind,
            colour,
            label: format!("m{i}"),
        });
    }
    fig.markers.push(Marker {
        at_m: [11.0, 21.0],
        kind: MarkerKind::Circle { radius_m: 0.2 },
        colour: [250, 250, 0],
        label: String::new(),
    });
    let layout = Layout::new(&fig, PX_PER_M);
    let image = render(&fig, PX_PER_M);
    for (i, colour) in colours.iter().enumerate() {
        let centre = [
            layout.map.x0 as f64 + 50.0 + 50.0 * i as f64,
            layout.map.y0 as f64 + 100.0,
        ];
        assert_eq!(pixel(&image, centre), *colour, "marker {i}");
    }
    // The circle's ring lies 0.2 m = 20 px from its centre, which stays raster coloured.
    let circle = [layout.map.x0 as f64 + 100.0, layout.map.y0 as f64 + 50.0];
    assert_eq!(pixel(&image, [circle[0] + 20.0, circle[1]]), [250, 250, 0]);
    assert_eq!(pixel(&image, circle), Colormap::Viridis.colour(0.0));
    // The event's label is written on the map beside its triangle.
    let event = [layout.map.x0 as f64 + 150.0, layout.map.y0 as f64 + 100.0];
    let label_area = PxRect::new(event[0] as i64 + 10, event[1] as i64 - 40, 40, 30);
    assert!(
        image
            .enumerate_pixels()
            .any(|(x, y, p)| { label_area.contains(i64::from(x), i64::from(y)) && p.0 == INK })
    );
    // Three labelled markers in the legend; the unlabelled circle is left out.
    assert_eq!(fig.legend_entries().len(), 3);
    let (corners, _) = legend::flow(&fig.legend_entries(), layout.legend_width);
    for (corner, colour) in corners.iter().zip(colours) {
        let c = legend::swatch_centre([
            layout.legend_at[0] + corner[0],
            layout.legend_at[1] + corner[1],
        ]);
        assert_eq!(pixel(&image, c), colour);
    }
}

#[test]
fn title_and_scale_bar_are_drawn_where_the_layout_puts_them() {
    let values = vec![0.0; 12];
    let fig = figure(Some(raster(&values)), Colormap::Viridis);
    let layout = Layout::new(&fig, PX_PER_M);
    let image = render(&fig, PX_PER_M);
    let title_w = i64::from(font::text_width("test", TITLE_SCALE));
    let title = PxRect::new(
        MARGIN,
        MARGIN,
        title_w,
        i64::from(font::text_height(TITLE_SCALE)),
    );
    assert!(!is_blank(&image, title, BACKGROUND));
    // At 100 px/m the 1 m scale bar is 100 px of ink.
    assert_eq!(layout.scale_bar_m, 1.0);
    let [x, y] = layout.scale_bar_at;
    let row = y + SCALE_BAR_THICK / 2;
    assert!((x..x + 100).all(|x| pixel(&image, [x as f64, row as f64]) == INK));
    assert_eq!(pixel(&image, [(x + 101) as f64, row as f64]), BACKGROUND);
}

#[test]
fn figure_without_raster_spans_its_overlays() {
    let mut fig = figure(None, Colormap::Viridis);
    let colour = [0, 0, 0];
    fig.polylines.push(Polyline {
        points_m: vec![[-1.0, 2.0], [3.0, 4.0]],
        colour,
        width_px: 2,
        label: "drone".into(),
    });
    let layout = Layout::new(&fig, 50.0);
    assert!(layout.bar.is_none());
    // 4 x 2 m of path plus 0.5 m each side at 50 px/m.
    assert_eq!((layout.map.width(), layout.map.height()), (250, 150));
    let image = render(&fig, 50.0);
    assert_eq!(pixel(&image, layout.to_px([1.0, 3.0])), colour);
    assert_eq!(
        layout.to_px([-1.5, 4.5]),
        [layout.map.x0 as f64, layout.map.y0 as f64]
    );
}

#[test]
fn bad_input_renders_without_panicking_and_fails_validation() {
    let values = vec![0.0; 12];
    let mut fig = figure(Some(raster(&values)), Colormap::Viridis);
    assert!(fig.validate(PX_PER_M).is_ok());
    for px_per_m in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            fig.validate(px_per_m),
            Err(PictureError::Scale { .. })
        ));
        let image = render(&fig, px_per_m);
        assert_eq!(
            Layout::new(&fig, px_per_m).map.width(),
            200,
            "falls back to {DEFAULT_PX_PER_M} px/m"
        );
        assert!(image.width() > 200);
    }
    // A scale that would make a huge image is lowered to the side limit.
    assert!(matches!(
        fig.validate(1.0e6),
        Err(PictureError::Size { .. })
    ));
    let layout = Layout::new(&fig, 1.0e6);
    assert_eq!(layout.map.width(), i64::from(MAX_MAP_SIDE_PX));
    fig.value_range = Some((1.0, 1.0));
    assert!(matches!(
        fig.validate(PX_PER_M),
        Err(PictureError::ValueRange { .. })
    ));
    fig.value_range = None;
    let bad = Raster {
        resolution_m: f64::NAN,
        ..raster(&values)
    };
    fig.raster = Some(bad);
    assert!(matches!(
        fig.validate(PX_PER_M),
        Err(PictureError::RasterGeometry { .. })
    ));
    let _ = render(&fig, PX_PER_M);
    fig.raster = Some(Raster {
        cols: u32::MAX,
        rows: 1,
        ..raster(&values)
    });
    assert!(matches!(
        fig.validate(PX_PER_M),
        Err(PictureError::RasterSize { .. })
    ));
    let image = render(&fig, PX_PER_M);
    assert!(image.width() <= MAX_MAP_SIDE_PX + 400);
}

#[test]
fn save_png_writes_a_decodable_png_of_the_rendered_image() {
    let values = vec![0.25; 12];
    let fig = figure(Some(raster(&values)), Colormap::RedYellowGreen);
    let path = std::env::temp_dir().join(format!("pictures-test-{}.png", std::process::id()));
    save_png(&fig, &path).expect("writes");
    let decoded = image::open(&path).expect("decodes").to_rgb8();
    std::fs::remove_file(&path).ok();
    assert_eq!(decoded, render(&fig, DEFAULT_PX_PER_M));
    let missing_dir = std::env::temp_dir()
        .join("pictures-no-such-dir")
        .join("x.png");
    assert!(matches!(
        save_png(&fig, &missing_dir),
        Err(PictureError::Write { .. })
    ));
}

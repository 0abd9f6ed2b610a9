use super::*;
use crate::canvas::is_blank;

fn pixel(image: &RgbImage, p: [f64; 2]) -> [u8; 3] {
    image.get_pixel(p[0] as u32, p[1] as u32).0
}

fn plot(series: Vec<Series>) -> SeriesPlot {
    SeriesPlot {
        title: "features".into(),
        x_label: "time [s]".into(),
        y_label: "matched".into(),
        x_range: None,
        y_range: None,
        series,
    }
}

fn series(label: &str, colour: [u8; 3], points: Vec<[f64; 2]>) -> Series {
    Series {
        label: label.into(),
        colour,
        points,
    }
}

#[test]
fn automatic_axes_span_the_data_on_nice_ticks() {
    let p = plot(vec![series(
        "a",
        [200, 0, 0],
        vec![[3.0, 4.0], [187.0, 23.0]],
    )]);
    let layout = PlotLayout::new(&p, [1000, 400]);
    assert!(layout.x.lo <= 3.0 && layout.x.hi >= 187.0);
    assert!(layout.y.lo <= 4.0 && layout.y.hi >= 23.0);
    // Limits fall on the first and last tick.
    for axis in [&layout.x, &layout.y] {
        assert_eq!(axis.ticks.first().map(|t| t.0), Some(axis.lo));
        assert_eq!(axis.ticks.last().map(|t| t.0), Some(axis.hi));
    }
    let x_labels: Vec<&str> = layout.x.ticks.iter().map(|(_, l)| l.as_str()).collect();
    // About 880 px of axis asks for 7 ticks over 184 s: 26.3 s rounds up to a 50 s step.
    assert_eq!(x_labels, ["0", "50", "100", "150", "200"]);
}

#[test]
fn a_data_point_lands_on_the_expected_pixel() {
    let colour = [0, 0, 230];
    let mut p = plot(vec![series("a", colour, vec![[0.0, 0.0], [100.0, 10.0]])]);
    p.x_range = Some((0.0, 100.0));
    p.y_range = Some((0.0, 10.0));
    let layout = PlotLayout::new(&p, [800, 400]);
    let r = layout.plot;
    // By hand: the line runs from the bottom-left to the top-right corner of the axes.
    assert_eq!(layout.to_px([0.0, 0.0]), [r.x0 as f64, r.y1 as f64]);
    assert_eq!(layout.to_px([100.0, 10.0]), [r.x1 as f64, r.y0 as f64]);
    let image = render_series_plot(&p, [800, 400]);
    for t in [0.25, 0.5, 0.75] {
        let at = [
            r.x0 as f64 + t * r.width() as f64,
            r.y1 as f64 - t * r.height() as f64,
        ];
        assert_eq!(pixel(&image, at), colour, "t = {t}");
    }
    // Given limits are kept exactly and the ticks stay inside them.
    assert_eq!((layout.y.lo, layout.y.hi), (0.0, 10.0));
    assert!(layout.y.ticks.iter().all(|(v, _)| (0.0..=10.0).contains(v)));
}

#[test]
fn non_finite_points_break_the_line() {
    let colour = [0, 150, 0];
    let points = vec![
        [0.0, 1.0],
        [1.0, 1.0],
        [f64::NAN, 1.0],
        [2.0, 1.0],
        [3.0, 1.0],
    ];
    let mut p = plot(vec![series("", colour, points)]);
    p.y_range = Some((0.0, 2.0));
    let layout = PlotLayout::new(&p, [600, 300]);
    let image = render_series_plot(&p, [600, 300]);
    let y = layout.to_px([0.0, 1.0])[1];
    let gap = layout.to_px([1.5, 1.0])[0];
    assert_eq!(pixel(&image, [layout.to_px([0.5, 1.0])[0], y]), colour);
    assert_eq!(pixel(&image, [layout.to_px([2.5, 1.0])[0], y]), colour);
    assert_ne!(pixel(&image, [gap, y]), colour);
    // An unlabelled series is not in the legend.
    assert!(legend_entries(&p).is_empty());
}

#[test]
fn ticks_labels_and_legend_are_drawn() {
    let colours = [[200, 0, 0], [0, 0, 200]];
    let p = plot(vec![
        series("observed", colours[0], vec![[0.0, 0.0], [10.0, 5.0]]),
        series("observable", colours[1], vec![[0.0, 5.0], [10.0, 0.0]]),
    ]);
    let layout = PlotLayout::new(&p, [700, 350]);
    let image = render_series_plot(&p, [700, 350]);
    let r = layout.plot;
    let text_h = i64::from(font::text_height(TEXT_SCALE));
    for (v, label) in &layout.x.ticks {
        let x = layout.to_px([*v, 0.0])[0].round() as i64;
        assert_eq!(
            pixel(&image, [x as f64, (r.y1 + 2) as f64]),
            INK,
            "x tick {label}"
        );
        let w = i64::from(font::text_width(label, TEXT_SCALE));
        let area = PxRect::new(x - w / 2, r.y1 + TICK_LEN + 6, w, text_h);
        assert!(!is_blank(&image, area, BACKGROUND), "x label {label}");
    }
    for (v, label) in &layout.y.ticks {
        let y = layout.to_px([0.0, *v])[1].round() as i64;
        assert_eq!(
            pixel(&image, [(r.x0 - 3) as f64, y as f64]),
            INK,
            "y tick {label}"
        );
    }
    let (corners, _) = legend::flow(&legend_entries(&p), layout.legend_width);
    for (corner, colour) in corners.iter().zip(colours) {
        let c = legend::swatch_centre([
            layout.legend_at[0] + corner[0],
            layout.legend_at[1] + corner[1],
        ]);
        assert_eq!(pixel(&image, c), colour);
    }
    assert!(layout.legend_at[1] + 30 <= i64::from(image.height()));
}

#[test]
fn degenerate_input_renders_and_sizes_are_clamped() {
    let empty = plot(Vec::new());
    let image = render_series_plot(&empty, [10, 100_000]);
    assert_eq!(
        (image.width(), image.height()),
        (MIN_PLOT_SIDE_PX, MAX_PLOT_SIDE_PX)
    );
    let flat = plot(vec![series("flat", [1, 2, 3], vec![[5.0, 7.0]; 3])]);
    let layout = PlotLayout::new(&flat, [400, 300]);
    assert!(layout.x.lo < 5.0 && layout.x.hi > 5.0 && layout.y.lo < 7.0 && layout.y.hi > 7.0);
    let image = render_series_plot(&flat, [400, 300]);
    assert_eq!(pixel(&image, layout.to_px([5.0, 7.0])), [1, 2, 3]);
    let mut absurd = plot(vec![series(
        "x",
        [0; 3],
        vec![[f64::MAX, f64::MIN], [f64::INFINITY, 0.0]],
    )]);
    absurd.x_range = Some((3.0, f64::NAN));
    let _ = render_series_plot(&absurd, [400, 300]);
}

#[test]
fn save_series_png_rejects_sizes_it_would_clamp() {
    let p = plot(vec![series("a", [200, 0, 0], vec![[0.0, 0.0], [1.0, 1.0]])]);
    let path = std::env::temp_dir().join(format!("pictures-series-{}.png", std::process::id()));
    assert!(matches!(
        save_series_png(&p, [10, 300], &path),
        Err(PictureError::Size { .. })
    ));
    save_series_png(&p, [500, 300], &path).expect("writes");
    let decoded = image::open(&path).expect("decodes").to_rgb8();
    std::fs::remove_file(&path).ok();
    assert_eq!(decoded, render_series_plot(&p, [500, 300]));
}

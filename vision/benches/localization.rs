//! One no-prior localization query (index look-up of every keypoint of a 400-keypoint
//! frame, P3P-RANSAC on at most 25 matches, LM refinement) against a 10,000-landmark map,
//! with same-run references: brute-force matching, and OpenCV's `solvePnPRansac` (P3P,
//! one thread) on the very same correspondences through `benches/opencv_pnp.py`.

use std::hint::black_box;
use std::process::Command;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use vision::index::brute_force_nearest_two;
use vision::localize::{Keypoint, LocalizationParams, Localizer};
use vision::p3p;
use vision::pnp::{self, Correspondence};
use vision::synthetic::{LocalizationProblem, SceneParams, View};
use vision::{Camera, Descriptor};

const LANDMARKS: usize = 10_000;
const KEYPOINTS: usize = 400;
const VIEWS: u64 = 100;

struct Setup {
    camera: Camera,
    localizer: Localizer,
    views: Vec<View>,
}

fn setup(params: &SceneParams) -> Setup {
    let problem = LocalizationProblem::generate_with(42, LANDMARKS, KEYPOINTS, params);
    let views = (0..VIEWS)
        .map(|s| problem.scene.view(&problem.camera, 1000 + s, KEYPOINTS))
        .collect();
    Setup {
        camera: problem.camera,
        localizer: Localizer::new(problem.scene.landmarks),
        views,
    }
}

/// Median over views of the fastest of `repeats` runs of `f` on each view, microseconds
/// (the fastest run filters out preemption on a shared machine).
fn median_us<T>(views: &[View], repeats: usize, mut f: impl FnMut(&View) -> T) -> f64 {
    let mut per_view: Vec<f64> = views
        .iter()
        .map(|v| {
            (0..repeats)
                .map(|_| {
                    let t = Instant::now();
                    black_box(f(v));
                    t.elapsed().as_secs_f64() * 1e6
                })
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    per_view.sort_by(f64::total_cmp);
    per_view[per_view.len() / 2]
}

fn correspondences(s: &Setup, v: &View, params: &LocalizationParams) -> Vec<Correspondence> {
    s.localizer
        .matches(&v.keypoints, params)
        .iter()
        .filter_map(|m| {
            let lm = &s.localizer.landmarks()[m.landmark];
            Correspondence::new(&s.camera, v.keypoints[m.keypoint].pixel, lm.position)
        })
        .collect()
}

fn brute_force_matches(descriptors: &[Descriptor], keypoints: &[Keypoint], max: u32) -> usize {
    keypoints
        .iter()
        .filter(|k| {
            brute_force_nearest_two(descriptors, &k.descriptor, max)
                .best
                .is_some()
        })
        .count()
}

fn report(s: &Setup) {
    let params = LocalizationParams::default();
    let mut ok = 0;
    let mut pos_err = Vec::new();
    for v in &s.views {
        if let Ok(est) = s.localizer.localize(&s.camera, &v.keypoints, &params) {
            ok += 1;
            pos_err.push(
                (est.world_from_camera.translation.vector - v.world_from_camera.translation.vector)
                    .norm(),
            );
        }
    }
    pos_err.sort_by(f64::total_cmp);
    let query = median_us(&s.views, 5, |v| {
        s.localizer.localize(&s.camera, &v.keypoints, &params)
    });
    let single = median_us(&s.views, 1, |v| {
        s.localizer.localize(&s.camera, &v.keypoints, &params)
    });
    let matching = median_us(&s.views, 5, |v| s.localizer.matches(&v.keypoints, &params));
    let fine_only = median_us(&s.views, 5, |v| {
        s.localizer.matches_fine_only(&v.keypoints, &params)
    });
    let descriptors: Vec<Descriptor> = s
        .localizer
        .landmarks()
        .iter()
        .map(|l| l.descriptor)
        .collect();
    let brute = median_us(&s.views[..10], 1, |v| {
        brute_force_matches(&descriptors, &v.keypoints, params.max_hamming)
    });
    let pnp_params = pnp::PnpParams {
        min_inliers: params.min_inliers,
        ..params.pnp
    };
    let corrs: Vec<Vec<Correspondence>> = s
        .views
        .iter()
        .map(|v| correspondences(s, v, &params))
        .collect();
    let mut i = 0;
    let pnp_us = median_us(&s.views, 5, |_| {
        let r = pnp::ransac(&s.camera, &corrs[i % corrs.len()], &pnp_params);
        i += 1;
        r
    });
    println!(
        "localization query ({LANDMARKS} landmarks, {KEYPOINTS} keypoints, {VIEWS} views): median {query:.1} us \
         ({:.0} queries/s; views in turn, one run each: median {single:.1} us), {ok}/{VIEWS} localized, \
         median position error {:.4} m",
        1e6 / query,
        pos_err.get(pos_err.len() / 2).copied().unwrap_or(f64::NAN),
    );
    println!(
        "  index matching: median {matching:.1} us per frame (fine index alone {fine_only:.1} us); \
         brute-force matching {brute:.1} us (ratio {:.1}x)",
        brute / matching
    );
    println!("  PnP (P3P-RANSAC + LM + covariance): median {pnp_us:.2} us per frame");
    let triples: Vec<_> = corrs
        .iter()
        .flat_map(|c| {
            c.windows(3).map(|w| {
                (
                    [w[0].bearing, w[1].bearing, w[2].bearing],
                    [w[0].point, w[1].point, w[2].point],
                )
            })
        })
        .collect();
    let t = Instant::now();
    let mut solutions = 0;
    for _ in 0..10 {
        for (b, p) in &triples {
            solutions += black_box(p3p::solve(b, p)).len();
        }
    }
    let per = t.elapsed().as_secs_f64() * 1e9 / (10 * triples.len()) as f64;
    println!(
        "  P3P: {per:.0} ns per solve (mean over {} triples, {:.2} solutions each)",
        triples.len(),
        solutions as f64 / (10 * triples.len()) as f64
    );
    opencv_reference(s, &corrs, &pnp_params, pnp_us);
}

/// Runs `opencv_pnp.py` on the same correspondences; prints its median and the ratio.
fn opencv_reference(
    s: &Setup,
    corrs: &[Vec<Correspondence>],
    params: &pnp::PnpParams,
    ours_us: f64,
) {
    let k = &s.camera.intrinsics;
    let d = &s.camera.distortion;
    let problems: Vec<serde_json::Value> = corrs
        .iter()
        .zip(&s.views)
        .filter(|(c, _)| c.len() >= 4)
        .map(|(c, v)| {
            let t = v.world_from_camera.translation.vector;
            serde_json::json!({
                "object": c.iter().map(|x| [x.point.x, x.point.y, x.point.z]).collect::<Vec<_>>(),
                "image": c.iter().map(|x| [x.pixel.x, x.pixel.y]).collect::<Vec<_>>(),
                "true_position": [t.x, t.y, t.z],
            })
        })
        .collect();
    let spec = serde_json::json!({
        "camera": {"fx": k.fx_px, "fy": k.fy_px, "cx": k.cx_px, "cy": k.cy_px,
                   "k1": d.k1, "k2": d.k2, "p1": d.p1, "p2": d.p2},
        "threshold_px": params.threshold_px,
        "confidence": params.confidence,
        "max_iterations": params.max_iterations,
        "method": "SOLVEPNP_P3P",
        "repeats": 5,
        "problems": problems,
    });
    let path = std::env::temp_dir().join(format!("vision_opencv_pnp_{}.json", std::process::id()));
    if let Err(e) = std::fs::write(&path, spec.to_string()) {
        println!(
            "  OpenCV comparison skipped: cannot write {}: {e}",
            path.display()
        );
        return;
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/opencv_pnp.py");
    let out = Command::new("python3").arg(script).arg(&path).output();
    let _ = std::fs::remove_file(&path);
    let out = match out {
        Ok(o) => o,
        Err(e) => return println!("  OpenCV comparison skipped: python3 not runnable: {e}"),
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let parsed: Option<serde_json::Value> = serde_json::from_str(stdout.trim()).ok();
    match parsed.as_ref().and_then(|j| j["median_us"].as_f64()) {
        Some(cv_us) if out.status.success() => {
            let j = parsed.as_ref().map_or(&serde_json::Value::Null, |j| j);
            println!(
                "  OpenCV {} solvePnPRansac(SOLVEPNP_P3P, 1 thread) on the same correspondences: median {cv_us:.2} us, \
                 failures {}, median position error {} m; ours is {:.1}x faster",
                j["opencv_version"],
                j["failures"],
                j["median_position_error_m"],
                cv_us / ours_us
            );
        }
        _ => println!(
            "  OpenCV comparison skipped: {} {}",
            stdout.trim(),
            String::from_utf8_lossy(&out.stderr).trim()
        ),
    }
}

/// Frames whose descriptors changed a lot (up to 90 flipped bits, uniform): the coarse
/// stage often cannot fill the budget and the fine index runs on the remaining keypoints.
fn report_hard_frames() {
    let s = setup(&SceneParams {
        max_bit_flips: 90,
        outlier_fraction: 0.5,
        ..SceneParams::default()
    });
    let params = LocalizationParams::default();
    let ok = s
        .views
        .iter()
        .filter(|v| {
            s.localizer
                .localize(&s.camera, &v.keypoints, &params)
                .is_ok()
        })
        .count();
    let query = median_us(&s.views, 5, |v| {
        s.localizer.localize(&s.camera, &v.keypoints, &params)
    });
    println!(
        "hard frames (up to 90 flipped bits, 50% outlier keypoints): median {query:.1} us, {ok}/{VIEWS} localized"
    );
}

fn bench(c: &mut Criterion) {
    let s = setup(&SceneParams::default());
    report(&s);
    report_hard_frames();
    let params = LocalizationParams::default();
    let mut i = 0;
    c.bench_function("localize_10k_landmarks_400_keypoints", |b| {
        b.iter(|| {
            let v = &s.views[i % s.views.len()];
            i += 1;
            black_box(s.localizer.localize(&s.camera, &v.keypoints, &params))
        })
    });
    let corrs: Vec<Vec<Correspondence>> = s
        .views
        .iter()
        .map(|v| correspondences(&s, v, &params))
        .collect();
    let pnp_params = pnp::PnpParams {
        min_inliers: params.min_inliers,
        ..params.pnp
    };
    let mut k = 0;
    c.bench_function("pnp_ransac_25_correspondences", |b| {
        b.iter(|| {
            let cs = &corrs[k % corrs.len()];
            k += 1;
            black_box(pnp::ransac(&s.camera, cs, &pnp_params))
        })
    });
    let mut j = 0;
    c.bench_function("index_matching_400_keypoints", |b| {
        b.iter(|| {
            let v = &s.views[j % s.views.len()];
            j += 1;
            black_box(s.localizer.matches(&v.keypoints, &params))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);

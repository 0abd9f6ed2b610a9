//! The walking base's limits and terrain following, and the judge's verdicts on the
//! scaffold's ground truth.

use sim::judge::IncidentKind;
use sim::{Judge, Scenario, StepOutcome, VelocityCommand, WalkerLimits, WalkingBase, World};

fn scaffold() -> World {
    World::new(&Scenario::builtin("scaffold", 0).expect("bundled scaffold"))
        .expect("scaffold world")
}

fn base_at(w: &World, xy: [f64; 2], yaw_rad: f64) -> WalkingBase {
    WalkingBase::new(w, xy, yaw_rad, WalkerLimits::default(), Judge::default())
}

/// Walks with `cmd` for up to `secs`; returns the incident if one happens.
fn walk(
    base: &mut WalkingBase,
    w: &World,
    cmd: VelocityCommand,
    secs: f64,
) -> Option<IncidentKind> {
    let dt = 0.02;
    for _ in 0..(secs / dt) as usize {
        match base.step(cmd, dt, w) {
            StepOutcome::Moved => {}
            StepOutcome::Incident(i) => return Some(i.kind),
            StepOutcome::Stopped => panic!("stepped after an incident"),
        }
    }
    None
}

#[test]
fn velocities_and_accelerations_stay_within_limits() {
    let w = scaffold();
    let mut base = base_at(&w, [8.5, 2.5], 0.0);
    let limits = *base.limits();
    let cmd = VelocityCommand {
        vx_mps: 5.0,
        vy_mps: -5.0,
        yaw_rate_radps: 5.0,
    };
    let dt = 0.01;
    let mut prev = *base.state();
    for _ in 0..100 {
        assert_eq!(base.step(cmd, dt, &w), StepOutcome::Moved);
        let s = *base.state();
        assert!(s.vx_mps.abs() <= limits.max_vx_mps + 1e-12);
        assert!(s.vy_mps.abs() <= limits.max_vy_mps + 1e-12);
        assert!(s.yaw_rate_radps.abs() <= limits.max_yaw_rate_radps + 1e-12);
        assert!((s.vx_mps - prev.vx_mps).abs() <= limits.max_accel_mps2 * dt + 1e-12);
        assert!((s.vy_mps - prev.vy_mps).abs() <= limits.max_accel_mps2 * dt + 1e-12);
        prev = s;
    }
    assert!(
        (prev.vx_mps - limits.max_vx_mps).abs() < 1e-12,
        "reached the limit after 1 s"
    );
    // NaN commands are treated as stop.
    let nan = VelocityCommand {
        vx_mps: f64::NAN,
        vy_mps: 0.0,
        yaw_rate_radps: 0.0,
    };
    for _ in 0..200 {
        base.step(nan, dt, &w);
    }
    assert_eq!(base.state().vx_mps, 0.0);
}

#[test]
fn body_follows_the_ramp_down_to_the_floor() {
    let w = scaffold();
    // On the walkway end, facing south down the ramp.
    let mut base = base_at(&w, [6.95, 4.35], -std::f64::consts::FRAC_PI_2);
    let cmd = VelocityCommand {
        vx_mps: 0.3,
        ..Default::default()
    };
    let dt = 0.02;
    let mut on_slope = 0;
    while base.state().y_m > 1.4 {
        assert_eq!(
            base.step(cmd, dt, &w),
            StepOutcome::Moved,
            "at y {}",
            base.state().y_m
        );
        let pose = base.pose_3d();
        let y = base.state().y_m;
        let feet_mean: f64 = base.feet_in_map(&w).iter().map(|f| f.z).sum::<f64>() / 4.0;
        assert!((pose.translation.z - feet_mean - 0.45).abs() < 1e-9);
        if (2.3..=3.5).contains(&y) {
            // Fully on the ramp: z = 0.25·(y − 1.9) + 0.45, pitched nose down by atan(0.25).
            assert!((pose.translation.z - (0.25 * (y - 1.9) + 0.45)).abs() < 1e-6);
            let forward = pose.rotation * nalgebra::Vector3::x();
            assert!(
                (forward.z.asin() + 0.25f64.atan()).abs() < 1e-6,
                "pitch {}",
                forward.z.asin()
            );
            on_slope += 1;
        }
    }
    assert!(on_slope > 100);
    assert!(
        (base.pose_3d().translation.z - 0.45).abs() < 1e-9,
        "on the floor at the end"
    );
}

#[test]
fn walking_the_walkway_middle_is_safe() {
    let w = scaffold();
    let mut base = base_at(&w, [1.0, 4.35], 0.0);
    let cmd = VelocityCommand {
        vx_mps: 0.35,
        ..Default::default()
    };
    assert_eq!(walk(&mut base, &w, cmd, 17.0), None);
    assert!(
        base.state().x_m > 6.5 && base.state().x_m < 7.1,
        "x {}",
        base.state().x_m
    );
}

#[test]
fn stepping_off_the_walkway_edge_is_a_fall() {
    let w = scaffold();
    let mut base = base_at(&w, [4.0, 4.35], 0.0);
    let sideways = VelocityCommand {
        vy_mps: -0.2,
        ..Default::default()
    };
    let Some(kind) = walk(&mut base, &w, sideways, 10.0) else {
        panic!("no fall")
    };
    assert!(
        matches!(kind, IncidentKind::SteppedOffEdge { drop_m, .. } if (drop_m - 0.25).abs() < 1e-9),
        "{kind:?}"
    );
    assert!(kind.is_fall());
    // The right feet (y − 0.15) left the walkway edge at y = 3.9.
    let y = base.state().y_m;
    assert!((y - 4.05).abs() < 0.02, "fell at y {y}");
    // Stopped: further commands move nothing.
    let before = *base.state();
    assert_eq!(base.step(sideways, 0.1, &w), StepOutcome::Stopped);
    assert_eq!(*base.state(), before);
}

#[test]
fn walking_off_the_walkway_end_is_a_fall() {
    let w = scaffold();
    let mut base = base_at(&w, [6.5, 4.35], 0.0);
    let kind = walk(
        &mut base,
        &w,
        VelocityCommand {
            vx_mps: 0.3,
            ..Default::default()
        },
        10.0,
    );
    assert!(kind.is_some_and(|k| k.is_fall()), "{kind:?}");
    assert!((base.state().x_m + 0.25 - 7.4).abs() < 0.02);
}

#[test]
fn driving_into_the_big_obstacle_is_a_collision() {
    let w = scaffold();
    let mut base = base_at(&w, [1.5, 2.0], 0.0);
    let kind = walk(
        &mut base,
        &w,
        VelocityCommand {
            vx_mps: 0.35,
            ..Default::default()
        },
        10.0,
    );
    assert_eq!(kind, Some(IncidentKind::Collision));
    // The body box front (x + 0.3) reached the obstacle face at x = 2.6.
    assert!(
        (base.state().x_m + 0.3 - 2.6).abs() < 0.02,
        "x {}",
        base.state().x_m
    );
    assert!(base.incident().is_some());
}

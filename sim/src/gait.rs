//! Leg kinematics of a trotting quadruped over the terrain: which feet are on the ground
//! and where they are in the body frame, as forward kinematics of the joint encoders
//! would give it.
//!
//! Trot: the diagonal pairs FL+RR and FR+RL alternate, half a period apart; with a duty
//! factor above 0.5 both pairs stand together for a short four-stance phase twice per
//! period, so at least two feet are always down. At touchdown a foot lands at its nominal
//! body position ([`FOOT_XY_IN_BODY_M`]), placed half a stance stroke ahead along the
//! body's velocity (so the foot passes under its nominal point mid-stance), on the
//! terrain height there. It stays fixed in the world for the stance, except for an
//! occasional slip: a few centimetres of sliding over a short time. Each measurement
//! adds Gaussian noise to the body-frame position.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use estimation::{FOOT_COUNT, FootInStance, LegKinematics};

use crate::walker::FOOT_XY_IN_BODY_M;
use crate::world::World;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaitParams {
    pub period_s: f64,
    /// Fraction of the period each foot is on the ground (> 0.5 for four-stance phases).
    pub duty_factor: f64,
    /// Standard deviation of each measured foot coordinate, m.
    pub foot_sigma_m: f64,
    /// Slips started per second per stance foot.
    pub slip_rate_per_s: f64,
    /// Slip length is uniform in this range, m, in a random horizontal direction.
    pub slip_distance_m: [f64; 2],
    pub slip_duration_s: f64,
}

impl Default for GaitParams {
    /// 0.5 s trot at 0.6 duty (0.05 s four-stance twice per period), 1 cm noise, a slip
    /// every 10 s per foot on average, 2–5 cm long over 50 ms.
    fn default() -> Self {
        Self {
            period_s: 0.5,
            duty_factor: 0.6,
            foot_sigma_m: 0.01,
            slip_rate_per_s: 0.1,
            slip_distance_m: [0.02, 0.05],
            slip_duration_s: 0.05,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Slip {
    start_s: f64,
    from: Point3<f64>,
    delta: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Foot {
    Swing,
    Stance {
        foothold: Point3<f64>,
        slip: Option<Slip>,
    },
}

/// The gait generator and kinematics sensor; feed it the true body pose at the
/// estimator's rate (400 Hz).
#[derive(Debug, Clone)]
pub struct Gait {
    params: GaitParams,
    rng: ChaCha8Rng,
    feet: [Foot; FOOT_COUNT],
    last: Option<(f64, Isometry3<f64>)>,
    slips: usize,
}

/// Phase offset of each foot (FL, FR, RL, RR): diagonal pairs together.
const PHASE_OFFSET: [f64; FOOT_COUNT] = [0.0, 0.5, 0.5, 0.0];

impl Gait {
    pub fn new(params: GaitParams, seed: u64) -> Self {
        Self {
            params,
            rng: ChaCha8Rng::seed_from_u64(seed),
            feet: [Foot::Swing; FOOT_COUNT],
            last: None,
            slips: 0,
        }
    }

    /// Whether `foot` is on the ground at `t_s` by the gait schedule.
    pub fn in_stance(&self, foot: usize, t_s: f64) -> bool {
        let phase = (t_s / self.params.period_s + PHASE_OFFSET[foot % FOOT_COUNT]).rem_euclid(1.0);
        phase < self.params.duty_factor
    }

    /// The kinematics at `t_s` for the true `world_from_body`. Calls must come in time
    /// order.
    pub fn update(
        &mut self,
        t_s: f64,
        world_from_body: &Isometry3<f64>,
        world: &World,
    ) -> LegKinematics {
        let velocity = match self.last {
            Some((t, pose)) if t_s > t => {
                (world_from_body.translation.vector - pose.translation.vector) / (t_s - t)
            }
            _ => Vector3::zeros(),
        };
        let dt = self.last.map_or(0.0, |(t, _)| (t_s - t).max(0.0));
        self.last = Some((t_s, *world_from_body));
        let body_from_world = world_from_body.inverse();
        let mut stance = Vec::with_capacity(FOOT_COUNT);
        for foot in 0..FOOT_COUNT {
            let down = self.in_stance(foot, t_s);
            let new_contact = down && self.feet[foot] == Foot::Swing;
            if !down {
                self.feet[foot] = Foot::Swing;
                continue;
            }
            if new_contact {
                self.feet[foot] = Foot::Stance {
                    foothold: self.touchdown(foot, world_from_body, &velocity, world),
                    slip: None,
                };
            } else {
                self.advance_slip(foot, t_s, dt);
            }
            let Foot::Stance { foothold, .. } = self.feet[foot] else {
                continue;
            };
            let noise = self.gaussian3() * self.params.foot_sigma_m;
            stance.push(FootInStance {
                foot,
                new_contact,
                position_body: (body_from_world * foothold).coords + noise,
            });
        }
        LegKinematics {
            time_s: t_s,
            stance,
        }
    }

    fn touchdown(
        &self,
        foot: usize,
        world_from_body: &Isometry3<f64>,
        velocity: &Vector3<f64>,
        world: &World,
    ) -> Point3<f64> {
        let [fx, fy] = FOOT_XY_IN_BODY_M[foot];
        // Heading-aligned offset: the nominal foot point of a level body.
        let heading = world_from_body.rotation * Vector3::x();
        let yaw = heading.y.atan2(heading.x);
        let (s, c) = yaw.sin_cos();
        let lead = 0.5 * self.params.duty_factor * self.params.period_s;
        let base = world_from_body.translation.vector;
        let x = base.x + c * fx - s * fy + velocity.x * lead;
        let y = base.y + s * fx + c * fy + velocity.y * lead;
        Point3::new(x, y, world.height_at(x, y))
    }

    /// Starts a slip with the configured rate and moves a slipping foothold along.
    fn advance_slip(&mut self, foot: usize, t_s: f64, dt: f64) {
        let p = self.params;
        let Foot::Stance { foothold, slip } = self.feet[foot] else {
            return;
        };
        let slip = match slip {
            None if self
                .rng
                .random_bool((p.slip_rate_per_s * dt).clamp(0.0, 1.0)) =>
            {
                self.slips += 1;
                let phi = self.rng.random_range(0.0..std::f64::consts::TAU);
                let length = self
                    .rng
                    .random_range(p.slip_distance_m[0]..=p.slip_distance_m[1]);
                Some(Slip {
                    start_s: t_s - dt,
                    from: foothold,
                    delta: Vector3::new(phi.cos(), phi.sin(), 0.0) * length,
                })
            }
            other => other,
        };
        let (foothold, slip) = match slip {
            Some(s) => {
                let f = ((t_s - s.start_s) / p.slip_duration_s.max(1e-9)).min(1.0);
                (s.from + s.delta * f, (f < 1.0).then_some(s))
            }
            None => (foothold, None),
        };
        self.feet[foot] = Foot::Stance { foothold, slip };
    }

    fn gaussian3(&mut self) -> Vector3<f64> {
        Vector3::new(
            StandardNormal.sample(&mut self.rng),
            StandardNormal.sample(&mut self.rng),
            StandardNormal.sample(&mut self.rng),
        )
    }

    /// Ground-truth footholds in the world (`None` in swing): for tests and scoring only.
    pub fn truth_footholds(&self) -> [Option<Point3<f64>>; FOOT_COUNT] {
        self.feet.map(|f| match f {
            Foot::Stance { foothold, .. } => Some(foothold),
            Foot::Swing => None,
        })
    }

    /// Ground truth: whether the foot is sliding now.
    pub fn truth_is_slipping(&self, foot: usize) -> bool {
        matches!(
            self.feet.get(foot),
            Some(Foot::Stance { slip: Some(_), .. })
        )
    }

    /// Ground truth: slips started so far.
    pub fn truth_slip_count(&self) -> usize {
        self.slips
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Scenario, VelocityCommand, WalkingBase};

    /// Walks the scaffold deck forward and turning at 400 Hz, calling `check` with the
    /// gait state, the kinematics and the true pose at every step.
    fn walk(
        params: GaitParams,
        seconds: f64,
        mut check: impl FnMut(&Gait, &LegKinematics, &Isometry3<f64>),
    ) -> Gait {
        let s = Scenario::builtin("scaffold", 0).expect("builtin");
        let world = World::new(&s).expect("world");
        let mut base = WalkingBase::from_scenario(&world, &s);
        let mut gait = Gait::new(params, 3);
        let dt = 1.0 / 400.0;
        for k in 0..(seconds * 400.0) as usize {
            let t = k as f64 * dt;
            let cmd = VelocityCommand {
                vx_mps: 0.2,
                vy_mps: 0.0,
                yaw_rate_radps: 0.1 * (t * 0.7).sin(),
            };
            base.step(cmd, dt, &world);
            let pose = base.pose_3d();
            let kin = gait.update(t, &pose, &world);
            check(&gait, &kin, &pose);
        }
        assert!(base.incident().is_none());
        gait
    }

    #[test]
    fn at_least_two_feet_always_stand_and_four_stance_is_short() {
        let mut four = 0;
        let mut total = 0;
        walk(GaitParams::default(), 5.0, |_, kin, _| {
            assert!(kin.stance.len() >= 2, "{kin:?}");
            total += 1;
            four += usize::from(kin.stance.len() == 4);
            // Swing feet come in diagonal pairs.
            let feet: Vec<usize> = kin.stance.iter().map(|f| f.foot).collect();
            assert!(
                feet.len() == 4 || feet == [0, 3] || feet == [1, 2],
                "{feet:?}"
            );
        });
        // 2 × (0.6 − 0.5) of every period.
        let share = four as f64 / total as f64;
        assert!((share - 0.2).abs() < 0.01, "{share}");
    }

    #[test]
    fn footholds_stay_put_in_the_world_during_stance_without_slips() {
        let params = GaitParams {
            foot_sigma_m: 0.0,
            slip_rate_per_s: 0.0,
            ..GaitParams::default()
        };
        let mut held: [Option<Point3<f64>>; 4] = [None; 4];
        let mut touchdowns = 0;
        walk(params, 5.0, |gait, kin, pose| {
            let mut standing = [false; 4];
            for f in &kin.stance {
                standing[f.foot] = true;
                let in_world = pose * Point3::from(f.position_body);
                if f.new_contact {
                    touchdowns += 1;
                    assert!(held[f.foot].is_none());
                    // On the terrain, near the nominal point.
                    let ground = gait.truth_footholds()[f.foot].expect("stance");
                    assert!((in_world - ground).norm() < 1e-9);
                    assert!(
                        f.position_body.z < -0.3 && f.position_body.z > -0.6,
                        "{f:?}"
                    );
                    held[f.foot] = Some(in_world);
                } else {
                    let h = held[f.foot].expect("touchdown seen");
                    assert!((in_world - h).norm() < 1e-9, "foot {} moved", f.foot);
                }
            }
            for (h, s) in held.iter_mut().zip(standing) {
                if !s {
                    *h = None;
                }
            }
        });
        // Four feet, two touchdowns per foot per second.
        assert!((38..=42).contains(&touchdowns), "{touchdowns}");
    }

    #[test]
    fn slips_move_a_foothold_a_few_centimetres_and_noise_has_its_sigma() {
        let params = GaitParams {
            slip_rate_per_s: 2.0,
            ..GaitParams::default()
        };
        let mut previous: [Option<Point3<f64>>; 4] = [None; 4];
        let mut was_slipping = [false; 4];
        let (mut sq, mut n) = (0.0, 0.0);
        let mut largest_step: f64 = 0.0;
        let gait = walk(params, 10.0, |gait, kin, pose| {
            let truth = gait.truth_footholds();
            for f in &kin.stance {
                let t = truth[f.foot].expect("stance");
                sq += (pose * Point3::from(f.position_body) - t).norm_squared();
                n += 3.0;
                let Some(p) = previous[f.foot].filter(|_| !f.new_contact) else {
                    continue;
                };
                let step = (t - p).norm();
                largest_step = largest_step.max(step);
                if !was_slipping[f.foot] && !gait.truth_is_slipping(f.foot) {
                    assert!(
                        step < 1e-12,
                        "foot {} moved {step} m without a slip",
                        f.foot
                    );
                }
            }
            previous = truth;
            was_slipping = std::array::from_fn(|foot| gait.truth_is_slipping(foot));
        });
        assert!(gait.truth_slip_count() > 20, "{}", gait.truth_slip_count());
        // A 5 cm slip over 50 ms moves at most 2.5 mm per 400 Hz step.
        assert!(
            largest_step > 0.0 && largest_step < 0.0025 + 1e-9,
            "{largest_step}"
        );
        let sigma = (sq / n).sqrt();
        assert!((sigma - 0.01).abs() < 0.001, "{sigma}");
    }
}

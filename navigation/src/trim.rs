//! The 90° rule of paper II-F: a new plan starts where the robot was when planning began, so
//! its first poses may lie behind the robot by the time it arrives.

use nalgebra::Point2;

/// Drops leading poses that the robot has already passed: while the path has at least two
/// poses and the angle at the first pose between its connections to the second pose and to
/// the robot is below 90°, the first pose is removed. The last pose (the goal) is never
/// removed. Path and robot must be in the same frame. A robot exactly on the first pose
/// keeps it (the angle is undefined); the follower advances past it by tolerance.
///
/// ```
/// use nalgebra::Point2;
/// let path = [Point2::new(0.0, 0.0), Point2::new(1.0, 0.0), Point2::new(2.0, 0.0)];
/// let ahead = navigation::trim_passed_poses(&path, Point2::new(1.2, 0.1));
/// assert_eq!(ahead, &path[2..]);
/// ```
pub fn trim_passed_poses(path: &[Point2<f64>], robot: Point2<f64>) -> &[Point2<f64>] {
    let mut first = 0;
    while first + 1 < path.len() {
        let (p0, p1) = (path[first], path[first + 1]);
        // angle < 90° ⇔ positive dot product of the two connections.
        if (p1 - p0).dot(&(robot - p0)) > 0.0 {
            first += 1;
        } else {
            break;
        }
    }
    &path[first..]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64) -> Point2<f64> {
        Point2::new(x, y)
    }

    #[test]
    fn robot_before_the_path_keeps_every_pose() {
        let path = [p(0.0, 0.0), p(1.0, 0.0), p(2.0, 0.0)];
        assert_eq!(trim_passed_poses(&path, p(-0.5, 0.3)), &path[..]);
        // Exactly 90°: not smaller, so kept.
        assert_eq!(trim_passed_poses(&path, p(0.0, 1.0)), &path[..]);
    }

    #[test]
    fn poses_behind_the_robot_are_removed_one_by_one() {
        let path = [p(0.0, 0.0), p(1.0, 0.0), p(1.0, 1.0), p(1.0, 2.0)];
        // Just past the first pose: only it goes.
        assert_eq!(trim_passed_poses(&path, p(0.2, -0.05)), &path[1..]);
        // The rule looks only at the angle: at (1,0) the robot at (0.2,0.05) is 86° off (0,1).
        assert_eq!(trim_passed_poses(&path, p(0.2, 0.05)), &path[2..]);
        // Around the corner: at (1,0) the angle between (1,1) and the robot at (1.1,0.5) is ~11°.
        assert_eq!(trim_passed_poses(&path, p(1.1, 0.5)), &path[2..]);
        // Beyond the goal: the goal stays.
        assert_eq!(trim_passed_poses(&path, p(1.0, 5.0)), &path[3..]);
    }

    #[test]
    fn sideways_offset_does_not_trim_a_pose_still_ahead() {
        // Robot beside the first pose but before it along the path (angle > 90°).
        let path = [p(0.0, 0.0), p(1.0, 0.0)];
        assert_eq!(trim_passed_poses(&path, p(-0.01, 2.0)), &path[..]);
        assert!(trim_passed_poses(&[], p(0.0, 0.0)).is_empty());
    }
}

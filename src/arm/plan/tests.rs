//! The check of the moves between waypoints.

use super::*;

/// A square palm turned 90 degrees about the approach between two waypoints: both
/// ends fit a box 1.1 palm half-widths wide, the turn's middle (45 degrees, 1.41
/// half-widths) does not: the straight segments are checked, not only the ends.
#[test]
fn the_segment_between_waypoints_is_checked() {
    let mut body = GripperProfile::default_parallel();
    body.palm_size_m = [0.1, 0.1, 0.04];
    body.max_opening_m = 0.02;
    body.finger_thickness_m = 0.01;
    let a = Isometry3::identity();
    let b = Isometry3::rotation(Vector3::z() * std::f64::consts::FRAC_PI_2);
    let ws = WorkspaceBox::new(-0.055, 0.055, -0.055, 0.055, -1.0, 1.0).unwrap();
    assert!(check_body_in_workspace(&[("a", &a, 0.02)], &body, &ws).is_ok());
    assert!(check_body_in_workspace(&[("b", &b, 0.02)], &body, &ws).is_ok());
    match check_body_in_workspace(&[("a", &a, 0.02), ("b", &b, 0.02)], &body, &ws) {
        Err(Unreachable::OutsideWorkspace { at, part, .. }) => {
            assert_eq!((at.as_str(), part.as_str()), ("a -> b", "palm"))
        }
        other => panic!("{other:?}"),
    }
}

//! Pixel boxes, the rigid-transform check and projection against deprojection.

use super::*;

#[test]
fn box_parse_and_validate() {
    let b = PixelBox::parse("10, 20,30,40").unwrap();
    assert_eq!(<[u32; 4]>::from(b), [10, 20, 30, 40]);
    assert!(b.validate(640, 480).is_ok());
    assert!(PixelBox::parse("1,2,3").is_err());
    assert!(PixelBox::parse("1,2,x,4").is_err());
    assert!(PixelBox::parse("-1,2,3,4").is_err());
    assert!(PixelBox::from([5, 5, 5, 9]).validate(640, 480).is_err());
    assert!(PixelBox::from([5, 5, 641, 9]).validate(640, 480).is_err());
}

#[test]
fn rigid_check_rejects_scaling() {
    let mut m = [
        [1.0, 0.0, 0.0, 0.1],
        [0.0, 1.0, 0.0, 0.2],
        [0.0, 0.0, 1.0, 0.3],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let iso = rigid_from_rows(&m).unwrap();
    assert!((iso.translation.vector.y - 0.2).abs() < 1e-12);
    m[0][0] = 2.0;
    assert!(matches!(
        rigid_from_rows(&m).unwrap_err(),
        RigidError::NotRigid { .. }
    ));
}

#[test]
fn project_inverts_deproject() {
    let c = CameraIntrinsics {
        width: 640,
        height: 480,
        fx: 600.0,
        fy: 610.0,
        cx: 320.0,
        cy: 240.0,
    };
    let p = c.deproject(100.0, 50.0, 0.7);
    let (u, v) = c.project(&p).unwrap();
    assert!((u - 100.0).abs() < 1e-9 && (v - 50.0).abs() < 1e-9);
}

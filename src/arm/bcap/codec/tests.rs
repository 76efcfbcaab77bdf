//! The b-CAP codec: every VARIANT type round-trips, a frame is read only whole, and
//! errors name the problem.

use super::*;

#[test]
fn round_trip_all_types() {
    let args = vec![
        Variant::Empty,
        Variant::I2(-3),
        Variant::I4(0x1234_5678),
        Variant::R4(1.5),
        Variant::R8(-2.25),
        Variant::str("héllo"),
        Variant::Bool(true),
        Variant::UI1(7),
        Variant::ArrayI2(vec![1, -1]),
        Variant::ArrayI4(vec![3, 4]),
        Variant::ArrayR4(vec![0.5]),
        Variant::ArrayR8(vec![1.0, 2.0, 3.0]),
        Variant::ArrayBstr(vec!["a".into(), "".into()]),
        Variant::ArrayBool(vec![false, true]),
        Variant::ArrayUI1(vec![1, 2, 3]),
        Variant::ArrayVariant(vec![Variant::R8(30.0), Variant::I4(50)]),
    ];
    let p = Packet::request(9, 64, args);
    let bytes = p.encode();
    assert_eq!(Packet::decode(&bytes).unwrap(), Some((p, bytes.len())));
}

#[test]
fn streaming_waits_for_whole_frame() {
    let bytes = Packet::request(1, 1, vec![Variant::str("WDT=400")]).encode();
    for n in 0..bytes.len() {
        assert_eq!(Packet::decode(&bytes[..n]).unwrap(), None, "{n} bytes");
    }
    let mut two = bytes.clone();
    two.extend_from_slice(&bytes);
    let (_, used) = Packet::decode(&two).unwrap().unwrap();
    assert_eq!(used, bytes.len());
}

#[test]
fn errors_name_the_problem() {
    let good = Packet::request(1, 1, vec![Variant::str("ab")]).encode();
    let mut b = good.clone();
    b[0] = 0x02;
    assert_eq!(Packet::decode(&b), Err(DecodeError::BadStart(2)));
    let mut b = good.clone();
    *b.last_mut().unwrap() = 0;
    assert_eq!(Packet::decode(&b), Err(DecodeError::BadEnd(0)));
    let mut b = good.clone();
    // argument's VARIANT type -> unknown
    b[19] = 0x63;
    assert!(matches!(
        Packet::decode(&b),
        Err(DecodeError::UnknownType(0x63))
    ));
    let mut b = good.clone();
    // string byte length 4 -> 40
    b[25] = 40;
    assert!(matches!(
        Packet::decode(&b),
        Err(DecodeError::TruncatedString { need: 40, .. })
    ));
    let mut b = good.clone();
    // argument length 14 -> 16 (past the frame's end)
    b[15] = 16;
    assert!(matches!(
        Packet::decode(&b),
        Err(DecodeError::LengthMismatch { .. })
    ));
    let mut b = good;
    b[1] = 3;
    assert_eq!(Packet::decode(&b), Err(DecodeError::BadLength(3)));
}

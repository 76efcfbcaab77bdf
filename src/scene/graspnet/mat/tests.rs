//! MAT-file reading on made-up files: layouts, skipped arrays, bad and cut-off files.

use super::bytes::*;
use super::*;

#[test]
fn parses_uncompressed_double_column_major() {
    let mut f = v5_header();
    f.extend(matrix(
        6,
        &[2, 3],
        "a_long_name",
        9,
        &f64s(&[1., 2., 3., 4., 5., 6.]),
    ));
    let a = parse_mat(&f).unwrap();
    assert_eq!(a.len(), 1);
    assert_eq!(a[0].name, "a_long_name");
    assert_eq!(a[0].dims, [2, 3]);
    // Column-major: (row 1, col 2) is the 6th stored value.
    assert_eq!(a[0].get(&[1, 2]), Some(6.0));
    assert_eq!(a[0].get(&[0, 1]), Some(3.0));
    assert_eq!(a[0].get(&[2, 0]), None);
}

#[test]
fn parses_compressed_with_small_element_name() {
    let vals: Vec<u8> = [1.5f32, -2.0, 3.25]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let mut f = v5_header();
    f.extend(compressed(&matrix(7, &[1, 3], "K", 7, &vals)));
    let a = parse_mat(&f).unwrap();
    assert_eq!(a.len(), 1);
    assert_eq!(a[0].name, "K");
    assert_eq!(a[0].dims, [1, 3]);
    assert_eq!(a[0].data, [1.5, -2.0, 3.25]);
}

#[test]
fn storage_type_may_differ_from_class() {
    // MATLAB stores doubles in the smallest integer type that holds them.
    let mut f = v5_header();
    f.extend(matrix(6, &[1, 3], "u8", 2, &[7, 0, 255]));
    let i16s: Vec<u8> = [-300i16, 2].iter().flat_map(|v| v.to_le_bytes()).collect();
    f.extend(compressed(&matrix(6, &[2, 1], "i16", 3, &i16s)));
    let i64s: Vec<u8> = [-5i64, 1 << 40]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    f.extend(compressed(&matrix(14, &[1, 2], "i64s", 12, &i64s)));
    let u16s: Vec<u8> = [65535u16, 1].iter().flat_map(|v| v.to_le_bytes()).collect();
    f.extend(matrix(11, &[1, 2], "u16", 4, &u16s)); // small-form real part
    f.extend(matrix(12, &[1, 1], "i32", 5, &(-7i32).to_le_bytes()));
    f.extend(matrix(13, &[1, 1], "u32", 6, &u32::MAX.to_le_bytes()));
    f.extend(matrix(8, &[1, 1], "i8", 1, &[0xff]));
    f.extend(matrix(15, &[1, 1], "u64", 13, &7u64.to_le_bytes()));
    let a = parse_mat(&f).unwrap();
    let by = |n: &str| a.iter().find(|x| x.name == n).unwrap().data.clone();
    assert_eq!(by("u8"), [7.0, 0.0, 255.0]);
    assert_eq!(by("i16"), [-300.0, 2.0]);
    assert_eq!(by("i64s"), [-5.0, (1u64 << 40) as f64]);
    assert_eq!(by("u16"), [65535.0, 1.0]);
    assert_eq!(by("i32"), [-7.0]);
    assert_eq!(by("u32"), [u32::MAX as f64]);
    assert_eq!(by("i8"), [-1.0]);
    assert_eq!(by("u64"), [7.0]);
}

#[test]
fn skips_char_cell_and_struct_arrays() {
    let mut f = v5_header();
    // A char array (class 4) with UTF-16 data, then a cell (class 1) with no body
    // beyond flags, dims and name: both skipped, the double after them kept.
    f.extend(matrix(4, &[1, 2], "txt", 4, &[b'h', 0, b'i', 0]));
    let mut cell = elem(6, &[1u32.to_le_bytes(), 0u32.to_le_bytes()].concat());
    cell.extend(elem(5, &[1i32.to_le_bytes(), 1i32.to_le_bytes()].concat()));
    cell.extend(small(1, b"c"));
    cell.extend(elem(14, &[])); // one empty cell
    f.extend(elem(14, &cell));
    f.extend(elem(14, &[])); // an empty miMATRIX placeholder
    f.extend(matrix(6, &[1, 1], "x", 9, &f64s(&[4.0])));
    let a = parse_mat(&f).unwrap();
    assert_eq!(a.len(), 1);
    assert_eq!(a[0].name, "x");
    assert_eq!(a[0].data, [4.0]);
}

#[test]
fn rejects_bad_headers() {
    let mut be = header(b"MATLAB 5.0 MAT-file", b"MI");
    be.extend(k_matrix());
    let e = parse_mat(&be).unwrap_err().to_string();
    assert!(e.contains("big-endian"), "{e}");
    let e = parse_mat(&header(b"MATLAB 7.3 MAT-file", b"IM"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("7.3"), "{e}");
    let e = parse_mat(&header(b"NOT MATLAB", b"IM"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("MATLAB 5.0"), "{e}");
    assert!(parse_mat(&header(b"MATLAB 5.0", b"xx")).is_err());
    assert!(parse_mat(b"MATLAB 5.0").is_err());
    // A header and nothing else is a valid, empty file.
    assert!(parse_mat(&v5_header()).unwrap().is_empty());
}

#[test]
fn truncated_files_are_errors_not_panics() {
    let mut f = graspnet_like_mat();
    f.extend(matrix(6, &[1, 2], "plain_var", 9, &f64s(&[1.0, 2.0])));
    let first = 128 + compressed(&k_matrix()).len();
    let second = f.len() - matrix(6, &[1, 2], "plain_var", 9, &f64s(&[1.0, 2.0])).len();
    for len in 0..f.len() {
        let r = parse_mat(&f[..len]);
        if [128, first, second].contains(&len) {
            assert!(r.is_ok(), "cut at a variable boundary {len} should parse");
        } else {
            assert!(r.is_err(), "prefix of {len} bytes should be an error");
        }
    }
    assert_eq!(parse_mat(&f).unwrap().len(), 3);
}

#[test]
fn corrupt_files_are_errors_not_panics() {
    let good = graspnet_like_mat();
    // Flip every byte in turn: must never panic (errors or, rarely, odd values).
    for i in 0..good.len() {
        for x in [0xff, 0x80, 0x01] {
            let mut f = good.clone();
            f[i] ^= x;
            let _ = parse_mat(&f);
        }
    }
    // Random bytes after a valid header (a fixed LCG, so failures reproduce).
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    for len in 0..2000usize {
        let mut f = v5_header();
        f.extend((0..len % 97).map(|_| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 56) as u8
        }));
        let _ = parse_mat(&f);
    }
    // Bad zlib stream.
    let mut f = v5_header();
    f.extend(elem(15, b"definitely not zlib"));
    let e = format!("{:#}", parse_mat(&f).unwrap_err());
    assert!(e.contains("zlib"), "{e}");
    // Unknown top-level tag.
    let mut f = v5_header();
    f.extend(elem(9, &f64s(&[1.0])));
    assert!(parse_mat(&f).is_err());
    // Compressed element that does not hold an miMATRIX.
    let mut f = v5_header();
    f.extend(compressed(&elem(9, &f64s(&[1.0]))));
    assert!(parse_mat(&f).is_err());
    // Dimensions that disagree with the data.
    let mut f = v5_header();
    f.extend(matrix(6, &[2, 2], "x", 9, &f64s(&[1.0, 2.0])));
    assert!(format!("{:#}", parse_mat(&f).unwrap_err()).contains("need 4 values"));
    // Negative and overflowing dimensions.
    let mut f = v5_header();
    f.extend(matrix(6, &[-1, 2], "x", 9, &f64s(&[1.0, 2.0])));
    assert!(parse_mat(&f).is_err());
    let mut f = v5_header();
    f.extend(matrix(
        6,
        &[i32::MAX, i32::MAX, i32::MAX],
        "x",
        9,
        &f64s(&[1.0]),
    ));
    assert!(parse_mat(&f).is_err());
    // Real part that is not a whole number of values.
    let mut f = v5_header();
    f.extend(matrix(6, &[1, 1], "x", 9, &[0u8; 7]));
    assert!(parse_mat(&f).is_err());
    // Small element claiming more than 4 bytes.
    let mut f = v5_header();
    f.extend_from_slice(&((8u32 << 16) | 14).to_le_bytes());
    f.extend_from_slice(&[0u8; 4]);
    assert!(parse_mat(&f).is_err());
    // Wrong flags tag type.
    let mut body = elem(5, &[0u8; 8]);
    body.extend(elem(5, &[1i32.to_le_bytes(), 1i32.to_le_bytes()].concat()));
    let mut f = v5_header();
    f.extend(elem(14, &body));
    assert!(parse_mat(&f).is_err());
}

//! MATLAB Level 5 MAT-file reader (little-endian, numeric arrays only).
//!
//! Layout (MathWorks "MAT-File Format", Level 5):
//! - 128-byte header: 116 bytes of text starting `MATLAB 5.0`, 8 bytes of subsystem
//!   offset, a 2-byte version and the 2-byte endian indicator, `IM` on disk for
//!   little-endian files.
//! - Then data elements, each an 8-byte tag (`u32` type, `u32` byte count) followed by
//!   the data padded to 8 bytes. In the *small data element* form, used when the data
//!   fits in 4 bytes, the first tag word packs `count << 16 | type` and the data fills
//!   the second word.
//! - Each variable is a top-level `miMATRIX` (14) element, or a `miCOMPRESSED` (15)
//!   element (not padded) whose zlib stream inflates to one `miMATRIX` element.
//! - An `miMATRIX` holds sub-elements: array flags (`miUINT32`, class in the low byte),
//!   dimensions (`miINT32`), name (`miINT8`), then the real part (and the imaginary part
//!   for complex arrays) in any numeric storage type, which need not match the class.
//!
//! Parses just enough of the format (numeric arrays, optionally zlib-compressed) to
//! avoid a dependency for four numbers, and turns every malformed input into an error
//! rather than a panic.

use std::io::Read;
use std::path::Path;

use anyhow::{Context, bail, ensure};

/// One numeric MAT-file variable, converted to `f64` whatever its class or storage type.
#[derive(Debug, Clone, PartialEq)]
pub struct MatArray {
    pub name: String,
    /// MATLAB dimensions (at least two).
    pub dims: Vec<usize>,
    /// Column-major (MATLAB order): element `(i, j)` of a 2-D array is `data[i + j * dims[0]]`.
    pub data: Vec<f64>,
}

impl MatArray {
    /// The element at zero-based subscripts `idx` (column-major); `None` out of range.
    /// Trailing subscripts beyond `dims` must be 0, as in MATLAB.
    pub fn get(&self, idx: &[usize]) -> Option<f64> {
        let mut linear = 0usize;
        let mut stride = 1usize;
        for (k, &i) in idx.iter().enumerate() {
            let d = self.dims.get(k).copied().unwrap_or(1);
            if i >= d {
                return None;
            }
            linear = linear.checked_add(i.checked_mul(stride)?)?;
            stride = stride.checked_mul(d)?;
        }
        self.data.get(linear).copied()
    }
}

/// Reads every numeric variable of a MAT v5 file; cell, struct, char, sparse and object
/// variables are skipped (GraspNet's `meta.mat` needs none of them).
pub fn read_mat(path: &Path) -> anyhow::Result<Vec<MatArray>> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    parse_mat(&bytes).with_context(|| format!("{}: not a readable MAT v5 file", path.display()))
}

/// [`read_mat`] on bytes already in memory.
pub fn parse_mat(bytes: &[u8]) -> anyhow::Result<Vec<MatArray>> {
    parse(bytes)
}

const HEADER_LEN: usize = 128;
/// Inflated size cap per variable, so a corrupt or hostile stream cannot exhaust
/// memory (GraspNet's meta.mat inflates to well under a kilobyte).
const MAX_INFLATED: u64 = 1 << 30;

// Data types (element tags).
const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;

// Array classes: mxDOUBLE_CLASS (6), mxSINGLE_CLASS (7), then the int8, uint8, int16,
// uint16, int32, uint32, int64, uint64 classes (8..=15). Lower classes are cell (1),
// struct (2), object (3), char (4) and sparse (5), which this reader skips.
const MX_DOUBLE: u32 = 6;
const MX_UINT64: u32 = 15;

/// A bounds-checked cursor: every read that would run past the end is an error.
struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Cursor { buf, pos: 0 }
    }

    fn remaining(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    fn take(&mut self, n: usize, what: &str) -> anyhow::Result<&'a [u8]> {
        let end = self.pos.checked_add(n);
        match end.and_then(|e| self.buf.get(self.pos..e)) {
            Some(s) => {
                self.pos += n;
                Ok(s)
            }
            None => bail!(
                "truncated: {what} needs {n} bytes at offset {} but only {} remain",
                self.pos,
                self.remaining()
            ),
        }
    }

    fn u32(&mut self, what: &str) -> anyhow::Result<u32> {
        self.take(4, what).map(|b| u32::from_le_bytes(first4(b)))
    }

    /// Skips the padding after `n` data bytes of a normal element. Tolerates missing
    /// padding at the very end of a buffer, which some writers omit.
    fn skip_padding(&mut self, n: usize) {
        let pad = (8 - n % 8) % 8;
        self.pos = self.pos.saturating_add(pad.min(self.remaining()));
    }
}

/// One data element: its type and its data bytes (without tag or padding).
struct Element<'a> {
    ty: u32,
    data: &'a [u8],
    /// Offset of the tag within its buffer, for error messages.
    offset: usize,
}

/// Reads one element in either tag form and skips its padding, except after
/// `miCOMPRESSED`, whose byte count is exact.
fn read_element<'a>(c: &mut Cursor<'a>, what: &str) -> anyhow::Result<Element<'a>> {
    let offset = c.pos;
    let w0 = c.u32(what)?;
    if w0 >> 16 != 0 {
        let (n, ty) = ((w0 >> 16) as usize, w0 & 0xffff);
        ensure!(
            n <= 4,
            "{what} at offset {offset}: small data element claims {n} bytes (at most 4 fit)"
        );
        let word = c.take(4, what)?;
        let data = word.get(..n).unwrap_or(word);
        return Ok(Element { ty, data, offset });
    }
    let n = c.u32(what)? as usize;
    let data = c.take(n, what)?;
    if w0 != MI_COMPRESSED {
        c.skip_padding(n);
    }
    Ok(Element {
        ty: w0,
        data,
        offset,
    })
}

fn parse(bytes: &[u8]) -> anyhow::Result<Vec<MatArray>> {
    let header = bytes.get(..HEADER_LEN).ok_or_else(|| {
        anyhow::anyhow!(
            "truncated: a MAT-file starts with a 128-byte header, file has {} bytes",
            bytes.len()
        )
    })?;
    if header.starts_with(b"MATLAB 7.3") {
        bail!("MAT v7.3 (HDF5) files are not supported; re-save with save(..., '-v7')");
    }
    ensure!(
        header.starts_with(b"MATLAB 5.0"),
        "header text does not start with 'MATLAB 5.0' (not a MAT v5 file)"
    );
    match header.get(126..128) {
        Some(b"IM") => {}
        Some(b"MI") => bail!("big-endian MAT-files are not supported (endian indicator 'MI')"),
        other => bail!("bad endian indicator {other:?} in header (expected 'IM')"),
    }

    let mut c = Cursor::new(bytes);
    c.pos = HEADER_LEN;
    let mut arrays = Vec::new();
    while c.remaining() > 0 {
        let el = read_element(&mut c, "top-level element")?;
        let parsed = match el.ty {
            MI_MATRIX => parse_matrix(el.data),
            MI_COMPRESSED => parse_compressed(el.data),
            ty => bail!(
                "unexpected element type {ty} at offset {} (a MAT-file holds only miMATRIX \
                 (14) and miCOMPRESSED (15) at top level)",
                el.offset
            ),
        };
        let parsed = parsed.with_context(|| format!("in the variable at offset {}", el.offset))?;
        arrays.extend(parsed);
    }
    Ok(arrays)
}

/// Inflates one `miCOMPRESSED` element, which must hold exactly one `miMATRIX`.
fn parse_compressed(z: &[u8]) -> anyhow::Result<Option<MatArray>> {
    let mut inflated = Vec::new();
    flate2::read::ZlibDecoder::new(z)
        .take(MAX_INFLATED + 1)
        .read_to_end(&mut inflated)
        .context("bad zlib data in miCOMPRESSED element")?;
    ensure!(
        inflated.len() as u64 <= MAX_INFLATED,
        "miCOMPRESSED element inflates to more than {MAX_INFLATED} bytes"
    );
    let mut c = Cursor::new(&inflated);
    let el = read_element(&mut c, "compressed variable")?;
    ensure!(
        el.ty == MI_MATRIX,
        "miCOMPRESSED element holds type {} (expected miMATRIX, 14)",
        el.ty
    );
    parse_matrix(el.data)
}

/// Parses the body of an `miMATRIX`; `None` for empty placeholders and skipped classes.
fn parse_matrix(body: &[u8]) -> anyhow::Result<Option<MatArray>> {
    if body.is_empty() {
        return Ok(None);
    }
    let mut c = Cursor::new(body);

    let flags = read_element(&mut c, "array flags")?;
    ensure!(
        flags.ty == MI_UINT32 && flags.data.len() == 8,
        "array flags must be 8 bytes of miUINT32 (6), found type {} with {} bytes",
        flags.ty,
        flags.data.len()
    );
    let flags0 = u32::from_le_bytes(first4(flags.data));
    let class = flags0 & 0xff;
    if !(MX_DOUBLE..=MX_UINT64).contains(&class) {
        return Ok(None);
    }

    let dims_el = read_element(&mut c, "dimensions")?;
    ensure!(
        dims_el.ty == MI_INT32,
        "dimensions must be miINT32 (5), found type {}",
        dims_el.ty
    );
    let (dim_words, rest) = dims_el.data.as_chunks::<4>();
    ensure!(
        rest.is_empty() && dim_words.len() >= 2,
        "dimensions must be at least two 4-byte integers, found {} bytes",
        dims_el.data.len()
    );
    let dims = dim_words
        .iter()
        .map(|w| {
            let d = i32::from_le_bytes(*w);
            usize::try_from(d).map_err(|_| anyhow::anyhow!("negative dimension {d}"))
        })
        .collect::<anyhow::Result<Vec<usize>>>()?;
    let count = dims
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| anyhow::anyhow!("dimensions {dims:?} overflow"))?;

    let name_el = read_element(&mut c, "array name")?;
    ensure!(
        matches!(name_el.ty, MI_INT8 | MI_UINT8 | MI_UTF8),
        "array name must be miINT8 (1), found type {}",
        name_el.ty
    );
    let name = String::from_utf8_lossy(name_el.data)
        .trim_end_matches('\0')
        .to_string();

    // Complex arrays (flag bit 0x0800) follow this with an imaginary part; only the
    // real part is kept, and reading stops here anyway.
    let real = read_element(&mut c, "real part").with_context(|| format!("variable '{name}'"))?;
    let data = numeric_to_f64(real.ty, real.data).with_context(|| format!("variable '{name}'"))?;
    ensure!(
        data.len() == count,
        "variable '{name}': dimensions {dims:?} need {count} values, real part has {}",
        data.len()
    );
    Ok(Some(MatArray { name, dims, data }))
}

/// The first four bytes of `b`, zero-filled if shorter (callers check lengths first).
fn first4(b: &[u8]) -> [u8; 4] {
    let mut w = [0u8; 4];
    for (d, s) in w.iter_mut().zip(b) {
        *d = *s;
    }
    w
}

/// Converts packed little-endian values of storage type `ty` to `f64` (64-bit integers
/// beyond 2^53 round, which no intrinsics or depth factor comes near).
fn numeric_to_f64(ty: u32, b: &[u8]) -> anyhow::Result<Vec<f64>> {
    macro_rules! conv {
        ($t:ty, $n:literal) => {{
            let (words, rest) = b.as_chunks::<$n>();
            ensure!(
                rest.is_empty(),
                "{} bytes of {} is not a whole number of values",
                b.len(),
                stringify!($t)
            );
            words
                .iter()
                .map(|w| <$t>::from_le_bytes(*w) as f64)
                .collect()
        }};
    }
    Ok(match ty {
        MI_INT8 => conv!(i8, 1),
        MI_UINT8 => conv!(u8, 1),
        MI_INT16 => conv!(i16, 2),
        MI_UINT16 => conv!(u16, 2),
        MI_INT32 => conv!(i32, 4),
        MI_UINT32 => conv!(u32, 4),
        MI_SINGLE => conv!(f32, 4),
        MI_DOUBLE => conv!(f64, 8),
        MI_INT64 => conv!(i64, 8),
        MI_UINT64 => conv!(u64, 8),
        other => bail!("real part has non-numeric storage type {other}"),
    })
}

/// MAT v5 byte builders (little-endian) for the tests here and the importer's.
#[cfg(test)]
pub(super) mod bytes {
    use std::io::Write;

    pub(in crate::scene::graspnet) fn header(text: &[u8], endian: &[u8; 2]) -> Vec<u8> {
        let mut h = vec![b' '; 116];
        h[..text.len()].copy_from_slice(text);
        h.extend_from_slice(&[0u8; 8]);
        h.extend_from_slice(&0x0100u16.to_le_bytes());
        h.extend_from_slice(endian);
        h
    }

    pub(in crate::scene::graspnet) fn v5_header() -> Vec<u8> {
        header(b"MATLAB 5.0 MAT-file, test", b"IM")
    }

    /// A normal-form element: tag, data, padding to 8 bytes.
    pub(in crate::scene::graspnet) fn elem(ty: u32, data: &[u8]) -> Vec<u8> {
        let mut v = ty.to_le_bytes().to_vec();
        v.extend_from_slice(&(data.len() as u32).to_le_bytes());
        v.extend_from_slice(data);
        while !v.len().is_multiple_of(8) {
            v.push(0);
        }
        v
    }

    /// A small-data-element: `n << 16 | type`, then the data in one padded word.
    pub(in crate::scene::graspnet) fn small(ty: u32, data: &[u8]) -> Vec<u8> {
        assert!(data.len() <= 4);
        let mut v = (((data.len() as u32) << 16) | ty).to_le_bytes().to_vec();
        let mut word = [0u8; 4];
        word[..data.len()].copy_from_slice(data);
        v.extend_from_slice(&word);
        v
    }

    pub(in crate::scene::graspnet) fn f64s(x: &[f64]) -> Vec<u8> {
        x.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    /// A full `miMATRIX` element; `name` uses the small form when it fits in 4 bytes.
    pub(in crate::scene::graspnet) fn matrix(
        class: u32,
        dims: &[i32],
        name: &str,
        real_ty: u32,
        real: &[u8],
    ) -> Vec<u8> {
        let mut body = elem(6, &[class.to_le_bytes(), 0u32.to_le_bytes()].concat());
        let d: Vec<u8> = dims.iter().flat_map(|x| x.to_le_bytes()).collect();
        body.extend(elem(5, &d));
        body.extend(if name.len() <= 4 {
            small(1, name.as_bytes())
        } else {
            elem(1, name.as_bytes())
        });
        body.extend(if real.len() <= 4 && !real.is_empty() {
            small(real_ty, real)
        } else {
            elem(real_ty, real)
        });
        elem(14, &body)
    }

    pub(in crate::scene::graspnet) fn compressed(element: &[u8]) -> Vec<u8> {
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(element).unwrap();
        let z = z.finish().unwrap();
        let mut v = 15u32.to_le_bytes().to_vec();
        v.extend_from_slice(&(z.len() as u32).to_le_bytes());
        v.extend(z);
        v
    }

    pub(in crate::scene::graspnet) fn k_matrix() -> Vec<u8> {
        // Column-major K = [[fx 0 cx] [0 fy cy] [0 0 1]].
        let k = [631.5, 0.0, 0.0, 0.0, 631.2, 0.0, 638.4, 366.5, 1.0];
        matrix(6, &[3, 3], "intrinsic_matrix", 9, &f64s(&k))
    }

    /// A file like GraspNet's: intrinsics compressed, factor_depth compressed.
    pub(in crate::scene::graspnet) fn graspnet_like_mat() -> Vec<u8> {
        let mut f = v5_header();
        f.extend(compressed(&k_matrix()));
        f.extend(compressed(&matrix(
            6,
            &[1, 1],
            "factor_depth",
            9,
            &f64s(&[1000.0]),
        )));
        f
    }
}

#[cfg(test)]
mod tests {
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
}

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
mod tests;

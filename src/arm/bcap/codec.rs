//! The b-CAP wire format: VARIANT values and packets (pure, no I/O).
//!
//! Layout (little-endian), as written and read by DENSO's MIT-licensed reference client
//! (DENSORobot/orin_bcap `Python/bCAPClient/bcapclient.py`, `_serialize`,
//! `_serialize_arg`, `_deserialize_arg`, `_bcap_recv`):
//!
//! ```text
//! 0x01 | u32 total length (whole frame, start and end byte included) | u16 serial
//! | i16 version | i32 function id (request) or HRESULT (reply) | u16 argument count
//! | per argument: u32 length of the value + value | 0x04
//! value: u16 VARIANT type | u32 count | data
//! ```
//!
//! * scalars: count 1, then the data (`VT_BOOL` is an i16, -1 = true, 0 = false);
//!   `VT_EMPTY` has count 1 and no data;
//! * `VT_BSTR`: count 1, u32 byte length, UTF-16LE bytes (no terminator);
//! * arrays (`type | VT_ARRAY`): u32 element count, then the elements; a string array
//!   repeats (u32 byte length, bytes); a `VT_VARIANT` array repeats whole values
//!   (type, count, data) *without* the u32 length prefix that top-level arguments have;
//! * replies with the HRESULT `S_EXECUTING` are interim ("still executing"): the client
//!   keeps reading until a final reply with its serial arrives (`_bcap_recv`).

use std::fmt;

pub const VT_EMPTY: u16 = 0;
pub const VT_I2: u16 = 2;
pub const VT_I4: u16 = 3;
pub const VT_R4: u16 = 4;
pub const VT_R8: u16 = 5;
pub const VT_BSTR: u16 = 8;
pub const VT_BOOL: u16 = 11;
pub const VT_VARIANT: u16 = 12;
pub const VT_UI1: u16 = 17;
pub const VT_ARRAY: u16 = 0x2000;

/// Start of a frame (SOH).
pub const SOH: u8 = 0x01;
/// End of a frame (EOT).
pub const EOT: u8 = 0x04;
/// Bytes of a frame without arguments: start, length, serial, version, id, count, end.
pub const MIN_FRAME: usize = 16;
/// Frames above this are refused as corrupt (a real reply is a few hundred bytes).
pub const MAX_FRAME: usize = 16 * 1024 * 1024;

/// HRESULT of an interim reply ("still executing"), `S_EXECUTING` in DENSO's headers.
pub const S_EXECUTING: i32 = 0x0000_0900;
pub const S_OK: i32 = 0;
/// `E_FAIL` as an i32.
pub const E_FAIL: i32 = 0x8000_4005_u32 as i32;
/// `E_ABORT` as an i32 (the fake's reply to a move stopped by Robot_Halt).
pub const E_ABORT: i32 = 0x8000_4004_u32 as i32;

/// b-CAP function ids used here (bcapclient.py).
pub mod func {
    pub const SERVICE_START: i32 = 1;
    pub const SERVICE_STOP: i32 = 2;
    pub const CONTROLLER_CONNECT: i32 = 3;
    pub const CONTROLLER_DISCONNECT: i32 = 4;
    pub const CONTROLLER_GET_ROBOT: i32 = 7;
    pub const CONTROLLER_GET_VARIABLE: i32 = 9;
    pub const ROBOT_GET_VARIABLE: i32 = 62;
    pub const ROBOT_EXECUTE: i32 = 64;
    /// `robot_change(handle, name)`: "ToolN" / "WorkN" (PacScript CHANGETOOL).
    pub const ROBOT_CHANGE: i32 = 66;
    pub const ROBOT_HALT: i32 = 70;
    pub const ROBOT_MOVE: i32 = 72;
    pub const ROBOT_RELEASE: i32 = 84;
    pub const VARIABLE_GET_VALUE: i32 = 101;
    pub const VARIABLE_PUT_VALUE: i32 = 102;
    pub const VARIABLE_RELEASE: i32 = 111;
}

/// The name of a function id ("Robot_Move"), or "function N".
pub fn function_name(id: i32) -> String {
    use func::*;
    match id {
        SERVICE_START => "Service_Start".into(),
        SERVICE_STOP => "Service_Stop".into(),
        CONTROLLER_CONNECT => "Controller_Connect".into(),
        CONTROLLER_DISCONNECT => "Controller_Disconnect".into(),
        CONTROLLER_GET_ROBOT => "Controller_GetRobot".into(),
        CONTROLLER_GET_VARIABLE => "Controller_GetVariable".into(),
        ROBOT_GET_VARIABLE => "Robot_GetVariable".into(),
        ROBOT_EXECUTE => "Robot_Execute".into(),
        ROBOT_CHANGE => "Robot_Change".into(),
        ROBOT_HALT => "Robot_Halt".into(),
        ROBOT_MOVE => "Robot_Move".into(),
        ROBOT_RELEASE => "Robot_Release".into(),
        VARIABLE_GET_VALUE => "Variable_GetValue".into(),
        VARIABLE_PUT_VALUE => "Variable_PutValue".into(),
        VARIABLE_RELEASE => "Variable_Release".into(),
        other => format!("function {other}"),
    }
}

/// A VARIANT value.
#[derive(Debug, Clone, PartialEq)]
pub enum Variant {
    Empty,
    I2(i16),
    I4(i32),
    R4(f32),
    R8(f64),
    Bstr(String),
    Bool(bool),
    UI1(u8),
    ArrayI2(Vec<i16>),
    ArrayI4(Vec<i32>),
    ArrayR4(Vec<f32>),
    ArrayR8(Vec<f64>),
    ArrayBstr(Vec<String>),
    ArrayBool(Vec<bool>),
    /// `VT_UI1 | VT_ARRAY`: raw bytes.
    ArrayUI1(Vec<u8>),
    ArrayVariant(Vec<Variant>),
}

impl Variant {
    pub fn str(s: &str) -> Variant {
        Variant::Bstr(s.to_string())
    }

    /// The VARIANT type number.
    pub fn vt(&self) -> u16 {
        match self {
            Variant::Empty => VT_EMPTY,
            Variant::I2(_) => VT_I2,
            Variant::I4(_) => VT_I4,
            Variant::R4(_) => VT_R4,
            Variant::R8(_) => VT_R8,
            Variant::Bstr(_) => VT_BSTR,
            Variant::Bool(_) => VT_BOOL,
            Variant::UI1(_) => VT_UI1,
            Variant::ArrayI2(_) => VT_I2 | VT_ARRAY,
            Variant::ArrayI4(_) => VT_I4 | VT_ARRAY,
            Variant::ArrayR4(_) => VT_R4 | VT_ARRAY,
            Variant::ArrayR8(_) => VT_R8 | VT_ARRAY,
            Variant::ArrayBstr(_) => VT_BSTR | VT_ARRAY,
            Variant::ArrayBool(_) => VT_BOOL | VT_ARRAY,
            Variant::ArrayUI1(_) => VT_UI1 | VT_ARRAY,
            Variant::ArrayVariant(_) => VT_VARIANT | VT_ARRAY,
        }
    }

    pub fn as_i32(&self) -> Option<i32> {
        match self {
            Variant::I4(v) => Some(*v),
            Variant::I2(v) => Some(i32::from(*v)),
            Variant::UI1(v) => Some(i32::from(*v)),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            Variant::Bstr(s) => Some(s),
            _ => None,
        }
    }

    /// A number of any numeric type.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Variant::R8(v) => Some(*v),
            Variant::R4(v) => Some(f64::from(*v)),
            other => other.as_i32().map(f64::from),
        }
    }

    /// Appends the value (type, count, data; no length prefix).
    pub fn encode_into(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.vt().to_le_bytes());
        let count = |out: &mut Vec<u8>, n: usize| out.extend_from_slice(&(n as u32).to_le_bytes());
        let bstr = |out: &mut Vec<u8>, s: &str| {
            let units: Vec<u8> = s.encode_utf16().flat_map(u16::to_le_bytes).collect();
            out.extend_from_slice(&(units.len() as u32).to_le_bytes());
            out.extend_from_slice(&units);
        };
        let boolean = |b: bool| if b { -1i16 } else { 0i16 };
        match self {
            Variant::Empty => count(out, 1),
            Variant::I2(v) => {
                count(out, 1);
                out.extend_from_slice(&v.to_le_bytes());
            }
            Variant::I4(v) => {
                count(out, 1);
                out.extend_from_slice(&v.to_le_bytes());
            }
            Variant::R4(v) => {
                count(out, 1);
                out.extend_from_slice(&v.to_le_bytes());
            }
            Variant::R8(v) => {
                count(out, 1);
                out.extend_from_slice(&v.to_le_bytes());
            }
            Variant::Bstr(s) => {
                count(out, 1);
                bstr(out, s);
            }
            Variant::Bool(b) => {
                count(out, 1);
                out.extend_from_slice(&boolean(*b).to_le_bytes());
            }
            Variant::UI1(v) => {
                count(out, 1);
                out.push(*v);
            }
            Variant::ArrayI2(v) => {
                count(out, v.len());
                v.iter()
                    .for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
            }
            Variant::ArrayI4(v) => {
                count(out, v.len());
                v.iter()
                    .for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
            }
            Variant::ArrayR4(v) => {
                count(out, v.len());
                v.iter()
                    .for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
            }
            Variant::ArrayR8(v) => {
                count(out, v.len());
                v.iter()
                    .for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
            }
            Variant::ArrayBstr(v) => {
                count(out, v.len());
                v.iter().for_each(|s| bstr(out, s));
            }
            Variant::ArrayBool(v) => {
                count(out, v.len());
                v.iter()
                    .for_each(|b| out.extend_from_slice(&boolean(*b).to_le_bytes()));
            }
            Variant::ArrayUI1(v) => {
                count(out, v.len());
                out.extend_from_slice(v);
            }
            Variant::ArrayVariant(v) => {
                count(out, v.len());
                v.iter().for_each(|x| x.encode_into(out));
            }
        }
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.encode_into(&mut out);
        out
    }

    /// Decodes one value from the start of `buf`; returns it and the bytes used.
    pub fn decode(buf: &[u8]) -> Result<(Variant, usize), DecodeError> {
        let mut r = Reader { buf, pos: 0 };
        let v = r.variant()?;
        Ok((v, r.pos))
    }
}

impl fmt::Display for Variant {
    /// Readable: strings quoted, arrays in brackets, `EMPTY`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fn list<T: fmt::Display>(f: &mut fmt::Formatter<'_>, v: &[T]) -> fmt::Result {
            f.write_str("[")?;
            for (i, x) in v.iter().enumerate() {
                if i > 0 {
                    f.write_str(", ")?;
                }
                write!(f, "{x}")?;
            }
            f.write_str("]")
        }
        match self {
            Variant::Empty => f.write_str("EMPTY"),
            Variant::I2(v) => write!(f, "{v}"),
            Variant::I4(v) => write!(f, "{v}"),
            Variant::R4(v) => write!(f, "{v}"),
            Variant::R8(v) => write!(f, "{v}"),
            Variant::Bstr(s) => write!(f, "{s:?}"),
            Variant::Bool(b) => write!(f, "{b}"),
            Variant::UI1(v) => write!(f, "{v}"),
            Variant::ArrayI2(v) => list(f, v),
            Variant::ArrayI4(v) => list(f, v),
            Variant::ArrayR4(v) => list(f, v),
            Variant::ArrayR8(v) => list(f, v),
            Variant::ArrayBstr(v) => {
                let q: Vec<String> = v.iter().map(|s| format!("{s:?}")).collect();
                list(f, &q)
            }
            Variant::ArrayBool(v) => list(f, v),
            Variant::ArrayUI1(v) => list(f, v),
            Variant::ArrayVariant(v) => list(f, v),
        }
    }
}

/// What is wrong with received bytes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("bad start byte 0x{0:02x} (expected 0x01)")]
    BadStart(u8),
    #[error("bad end byte 0x{0:02x} (expected 0x04)")]
    BadEnd(u8),
    #[error("frame length {0} outside {MIN_FRAME} ... {MAX_FRAME}")]
    BadLength(usize),
    #[error("length mismatch: {what}: declared {declared} bytes, used {used}")]
    LengthMismatch {
        what: String,
        declared: usize,
        used: usize,
    },
    #[error("unknown variant type 0x{0:04x}")]
    UnknownType(u16),
    #[error("truncated string: {need} bytes declared, {have} left")]
    TruncatedString { need: usize, have: usize },
    #[error("string of odd byte length {0} (UTF-16LE needs pairs)")]
    OddString(usize),
    #[error("truncated value: {what} needs {need} bytes, {have} left")]
    Truncated {
        what: &'static str,
        need: usize,
        have: usize,
    },
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], DecodeError> {
        let have = self.buf.len() - self.pos;
        if n > have {
            return Err(DecodeError::Truncated {
                what,
                need: n,
                have,
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u16(&mut self, what: &'static str) -> Result<u16, DecodeError> {
        Ok(u16::from_le_bytes(self.take(2, what)?.try_into().unwrap()))
    }
    fn i16(&mut self, what: &'static str) -> Result<i16, DecodeError> {
        Ok(i16::from_le_bytes(self.take(2, what)?.try_into().unwrap()))
    }
    fn u32(&mut self, what: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    fn i32(&mut self, what: &'static str) -> Result<i32, DecodeError> {
        Ok(i32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    fn f32(&mut self) -> Result<f32, DecodeError> {
        Ok(f32::from_le_bytes(
            self.take(4, "VT_R4")?.try_into().unwrap(),
        ))
    }
    fn f64(&mut self) -> Result<f64, DecodeError> {
        Ok(f64::from_le_bytes(
            self.take(8, "VT_R8")?.try_into().unwrap(),
        ))
    }
    fn bstr(&mut self) -> Result<String, DecodeError> {
        let n = self.u32("VT_BSTR length")? as usize;
        let have = self.buf.len() - self.pos;
        if n > have {
            return Err(DecodeError::TruncatedString { need: n, have });
        }
        if !n.is_multiple_of(2) {
            return Err(DecodeError::OddString(n));
        }
        let bytes = self.take(n, "VT_BSTR")?;
        let units: Vec<u16> = bytes
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect();
        Ok(String::from_utf16_lossy(&units))
    }
    /// Element count of an array, refused when it cannot fit the remaining bytes.
    fn count(&mut self, elem: usize) -> Result<usize, DecodeError> {
        let n = self.u32("count")? as usize;
        let have = self.buf.len() - self.pos;
        if n.saturating_mul(elem) > have {
            return Err(DecodeError::Truncated {
                what: "array",
                need: n.saturating_mul(elem),
                have,
            });
        }
        Ok(n)
    }
    fn variant(&mut self) -> Result<Variant, DecodeError> {
        let vt = self.u16("VARIANT type")?;
        if vt & VT_ARRAY != 0 {
            let base = vt & !VT_ARRAY;
            let v = match base {
                VT_I2 => {
                    let n = self.count(2)?;
                    Variant::ArrayI2(
                        (0..n)
                            .map(|_| self.i16("VT_I2"))
                            .collect::<Result<_, _>>()?,
                    )
                }
                VT_I4 => {
                    let n = self.count(4)?;
                    Variant::ArrayI4(
                        (0..n)
                            .map(|_| self.i32("VT_I4"))
                            .collect::<Result<_, _>>()?,
                    )
                }
                VT_R4 => {
                    let n = self.count(4)?;
                    Variant::ArrayR4((0..n).map(|_| self.f32()).collect::<Result<_, _>>()?)
                }
                VT_R8 => {
                    let n = self.count(8)?;
                    Variant::ArrayR8((0..n).map(|_| self.f64()).collect::<Result<_, _>>()?)
                }
                VT_BSTR => {
                    let n = self.count(4)?;
                    Variant::ArrayBstr((0..n).map(|_| self.bstr()).collect::<Result<_, _>>()?)
                }
                VT_BOOL => {
                    let n = self.count(2)?;
                    Variant::ArrayBool(
                        (0..n)
                            .map(|_| self.i16("VT_BOOL").map(|b| b != 0))
                            .collect::<Result<_, _>>()?,
                    )
                }
                VT_UI1 => {
                    let n = self.count(1)?;
                    Variant::ArrayUI1(self.take(n, "VT_UI1 array")?.to_vec())
                }
                VT_VARIANT => {
                    let n = self.count(6)?;
                    Variant::ArrayVariant((0..n).map(|_| self.variant()).collect::<Result<_, _>>()?)
                }
                _ => return Err(DecodeError::UnknownType(vt)),
            };
            return Ok(v);
        }
        let _count = self.u32("count")?;
        Ok(match vt {
            VT_EMPTY => Variant::Empty,
            VT_I2 => Variant::I2(self.i16("VT_I2")?),
            VT_I4 => Variant::I4(self.i32("VT_I4")?),
            VT_R4 => Variant::R4(self.f32()?),
            VT_R8 => Variant::R8(self.f64()?),
            VT_BSTR => Variant::Bstr(self.bstr()?),
            VT_BOOL => Variant::Bool(self.i16("VT_BOOL")? != 0),
            VT_UI1 => Variant::UI1(self.take(1, "VT_UI1")?[0]),
            _ => return Err(DecodeError::UnknownType(vt)),
        })
    }
}

/// One b-CAP frame: a request (`id` = function id) or a reply (`id` = HRESULT).
#[derive(Debug, Clone, PartialEq)]
pub struct Packet {
    pub serial: u16,
    /// 0 in requests.
    pub version: i16,
    /// Function id in a request, result code (HRESULT) in a reply.
    pub id: i32,
    pub args: Vec<Variant>,
}

impl Packet {
    pub fn request(serial: u16, function: i32, args: Vec<Variant>) -> Packet {
        Packet {
            serial,
            version: 0,
            id: function,
            args,
        }
    }

    /// A reply's "still executing" flag.
    pub fn is_interim(&self) -> bool {
        self.id == S_EXECUTING
    }

    /// A reply with a negative HRESULT.
    pub fn is_error(&self) -> bool {
        self.id < 0
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut out = vec![SOH, 0, 0, 0, 0];
        out.extend_from_slice(&self.serial.to_le_bytes());
        out.extend_from_slice(&self.version.to_le_bytes());
        out.extend_from_slice(&self.id.to_le_bytes());
        out.extend_from_slice(&(self.args.len() as u16).to_le_bytes());
        for a in &self.args {
            let v = a.encode();
            out.extend_from_slice(&(v.len() as u32).to_le_bytes());
            out.extend_from_slice(&v);
        }
        out.push(EOT);
        let n = out.len() as u32;
        out[1..5].copy_from_slice(&n.to_le_bytes());
        out
    }

    /// Streaming decode: `Ok(None)` until a whole frame is in `buf`, then the packet and
    /// the number of bytes it used (drop them from the buffer).
    pub fn decode(buf: &[u8]) -> Result<Option<(Packet, usize)>, DecodeError> {
        let Some(&first) = buf.first() else {
            return Ok(None);
        };
        if first != SOH {
            return Err(DecodeError::BadStart(first));
        }
        if buf.len() < 5 {
            return Ok(None);
        }
        let total = u32::from_le_bytes(buf[1..5].try_into().unwrap()) as usize;
        if !(MIN_FRAME..=MAX_FRAME).contains(&total) {
            return Err(DecodeError::BadLength(total));
        }
        if buf.len() < total {
            return Ok(None);
        }
        let frame = &buf[..total];
        if frame[total - 1] != EOT {
            return Err(DecodeError::BadEnd(frame[total - 1]));
        }
        let body = &frame[..total - 1];
        let mut r = Reader { buf: body, pos: 5 };
        let serial = r.u16("serial")?;
        let version = r.i16("version")?;
        let id = r.i32("id")?;
        let argc = r.u16("argument count")? as usize;
        let mut args = Vec::with_capacity(argc.min(64));
        for i in 0..argc {
            let len = r.u32("argument length")? as usize;
            let have = body.len() - r.pos;
            if len > have {
                return Err(DecodeError::LengthMismatch {
                    what: format!("argument {i} of {argc}"),
                    declared: len,
                    used: have,
                });
            }
            let (v, used) = Variant::decode(&body[r.pos..r.pos + len])?;
            if used != len {
                return Err(DecodeError::LengthMismatch {
                    what: format!("argument {i} of {argc}"),
                    declared: len,
                    used,
                });
            }
            r.pos += len;
            args.push(v);
        }
        if r.pos != body.len() {
            return Err(DecodeError::LengthMismatch {
                what: "frame".into(),
                declared: total,
                used: r.pos + 1,
            });
        }
        Ok(Some((
            Packet {
                serial,
                version,
                id,
                args,
            },
            total,
        )))
    }

    /// "Robot_Execute(2, \"TakeArm\", EMPTY)" for requests.
    pub fn describe_request(&self) -> String {
        let a: Vec<String> = self.args.iter().map(|v| v.to_string()).collect();
        format!("{}({})", function_name(self.id), a.join(", "))
    }
}

#[cfg(test)]
mod tests;

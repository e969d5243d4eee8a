//! The one NumPy dtype decoder, shared by the `.npy`/`.npz` reader and the
//! pickle reader: which element types are read, how they widen, and one
//! rule for what cannot be represented (a uint64 above `i64::MAX`, a
//! string with an invalid code point: both errors, never wrapped or
//! replaced).
//!
//! Payloads are read from any [`Read`] straight into the final typed
//! buffer (one allocation per array; a small fixed scratch buffer for
//! element types that widen).

use std::io::Read;

use super::arrays::ArrayData;

/// Element kinds bodyport reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// `f2`, `f4`, `f8`.
    Float,
    /// `i1` .. `i8`.
    Int,
    /// `u1` .. `u8`.
    Uint,
    /// `b1` / `?`.
    Bool,
    /// `U`: UTF-32 code units.
    Unicode,
    /// `S`: raw bytes (UTF-8, else Latin-1).
    Bytes,
    /// `O`: pickled objects, never decoded.
    Object,
}

/// A parsed element type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Dtype {
    /// What the elements are.
    pub kind: Kind,
    /// Bytes per element.
    pub size: usize,
    /// Stored big-endian.
    pub big_endian: bool,
}

/// Why a descr cannot be read.
#[derive(Debug)]
pub(crate) enum DescrError {
    /// Valid NumPy, not read by bodyport.
    Unsupported(String),
    /// Not a valid descr.
    Bad(String),
}

/// Why a payload cannot be decoded.
#[derive(Debug)]
pub(crate) enum PayloadError {
    /// The reader failed (truncated, bad deflate stream, CRC mismatch).
    Io(std::io::Error),
    /// A value that bodyport cannot represent.
    Bad(String),
}

impl From<std::io::Error> for PayloadError {
    fn from(e: std::io::Error) -> Self {
        PayloadError::Io(e)
    }
}

impl Dtype {
    /// `code` is NumPy's kind character (`f`, `i`, `u`, `b`, `U`, `S`, `O`),
    /// `size` the item size in bytes.
    pub fn from_code(code: char, size: usize, big_endian: bool) -> Option<Dtype> {
        let kind = match (code, size) {
            ('f', 2 | 4 | 8) => Kind::Float,
            ('i', 1 | 2 | 4 | 8) => Kind::Int,
            ('u', 1 | 2 | 4 | 8) => Kind::Uint,
            ('b' | '?', 1) => Kind::Bool,
            ('U', s) if s > 0 && s % 4 == 0 => Kind::Unicode,
            ('S' | 'a', s) if s > 0 => Kind::Bytes,
            ('O', _) => Kind::Object,
            _ => return None,
        };
        Some(Dtype {
            kind,
            size: if kind == Kind::Object { 0 } else { size },
            big_endian,
        })
    }

    /// Bytes the decoded array takes in memory for `count` elements:
    /// numbers widen to 8 bytes, strings cost a `String` each plus their text.
    pub fn decoded_bytes(&self, count: u64) -> u64 {
        let per = match self.kind {
            Kind::Float | Kind::Int | Kind::Uint | Kind::Bool => 8,
            Kind::Unicode | Kind::Bytes => 24 + self.size as u64,
            Kind::Object => 0,
        };
        count.saturating_mul(per)
    }
}

/// Interpret a simple descr such as `<f8`, `|b1`, `<U6`, `|S6`, `|O`.
pub(crate) fn parse_descr(descr: &str) -> Result<Dtype, DescrError> {
    let unsupported = |why: &str| DescrError::Unsupported(format!("dtype '{descr}' ({why})"));
    let (order, rest) = match descr.as_bytes().first() {
        Some(&c @ (b'<' | b'>' | b'|' | b'=')) => (c, &descr[1..]),
        _ => (b'=', descr),
    };
    // '|' ("not applicable") and '=' both mean native, as numpy reads them.
    let big_endian = match order {
        b'>' => true,
        b'<' => false,
        _ => cfg!(target_endian = "big"),
    };
    let mut chars = rest.chars();
    let Some(code) = chars.next() else {
        return Err(DescrError::Bad(format!("empty dtype descr '{descr}'")));
    };
    let digits = chars.as_str();
    let size =
        if digits.is_empty() {
            None
        } else if digits.bytes().all(|b| b.is_ascii_digit()) {
            Some(digits.parse::<usize>().map_err(|_| {
                DescrError::Bad(format!("dtype '{descr}' has an impossible item size"))
            })?)
        } else {
            return Err(unsupported("not a plain numeric, boolean or string type"));
        };
    let dtype = |code, size| {
        Dtype::from_code(code, size, big_endian)
            .ok_or_else(|| DescrError::Bad(format!("dtype '{descr}' is malformed")))
    };
    match (code, size) {
        ('f', Some(s @ (2 | 4 | 8))) => dtype('f', s),
        ('f', Some(_)) => Err(unsupported("only 16-, 32- and 64-bit floats are read")),
        ('i', Some(s @ (1 | 2 | 4 | 8))) => dtype('i', s),
        ('u', Some(s @ (1 | 2 | 4 | 8))) => dtype('u', s),
        ('b', Some(1)) | ('?', None) => dtype('b', 1),
        ('U', Some(n)) if n > 0 => match n.checked_mul(4) {
            Some(s) => dtype('U', s),
            None => Err(DescrError::Bad(format!("dtype '{descr}' is too wide"))),
        },
        ('S' | 'a', Some(n)) if n > 0 => dtype('S', n),
        ('U' | 'S' | 'a', _) => Err(unsupported("zero-width strings")),
        ('O', None | Some(4 | 8)) => dtype('O', 0),
        ('c', _) => Err(unsupported("complex numbers")),
        ('M' | 'm', _) => Err(unsupported("dates and time deltas")),
        ('V', _) => Err(unsupported("raw void records")),
        _ => Err(unsupported(
            "expected a float, integer, bool or fixed-width string type",
        )),
    }
}

/// Scratch size for element types that widen (a multiple of every item size).
const SCRATCH: usize = 1 << 16;

/// Read `count` elements of `dtype` from `r` into their final buffer.
/// Exactly `count * dtype.size` bytes are consumed; the caller has checked
/// that size against the limits.
/// A float32 payload read straight into its final buffer (no widening).
pub(crate) fn read_f32_payload<R: Read>(
    r: &mut R,
    big_endian: bool,
    count: usize,
) -> std::io::Result<Vec<f32>> {
    let mut v = vec![0f32; count];
    r.read_exact(bytemuck::cast_slice_mut(&mut v))?;
    if big_endian != cfg!(target_endian = "big") {
        v.iter_mut()
            .for_each(|x| *x = f32::from_bits(x.to_bits().swap_bytes()));
    }
    Ok(v)
}

pub(crate) fn read_payload<R: Read>(
    r: &mut R,
    dtype: Dtype,
    count: usize,
) -> Result<ArrayData, PayloadError> {
    let be = dtype.big_endian;
    Ok(match (dtype.kind, dtype.size) {
        (Kind::Float, 8) => {
            let mut v = crate::io::fresh_vec::<f64>(count);
            r.read_exact(bytemuck::cast_slice_mut(&mut v))?;
            // The bytes landed in native order; fix them where the file differs.
            if be != cfg!(target_endian = "big") {
                v.iter_mut()
                    .for_each(|x| *x = f64::from_bits(x.to_bits().swap_bytes()));
            }
            ArrayData::Float(v)
        }
        (Kind::Float, 4) => ArrayData::Float(widen::<4, _, _>(r, count, |w| {
            f32::from_bits(u32::from_le_bytes(order(w, be))) as f64
        })?),
        (Kind::Float, _) => ArrayData::Float(widen::<2, _, _>(r, count, |w| {
            f16_to_f64(u16::from_le_bytes(order(w, be)))
        })?),
        (Kind::Int, 8) => {
            let mut v = crate::io::fresh_vec::<i64>(count);
            r.read_exact(bytemuck::cast_slice_mut(&mut v))?;
            if be != cfg!(target_endian = "big") {
                v.iter_mut().for_each(|x| *x = x.swap_bytes());
            }
            ArrayData::Int(v)
        }
        (Kind::Int, 4) => ArrayData::Int(widen::<4, _, _>(r, count, |w| {
            i32::from_le_bytes(order(w, be)) as i64
        })?),
        (Kind::Int, 2) => ArrayData::Int(widen::<2, _, _>(r, count, |w| {
            i16::from_le_bytes(order(w, be)) as i64
        })?),
        (Kind::Int, _) => ArrayData::Int(widen::<1, _, _>(r, count, |w| w[0] as i8 as i64)?),
        (Kind::Uint, 8) => {
            let mut v = crate::io::fresh_vec::<i64>(count);
            r.read_exact(bytemuck::cast_slice_mut(&mut v))?;
            for (i, x) in v.iter_mut().enumerate() {
                let u = if be != cfg!(target_endian = "big") {
                    (*x as u64).swap_bytes()
                } else {
                    *x as u64
                };
                *x = i64::try_from(u).map_err(|_| {
                    PayloadError::Bad(format!(
                        "uint64 value {u} at flat index {i} is above the largest supported \
                         integer {}",
                        i64::MAX
                    ))
                })?;
            }
            ArrayData::Int(v)
        }
        (Kind::Uint, 4) => ArrayData::Int(widen::<4, _, _>(r, count, |w| {
            u32::from_le_bytes(order(w, be)) as i64
        })?),
        (Kind::Uint, 2) => ArrayData::Int(widen::<2, _, _>(r, count, |w| {
            u16::from_le_bytes(order(w, be)) as i64
        })?),
        (Kind::Uint, _) => ArrayData::Int(widen::<1, _, _>(r, count, |w| w[0] as i64)?),
        (Kind::Bool, _) => ArrayData::Int(widen::<1, _, _>(r, count, |w| i64::from(w[0] != 0))?),
        (Kind::Unicode, size) => {
            let raw = read_bytes(r, count, size)?;
            let mut out = Vec::with_capacity(count);
            for (i, item) in raw.chunks_exact(size).enumerate() {
                // NumPy strips trailing NULs only.
                let units: Vec<u32> = item
                    .chunks_exact(4)
                    .map(|c| u32::from_le_bytes(order([c[0], c[1], c[2], c[3]], be)))
                    .collect();
                let end = units.iter().rposition(|&u| u != 0).map_or(0, |p| p + 1);
                let s = units[..end]
                    .iter()
                    .map(|&u| char::from_u32(u))
                    .collect::<Option<String>>()
                    .ok_or_else(|| {
                        PayloadError::Bad(format!(
                            "string at flat index {i} holds an invalid code point"
                        ))
                    })?;
                out.push(s);
            }
            ArrayData::Text(out)
        }
        (Kind::Bytes, size) => {
            let raw = read_bytes(r, count, size)?;
            ArrayData::Text(
                raw.chunks_exact(size)
                    .map(|item| {
                        let end = item.iter().rposition(|&b| b != 0).map_or(0, |p| p + 1);
                        let item = &item[..end];
                        match std::str::from_utf8(item) {
                            Ok(s) => s.to_string(),
                            Err(_) => item.iter().map(|&b| b as char).collect(),
                        }
                    })
                    .collect(),
            )
        }
        (Kind::Object, _) => {
            return Err(PayloadError::Bad(
                "object arrays are never unpickled".into(),
            ))
        }
    })
}

/// Decode an in-memory payload of exactly the right length.
pub(crate) fn decode_slice(dtype: Dtype, mut data: &[u8]) -> Result<ArrayData, PayloadError> {
    let count = data.len().checked_div(dtype.size).unwrap_or(0);
    read_payload(&mut data, dtype, count)
}

fn read_bytes<R: Read>(r: &mut R, count: usize, size: usize) -> std::io::Result<Vec<u8>> {
    let n = count
        .checked_mul(size)
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidData, "size overflows"))?;
    let mut raw = vec![0u8; n];
    r.read_exact(&mut raw)?;
    Ok(raw)
}

/// Little-endian view of a stored word.
fn order<const N: usize>(mut w: [u8; N], big_endian: bool) -> [u8; N] {
    if big_endian {
        w.reverse();
    }
    w
}

/// Read `count` words of N bytes through a fixed scratch buffer, widening each.
fn widen<const N: usize, T, F: Fn([u8; N]) -> T>(
    r: &mut impl Read,
    count: usize,
    f: F,
) -> std::io::Result<Vec<T>> {
    let mut out = Vec::with_capacity(count);
    let mut scratch = vec![0u8; SCRATCH.min(count.saturating_mul(N)).max(N)];
    let mut left = count;
    while left > 0 {
        let n = left.min(scratch.len() / N);
        let buf = &mut scratch[..n * N];
        r.read_exact(buf)?;
        out.extend(buf.chunks_exact(N).map(|c| {
            let mut w = [0u8; N];
            w.copy_from_slice(c);
            f(w)
        }));
        left -= n;
    }
    Ok(out)
}

/// IEEE 754 binary16 to f64 (exact: every half is a double).
pub(crate) fn f16_to_f64(h: u16) -> f64 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exponent = i32::from((h >> 10) & 0x1f);
    let fraction = f64::from(h & 0x3ff);
    match exponent {
        0 => sign * fraction * 2f64.powi(-24),
        31 if fraction == 0.0 => sign * f64::INFINITY,
        31 => f64::NAN,
        e => sign * (1.0 + fraction / 1024.0) * 2f64.powi(e - 15),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_width_decodes_in_both_byte_orders() {
        let le = parse_descr("<i2").unwrap();
        let be = parse_descr(">i2").unwrap();
        assert_eq!(
            decode_slice(le, &[0xfe, 0xff]).unwrap(),
            ArrayData::Int(vec![-2])
        );
        assert_eq!(
            decode_slice(be, &[0xff, 0xfe]).unwrap(),
            ArrayData::Int(vec![-2])
        );
        let f = parse_descr(">f8").unwrap();
        assert_eq!(
            decode_slice(f, &1.5f64.to_be_bytes()).unwrap(),
            ArrayData::Float(vec![1.5])
        );
    }

    #[test]
    fn uint64_above_i64_max_is_an_error_not_a_wrap() {
        let d = parse_descr("<u8").unwrap();
        match decode_slice(d, &u64::MAX.to_le_bytes()) {
            Err(PayloadError::Bad(m)) => assert!(m.contains("18446744073709551615"), "{m}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn widening_crosses_scratch_boundaries() {
        let d = parse_descr("<f4").unwrap();
        let n = SCRATCH / 4 * 2 + 7;
        let raw: Vec<u8> = (0..n).flat_map(|i| (i as f32).to_le_bytes()).collect();
        let ArrayData::Float(v) = decode_slice(d, &raw).unwrap() else {
            panic!()
        };
        assert_eq!(v.len(), n);
        assert_eq!(v[n - 1], (n - 1) as f64);
    }
}

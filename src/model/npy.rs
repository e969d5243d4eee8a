//! `.npy` arrays and `.npz` archives: reading any numeric, boolean or
//! fixed-width string array into an [`Array`] / [`ArrayMap`], and writing
//! float, integer and string arrays that `numpy.load` reads back.
//!
//! Parsed by hand rather than with an npy crate: errors must name the file and member, and no allocation may exceed the real data length.

use std::io::{Cursor, Read, Seek, Write};
use std::path::Path;

use zip::result::ZipError;
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, DateTime, ZipArchive, ZipWriter};

use super::arrays::{shape_str, Array, ArrayData, ArrayMap, Entry};
use super::dtype::{
    parse_descr, read_f32_payload, read_payload, DescrError, Dtype, Kind, PayloadError,
};
use super::limits::{Budget, Limits};
use crate::error::{Error, Result};

/// The six bytes every `.npy` file starts with.
const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// Deflate cannot expand data by more than about 1032:1, so a larger
/// declared size is a lie.
const MAX_DEFLATE_RATIO: u64 = 1032;

/// Longest header dict accepted (numpy's own reader stops at 10,000 bytes).
const MAX_HEADER: usize = 1 << 20;

/// Headers are padded so the data starts on this boundary (as numpy does).
const HEADER_ALIGN: usize = 64;

// ---------------------------------------------------------------- reading

/// Read every entry of an `.npz` archive; object arrays are skipped.
/// Memory is bounded by [`Limits::from_env`].
pub fn read_npz(path: &Path) -> Result<ArrayMap> {
    read_npz_with(path, Limits::from_env()?)
}

/// [`read_npz`] under explicit limits.
pub fn read_npz_with(path: &Path, limits: Limits) -> Result<ArrayMap> {
    read_npz_file(path, limits, &[])
}

/// [`read_npz`] for a model file: the float32 members named in `keep_f32`
/// (the large bases) stay float32 as stored instead of being widened, and
/// are taken out with [`ArrayMap::take_floats`].
pub fn read_npz_model(path: &Path, keep_f32: &[&str]) -> Result<ArrayMap> {
    read_npz_file(path, Limits::from_env()?, keep_f32)
}

/// Read an `.npz` from the file: on Unix its members are read by offset
/// straight into their final buffers (a stored member is copied once,
/// from the page cache; the whole file is never held), elsewhere the file
/// is read whole first.
fn read_npz_file(path: &Path, limits: Limits, keep_f32: &[&str]) -> Result<ArrayMap> {
    #[cfg(unix)]
    {
        let (file, len) = crate::io::open_input(path, limits.file)?;
        let archive = ZipArchive::new(&file).map_err(|e| {
            zip_error(
                path,
                "cannot read the zip directory (is the file truncated?)",
                e,
            )
        })?;
        parse_npz_keeping(path, Source::File(&file, len), archive, limits, keep_f32)
    }
    #[cfg(not(unix))]
    {
        let bytes = crate::io::read_input(path, limits.file)?;
        parse_bytes_keeping(path, &bytes, limits, keep_f32)
    }
}

/// Read one `.npy` file.
pub fn read_npy(path: &Path) -> Result<Array> {
    let limits = Limits::from_env()?;
    let bytes = crate::io::read_input(path, limits.file)?;
    parse_npy_with(path, &bytes, limits)
}

/// Parse the bytes of one `.npy` file; `path` names it in errors.
/// Object (pickled) arrays are refused: bodyport never unpickles them.
pub fn parse_npy(path: &Path, bytes: &[u8]) -> Result<Array> {
    parse_npy_with(path, bytes, Limits::default())
}

/// [`parse_npy`] under explicit limits.
pub fn parse_npy_with(path: &Path, bytes: &[u8], limits: Limits) -> Result<Array> {
    let ctx = Ctx {
        path,
        format: "npy",
        member: None,
    };
    let mut r = bytes;
    let h = read_header(&ctx, &mut r, bytes.len() as u64)?;
    if h.dtype.kind == Kind::Object {
        return Err(ctx.unsupported(
            "the array has dtype 'O' (pickled Python objects), which bodyport never unpickles"
                .into(),
        ));
    }
    Budget::new(path, limits).take("the array", h.decoded_bytes())?;
    read_body(&ctx, &mut r, &h)
}

/// Parse the bytes of an `.npz` archive; `path` names it in errors.
/// Keys are member names without `.npy`; object arrays (dtype `O`, e.g.
/// SMPL-X `joint2num`) are left out of the map.
pub fn parse_npz(path: &Path, bytes: &[u8]) -> Result<ArrayMap> {
    parse_npz_with(path, bytes, Limits::default())
}

/// [`parse_npz`] under explicit limits. Every member's header is read and
/// its decoded size charged to one budget before any payload is
/// decompressed; the payloads are then inflated in parallel, each straight
/// into its final buffer.
pub fn parse_npz_with(path: &Path, bytes: &[u8], limits: Limits) -> Result<ArrayMap> {
    parse_bytes_keeping(path, bytes, limits, &[])
}

/// [`parse_npz_with`] of an archive in memory, keeping the float32 members
/// named in `keep_f32` as stored.
fn parse_bytes_keeping(
    path: &Path,
    bytes: &[u8],
    limits: Limits,
    keep_f32: &[&str],
) -> Result<ArrayMap> {
    let archive = ZipArchive::new(Cursor::new(bytes)).map_err(|e| {
        zip_error(
            path,
            "cannot read the zip directory (is the file truncated?)",
            e,
        )
    })?;
    parse_npz_keeping(path, Source::Bytes(bytes), archive, limits, keep_f32)
}

/// Where an archive's bytes come from: memory, or the file itself, read by
/// offset (so parallel readers need no shared position).
#[derive(Clone, Copy)]
enum Source<'a> {
    Bytes(&'a [u8]),
    #[cfg(unix)]
    File(&'a std::fs::File, u64),
}

impl Source<'_> {
    /// Bytes in the archive.
    fn len(&self) -> u64 {
        match self {
            Source::Bytes(b) => b.len() as u64,
            #[cfg(unix)]
            Source::File(_, len) => *len,
        }
    }

    /// Fill `buf` from `offset`; an `UnexpectedEof` error past the end.
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> std::io::Result<()> {
        let eof = || std::io::Error::from(std::io::ErrorKind::UnexpectedEof);
        match self {
            Source::Bytes(b) => {
                let at = usize::try_from(offset).map_err(|_| eof())?;
                let end = at.checked_add(buf.len()).ok_or_else(eof)?;
                buf.copy_from_slice(b.get(at..end).ok_or_else(eof)?);
                Ok(())
            }
            #[cfg(unix)]
            Source::File(f, len) => {
                if offset.saturating_add(buf.len() as u64) > *len {
                    return Err(eof());
                }
                std::os::unix::fs::FileExt::read_exact_at(*f, buf, offset)
            }
        }
    }
}

/// A stored member's bytes `pos..end` of a [`Source`], with their CRC-32.
struct StoredReader<'a> {
    src: Source<'a>,
    pos: u64,
    end: u64,
    crc: libdeflater::Crc,
}

impl Read for StoredReader<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = (buf.len() as u64).min(self.end.saturating_sub(self.pos)) as usize;
        if n == 0 {
            return Ok(0);
        }
        self.src.read_at(self.pos, &mut buf[..n])?;
        self.crc.update(&buf[..n]);
        self.pos += n as u64;
        Ok(n)
    }
}

/// Bytes per part of a large stored payload read by [`read_split`].
const PART: usize = 4 << 20;

/// A stored float payload in native byte order (float64, or float32 kept
/// as stored) of more than one [`PART`]: read into its final buffer in
/// parts, in parallel (the copies from the page cache and the first
/// touches of the new pages shared between threads), then checksummed.
/// `None` for any other payload (read by [`read_member`]).
fn read_split(r: &mut StoredReader, h: &Parsed, keep_f32: bool) -> Option<std::io::Result<Member>> {
    let native = h.dtype.big_endian == cfg!(target_endian = "big");
    let f64s = h.dtype.size == 8;
    let f32s = h.dtype.size == 4 && keep_f32;
    if h.dtype.kind != Kind::Float || !native || !(f64s || f32s) || h.count * h.dtype.size <= PART {
        return None;
    }
    fn read<T: bytemuck::Pod + Send>(
        r: &mut StoredReader,
        count: usize,
    ) -> std::io::Result<Vec<T>> {
        use rayon::prelude::*;
        let mut v = crate::io::fresh_vec::<T>(count);
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut v);
        if r.pos.saturating_add(bytes.len() as u64) > r.end {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        let (src, at) = (r.src, r.pos);
        bytes
            .par_chunks_mut(PART)
            .enumerate()
            .try_for_each(|(i, part)| src.read_at(at + (i * PART) as u64, part))?;
        r.crc.update(bytes);
        r.pos += bytes.len() as u64;
        Ok(v)
    }
    Some((|| {
        if f64s {
            let v = read::<f64>(r, h.count)?;
            let v = if h.fortran_order {
                fortran_to_c(&h.shape, v)
            } else {
                v
            };
            Ok(Member::Array(Array {
                shape: h.shape.clone(),
                data: ArrayData::Float(v),
            }))
        } else {
            let v = read::<f32>(r, h.count)?;
            let v = if h.fortran_order {
                fortran_to_c(&h.shape, v)
            } else {
                v
            };
            Ok(Member::F32(h.shape.clone(), v))
        }
    })())
}

/// The error of the zip crate while doing `what`.
fn zip_error(path: &Path, what: &str, e: ZipError) -> Error {
    match e {
        ZipError::UnsupportedArchive(m) => Error::Unsupported {
            path: path.to_path_buf(),
            detail: format!("{what}: {m}"),
        },
        other => corrupt(path, "npz", format!("{what}: {other}")),
    }
}

/// One decoded npz member.
enum Member {
    Array(Array),
    F32(Vec<usize>, Vec<f32>),
}

/// The payload of one member; float32 stays float32 when `keep_f32`.
fn read_member<R: Read>(ctx: &Ctx, r: &mut R, h: &Parsed, keep_f32: bool) -> Result<Member> {
    if keep_f32 && h.dtype.kind == Kind::Float && h.dtype.size == 4 {
        let v = read_f32_payload(r, h.dtype.big_endian, h.count)
            .map_err(|e| body_error(ctx, h, PayloadError::Io(e)))?;
        let v = if h.fortran_order {
            fortran_to_c(&h.shape, v)
        } else {
            v
        };
        return Ok(Member::F32(h.shape.clone(), v));
    }
    Ok(Member::Array(read_body(ctx, r, h)?))
}

/// Inflate a deflated npz member whole with libdeflate (the archive
/// declares its size, so the output buffer is allocated once) and check the
/// CRC-32 and size the archive declares. Float payloads in native byte
/// order (float32 kept as stored, float64) are inflated into their final
/// typed buffer and the npy header is moved off the front in place; other
/// members go through [`read_member`] from the inflated bytes.
fn inflate_member(
    ctx: &Ctx,
    raw: &[u8],
    (crc, size): (u32, u64),
    h: &Parsed,
    keep_f32: bool,
) -> Result<Member> {
    let size = usize::try_from(size).map_err(|_| {
        ctx.corrupt(format!(
            "declares {size} bytes, more than memory can address"
        ))
    })?;
    let start = usize::try_from(h.data_start).unwrap_or(usize::MAX);
    let native = h.dtype.big_endian == cfg!(target_endian = "big");
    let fast32 = keep_f32 && h.dtype.kind == Kind::Float && h.dtype.size == 4 && native;
    let fast64 = h.dtype.kind == Kind::Float && h.dtype.size == 8 && native;
    let payload = h.count.saturating_mul(h.dtype.size);
    if (fast32 || fast64) && start.checked_add(payload) == Some(size) {
        // The whole member inflated into one buffer of its element type,
        // then the header dropped and the order made C.
        fn typed<T: bytemuck::Pod>(
            ctx: &Ctx,
            raw: &[u8],
            crc: u32,
            (size, start): (usize, usize),
            h: &Parsed,
        ) -> Result<Vec<T>> {
            let mut v = crate::io::fresh_vec::<T>(size.div_ceil(std::mem::size_of::<T>()));
            inflate_into(ctx, raw, crc, &mut bytemuck::cast_slice_mut(&mut v)[..size])?;
            let v = drop_header(v, start, h.count);
            Ok(if h.fortran_order {
                fortran_to_c(&h.shape, v)
            } else {
                v
            })
        }
        if fast32 {
            let v = typed::<f32>(ctx, raw, crc, (size, start), h)?;
            return Ok(Member::F32(h.shape.clone(), v));
        }
        return Ok(Member::Array(Array {
            shape: h.shape.clone(),
            data: ArrayData::Float(typed::<f64>(ctx, raw, crc, (size, start), h)?),
        }));
    }
    let mut bytes = crate::io::fresh_vec::<u8>(size);
    inflate_into(ctx, raw, crc, &mut bytes)?;
    let mut body = bytes.get(start..).unwrap_or_default();
    read_member(ctx, &mut body, h, keep_f32)
}

/// Inflate the raw deflate stream `raw` into `out`, which must be filled
/// exactly (the declared size), with the CRC-32 `crc`.
fn inflate_into(ctx: &Ctx, raw: &[u8], crc: u32, out: &mut [u8]) -> Result<()> {
    let size = out.len();
    let made = match libdeflater::Decompressor::new().deflate_decompress(raw, out) {
        Ok(n) => n,
        Err(libdeflater::DecompressionError::InsufficientSpace) => {
            return Err(ctx.corrupt(format!(
                "the member holds more bytes than the {size} it declares"
            )))
        }
        Err(libdeflater::DecompressionError::BadData) => {
            return Err(ctx
                .corrupt("cannot extract: invalid deflate data (a damaged or cut stream)".into()))
        }
    };
    let got = libdeflater::crc32(&out[..made]);
    if made != size || got != crc {
        return Err(ctx.corrupt(format!(
            "cannot extract: {made} bytes with CRC-32 {got:08x}, the archive declares {size} with {crc:08x}"
        )));
    }
    Ok(())
}

/// `v`'s bytes hold an npy header of `start` bytes and then `count`
/// elements: move the elements to the front (in place) and keep only them.
fn drop_header<T: bytemuck::Pod>(mut v: Vec<T>, start: usize, count: usize) -> Vec<T> {
    let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut v);
    let n = count * std::mem::size_of::<T>();
    bytes.copy_within(start..start + n, 0);
    v.truncate(count);
    v
}

/// Where a member's data lies in the archive and what it declares.
struct Placed {
    deflated: bool,
    data_start: u64,
    compressed: u64,
    crc: u32,
    size: u64,
}

/// [`parse_npz_with`] of the archive `archive` over `src`, keeping the
/// float32 members named in `keep_f32` as stored.
fn parse_npz_keeping<R: Read + Seek>(
    path: &Path,
    src: Source,
    mut archive: ZipArchive<R>,
    limits: Limits,
    keep_f32: &[&str],
) -> Result<ArrayMap> {
    let zip_err = |what: &str, e: ZipError| zip_error(path, what, e);
    refuse_duplicate_names(path, src, &archive)?;
    let mut budget = Budget::new(path, limits);
    // Phase 1: names, size bounds and headers (only the first bytes of each
    // member are inflated).
    let mut members: Vec<(Placed, String, Parsed)> = Vec::new();
    for index in 0..archive.len() {
        let mut file = archive
            .by_index(index)
            .map_err(|e| zip_err(&format!("zip member #{index}"), e))?;
        let name = file.name().to_string();
        let Some(key) = name.strip_suffix(".npy") else {
            return Err(corrupt(
                path,
                "npz",
                format!(
                    "member '{}' is not an array: npz members are named '<key>.npy'",
                    quote_short(&name)
                ),
            ));
        };
        let ctx = Ctx {
            path,
            format: "npz",
            member: Some(key),
        };
        let declared = file.size();
        let compressed = file.compressed_size();
        let bound = match file.compression() {
            CompressionMethod::Stored => compressed,
            _ => compressed.saturating_mul(MAX_DEFLATE_RATIO),
        };
        if declared > bound {
            return Err(ctx.corrupt(format!(
                "declares {declared} uncompressed bytes from {compressed} stored bytes"
            )));
        }
        let h = read_header(&ctx, &mut file, declared)?;
        if h.dtype.kind == Kind::Object {
            continue;
        }
        budget.take(&format!("member '{}'", quote_short(key)), h.decoded_bytes())?;
        let deflated = match file.compression() {
            CompressionMethod::Stored => false,
            CompressionMethod::Deflated => true,
            other => {
                return Err(ctx.unsupported(format!(
                    "compression method {other} (npz members are stored or deflated)"
                )))
            }
        };
        let placed = Placed {
            deflated,
            data_start: file.data_start(),
            compressed,
            crc: file.crc32(),
            size: declared,
        };
        members.push((placed, key.to_string(), h));
    }
    // Phase 2: payloads, in parallel across members, each read by offset
    // straight into its final buffer. Largest first, each thread taking the
    // next member when it is free (a split of the list could leave the
    // largest, the corrective basis, to inflate alone at the end); each
    // result goes to its member's slot, so the order of work changes nothing.
    let mut order: Vec<usize> = (0..members.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(members[i].2.decoded_bytes()));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let slots: Vec<std::sync::Mutex<Option<Result<Member>>>> = members
        .iter()
        .map(|_| std::sync::Mutex::new(None))
        .collect();
    let read_one = |(at, key, h): &(Placed, String, Parsed)| -> Result<Member> {
        let ctx = Ctx {
            path,
            format: "npz",
            member: Some(key),
        };
        let keep = keep_f32.contains(&key.as_str());
        if at.deflated {
            let start = at.data_start;
            if start.saturating_add(at.compressed) > src.len() {
                return Err(ctx.corrupt("the compressed data ends early".into()));
            }
            let mut raw = crate::io::fresh_vec::<u8>(at.compressed as usize);
            src.read_at(start, &mut raw)
                .map_err(|e| ctx.corrupt(format!("cannot extract: {e}")))?;
            return inflate_member(&ctx, &raw, (at.crc, at.size), h, keep);
        }
        let mut r = StoredReader {
            src,
            pos: at.data_start,
            end: at.data_start.saturating_add(at.size),
            crc: libdeflater::Crc::new(),
        };
        if r.end > src.len() {
            return Err(ctx.corrupt("truncated: the data ends early".into()));
        }
        std::io::copy(&mut (&mut r).take(h.data_start), &mut std::io::sink())
            .map_err(|e| ctx.corrupt(format!("cannot extract: {e}")))?;
        let member = match read_split(&mut r, h, keep) {
            Some(read) => read.map_err(|e| body_error(&ctx, h, PayloadError::Io(e)))?,
            None => read_member(&ctx, &mut r, h, keep)?,
        };
        let (made, got) = (r.pos - at.data_start, r.crc.sum());
        if made != at.size || got != at.crc {
            return Err(ctx.corrupt(format!(
                    "cannot extract: {made} bytes with CRC-32 {got:08x}, the archive declares {} with {:08x}",
                    at.size, at.crc
                )));
        }
        Ok(member)
    };
    rayon::scope(|scope| {
        for _ in 0..rayon::current_num_threads().min(members.len()) {
            scope.spawn(|_| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(&m) = order.get(i) else { break };
                let got = read_one(&members[m]);
                *slots[m].lock().expect("a reader does not panic") = Some(got);
            });
        }
    });
    let arrays = slots.into_iter().map(|s| {
        s.into_inner()
            .expect("a reader does not panic")
            .expect("every member is read")
    });
    let mut map = ArrayMap::new(path);
    for ((_, key, _), array) in members.into_iter().zip(arrays) {
        match array? {
            Member::Array(a) => {
                map.entries.insert(key, Entry::Dense(a));
            }
            Member::F32(shape, v) => map.insert_f32(key, shape, v),
        }
    }
    Ok(map)
}

/// The zip crate keeps only the last of several members with one name;
/// walk the central directory and refuse the archive instead of silently
/// reading one of them.
fn refuse_duplicate_names<R: Read + Seek>(
    path: &Path,
    src: Source,
    archive: &ZipArchive<R>,
) -> Result<()> {
    // The central directory runs from its start to the end of the archive.
    let start = archive.central_directory_start();
    let mut bytes = vec![0u8; src.len().saturating_sub(start) as usize];
    if src.read_at(start, &mut bytes).is_err() {
        return Err(corrupt(
            path,
            "npz",
            "the central directory is inconsistent".into(),
        ));
    }
    let mut at = 0usize;
    let mut seen = std::collections::HashSet::new();
    let mut records = 0usize;
    while let Some(rec) = bytes.get(at..at.saturating_add(46)) {
        if rec[..4] != [0x50, 0x4b, 0x01, 0x02] {
            break;
        }
        let len = |o: usize| usize::from(u16::from_le_bytes([rec[o], rec[o + 1]]));
        let (name_len, extra, comment) = (len(28), len(30), len(32));
        let name = bytes
            .get(at + 46..at + 46 + name_len)
            .map(String::from_utf8_lossy)
            .unwrap_or_default()
            .into_owned();
        if !seen.insert(name.clone()) {
            return Err(corrupt(
                path,
                "npz",
                format!(
                    "member '{}' appears more than once (which one to use is ambiguous)",
                    quote_short(&name)
                ),
            ));
        }
        records += 1;
        at += 46 + name_len + extra + comment;
    }
    if records != 0 && records < archive.len() {
        return Err(corrupt(
            path,
            "npz",
            "the central directory is inconsistent".into(),
        ));
    }
    Ok(())
}

/// At most 80 characters of a name an error quotes.
pub(crate) fn quote_short(s: &str) -> String {
    if s.chars().count() > 80 {
        format!("{}...", s.chars().take(80).collect::<String>())
    } else {
        s.to_string()
    }
}

/// Which file (and npz member) an error is about.
struct Ctx<'a> {
    path: &'a Path,
    format: &'static str,
    member: Option<&'a str>,
}

impl Ctx<'_> {
    fn prefixed(&self, detail: String) -> String {
        match self.member {
            Some(m) => format!("member '{}': {detail}", quote_short(m)),
            None => detail,
        }
    }

    fn corrupt(&self, detail: String) -> Error {
        corrupt(self.path, self.format, self.prefixed(detail))
    }

    fn unsupported(&self, detail: String) -> Error {
        Error::Unsupported {
            path: self.path.to_path_buf(),
            detail: self.prefixed(detail),
        }
    }
}

fn corrupt(path: &Path, format: &'static str, detail: String) -> Error {
    Error::Corrupt {
        path: path.to_path_buf(),
        format,
        detail,
    }
}

/// A checked `.npy` header: what the payload holds and where it starts.
#[derive(Debug)]
struct Parsed {
    dtype: Dtype,
    shape: Vec<usize>,
    fortran_order: bool,
    count: usize,
    /// Bytes before the payload.
    data_start: u64,
}

impl Parsed {
    fn decoded_bytes(&self) -> u64 {
        self.dtype.decoded_bytes(self.count as u64)
    }
}

/// Read exactly `buf.len()` bytes or explain the truncation.
fn fill<R: Read>(ctx: &Ctx, r: &mut R, buf: &mut [u8], what: &str, total: u64) -> Result<()> {
    r.read_exact(buf).map_err(|e| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            ctx.corrupt(format!("truncated: {what}, the file has {total} bytes"))
        } else {
            ctx.corrupt(format!("cannot extract: {e}"))
        }
    })
}

/// Read and check the magic, version and header dict of a payload of
/// `total` bytes; the reader is left at the first data byte.
fn read_header<R: Read>(ctx: &Ctx, r: &mut R, total: u64) -> Result<Parsed> {
    let have = |n: usize| total >= n as u64;
    let mut prefix = [0u8; 12];
    if !have(MAGIC.len()) {
        let mut head = vec![0u8; total as usize];
        fill(ctx, r, &mut head, "the npy magic", total)?;
        if MAGIC.starts_with(&head) {
            return Err(ctx.corrupt(truncated("the npy magic", MAGIC.len(), head.len())));
        }
        return Err(ctx.corrupt("does not start with the npy magic '\\x93NUMPY'".into()));
    }
    fill(ctx, r, &mut prefix[..6], "the npy magic", total)?;
    if prefix[..6] != MAGIC[..] {
        return Err(ctx.corrupt("does not start with the npy magic '\\x93NUMPY'".into()));
    }
    if !have(8) {
        return Err(ctx.corrupt(truncated("the format version", 8, total as usize)));
    }
    fill(ctx, r, &mut prefix[6..8], "the format version", total)?;
    let (major, minor) = (prefix[6], prefix[7]);
    let len_size = match (major, minor) {
        (1, 0) => 2,
        (2, 0) | (3, 0) => 4,
        _ => {
            return Err(ctx.unsupported(format!(
                "npy format version {major}.{minor} (known: 1.0, 2.0, 3.0)"
            )))
        }
    };
    let start = 8 + len_size;
    if !have(start) {
        return Err(ctx.corrupt(truncated("the header length", start, total as usize)));
    }
    fill(ctx, r, &mut prefix[8..start], "the header length", total)?;
    let header_len = match prefix[8..start] {
        [a, b] => u16::from_le_bytes([a, b]) as usize,
        [a, b, c, d] => u32::from_le_bytes([a, b, c, d]) as usize,
        _ => unreachable!("two or four bytes"),
    };
    if header_len > MAX_HEADER {
        return Err(ctx.corrupt(format!(
            "header of {header_len} bytes (at most {MAX_HEADER} are accepted)"
        )));
    }
    let data_start = start.saturating_add(header_len);
    if !have(data_start) {
        return Err(ctx.corrupt(truncated(
            &format!("the {header_len}-byte header"),
            data_start,
            total as usize,
        )));
    }
    // Bounded by `total`, which the caller has checked against the limits.
    let mut raw = vec![0u8; header_len];
    fill(ctx, r, &mut raw, "the header", total)?;
    // Versions 1 and 2 are Latin-1, version 3 is UTF-8.
    let text: String = if major == 3 {
        std::str::from_utf8(&raw)
            .map_err(|e| ctx.corrupt(format!("header is not UTF-8: {e}")))?
            .to_string()
    } else {
        raw.iter().map(|&b| b as char).collect()
    };
    let header = parse_header(&text).map_err(|(at, what)| {
        ctx.corrupt(format!(
            "header at byte {}: {what} (header: {})",
            start + at,
            snippet(&text)
        ))
    })?;
    let dtype = parse_descr(&header.descr).map_err(|e| match e {
        DescrError::Unsupported(m) => ctx.unsupported(m),
        DescrError::Bad(m) => ctx.corrupt(m),
    })?;
    let parsed = |count| Parsed {
        dtype,
        shape: header.shape.clone(),
        fortran_order: header.fortran_order,
        count,
        data_start: data_start as u64,
    };
    if dtype.kind == Kind::Object {
        return Ok(parsed(0));
    }
    let data_len = total - data_start as u64;
    let count = element_count(&header.shape).ok_or_else(|| {
        ctx.corrupt(format!(
            "shape {} has more elements than memory can address",
            shape_str(&header.shape)
        ))
    })?;
    let expected = count.checked_mul(dtype.size).ok_or_else(|| {
        ctx.corrupt(format!(
            "shape {} of {}-byte elements overflows the address space",
            shape_str(&header.shape),
            dtype.size
        ))
    })?;
    if expected as u64 != data_len {
        return Err(ctx.corrupt(format!(
            "shape {} of {}-byte elements needs {expected} data bytes, the file has {data_len}",
            shape_str(&header.shape),
            dtype.size,
        )));
    }
    Ok(parsed(count))
}

/// Read the payload described by `h` into its final buffer.
fn read_body<R: Read>(ctx: &Ctx, r: &mut R, h: &Parsed) -> Result<Array> {
    let data = read_payload(r, h.dtype, h.count).map_err(|e| body_error(ctx, h, e))?;
    let data = if h.fortran_order {
        match data {
            ArrayData::Float(v) => ArrayData::Float(fortran_to_c(&h.shape, v)),
            ArrayData::Int(v) => ArrayData::Int(fortran_to_c(&h.shape, v)),
            ArrayData::Text(v) => ArrayData::Text(fortran_to_c(&h.shape, v)),
        }
    } else {
        data
    };
    Ok(Array {
        shape: h.shape.clone(),
        data,
    })
}
/// The error for a payload that cannot be read.
fn body_error(ctx: &Ctx, h: &Parsed, e: PayloadError) -> Error {
    match e {
        PayloadError::Io(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
            ctx.corrupt("truncated: the data ends early".into())
        }
        PayloadError::Io(e) => ctx.corrupt(format!("cannot extract: {e}")),
        PayloadError::Bad(m) if h.dtype.kind == Kind::Uint => ctx.unsupported(m),
        PayloadError::Bad(m) => ctx.corrupt(m),
    }
}

fn truncated(what: &str, needed: usize, have: usize) -> String {
    format!("truncated: {what} needs {needed} bytes, the file has {have}")
}

/// The header, shortened for messages.
fn snippet(text: &str) -> String {
    let t = text.trim_end();
    if t.chars().count() > 120 {
        format!("{:?}...", t.chars().take(120).collect::<String>())
    } else {
        format!("{t:?}")
    }
}

/// Product of the dimensions, `None` on overflow (a zero dimension wins).
fn element_count(shape: &[usize]) -> Option<usize> {
    if shape.contains(&0) {
        return Some(0);
    }
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

/// The header dict, before the descr is interpreted.
struct Header {
    descr: String,
    fortran_order: bool,
    shape: Vec<usize>,
}

/// Error of the dict parser: byte offset inside the header and message.
type HeaderError = (usize, String);

/// Parse `{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }`
/// strictly: exactly these three keys, each once, nothing but padding after.
fn parse_header(text: &str) -> std::result::Result<Header, HeaderError> {
    let mut p = Lexer {
        s: text.as_bytes(),
        at: 0,
    };
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    p.expect(b'{')?;
    loop {
        p.skip_ws();
        if p.eat(b'}') {
            break;
        }
        let key_at = p.at;
        let key = p.string()?;
        p.skip_ws();
        p.expect(b':')?;
        p.skip_ws();
        let duplicate = match key.as_str() {
            "descr" => {
                if p.peek() == Some(b'[') {
                    return Err((
                        p.at,
                        "structured dtypes (a list descr) are not supported".into(),
                    ));
                }
                descr.replace(p.string()?).is_some()
            }
            "fortran_order" => fortran.replace(p.boolean()?).is_some(),
            "shape" => shape.replace(p.shape()?).is_some(),
            other => {
                return Err((
                    key_at,
                    format!("unexpected key '{other}' (expected descr, fortran_order, shape)"),
                ))
            }
        };
        if duplicate {
            return Err((key_at, format!("key '{key}' appears twice")));
        }
        p.skip_ws();
        if p.eat(b',') {
            continue;
        }
        p.expect(b'}')?;
        break;
    }
    p.skip_ws();
    if p.at != p.s.len() {
        return Err((p.at, "unexpected text after the closing '}'".into()));
    }
    match (descr, fortran, shape) {
        (Some(descr), Some(fortran_order), Some(shape)) => Ok(Header {
            descr,
            fortran_order,
            shape,
        }),
        (d, f, _) => {
            let missing = if d.is_none() {
                "descr"
            } else if f.is_none() {
                "fortran_order"
            } else {
                "shape"
            };
            Err((p.at, format!("missing key '{missing}'")))
        }
    }
}

/// A cursor over the header text.
struct Lexer<'a> {
    s: &'a [u8],
    at: usize,
}

impl Lexer<'_> {
    fn peek(&self) -> Option<u8> {
        self.s.get(self.at).copied()
    }

    fn skip_ws(&mut self) {
        while matches!(self.peek(), Some(b' ' | b'\t' | b'\n' | b'\r')) {
            self.at += 1;
        }
    }

    fn eat(&mut self, c: u8) -> bool {
        if self.peek() == Some(c) {
            self.at += 1;
            true
        } else {
            false
        }
    }

    fn expect(&mut self, c: u8) -> std::result::Result<(), HeaderError> {
        if self.eat(c) {
            Ok(())
        } else {
            Err((
                self.at,
                format!("expected '{}', found {}", c as char, self.found()),
            ))
        }
    }

    fn found(&self) -> String {
        match self.peek() {
            Some(c) => format!("'{}'", c as char),
            None => "the end of the header".into(),
        }
    }

    /// A quoted string without escapes (`'...'` or `"..."`).
    fn string(&mut self) -> std::result::Result<String, HeaderError> {
        let quote = match self.peek() {
            Some(q @ (b'\'' | b'"')) => q,
            _ => {
                return Err((
                    self.at,
                    format!("expected a quoted string, found {}", self.found()),
                ))
            }
        };
        let begin = self.at + 1;
        let len = self.s[begin..]
            .iter()
            .position(|&c| c == quote)
            .ok_or((self.at, "unterminated string".to_string()))?;
        let body = &self.s[begin..begin + len];
        if body.contains(&b'\\') {
            return Err((begin, "escapes in header strings are not supported".into()));
        }
        self.at = begin + len + 1;
        // `s` came from a &str and quotes are ASCII, so the slice is UTF-8.
        Ok(String::from_utf8_lossy(body).into_owned())
    }

    fn boolean(&mut self) -> std::result::Result<bool, HeaderError> {
        for (word, value) in [("True", true), ("False", false)] {
            if self.s[self.at..].starts_with(word.as_bytes()) {
                self.at += word.len();
                return Ok(value);
            }
        }
        Err((
            self.at,
            format!("expected True or False, found {}", self.found()),
        ))
    }

    /// `()`, `(3,)` or `(3, 4)`; Python 2 long suffixes (`3L`) are accepted.
    fn shape(&mut self) -> std::result::Result<Vec<usize>, HeaderError> {
        let open = self.at;
        self.expect(b'(')?;
        let mut dims = Vec::new();
        let mut trailing_comma = false;
        loop {
            self.skip_ws();
            if self.eat(b')') {
                break;
            }
            dims.push(self.dimension()?);
            self.skip_ws();
            trailing_comma = self.eat(b',');
            if !trailing_comma {
                self.skip_ws();
                self.expect(b')')?;
                break;
            }
        }
        if dims.len() == 1 && !trailing_comma {
            return Err((
                open,
                "a one-element shape needs a trailing comma: (n,)".into(),
            ));
        }
        Ok(dims)
    }

    fn dimension(&mut self) -> std::result::Result<usize, HeaderError> {
        let begin = self.at;
        while matches!(self.peek(), Some(b'0'..=b'9')) {
            self.at += 1;
        }
        if self.at == begin {
            return Err((
                begin,
                format!("expected a dimension, found {}", self.found()),
            ));
        }
        let digits = std::str::from_utf8(&self.s[begin..self.at]).unwrap_or("");
        let value = digits
            .parse::<usize>()
            .map_err(|_| (begin, format!("dimension {digits} is too large")))?;
        self.eat(b'L');
        Ok(value)
    }
}

/// Reorder elements stored in Fortran (column-major) order into C order.
fn fortran_to_c<T: Clone>(shape: &[usize], data: Vec<T>) -> Vec<T> {
    if shape.len() < 2 || data.is_empty() {
        return data;
    }
    let mut strides = Vec::with_capacity(shape.len());
    let mut stride = 1;
    for &d in shape {
        strides.push(stride);
        stride *= d;
    }
    let mut index = vec![0usize; shape.len()];
    let mut offset = 0;
    let mut out = Vec::with_capacity(data.len());
    for _ in 0..data.len() {
        out.push(data[offset].clone());
        // Advance the C-order index: last axis fastest.
        for k in (0..shape.len()).rev() {
            index[k] += 1;
            offset += strides[k];
            if index[k] < shape[k] {
                break;
            }
            offset -= strides[k] * shape[k];
            index[k] = 0;
        }
    }
    out
}

// ---------------------------------------------------------------- writing

/// Borrowed element data to encode as one `.npy` array (C order).
#[derive(Debug, Clone, Copy)]
pub enum NpyData<'a> {
    /// Written as `<f8`.
    F64(&'a [f64]),
    /// Written as `<f4`.
    F32(&'a [f32]),
    /// Written as `<i8`.
    I64(&'a [i64]),
    /// Written as `<i4`.
    I32(&'a [i32]),
    /// Written as `<U{longest}` (at least `<U1`, as numpy does).
    Str(&'a [String]),
}

impl NpyData<'_> {
    fn len(&self) -> usize {
        match self {
            NpyData::F64(v) => v.len(),
            NpyData::F32(v) => v.len(),
            NpyData::I64(v) => v.len(),
            NpyData::I32(v) => v.len(),
            NpyData::Str(v) => v.len(),
        }
    }
}

/// The bytes of a version 1.0 `.npy` file (version 2.0 if the header
/// needs it) holding `data` with `shape`; the shape must match the length.
pub fn encode_npy(shape: &[usize], data: NpyData<'_>) -> Result<Vec<u8>> {
    let count = element_count(shape)
        .ok_or_else(|| Error::Usage(format!("npy shape {} overflows", shape_str(shape))))?;
    if count != data.len() {
        return Err(Error::Usage(format!(
            "npy shape {} needs {count} values, {} were given",
            shape_str(shape),
            data.len()
        )));
    }
    let width = match data {
        NpyData::Str(v) => v
            .iter()
            .map(|s| s.chars().count())
            .max()
            .unwrap_or(0)
            .max(1),
        _ => 0,
    };
    let descr = match data {
        NpyData::F64(_) => "<f8".to_string(),
        NpyData::F32(_) => "<f4".to_string(),
        NpyData::I64(_) => "<i8".to_string(),
        NpyData::I32(_) => "<i4".to_string(),
        NpyData::Str(_) => format!("<U{width}"),
    };
    let mut header = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': {}, }}",
        shape_str(shape)
    );
    // Pad (with the final '\n') so the data starts on a 64-byte boundary.
    let mut prefix = 10;
    let padded =
        |prefix: usize, len: usize| (len + 1 + prefix).next_multiple_of(HEADER_ALIGN) - prefix;
    let mut header_len = padded(prefix, header.len());
    let version = if header_len > usize::from(u16::MAX) {
        prefix = 12;
        header_len = padded(prefix, header.len());
        2u8
    } else {
        1u8
    };
    let header_len_u32 = u32::try_from(header_len).map_err(|_| {
        Error::Usage(format!(
            "npy header for shape {} is too long",
            shape_str(shape)
        ))
    })?;
    while header.len() + 1 < header_len {
        header.push(' ');
    }
    header.push('\n');
    let item = match data {
        NpyData::F64(_) | NpyData::I64(_) => 8,
        NpyData::F32(_) | NpyData::I32(_) => 4,
        NpyData::Str(_) => 4 * width,
    };
    let mut out = Vec::with_capacity(prefix + header_len + count * item);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[version, 0]);
    if version == 1 {
        out.extend_from_slice(&(header_len_u32 as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&header_len_u32.to_le_bytes());
    }
    out.extend_from_slice(header.as_bytes());
    match data {
        NpyData::F64(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        NpyData::F32(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        NpyData::I64(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        NpyData::I32(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        NpyData::Str(v) => {
            for s in v {
                let mut n = 0;
                for c in s.chars() {
                    out.extend_from_slice(&u32::from(c).to_le_bytes());
                    n += 1;
                }
                out.resize(out.len() + 4 * (width - n), 0);
            }
        }
    }
    Ok(out)
}

/// Write a float32 `.npy` file (C order) atomically.
pub fn write_npy_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    let bytes = encode_npy(shape, NpyData::F32(data)).map_err(|e| with_path(path, e))?;
    crate::io::write_atomic(path, |w| w.write_all(&bytes).map_err(crate::io::werr(path)))
}

fn with_path(path: &Path, e: Error) -> Error {
    match e {
        Error::Usage(m) => Error::Usage(format!("{}: {m}", path.display())),
        other => other,
    }
}

/// Builds an `.npz` archive (stored, uncompressed members, fixed
/// timestamps) so the same arrays always give the same bytes.
///
/// Errors in `add_*` (shape/length mismatch, repeated key) are kept and
/// reported by [`NpzWriter::to_bytes`] / [`NpzWriter::write`].
#[derive(Debug, Default)]
pub struct NpzWriter {
    members: Vec<(String, Vec<u8>)>,
    problem: Option<String>,
    deflate: bool,
}

impl NpzWriter {
    /// An empty archive.
    pub fn new() -> Self {
        Self::default()
    }

    /// Deflate the members (like `numpy.savez_compressed`); the bytes stay
    /// deterministic for a given build of the compressor.
    pub fn compressed(mut self, deflate: bool) -> Self {
        self.deflate = deflate;
        self
    }

    fn add(&mut self, key: &str, shape: &[usize], data: NpyData<'_>) {
        if self.problem.is_some() {
            return;
        }
        if self.members.iter().any(|(k, _)| k == key) {
            self.problem = Some(format!("npz key '{key}' added twice"));
            return;
        }
        match encode_npy(shape, data) {
            Ok(bytes) => self.members.push((key.to_string(), bytes)),
            Err(e) => self.problem = Some(format!("npz key '{key}': {e}")),
        }
    }

    /// Add a float64 array.
    pub fn add_f64(&mut self, key: &str, shape: &[usize], data: &[f64]) {
        self.add(key, shape, NpyData::F64(data));
    }
    /// Add a float32 array.
    pub fn add_f32(&mut self, key: &str, shape: &[usize], data: &[f32]) {
        self.add(key, shape, NpyData::F32(data));
    }
    /// Add an int64 array.
    pub fn add_i64(&mut self, key: &str, shape: &[usize], data: &[i64]) {
        self.add(key, shape, NpyData::I64(data));
    }
    /// Add an int32 array.
    pub fn add_i32(&mut self, key: &str, shape: &[usize], data: &[i32]) {
        self.add(key, shape, NpyData::I32(data));
    }
    /// Add a unicode (`<U`) string array.
    pub fn add_str(&mut self, key: &str, shape: &[usize], data: &[String]) {
        self.add(key, shape, NpyData::Str(data));
    }

    /// The archive's bytes: members `<key>.npy` in insertion order, stored,
    /// dated 1980-01-01.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        if let Some(p) = &self.problem {
            return Err(Error::Usage(p.clone()));
        }
        let sink = self
            .write_zip(Cursor::new(Vec::new()))
            .map_err(|e| Error::Usage(format!("cannot build the npz archive: {e}")))?;
        Ok(sink.into_inner())
    }

    /// Write the archive atomically (streamed: members are not copied again).
    pub fn write(&self, path: &Path) -> Result<()> {
        if let Some(p) = &self.problem {
            return Err(Error::Usage(format!("{}: {p}", path.display())));
        }
        crate::io::write_atomic(path, |w| {
            self.write_zip(w).map(|_| ()).map_err(|e| match e {
                ZipError::Io(io) => Error::io(path, io),
                other => Error::Usage(format!(
                    "{}: cannot build the npz archive: {other}",
                    path.display()
                )),
            })
        })
    }

    fn write_zip<W: Write + Seek>(&self, sink: W) -> std::result::Result<W, ZipError> {
        // After the first I/O error the sink swallows everything, so the
        // zip writer's drop (which finishes the archive) has nothing to
        // report; the first error is returned here, once.
        let slot = std::rc::Rc::new(std::cell::RefCell::new(None));
        let mut zip = ZipWriter::new(FirstError {
            inner: sink,
            error: slot.clone(),
        });
        let finished = self.fill_zip(&mut zip).and_then(|()| zip.finish());
        let first = slot.borrow_mut().take();
        match (finished, first) {
            (_, Some(e)) => Err(ZipError::Io(e)),
            (Ok(w), None) => Ok(w.inner),
            (Err(e), None) => Err(e),
        }
    }

    fn fill_zip<W: Write + Seek>(
        &self,
        zip: &mut ZipWriter<FirstError<W>>,
    ) -> std::result::Result<(), ZipError> {
        for (key, bytes) in &self.members {
            let options = SimpleFileOptions::default()
                .compression_method(if self.deflate {
                    CompressionMethod::Deflated
                } else {
                    CompressionMethod::Stored
                })
                .last_modified_time(DateTime::default())
                .unix_permissions(0o644)
                .large_file(bytes.len() as u64 >= u64::from(u32::MAX));
            zip.start_file(format!("{key}.npy"), options)?;
            zip.write_all(bytes)?;
        }
        Ok(())
    }
}

/// A sink that keeps its first error and then accepts (and drops) everything.
struct FirstError<W> {
    inner: W,
    error: std::rc::Rc<std::cell::RefCell<Option<std::io::Error>>>,
}

impl<W: Write> Write for FirstError<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.error.borrow().is_some() {
            return Ok(buf.len());
        }
        match self.inner.write(buf) {
            Ok(n) => Ok(n),
            Err(e) => {
                *self.error.borrow_mut() = Some(e);
                Ok(buf.len())
            }
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if self.error.borrow().is_none() {
            if let Err(e) = self.inner.flush() {
                *self.error.borrow_mut() = Some(e);
            }
        }
        Ok(())
    }
}

impl<W: Seek> Seek for FirstError<W> {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disk that fills up after `room` bytes.
    struct Full {
        data: Cursor<Vec<u8>>,
        room: usize,
    }
    impl Write for Full {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if self.data.get_ref().len() + buf.len() > self.room {
                return Err(std::io::Error::from(std::io::ErrorKind::StorageFull));
            }
            self.data.write(buf)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    impl Seek for Full {
        fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
            self.data.seek(pos)
        }
    }

    #[test]
    fn a_full_disk_is_reported_once_as_the_first_io_error() {
        let mut w = NpzWriter::new();
        w.add_f64("a", &[1000], &[1.0; 1000]);
        let sink = Full {
            data: Cursor::new(Vec::new()),
            room: 3000,
        };
        match w.write_zip(sink) {
            Err(ZipError::Io(e)) => assert_eq!(e.kind(), std::io::ErrorKind::StorageFull),
            Err(other) => panic!("expected the I/O error, got {other}"),
            Ok(_) => panic!("expected the I/O error"),
        }
    }
}

//! The frames IR that the vertex-cache writers read (`.npy`, OBJ frames,
//! the EXR vertex-animation texture): a rest mesh, its faces and UVs, and a
//! source that hands out evaluated frames a chunk at a time, so no writer
//! ever holds a whole clip.
//!
//! The writers here check each chunk for values a float32 file cannot hold
//! (NaN, ±inf, beyond f32's range) and stop with an error naming the frame;
//! their outputs are staged under temporary names, so nothing is left.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::io::{werr, write_atomic, OutputSet};

/// Texture coordinates of a mesh: UVs and per-face UV indices.
#[derive(Debug, Clone, Copy)]
pub struct MeshUvs<'a> {
    /// UV coordinates.
    pub vt: &'a [[f64; 2]],
    /// Per-face UV indices, one triangle per mesh face.
    pub ft: &'a [[u32; 3]],
}

/// What the normals of a [`Chunk`] are (the sidecar says so too).
pub const NORMALS_RULE: &str = "per-frame vertex normals: area-weighted sum of face normals, \
     unit length; +Y for vertices on no face or only on degenerate faces";

/// Evaluated frames `first..first + n`.
#[derive(Debug, Clone, Copy)]
pub struct Chunk<'a> {
    /// Index of the first frame of the chunk in the output.
    pub first: usize,
    /// Frames in the chunk.
    pub n: usize,
    /// Vertices (n, V, 3), model space, metres.
    pub vertices: &'a [f64],
    /// Joints (n, K, 3).
    pub joints: &'a [f64],
    /// Unit vertex normals (n, V, 3), when asked for.
    pub normals: Option<&'a [f64]>,
}

/// Receives the chunks of a source, in order.
pub type Sink<'s> = dyn FnMut(&Chunk) -> Result<()> + 's;

/// Evaluated frames `first..first + n` with float32 vertices, from
/// [`FrameSource::run_f32`].
pub struct Chunk32<'a> {
    /// Index of the first frame of the chunk in the output.
    pub first: usize,
    /// Frames in the chunk.
    pub n: usize,
    /// Vertices (n, V, 3), model space, metres, as float32: the bits of
    /// `x as f32` of the f64 vertices [`FrameSource::run`] hands out (NaN
    /// stays NaN, values beyond float32 become ±inf). A writer may take
    /// the buffer, leaving another `Vec` (contents unspecified) in its place.
    pub vertices: &'a mut Vec<f32>,
    /// Joints (n, K, 3).
    pub joints: &'a [f64],
    /// The f64 value of `vertices[i]`, for a message about a value that
    /// float32 cannot hold.
    pub exact: &'a dyn Fn(usize) -> f64,
}

/// Receives the chunks of [`FrameSource::run_f32`], in order.
pub type Sink32<'s> = dyn FnMut(Chunk32) -> Result<()> + 's;

/// Where frames come from: called once per writer, it hands every chunk to
/// the sink in frame order (with normals when `normals` is set).
pub trait FrameSource {
    /// Produce every chunk, in order.
    fn run(&self, normals: bool, sink: &mut Sink) -> Result<()>;

    /// Produce every chunk, in order, with float32 vertices (for writers
    /// that store float32 only). By default the chunks of [`run`] are
    /// converted; a source that can store its results as float32 directly
    /// overrides it.
    ///
    /// [`run`]: FrameSource::run
    fn run_f32(&self, sink: &mut Sink32) -> Result<()> {
        let mut buf = Vec::new();
        self.run(false, &mut |c| {
            buf.clear();
            buf.extend(c.vertices.iter().map(|&x| x as f32));
            sink(Chunk32 {
                first: c.first,
                n: c.n,
                vertices: &mut buf,
                joints: c.joints,
                exact: &|i| c.vertices[i],
            })
        })
    }
}

/// The frames IR.
pub struct Frames<'a> {
    /// The rest mesh (V, 3): the topology the frames index, and the base
    /// that offsets are taken from.
    pub rest: &'a [f64],
    /// Triangles.
    pub faces: &'a [[u32; 3]],
    /// Texture coordinates, if any.
    pub uvs: Option<MeshUvs<'a>>,
    /// Joints per frame K.
    pub n_joints: usize,
    /// Frames the source produces.
    pub n_frames: usize,
    /// Output frame rate, when the frames come from a clip.
    pub fps: Option<f64>,
    /// The frames.
    pub source: &'a dyn FrameSource,
}

impl Frames<'_> {
    /// Vertices per frame V.
    pub fn n_verts(&self) -> usize {
        self.rest.len() / 3
    }
}

/// First value of `values` (frame-major, `per_frame` values each) that f32
/// cannot hold, as (frame, value).
pub fn non_f32(values: &[f64], per_frame: usize, first: usize) -> Option<(usize, f64)> {
    values
        .iter()
        .position(|&x| !(x as f32).is_finite())
        .map(|i| (first + i / per_frame.max(1), values[i]))
}

fn check_chunk(
    path: &Path,
    what: &str,
    values: &[f64],
    per_frame: usize,
    first: usize,
) -> Result<()> {
    match non_f32(values, per_frame, first) {
        Some((f, x)) => Err(Error::output(
            path,
            format!(
                "{what} of frame {f} holds {x}, which a float32 file cannot store; nothing was written"
            ),
        )),
        None => Ok(()),
    }
}

/// The `.npy` header (version 1.0, or 2.0 when longer) of a little-endian
/// float32 C-order array of `shape`, padded so the data is 64-byte aligned.
pub fn npy_f32_header(shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
    let padded = |prefix: usize| (dict.len() + 1 + prefix).next_multiple_of(64) - prefix;
    let (version, prefix) = if padded(10) > usize::from(u16::MAX) {
        (2u8, 12)
    } else {
        (1u8, 10)
    };
    let len = padded(prefix);
    let mut out = Vec::with_capacity(prefix + len);
    out.extend_from_slice(b"\x93NUMPY");
    out.extend_from_slice(&[version, 0]);
    if version == 1 {
        out.extend_from_slice(&(len as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(len as u32).to_le_bytes());
    }
    out.extend_from_slice(dict.as_bytes());
    out.resize(prefix + len - 1, b' ');
    out.push(b'\n');
    out
}

/// Which array of the frames a `.npy` holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NpyField {
    /// Vertices (F, V, 3).
    Vertices,
    /// Joints (F, K, 3).
    Joints,
}

/// Write the frames' vertices or joints as a float32 `.npy`, chunk by chunk
/// (the header is known up front), atomically.
pub fn write_npy(frames: &Frames, field: NpyField, path: &Path) -> Result<()> {
    let per = match field {
        NpyField::Vertices => frames.n_verts(),
        NpyField::Joints => frames.n_joints,
    };
    write_atomic(path, |w| {
        w.write_all(&npy_f32_header(&[frames.n_frames, per, 3]))
            .map_err(werr(path))?;
        write_behind(w, path, |out| match field {
            // The source stores float32 directly; its buffer goes to the
            // writing thread and a written one takes its place.
            NpyField::Vertices => frames.source.run_f32(&mut |c| {
                check_f32(path, "a coordinate", c.vertices, 3 * per, c.first, c.exact)?;
                to_le(c.vertices);
                let mut buf = out.buffer();
                std::mem::swap(&mut buf, c.vertices);
                out.send(buf)
            }),
            NpyField::Joints => frames.source.run(false, &mut |c| {
                let mut buf = out.buffer();
                encode_chunk(path, "a coordinate", c.joints, 3 * per, c.first, &mut buf)?;
                out.send(buf)
            }),
        })
    })
}

/// The [`check_chunk`] error for the first value of `values` (float32,
/// frame-major, `per_frame` each, the first being frame `first`) that is
/// not finite, naming its f64 value `exact(i)`. Checked in parallel blocks.
fn check_f32(
    path: &Path,
    what: &str,
    values: &[f32],
    per_frame: usize,
    first: usize,
    exact: &dyn Fn(usize) -> f64,
) -> Result<()> {
    use rayon::prelude::*;
    // not a tolerance: values per parallel task.
    const BLOCK: usize = 1 << 15;
    // Each block without an early exit, so the test vectorises.
    if values
        .par_chunks(BLOCK)
        .all(|b| b.iter().fold(true, |ok, y| ok & y.is_finite()))
    {
        return Ok(());
    }
    let i = values
        .iter()
        .position(|y| !y.is_finite())
        .expect("a value is not finite");
    let f = first + i / per_frame.max(1);
    Err(Error::output(
        path,
        format!(
            "{what} of frame {f} holds {}, which a float32 file cannot store; nothing was written",
            exact(i)
        ),
    ))
}

/// Store float32 values little-endian in place (nothing to do on a
/// little-endian machine).
fn to_le(values: &mut [f32]) {
    if cfg!(target_endian = "big") {
        for o in values.iter_mut() {
            *o = f32::from_bits(o.to_bits().to_le());
        }
    }
}

/// The hand-over of [`write_behind`]: encoded chunks go to the writing
/// thread, and its written buffers come back for reuse.
struct WriteBehind<'p> {
    full: std::sync::mpsc::SyncSender<Vec<f32>>,
    empty: std::sync::mpsc::Receiver<Vec<f32>>,
    path: &'p Path,
}

impl WriteBehind<'_> {
    /// A buffer to encode the next chunk into (a written one when there is
    /// one, so its pages are not faulted in again).
    fn buffer(&self) -> Vec<f32> {
        self.empty.try_recv().unwrap_or_default()
    }

    /// Queue `buf` (little-endian float32) to be written after the chunks
    /// before it. An error when the writer has stopped (its own error is
    /// the one [`write_behind`] reports).
    fn send(&self, buf: Vec<f32>) -> Result<()> {
        self.full
            .send(buf)
            .map_err(|_| Error::output(self.path, "the writing thread stopped"))
    }
}

/// Run `produce` while a second thread writes the buffers it sends to the
/// file behind `w`, in order: chunk i is written while chunk i + 1 is
/// evaluated. At most two encoded chunks wait, so memory stays bounded. A
/// write error stops the producer at its next send and is the error
/// returned.
fn write_behind<T>(
    w: &mut std::io::BufWriter<std::fs::File>,
    path: &Path,
    produce: impl FnOnce(&WriteBehind) -> Result<T>,
) -> Result<T> {
    use std::sync::mpsc;
    // What is buffered (the header) goes first; the chunks go to the file
    // directly.
    w.flush().map_err(werr(path))?;
    let file = w.get_mut();
    std::thread::scope(|scope| {
        let (full, to_write) = mpsc::sync_channel::<Vec<f32>>(1);
        let (give_back, empty) = mpsc::channel();
        let writer = scope.spawn(move || -> std::io::Result<()> {
            for buf in to_write {
                file.write_all(le_bytes(&buf))?;
                // The producer may be gone already; the buffer is then dropped.
                let _ = give_back.send(buf);
            }
            Ok(())
        });
        let hand = WriteBehind { full, empty, path };
        let produced = produce(&hand);
        drop(hand);
        let written = writer
            .join()
            .expect("the npy writing thread does not panic");
        written.map_err(werr(path))?;
        produced
    })
}

/// `values` (frame-major, `per_frame` each, the first being frame `first`)
/// as float32 in `buf` (replacing its contents), each stored little-endian
/// (see [`le_bytes`]); the [`check_chunk`] error for a value float32 cannot
/// hold. The conversion and the check run in parallel blocks.
fn encode_chunk(
    path: &Path,
    what: &str,
    values: &[f64],
    per_frame: usize,
    first: usize,
    buf: &mut Vec<f32>,
) -> Result<()> {
    use rayon::prelude::*;
    // not a tolerance: values per parallel task.
    const BLOCK: usize = 1 << 15;
    buf.clear();
    buf.resize(values.len(), 0.0);
    let all_finite = buf
        .par_chunks_mut(BLOCK)
        .zip(values.par_chunks(BLOCK))
        .map(|(out, xs)| {
            for (o, &x) in out.iter_mut().zip(xs) {
                *o = x as f32;
            }
            let finite = out.iter().all(|y| y.is_finite());
            for o in out.iter_mut() {
                *o = f32::from_bits(o.to_bits().to_le());
            }
            finite
        })
        .all(|finite| finite);
    if !all_finite {
        check_chunk(path, what, values, per_frame, first)?;
    }
    Ok(())
}

/// The bytes of float32 values already in little-endian order.
fn le_bytes(values: &[f32]) -> &[u8] {
    bytemuck::cast_slice(values)
}

/// Run `write` on `frames` while the joints of every chunk its source hands
/// out also go to `path` (a float32 `.npy` (F, K, 3), written atomically):
/// vertices and joints come from one evaluation of the clip. When `write`
/// fails, or a joint is beyond float32, `path` is not written.
pub fn with_joints_npy<T>(
    frames: &Frames,
    path: &Path,
    write: impl FnOnce(&Frames) -> Result<T>,
) -> Result<T> {
    struct Tee<'a, 'w> {
        inner: &'a dyn FrameSource,
        out: std::cell::RefCell<&'w mut dyn Write>,
        path: &'a Path,
        per_frame: usize,
        frames_seen: std::cell::Cell<usize>,
    }
    impl Tee<'_, '_> {
        /// Encode a chunk's joints (frames `first..first + n`) and write them.
        fn tee(&self, joints: &[f64], first: usize, n: usize, buf: &mut Vec<f32>) -> Result<()> {
            encode_chunk(self.path, "a joint", joints, self.per_frame, first, buf)?;
            self.out
                .borrow_mut()
                .write_all(le_bytes(buf))
                .map_err(werr(self.path))?;
            self.frames_seen.set(self.frames_seen.get() + n);
            Ok(())
        }
    }
    impl FrameSource for Tee<'_, '_> {
        fn run(&self, normals: bool, sink: &mut Sink) -> Result<()> {
            let mut buf = Vec::new();
            self.inner.run(normals, &mut |c| {
                self.tee(c.joints, c.first, c.n, &mut buf)?;
                sink(c)
            })
        }

        fn run_f32(&self, sink: &mut Sink32) -> Result<()> {
            let mut buf = Vec::new();
            self.inner.run_f32(&mut |c| {
                self.tee(c.joints, c.first, c.n, &mut buf)?;
                sink(c)
            })
        }
    }
    let mut result = None;
    write_atomic(path, |w| {
        w.write_all(&npy_f32_header(&[frames.n_frames, frames.n_joints, 3]))
            .map_err(werr(path))?;
        let tee = Tee {
            inner: frames.source,
            out: std::cell::RefCell::new(w),
            path,
            per_frame: 3 * frames.n_joints,
            frames_seen: std::cell::Cell::new(0),
        };
        let teed = Frames {
            source: &tee,
            ..*frames
        };
        let r = write(&teed)?;
        if tee.frames_seen.get() != frames.n_frames {
            return Err(Error::output(
                path,
                format!(
                    "the writer read {} of {} frames once through; the joints need exactly one pass",
                    tee.frames_seen.get(),
                    frames.n_frames
                ),
            ));
        }
        result = Some(r);
        Ok(())
    })?;
    Ok(result.expect("set when write_atomic succeeds"))
}

/// Write one OBJ per frame (`frame_00000.obj`, ...) into a temporary folder
/// renamed into place at the end, so a failure leaves nothing behind. An
/// existing empty folder is replaced; a missing one is created.
pub fn write_obj_folder(frames: &Frames, dir: &Path) -> Result<Vec<PathBuf>> {
    if dir.exists() {
        let non_empty = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .next()
            .is_some();
        if non_empty {
            return Err(Error::output(dir, "output folder exists and is not empty"));
        }
    }
    // staged through io::OutputSet: a unique temporary folder, removed on
    // failure or SIGINT/SIGTERM, renamed into place at the end
    let mut set = OutputSet::new();
    let tmp = set.folder(dir)?;
    let v = frames.n_verts();
    frames
        .source
        .run(false, &mut |c| {
            check_chunk(dir, "a coordinate", c.vertices, 3 * v, c.first)?;
            for i in 0..c.n {
                let f = c.first + i;
                super::mesh::write_obj(
                    &tmp.join(format!("frame_{f:05}.obj")),
                    &super::mesh::MeshFrame {
                        vertices: &c.vertices[i * 3 * v..(i + 1) * 3 * v],
                        faces: frames.faces,
                        uvs: frames.uvs,
                    },
                )?;
            }
            Ok(())
        })
        .map_err(|e| set.blame(e))?;
    set.commit()?;
    Ok((0..frames.n_frames)
        .map(|i| dir.join(format!("frame_{i:05}.obj")))
        .collect())
}

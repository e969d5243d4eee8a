//! Vertex caches of evaluated frames: vertex-animation textures (VAT) in
//! OpenEXR, with a JSON sidecar that says how to read them back.
//!
//! Layout: one pixel per vertex, the frames one after the other from the
//! first scan line down. A frame's vertices fill `rows_per_frame =
//! ceil(V / width)` rows left to right; the last row of a frame is padded
//! with zeros. So pixel `(x, y)` holds vertex `v = (y % rows_per_frame) ·
//! width + x` of frame `y / rows_per_frame`, and the flat pixel index is
//! `frame · rows_per_frame · width + v`. Channels R, G, B are x, y, z in
//! the model's own axes, in metres.
//!
//! Files written for `OUT.exr`: `OUT.exr` (positions or offsets),
//! `OUT.normals.exr` (optional, per-frame unit vertex normals),
//! `OUT.rest.obj` (the rest mesh: the offset base, and the topology and
//! vertex order the texture indexes), and `OUT.json` (the sidecar). All
//! are staged under temporary names and renamed into place together, the
//! sidecar last, so a failure leaves none of them behind.

use std::io::Write;
use std::path::{Path, PathBuf};

use exr::block::writer::ChunksWriter;
use exr::block::{BlockIndex, UncompressedBlock};
use exr::meta::Headers;
use exr::prelude::{
    f16, AnyChannel, AnyChannels, Blocks, Compression, Encoding, FlatSamples, Image, Layer,
    LayerAttributes, LineOrder, SmallVec, Vec2, WritableImage,
};
use serde::Serialize;

use crate::error::{Error, Result};
use crate::export::frames::Frames;
use crate::export::mesh::{write_obj, MeshFrame};
use crate::io::{write_atomic, OutputSet};

/// Version of the sidecar layout; bump on any incompatible change.
pub const SIDECAR_VERSION: u32 = 1;

/// What the main texture stores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum VatMode {
    /// Absolute posed positions.
    #[default]
    Positions,
    /// Posed position minus the rest mesh (`OUT.rest.obj`) of the same vertex.
    Offsets,
}

/// Sample type of the textures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum VatPrecision {
    /// 32-bit float: the f32 cast of the evaluated values, exactly.
    #[default]
    F32,
    /// 16-bit float: half the size, relative error at most 2^-11.
    F16,
}

/// EXR compression of the textures (both are lossless).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum VatCompression {
    /// No compression: the fastest to write and to read.
    #[default]
    None,
    /// zlib over 16 scan lines at a time.
    Zip,
}

/// What the rest mesh of the frames is (for the sidecar): offsets are
/// taken from it and `OUT.rest.obj` holds it.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum OffsetBase {
    /// The model's `v_template`: no shape applied.
    #[default]
    Template,
    /// The shaped rest mesh `v_template + shapedirs · c` for these
    /// coefficients (in the order of the model's shape ranges: β, ψ, DMPL).
    Shaped(Vec<f64>),
}

/// Options of a vertex-animation texture (the frame rate comes from the frames).
#[derive(Debug, Clone)]
pub struct VatOptions {
    /// Positions or offsets from the rest mesh.
    pub mode: VatMode,
    /// Sample type of the textures.
    pub precision: VatPrecision,
    /// Also write `OUT.normals.exr`.
    pub normals: bool,
    /// Widest texture; wider frames wrap onto several rows.
    pub max_width: usize,
    /// EXR compression.
    pub compression: VatCompression,
    /// What the frames' rest mesh is, for the sidecar.
    pub base: OffsetBase,
    /// The content's up axis (true: +Z) and how it was found, for the sidecar.
    pub content_up: Option<(bool, String)>,
}

impl Default for VatOptions {
    fn default() -> Self {
        VatOptions {
            mode: VatMode::Positions,
            precision: VatPrecision::F32,
            normals: false,
            max_width: 8192,
            compression: VatCompression::None,
            base: OffsetBase::Template,
            content_up: None,
        }
    }
}

/// What the VAT writer produced.
#[derive(Debug, Clone, Default)]
pub struct VatReport {
    /// Files written, sidecar last.
    pub written: Vec<PathBuf>,
    /// Frames.
    pub frames: usize,
    /// Vertices per frame.
    pub vertices: usize,
    /// Texture width in pixels.
    pub width: usize,
    /// Texture height in pixels.
    pub height: usize,
    /// Rows per frame.
    pub rows_per_frame: usize,
    /// Bytes of the main texture.
    pub texture_bytes: usize,
    /// Largest distance (per axis, metres) between a position reconstructed
    /// from the texture (and the rest mesh in offsets mode) and the
    /// evaluated one.
    pub max_error: f64,
}

/// The sidecar `OUT.json`. Field order is the file's key order.
#[derive(Debug, Clone, Serialize)]
struct Sidecar {
    format: &'static str,
    version: u32,
    generator: String,
    texture: String,
    normals_texture: Option<String>,
    rest_mesh: String,
    frame_count: usize,
    fps: Option<f64>,
    vertex_count: usize,
    width: usize,
    height: usize,
    rows_per_frame: usize,
    layout: Layout,
    channels: Channels,
    mode: &'static str,
    offset_base: Base,
    precision: &'static str,
    compression: &'static str,
    bounds: Bounds,
    #[serde(rename = "max_rounding_error_m")]
    max_error: f64,
    units: &'static str,
    axes: &'static str,
    content_up: Option<ContentUp>,
    normals: Option<Normals>,
}

#[derive(Debug, Clone, Serialize)]
struct ContentUp {
    axis: &'static str,
    reason: String,
    to_y_up: &'static str,
}

#[derive(Debug, Clone, Serialize)]
struct Layout {
    origin: &'static str,
    pixel_of_vertex: &'static str,
    vertex_of_pixel: &'static str,
    padding: &'static str,
    texel_center: &'static str,
}

/// Which axis each EXR channel holds.
#[derive(Debug, Clone, Serialize)]
struct Channels {
    #[serde(rename = "R")]
    r: &'static str,
    #[serde(rename = "G")]
    g: &'static str,
    #[serde(rename = "B")]
    b: &'static str,
}

#[derive(Debug, Clone, Serialize)]
struct Base {
    kind: &'static str,
    coefficients: Option<Vec<f64>>,
    mesh: String,
    reconstruct: &'static str,
}

#[derive(Debug, Clone, Serialize)]
struct Bounds {
    min: [f64; 3],
    max: [f64; 3],
}

#[derive(Debug, Clone, Serialize)]
struct Normals {
    kind: &'static str,
    bounds: Bounds,
}

/// The companion paths of `OUT.exr`: normals, rest mesh, sidecar.
pub fn companion_paths(path: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "vat".into());
    (
        path.with_file_name(format!("{stem}.normals.exr")),
        path.with_file_name(format!("{stem}.rest.obj")),
        path.with_file_name(format!("{stem}.json")),
    )
}

/// Write `frames` as an EXR vertex-animation texture plus rest mesh,
/// optional normals texture and sidecar (see the module doc). The frames
/// are packed into scan-line blocks as they arrive; only one block per
/// texture is held.
pub fn write_vat(frames: &Frames, opts: &VatOptions, path: &Path) -> Result<VatReport> {
    let v = frames.n_verts();
    let f = frames.n_frames;
    check(frames, opts, path)?;
    let width = v.min(opts.max_width);
    let rows = v.div_ceil(width);
    let height = f * rows;
    if height > i32::MAX as usize {
        return Err(Error::Unsupported {
            path: path.to_path_buf(),
            detail: format!("{f} frames of {rows} rows are taller than an EXR can be"),
        });
    }
    // The base as the rest OBJ stores it, so a reader's f32 base plus the
    // stored offset is the position.
    let base_f32: Vec<f64> = frames.rest.iter().map(|&x| x as f32 as f64).collect();
    let offset_base = match opts.mode {
        VatMode::Positions => None,
        VatMode::Offsets => Some(&base_f32[..]),
    };
    let (normals_path, rest_path, sidecar_path) = companion_paths(path);
    let layout = Layout2 {
        v,
        width,
        rows,
        height,
        precision: opts.precision,
        compression: opts.compression,
    };

    // One commit for the whole set (io::OutputSet): all files or none, and
    // the previous set stays as it was on failure.
    let mut set = OutputSet::new();
    let tex_tmp = set.path(path)?;
    let norm_tmp = if opts.normals {
        Some(set.path(&normals_path)?)
    } else {
        None
    };
    let (tex, norm) = stream_textures(
        frames,
        &layout,
        offset_base,
        &tex_tmp,
        norm_tmp.as_deref(),
        path,
        &normals_path,
    )
    .map_err(|e| set.blame(e))?;
    let rest_tmp = set.path(&rest_path)?;
    write_obj(
        &rest_tmp,
        &MeshFrame {
            vertices: frames.rest,
            faces: frames.faces,
            uvs: frames.uvs,
        },
    )
    .map_err(|e| set.blame(e))?;
    let json = sidecar_json(
        frames,
        opts,
        &layout,
        path,
        &tex,
        norm.as_ref(),
        &normals_path,
        &rest_path,
    )?;
    set.file(&sidecar_path, |w| {
        w.write_all(&json).map_err(|e| Error::io(&sidecar_path, e))
    })?;
    set.commit()?;
    let mut written = vec![path.to_path_buf()];
    if opts.normals {
        written.push(normals_path.clone());
    }
    written.extend([rest_path.clone(), sidecar_path.clone()]);
    Ok(VatReport {
        written,
        frames: f,
        vertices: v,
        width,
        height,
        rows_per_frame: rows,
        texture_bytes: tex.bytes,
        max_error: tex.max_error,
    })
}

/// Texture geometry and encoding.
struct Layout2 {
    v: usize,
    width: usize,
    rows: usize,
    height: usize,
    precision: VatPrecision,
    compression: VatCompression,
}

impl Layout2 {
    fn exr_compression(&self) -> Compression {
        match self.compression {
            VatCompression::None => Compression::Uncompressed,
            VatCompression::Zip => Compression::ZIP16,
        }
    }

    /// The headers the `exr` crate gives an RGB layer of this size and
    /// encoding (inferred from an empty image, so they are the crate's own).
    fn headers(&self) -> Headers {
        let empty = || match self.precision {
            VatPrecision::F32 => FlatSamples::F32(Vec::new()),
            VatPrecision::F16 => FlatSamples::F16(Vec::new()),
        };
        let mut list = SmallVec::new();
        for name in ["R", "G", "B"] {
            list.push(AnyChannel::new(name, empty()));
        }
        let encoding = Encoding {
            compression: self.exr_compression(),
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        };
        let layer = Layer::new(
            (self.width, self.height),
            LayerAttributes::default(),
            encoding,
            AnyChannels::sort(list),
        );
        Image::from_layer(layer).write().infer_meta_data()
    }
}

/// What one texture stored.
#[derive(Debug, Clone)]
struct Written {
    bounds: Bounds,
    max_error: f64,
    bytes: usize,
}

/// Scan lines of one texture, collected into blocks and handed to the EXR
/// chunk writer as each block fills.
struct Packer<'a> {
    layout: &'a Layout2,
    lines_per_block: usize,
    block: Vec<u8>,
    lines: usize,
    next_y: usize,
    lo: [f64; 3],
    hi: [f64; 3],
    err: f64,
    path: &'a Path,
    what: &'static str,
}

impl<'a> Packer<'a> {
    fn new(layout: &'a Layout2, path: &'a Path, what: &'static str) -> Packer<'a> {
        Packer {
            layout,
            lines_per_block: layout.exr_compression().scan_lines_per_block(),
            block: Vec::new(),
            lines: 0,
            next_y: 0,
            lo: [f64::INFINITY; 3],
            hi: [f64::NEG_INFINITY; 3],
            err: 0.0,
            path,
            what,
        }
    }

    /// Append frame `fi` ((V, 3) `values`, minus `base` when given).
    fn push_frame(
        &mut self,
        fi: usize,
        values: &[f64],
        base: Option<&[f64]>,
        emit: &mut dyn FnMut(usize, UncompressedBlock) -> Result<()>,
    ) -> Result<()> {
        let l = self.layout;
        for r in 0..l.rows {
            // Channels in the header's (sorted) order: B, G, R.
            for c in [2, 1, 0] {
                for x in 0..l.width {
                    let vi = r * l.width + x;
                    let value = if vi < l.v {
                        let raw = values[3 * vi + c];
                        let x = match base {
                            Some(b) => raw - b[3 * vi + c],
                            None => raw,
                        };
                        Some(x)
                    } else {
                        None
                    };
                    let stored = match l.precision {
                        VatPrecision::F32 => {
                            let s = value.map_or(0.0, |x| x as f32);
                            self.block.extend_from_slice(&s.to_ne_bytes());
                            s as f64
                        }
                        VatPrecision::F16 => {
                            // Straight from f64: rounding through f32 first could round twice.
                            let s = value.map_or(f16::ZERO, f16::from_f64);
                            self.block.extend_from_slice(&s.to_ne_bytes());
                            s.to_f64()
                        }
                    };
                    if let Some(x) = value {
                        if !stored.is_finite() {
                            return Err(self.unstorable(fi, x));
                        }
                        self.lo[c] = self.lo[c].min(stored);
                        self.hi[c] = self.hi[c].max(stored);
                        self.err = self.err.max((stored - x).abs());
                    }
                }
            }
            self.lines += 1;
            if self.lines == self.lines_per_block || self.next_y + self.lines == l.height {
                let y0 = self.next_y;
                let block = UncompressedBlock {
                    index: BlockIndex {
                        layer: 0,
                        pixel_position: Vec2(0, y0),
                        pixel_size: Vec2(l.width, self.lines),
                        level: Vec2(0, 0),
                    },
                    data: std::mem::take(&mut self.block),
                };
                emit(y0 / self.lines_per_block, block)?;
                self.next_y += self.lines;
                self.lines = 0;
            }
        }
        Ok(())
    }

    fn unstorable(&self, fi: usize, x: f64) -> Error {
        Error::Unsupported {
            path: self.path.to_path_buf(),
            detail: match self.layout.precision {
                VatPrecision::F16 if x.is_finite() => format!(
                    "{} of frame {fi}: the value {x} does not fit the texture's sample type \
                     (float16 holds at most 65504; use float32)",
                    self.what
                ),
                _ => format!(
                    "{} of frame {fi}: the value {x} cannot be stored in a float texture; \
                     nothing was written",
                    self.what
                ),
            },
        }
    }

    fn bounds(&self) -> Bounds {
        Bounds {
            min: self.lo,
            max: self.hi,
        }
    }
}

/// An error of ours carried through the `exr` crate's closures.
fn exr_err(slot: &mut Option<Error>, e: Error) -> exr::error::Error {
    *slot = Some(e);
    exr::error::Error::Aborted
}

/// Write the positions texture to `tex_tmp` and, when `norm_tmp` is given,
/// the normals texture, consuming the frame source once.
#[allow(clippy::too_many_arguments)]
fn stream_textures(
    frames: &Frames,
    layout: &Layout2,
    offset_base: Option<&[f64]>,
    tex_tmp: &Path,
    norm_tmp: Option<&Path>,
    path: &Path,
    normals_path: &Path,
) -> Result<(Written, Option<Written>)> {
    let headers = layout.headers();
    let mut ours: Option<Error> = None;
    let mut tex = Packer::new(layout, path, "vertices");
    let mut norm = Packer::new(layout, normals_path, "normals");
    let v = layout.v;
    let encoder = |e: exr::error::Error, target: &Path| Error::Unsupported {
        path: target.to_path_buf(),
        detail: format!("the EXR encoder refused the texture: {e}"),
    };
    // Runs the source into one or two chunk writers.
    let mut run = |w1: &mut dyn FnMut(usize, UncompressedBlock) -> Result<()>,
                   mut w2: Option<&mut dyn FnMut(usize, UncompressedBlock) -> Result<()>>|
     -> Result<()> {
        frames.source.run(w2.is_some(), &mut |c| {
            for i in 0..c.n {
                let vals = &c.vertices[i * 3 * v..(i + 1) * 3 * v];
                tex.push_frame(c.first + i, vals, offset_base, w1)?;
                if let (Some(w2), Some(n)) = (w2.as_deref_mut(), c.normals) {
                    norm.push_frame(c.first + i, &n[i * 3 * v..(i + 1) * 3 * v], None, w2)?;
                }
            }
            Ok(())
        })
    };
    write_atomic(tex_tmp, |f1| {
        let r = exr::block::write(&mut *f1, headers.clone(), true, |meta1, cw1| {
            let mut put1 = |i: usize, b: UncompressedBlock| -> Result<()> {
                let chunk = b
                    .compress_to_chunk(&meta1.headers)
                    .map_err(|e| encoder(e, path))?;
                cw1.write_chunk(i, chunk).map_err(|e| encoder(e, path))
            };
            match norm_tmp {
                None => run(&mut put1, None).map_err(|e| exr_err(&mut ours, e)),
                Some(nt) => write_atomic(nt, |f2| {
                    let r = exr::block::write(&mut *f2, headers.clone(), true, |meta2, cw2| {
                        let mut put2 = |i: usize, b: UncompressedBlock| -> Result<()> {
                            let chunk = b
                                .compress_to_chunk(&meta2.headers)
                                .map_err(|e| encoder(e, normals_path))?;
                            cw2.write_chunk(i, chunk)
                                .map_err(|e| encoder(e, normals_path))
                        };
                        run(&mut put1, Some(&mut put2)).map_err(|e| exr_err(&mut ours, e))
                    });
                    match (r, ours.take()) {
                        (_, Some(e)) => Err(e),
                        (Err(e), None) => Err(encoder(e, normals_path)),
                        (Ok(()), None) => Ok(()),
                    }
                })
                .map_err(|e| exr_err(&mut ours, e)),
            }
        });
        match (r, ours.take()) {
            (_, Some(e)) => Err(e),
            (Err(e), None) => Err(encoder(e, path)),
            (Ok(()), None) => Ok(()),
        }
    })?;
    let size = |p: &Path| {
        std::fs::metadata(p)
            .map(|m| m.len() as usize)
            .map_err(|e| Error::io(p, e))
    };
    let t = Written {
        bounds: tex.bounds(),
        max_error: tex.err,
        bytes: size(tex_tmp)?,
    };
    let n = match norm_tmp {
        Some(p) => Some(Written {
            bounds: norm.bounds(),
            max_error: norm.err,
            bytes: size(p)?,
        }),
        None => None,
    };
    Ok((t, n))
}

#[allow(clippy::too_many_arguments)]
fn sidecar_json(
    frames: &Frames,
    opts: &VatOptions,
    layout: &Layout2,
    path: &Path,
    tex: &Written,
    normals: Option<&Written>,
    normals_path: &Path,
    rest_path: &Path,
) -> Result<Vec<u8>> {
    let name = |p: &Path| {
        p.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let sidecar = Sidecar {
        format: "bodyport-vat",
        version: SIDECAR_VERSION,
        generator: format!("bodyport {}", env!("CARGO_PKG_VERSION")),
        texture: name(path),
        normals_texture: normals.map(|_| name(normals_path)),
        rest_mesh: name(rest_path),
        frame_count: frames.n_frames,
        fps: frames.fps.filter(|&r| r > 0.0),
        vertex_count: layout.v,
        width: layout.width,
        height: layout.height,
        rows_per_frame: layout.rows,
        layout: Layout {
            origin: "y = 0 is the first scan line of the EXR data window (the top row)",
            pixel_of_vertex: "x = vertex % width, y = frame * rows_per_frame + vertex / width",
            vertex_of_pixel:
                "frame = y / rows_per_frame, vertex = (y % rows_per_frame) * width + x",
            padding: "pixels with vertex >= vertex_count are 0",
            texel_center:
                "u = (x + 0.5) / width, v = (y + 0.5) / height from the top row (bottom-up: 1 - v)",
        },
        channels: Channels {
            r: "x",
            g: "y",
            b: "z",
        },
        mode: match opts.mode {
            VatMode::Positions => "positions",
            VatMode::Offsets => "offsets",
        },
        offset_base: Base {
            kind: match opts.base {
                OffsetBase::Template => "v_template",
                OffsetBase::Shaped(_) => "shaped",
            },
            coefficients: match &opts.base {
                OffsetBase::Template => None,
                OffsetBase::Shaped(c) => Some(c.clone()),
            },
            mesh: name(rest_path),
            reconstruct: match opts.mode {
                VatMode::Positions => {
                    "position = texel (the rest mesh gives topology and vertex order)"
                }
                VatMode::Offsets => {
                    "position = rest_mesh.v[vertex] + texel (OBJ vertex order = vertex index)"
                }
            },
        },
        precision: match opts.precision {
            VatPrecision::F32 => "float32",
            VatPrecision::F16 => "float16",
        },
        compression: match opts.compression {
            VatCompression::None => "none",
            VatCompression::Zip => "zip",
        },
        bounds: tex.bounds.clone(),
        max_error: tex.max_error,
        units: "metres",
        axes: "the model file's axes, unchanged (SMPL-family files are +Y up)",
        content_up: opts.content_up.as_ref().map(|(z, why)| ContentUp {
            axis: if *z { "+Z" } else { "+Y" },
            reason: why.clone(),
            to_y_up: if *z {
                "rotate -90 degrees about +X: (x, y, z) -> (x, z, -y)"
            } else {
                "none"
            },
        }),
        normals: normals.map(|n| Normals {
            kind: crate::export::frames::NORMALS_RULE,
            bounds: n.bounds.clone(),
        }),
    };
    let mut json = serde_json::to_vec_pretty(&sidecar)
        .map_err(|e| Error::io(path, std::io::Error::other(e)))?;
    json.push(b'\n');
    Ok(json)
}

fn check(frames: &Frames, opts: &VatOptions, path: &Path) -> Result<()> {
    let v = frames.n_verts();
    let f = frames.n_frames;
    let refuse = |msg: String| Err(Error::output(path, msg));
    if path
        .extension()
        .is_none_or(|e| !e.eq_ignore_ascii_case("exr"))
    {
        return refuse("a vertex-animation texture must be an .exr file".into());
    }
    if f == 0 || v == 0 {
        return refuse(format!(
            "nothing to bake ({f} frames of {v} vertices); a VAT needs at least one of each"
        ));
    }
    if opts.max_width == 0 {
        return refuse("the texture's maximum width must be at least 1 pixel".into());
    }
    if let Some(r) = frames.fps {
        if !(r.is_finite() && r >= 0.0) {
            return refuse(format!("frame rate {r} is not a positive number"));
        }
    }
    Ok(())
}

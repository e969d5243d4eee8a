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

use std::io::{Cursor, Write};
use std::path::{Path, PathBuf};

use exr::prelude::{
    f16, AnyChannel, AnyChannels, Blocks, Compression, Encoding, FlatSamples, Image, Layer,
    LayerAttributes, LineOrder, SmallVec, WritableImage,
};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::eval::{kernels, Posed};
use crate::export::mesh::{write_obj, MeshFrame};
use crate::io::{werr, write_atomic};
use crate::model::BodyModel;

/// Version of the sidecar layout; bump on any incompatible change.
pub const SIDECAR_VERSION: u32 = 1;

/// What the main texture stores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VatMode {
    /// Absolute posed positions.
    #[default]
    Positions,
    /// Posed position minus the rest mesh (`OUT.rest.obj`) of the same vertex.
    Offsets,
}

/// Sample type of the textures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VatPrecision {
    /// 32-bit float: the f32 cast of the evaluated values, exactly.
    #[default]
    F32,
    /// 16-bit float: half the size, relative error at most 2^-11.
    F16,
}

/// EXR compression of the textures (both are lossless).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VatCompression {
    /// No compression: the fastest to write and to read.
    #[default]
    None,
    /// zlib over 16 scan lines at a time.
    Zip,
}

/// The rest mesh that offsets are taken from (and that `OUT.rest.obj` holds).
#[derive(Debug, Clone, PartialEq, Default)]
pub enum OffsetBase {
    /// The model's `v_template`: no shape applied.
    #[default]
    Template,
    /// The shaped rest mesh `v_template + shapedirs · c` for these
    /// coefficients (length = the model's total shape components, in the
    /// order of its shape ranges: β, ψ, DMPL).
    Shaped(Vec<f64>),
}

impl OffsetBase {
    /// The shaped rest mesh of per-frame coefficients `coeffs` (length S):
    /// only the β range is kept, since expression and DMPL coefficients
    /// are motion that the texture stores.
    pub fn shape_of(model: &BodyModel, coeffs: &[f64]) -> OffsetBase {
        let mut c = vec![0.0; model.n_shape_total()];
        if let Some(r) = model.range(crate::model::ShapeKind::Shape) {
            let end = (r.start + r.len).min(coeffs.len()).min(c.len());
            if r.start < end {
                c[r.start..end].copy_from_slice(&coeffs[r.start..end]);
            }
        }
        OffsetBase::Shaped(c)
    }
}

/// Options of a vertex-animation texture.
#[derive(Debug, Clone)]
pub struct VatOptions {
    /// Output frame rate written to the sidecar; 0 when unknown (written as null).
    pub fps: f64,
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
    /// The rest mesh written as `OUT.rest.obj` and used as the offset base.
    pub base: OffsetBase,
}

impl Default for VatOptions {
    fn default() -> Self {
        VatOptions {
            fps: 0.0,
            mode: VatMode::Positions,
            precision: VatPrecision::F32,
            normals: false,
            max_width: 8192,
            compression: VatCompression::None,
            base: OffsetBase::Template,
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
    normals: Option<Normals>,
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

/// Write `posed` frames of `model` as an EXR vertex-animation texture plus
/// rest mesh, optional normals texture and sidecar (see the module doc).
pub fn write_vat(
    model: &BodyModel,
    posed: &Posed,
    opts: &VatOptions,
    path: &Path,
) -> Result<VatReport> {
    let v = model.n_verts();
    let f = posed.n_frames;
    check(model, posed, opts, path)?;
    let width = v.min(opts.max_width);
    let rows = v.div_ceil(width);
    let height = f * rows;
    if height > i32::MAX as usize {
        return Err(Error::Usage(format!(
            "{}: {f} frames of {rows} rows are taller than an EXR can be",
            path.display()
        )));
    }
    let base = rest_mesh(model, &opts.base)?;
    // The base as the rest OBJ stores it, so a reader's f32 base plus the
    // stored offset is the position.
    let base_f32: Vec<f64> = base.iter().map(|&x| x as f32 as f64).collect();
    let offset_base = match opts.mode {
        VatMode::Positions => None,
        VatMode::Offsets => Some(&base_f32[..]),
    };

    let n3 = 3 * v;
    let positions = |fi: usize, out: &mut [f64]| {
        let src = &posed.vertices[fi * n3..(fi + 1) * n3];
        match offset_base {
            None => out.copy_from_slice(src),
            Some(b) => {
                for ((o, p), b) in out.iter_mut().zip(src).zip(b) {
                    *o = p - b;
                }
            }
        }
    };
    let frame_px = width * rows;
    let packed = pack(&positions, v, f, frame_px, opts.precision, path, "vertices")?;
    let max_error = packed.max_error;
    let texture = encode_exr(packed.channels, width, height, opts.compression, path)?;

    let (normals_path, rest_path, sidecar_path) = companion_paths(path);
    let normals = if opts.normals {
        let normals = |fi: usize, out: &mut [f64]| {
            frame_normals(&posed.vertices[fi * n3..(fi + 1) * n3], &model.faces, out)
        };
        let packed = pack(
            &normals,
            v,
            f,
            frame_px,
            opts.precision,
            &normals_path,
            "normals",
        )?;
        let bounds = packed.bounds.clone();
        let bytes = encode_exr(
            packed.channels,
            width,
            height,
            opts.compression,
            &normals_path,
        )?;
        Some((bytes, bounds))
    } else {
        None
    };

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
        normals_texture: normals.as_ref().map(|_| name(&normals_path)),
        rest_mesh: name(&rest_path),
        frame_count: f,
        fps: (opts.fps > 0.0).then_some(opts.fps),
        vertex_count: v,
        width,
        height,
        rows_per_frame: rows,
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
            mesh: name(&rest_path),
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
        bounds: packed.bounds,
        max_error,
        units: "metres",
        axes: "the model file's axes, unchanged (SMPL-family files are +Y up)",
        normals: normals.as_ref().map(|(_, b)| Normals {
            kind: "per-frame vertex normals: area-weighted sum of face normals, unit length; \
                   0 for vertices on no face or only on degenerate faces",
            bounds: b.clone(),
        }),
    };
    let mut json = serde_json::to_vec_pretty(&sidecar)
        .map_err(|e| Error::io(&sidecar_path, std::io::Error::other(e)))?;
    json.push(b'\n');

    // harden: one commit for the whole set (crate::io::OutputSet): all files or none,
    // and the previous set stays untouched on failure.
    let mut set = crate::io::OutputSet::new();
    let mut written = vec![path.to_path_buf()];
    write_bytes(&set.path(path)?, &texture).map_err(|e| set.blame(e))?;
    if let Some((bytes, _)) = &normals {
        write_bytes(&set.path(&normals_path)?, bytes).map_err(|e| set.blame(e))?;
        written.push(normals_path.clone());
    }
    write_obj(
        &set.path(&rest_path)?,
        &MeshFrame {
            vertices: &base,
            faces: &model.faces,
            uvs: model.uvs.as_ref(),
        },
    )
    .map_err(|e| set.blame(e))?;
    written.push(rest_path.clone());
    write_bytes(&set.path(&sidecar_path)?, &json).map_err(|e| set.blame(e))?;
    written.push(sidecar_path.clone());
    set.commit()?;
    Ok(VatReport {
        written,
        frames: f,
        vertices: v,
        width,
        height,
        rows_per_frame: rows,
        texture_bytes: texture.len(),
        max_error,
    })
}

fn check(model: &BodyModel, posed: &Posed, opts: &VatOptions, path: &Path) -> Result<()> {
    let v = model.n_verts();
    let f = posed.n_frames;
    let usage = |msg: String| Err(Error::Usage(format!("{}: {msg}", path.display())));
    if crate::model::extension(path) != "exr" {
        return usage("a vertex-animation texture must be an .exr file".into());
    }
    if f == 0 || v == 0 {
        return usage(format!(
            "nothing to bake ({f} frames of {v} vertices); a VAT needs at least one of each"
        ));
    }
    if posed.vertices.len() != f * v * 3 {
        return usage(format!(
            "{} vertex coordinates do not make {f} frames of the model's {v} vertices",
            posed.vertices.len()
        ));
    }
    if opts.max_width == 0 {
        return usage("the texture's maximum width must be at least 1 pixel".into());
    }
    if !(opts.fps.is_finite() && opts.fps >= 0.0) {
        return usage(format!(
            "frame rate {} is not a positive number (0 = unknown)",
            opts.fps
        ));
    }
    Ok(())
}

/// The rest mesh (V, 3) that `base` names.
fn rest_mesh(model: &BodyModel, base: &OffsetBase) -> Result<Vec<f64>> {
    match base {
        OffsetBase::Template => Ok(model.v_template.clone()),
        OffsetBase::Shaped(c) => {
            if c.len() != model.n_shape_total() || c.iter().any(|x| !x.is_finite()) {
                return Err(Error::Usage(format!(
                    "{}: the offset base needs {2} finite shape coefficients, found {1}",
                    model.source().display(),
                    c.len(),
                    model.n_shape_total()
                )));
            }
            let mut out = vec![0.0; model.v_template.len()];
            kernels::blend(&model.v_template, &model.shapedirs, c, &mut out);
            Ok(out)
        }
    }
}

/// Channel planes of one texture, with the bounds of what they store.
struct Packed {
    channels: [FlatSamples; 3],
    bounds: Bounds,
    max_error: f64,
}

/// A texture sample type.
trait Sample: Copy + Default + Send + Sync {
    fn round(x: f64) -> Self;
    fn value(self) -> f64;
    fn planes(r: Vec<Self>, g: Vec<Self>, b: Vec<Self>) -> [FlatSamples; 3];
}

impl Sample for f32 {
    fn round(x: f64) -> f32 {
        x as f32
    }
    fn value(self) -> f64 {
        self as f64
    }
    fn planes(r: Vec<f32>, g: Vec<f32>, b: Vec<f32>) -> [FlatSamples; 3] {
        [
            FlatSamples::F32(r),
            FlatSamples::F32(g),
            FlatSamples::F32(b),
        ]
    }
}

impl Sample for f16 {
    fn round(x: f64) -> f16 {
        // Straight from f64: rounding through f32 first could round twice.
        f16::from_f64(x)
    }
    fn value(self) -> f64 {
        self.to_f64()
    }
    fn planes(r: Vec<f16>, g: Vec<f16>, b: Vec<f16>) -> [FlatSamples; 3] {
        [
            FlatSamples::F16(r),
            FlatSamples::F16(g),
            FlatSamples::F16(b),
        ]
    }
}

/// Per frame: min, max, largest rounding error, first value that overflows.
type Stats = ([f64; 3], [f64; 3], f64, Option<f64>);

/// Fills the (V, 3) values of one frame.
type FrameSource<'a> = dyn Fn(usize, &mut [f64]) + Sync + 'a;

/// Scatter the (V, 3) values that `source` gives for each of `f` frames
/// into three planes of `frame_px` pixels per frame, rounded to `precision`.
fn pack(
    source: &FrameSource,
    v: usize,
    f: usize,
    frame_px: usize,
    precision: VatPrecision,
    path: &Path,
    what: &str,
) -> Result<Packed> {
    let (planes, stats) = match precision {
        VatPrecision::F32 => pack_as::<f32>(source, v, f, frame_px),
        VatPrecision::F16 => pack_as::<f16>(source, v, f, frame_px),
    };
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut err = 0.0f64;
    for (fi, (l, h, e, bad)) in stats.into_iter().enumerate() {
        if let Some(x) = bad {
            return Err(Error::Unsupported {
                path: path.to_path_buf(),
                detail: format!(
                    "{what} of frame {fi}: the value {x} does not fit the texture's sample type \
                     (float16 holds at most 65504; use float32)"
                ),
            });
        }
        for c in 0..3 {
            lo[c] = lo[c].min(l[c]);
            hi[c] = hi[c].max(h[c]);
        }
        err = err.max(e);
    }
    Ok(Packed {
        channels: planes,
        bounds: Bounds { min: lo, max: hi },
        max_error: err,
    })
}

fn pack_as<T: Sample>(
    source: &FrameSource,
    v: usize,
    f: usize,
    frame_px: usize,
) -> ([FlatSamples; 3], Vec<Stats>) {
    let n = f * frame_px;
    let (mut pr, mut pg, mut pb) = (
        vec![T::default(); n],
        vec![T::default(); n],
        vec![T::default(); n],
    );
    let stats = pr
        .par_chunks_exact_mut(frame_px)
        .zip(pg.par_chunks_exact_mut(frame_px))
        .zip(pb.par_chunks_exact_mut(frame_px))
        .enumerate()
        .map_init(
            || vec![0.0; 3 * v],
            |src, (fi, ((r, g), b))| {
                source(fi, src);
                let mut lo = [f64::INFINITY; 3];
                let mut hi = [f64::NEG_INFINITY; 3];
                let (mut err, mut bad) = (0.0f64, None);
                let planes = [r, g, b];
                for (c, plane) in planes.into_iter().enumerate() {
                    for (i, out) in plane[..v].iter_mut().enumerate() {
                        let x = src[3 * i + c];
                        let s = T::round(x);
                        let sv = s.value();
                        if !sv.is_finite() && bad.is_none() {
                            bad = Some(x);
                        }
                        lo[c] = lo[c].min(sv);
                        hi[c] = hi[c].max(sv);
                        err = err.max((sv - x).abs());
                        *out = s;
                    }
                }
                (lo, hi, err, bad)
            },
        )
        .collect();
    (T::planes(pr, pg, pb), stats)
}

/// Encode three planes as an RGB EXR in memory. Scan lines are written in
/// increasing order so parallel compression still gives the same bytes.
fn encode_exr(
    planes: [FlatSamples; 3],
    width: usize,
    height: usize,
    compression: VatCompression,
    path: &Path,
) -> Result<Vec<u8>> {
    let [r, g, b] = planes;
    let mut list = SmallVec::new();
    list.push(AnyChannel::new("R", r));
    list.push(AnyChannel::new("G", g));
    list.push(AnyChannel::new("B", b));
    let encoding = Encoding {
        compression: match compression {
            VatCompression::None => Compression::Uncompressed,
            VatCompression::Zip => Compression::ZIP16,
        },
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    let layer = Layer::new(
        (width, height),
        LayerAttributes::default(),
        encoding,
        AnyChannels::sort(list),
    );
    let image = Image::from_layer(layer);
    let mut out = Cursor::new(Vec::new());
    let w = image.write();
    let w = if compression == VatCompression::None {
        // Nothing to compress: threads would only add synchronisation.
        w.non_parallel()
    } else {
        w
    };
    w.to_buffered(&mut out).map_err(|e| Error::Unsupported {
        path: path.to_path_buf(),
        detail: format!("the EXR encoder refused the texture: {e}"),
    })?;
    Ok(out.into_inner())
}

/// Per-frame unit vertex normals (F, V, 3) of (F, V, 3) `vertices`.
pub fn vertex_normals(vertices: &[f64], faces: &[[u32; 3]], v: usize) -> Vec<f64> {
    let mut out = vec![0.0; vertices.len()];
    out.par_chunks_exact_mut(3 * v)
        .zip(vertices.par_chunks_exact(3 * v))
        .for_each(|(n, p)| frame_normals(p, faces, n));
    out
}

/// Unit vertex normals (V, 3) of one frame: each vertex sums the cross
/// products of its faces (area-weighted normals), then normalises; 0 where
/// that sum is 0. Face indices must be < V (checked by [`BodyModel::new`]).
pub fn frame_normals(p: &[f64], faces: &[[u32; 3]], n: &mut [f64]) {
    // Whole points, so each face costs three bounds checks, not nine.
    let pts: Vec<[f64; 3]> = p.chunks_exact(3).map(|q| [q[0], q[1], q[2]]).collect();
    let mut acc = vec![[0.0f64; 3]; pts.len()];
    for t in faces {
        let [a, b, c] = t.map(|i| i as usize);
        let (pa, pb, pc) = (pts[a], pts[b], pts[c]);
        let e1 = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
        let e2 = [pc[0] - pa[0], pc[1] - pa[1], pc[2] - pa[2]];
        let x = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        for i in [a, b, c] {
            let q = &mut acc[i];
            q[0] += x[0];
            q[1] += x[1];
            q[2] += x[2];
        }
    }
    for (out, q) in n.chunks_exact_mut(3).zip(&acc) {
        let l = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
        if l > 0.0 && l.is_finite() {
            out.iter_mut().zip(q).for_each(|(o, x)| *o = x / l);
        } else {
            out.fill(0.0);
        }
    }
}

fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes).map_err(werr(path)))
}

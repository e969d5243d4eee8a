//! UsdSkel writer: reads only the [`Avatar`] and writes a `.usda` layer,
//! or a `.usdz` package holding that layer.
//!
//! Layout (prim paths):
//! - `/Body` `SkelRoot`, the stage's default prim; carries the axis/unit
//!   conversion as xformOps (`rotateX = 90` for `--up z`, `scale` for
//!   `--units cm`) and `customData.bodyport` (family, betas, what each
//!   blend shape is).
//! - `/Body/Skeleton` `Skeleton` (+ SkelBindingAPI): joint paths, original
//!   `jointNames`, world `bindTransforms` = Translate(J_k), local
//!   `restTransforms`; `skel:animationSource` (a `clip` variant set when
//!   there are several clips).
//! - `/Body/Mesh` `Mesh` (+ SkelBindingAPI): the model's vertices in the
//!   bind pose, UVs face-varying, `primvars:skel:jointIndices/jointWeights`
//!   (elementSize = influences), identity `geomBindTransform`, the blend
//!   shapes `/Body/Mesh/<name>` (sparse `pointIndices` where smaller).
//! - `/Body/Animations/<clip>` `SkelAnimation` per clip (time code i =
//!   frame i), or `/Body/Animations/pose`: one time sample at 0 (Blender's
//!   importer ignores untimed SkelAnimation values).
//!
//! Everything below `/Body` is in model space (metres, Y-up); stage
//! metadata says what the file space is.

mod names;
mod stage;
mod text;
mod usdz;

use crate::error::{Error, Result};
use crate::rig::Avatar;

pub use stage::{ANIMATIONS, MESH, ROOT, SKELETON};
pub use usdz::ALIGNMENT as USDZ_ALIGNMENT;

/// What the USD writer produced.
#[derive(Debug, Clone, Default)]
pub struct UsdReport {
    /// File size in bytes.
    pub bytes: usize,
    /// Blend shapes written.
    pub blend_shapes: usize,
    /// Blend shapes stored with sparse `pointIndices`.
    pub sparse_blend_shapes: usize,
    /// `SkelAnimation` clips written (a pose is not counted).
    pub animations: usize,
    /// Time samples over all clips.
    pub time_samples: usize,
    /// Joints of the skeleton.
    pub joints: usize,
    /// Mesh points (the model's vertices; UV seams are face-varying).
    pub points: usize,
}

/// Container of the written file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UsdContainer {
    /// Text layer `.usda`.
    Usda,
    /// Zip package `.usdz` (uncompressed, 64-byte aligned) holding `body.usda`.
    Usdz,
}

/// Name of the root layer inside a `.usdz` (fixed, so bytes do not depend on the output name).
pub const USDZ_ROOT_LAYER: &str = "body.usda";

/// The `.usda` text of `avatar`.
pub fn to_usda(avatar: &Avatar) -> Result<(String, UsdReport)> {
    stage::usda(avatar)
}

/// Serialise `avatar` into `container` bytes.
pub fn to_bytes(avatar: &Avatar, container: UsdContainer) -> Result<(Vec<u8>, UsdReport)> {
    let (text, mut report) = stage::usda(avatar)?;
    let bytes = match container {
        UsdContainer::Usda => text.into_bytes(),
        UsdContainer::Usdz => usdz::package(&[(USDZ_ROOT_LAYER, text.as_bytes())])?,
    };
    report.bytes = bytes.len();
    Ok((bytes, report))
}

/// Write `avatar` as `.usda` or `.usdz`, atomically (the binary `.usdc`
/// is refused when the output is parsed: [`crate::export::Output`]).
pub fn write(avatar: &Avatar, out: &crate::export::Output) -> Result<UsdReport> {
    use crate::export::Format;
    let path = &out.path;
    let container = match out.format {
        Format::Usda => UsdContainer::Usda,
        Format::Usdz => UsdContainer::Usdz,
        _ => return Err(Error::output(path, "a USD output is .usda or .usdz")),
    };
    let (bytes, report) = to_bytes(avatar, container)?;
    crate::io::write_bytes_atomic(path, &bytes)?;
    Ok(report)
}

//! Vertex caches of evaluated frames: vertex-animation textures (OpenEXR)
//! with a JSON sidecar.
//!
//! (Stub: being written.)

use std::path::Path;

use crate::error::{Error, Result};
use crate::eval::Posed;
use crate::model::BodyModel;

/// Options of a vertex-animation texture.
#[derive(Debug, Clone, Default)]
pub struct VatOptions {
    /// Output frame rate (written to the sidecar).
    pub fps: f64,
}

/// What the VAT writer produced.
#[derive(Debug, Clone, Default)]
pub struct VatReport {
    /// Files written.
    pub written: Vec<std::path::PathBuf>,
}

/// Write `posed` frames of `model` as an EXR vertex-animation texture plus sidecar.
pub fn write_vat(
    model: &BodyModel,
    posed: &Posed,
    opts: &VatOptions,
    path: &Path,
) -> Result<VatReport> {
    let _ = (model, posed, opts);
    Err(Error::Unsupported {
        path: path.to_path_buf(),
        detail: "EXR output is not implemented yet".into(),
    })
}

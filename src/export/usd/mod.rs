//! UsdSkel writer: reads only the [`Avatar`].
//!
//! (Stub: being written.)

use std::path::Path;

use crate::error::{Error, Result};
use crate::rig::Avatar;

/// What the USD writer produced.
#[derive(Debug, Clone, Default)]
pub struct UsdReport {
    /// File size in bytes.
    pub bytes: usize,
    /// Blend shapes written.
    pub blend_shapes: usize,
}

/// Write `avatar` as `.usda` or `.usdz`, atomically.
pub fn write(avatar: &Avatar, path: &Path) -> Result<UsdReport> {
    let _ = avatar;
    Err(Error::Unsupported {
        path: path.to_path_buf(),
        detail: "USD output is not implemented yet".into(),
    })
}

//! `.npy` arrays and `.npz` archives: reading into [`ArrayMap`] and
//! writing float32 results.
//!
//! (Stub: the full reader is being written.)

use std::path::Path;

use super::arrays::{Array, ArrayMap};
use crate::error::{Error, Result};

/// Read every entry of an `.npz` archive; object arrays are skipped.
pub fn read_npz(path: &Path) -> Result<ArrayMap> {
    Err(Error::Unsupported {
        path: path.to_path_buf(),
        detail: "npz reading is not implemented yet".into(),
    })
}

/// Read one `.npy` file.
pub fn read_npy(path: &Path) -> Result<Array> {
    Err(Error::Unsupported {
        path: path.to_path_buf(),
        detail: "npy reading is not implemented yet".into(),
    })
}

/// Write a float32 `.npy` file (C order) atomically.
pub fn write_npy_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    let _ = (shape, data);
    Err(Error::Unsupported {
        path: path.to_path_buf(),
        detail: "npy writing is not implemented yet".into(),
    })
}

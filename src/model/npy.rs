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

/// Parse the bytes of one `.npy` file; `path` names it in errors.
pub fn parse_npy(path: &Path, bytes: &[u8]) -> Result<Array> {
    let _ = bytes;
    read_npy(path)
}

/// Parse the bytes of an `.npz` archive; `path` names it in errors.
pub fn parse_npz(path: &Path, bytes: &[u8]) -> Result<ArrayMap> {
    let _ = bytes;
    read_npz(path)
}

/// Builds an `.npz` archive (stored, uncompressed members, fixed
/// timestamps) so the same arrays always give the same bytes.
#[derive(Debug, Default)]
pub struct NpzWriter {
    members: Vec<(String, Vec<u8>)>,
}

impl NpzWriter {
    /// An empty archive.
    pub fn new() -> Self {
        Self::default()
    }
    /// Add a float64 array.
    pub fn add_f64(&mut self, key: &str, shape: &[usize], data: &[f64]) {
        let _ = (key, shape, data);
    }
    /// Add a float32 array.
    pub fn add_f32(&mut self, key: &str, shape: &[usize], data: &[f32]) {
        let _ = (key, shape, data);
    }
    /// Add an int64 array.
    pub fn add_i64(&mut self, key: &str, shape: &[usize], data: &[i64]) {
        let _ = (key, shape, data);
    }
    /// Add an int32 array.
    pub fn add_i32(&mut self, key: &str, shape: &[usize], data: &[i32]) {
        let _ = (key, shape, data);
    }
    /// Add a unicode (`<U`) string array.
    pub fn add_str(&mut self, key: &str, shape: &[usize], data: &[String]) {
        let _ = (key, shape, data);
    }
    /// Write the archive atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        let _ = &self.members;
        Err(Error::Unsupported {
            path: path.to_path_buf(),
            detail: "npz writing is not implemented yet".into(),
        })
    }
}

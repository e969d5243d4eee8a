//! SMPL / SMPL-H / MANO `.pkl` files (chumpy pickles) into an [`ArrayMap`].
//!
//! (Stub: the full reader is being written.)

use std::path::Path;

use super::arrays::ArrayMap;
use crate::error::{Error, Result};

/// Read the top-level dict of a model pickle as named arrays.
pub fn read_pkl(path: &Path) -> Result<ArrayMap> {
    Err(Error::Unsupported {
        path: path.to_path_buf(),
        detail: "pickle reading is not implemented yet".into(),
    })
}

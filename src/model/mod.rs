//! Stage 1, load: [`BodyModel`] and its readers.
//!
//! Every reader turns its file into an [`ArrayMap`] (named arrays as
//! stored); [`BodyModel::from_arrays`] gives them meaning and checks them.

pub mod arrays;
mod body;
pub mod bodyfile;
// harden: shared dtype decoder and the resource policy
mod dtype;
mod info;
pub mod limits;
pub mod makehuman;
pub mod names;
pub mod npy;
pub mod obj;
pub mod pickle;
pub mod pkl;

use std::path::Path;

pub use arrays::{Array, ArrayData, ArrayMap, CscMatrix, Entry};
pub use body::{
    BodyModel, Dirs, DirsBand, Family, HandPca, HandSide, ModelParts, ShapeKind, ShapeRange,
    SparseRows, Uvs,
};
pub use info::ModelInfo;

use crate::error::{Error, Result};

/// Read the named arrays of a `.pkl` or `.npz` file.
pub fn read_arrays(path: &Path) -> Result<ArrayMap> {
    match extension(path).as_str() {
        "pkl" => pkl::read_pkl(path),
        "npz" => npy::read_npz(path),
        other => Err(Error::Unsupported {
            path: path.to_path_buf(),
            detail: format!(
                "model files are .pkl or .npz, not '.{other}' (MakeHuman folders go through `bodyport convert`)"
            ),
        }),
    }
}

/// Read a body model from a `.pkl` or `.npz` file. The bases of an `.npz`
/// stay in the file's layout and precision (float32 is not widened).
pub fn load(path: &Path) -> Result<BodyModel> {
    let map = match extension(path).as_str() {
        "npz" => npy::read_npz_model(path, &["shapedirs", "posedirs"])?,
        _ => read_arrays(path)?,
    };
    BodyModel::from_arrays_owned(map)
}

/// Read a DMPL file (`dmpls.npz` with `eigvec`) and append it to `model`.
pub fn add_dmpl(model: BodyModel, dmpl: &Path) -> Result<BodyModel> {
    model.with_dmpl(&read_arrays(dmpl)?)
}

/// Lower-case extension of `path`, or "".
pub(crate) fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

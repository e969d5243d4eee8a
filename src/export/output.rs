//! The output of a command: a path and the file kind its name asks for,
//! parsed once from the extension (a trailing `/`, an existing folder or no
//! extension is a folder of OBJ frames).

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::error::{Error, Result};

/// Kinds of output file bodyport writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// float32 array (frames, V, 3).
    Npy,
    /// One Wavefront OBJ mesh.
    Obj,
    /// One binary PLY mesh.
    Ply,
    /// A folder of OBJ frames (or of batch outputs).
    Folder,
    /// An OpenEXR vertex-animation texture with its sidecar files.
    Exr,
    /// Binary glTF.
    Glb,
    /// glTF JSON with an embedded buffer.
    Gltf,
    /// UsdSkel text.
    Usda,
    /// UsdSkel package.
    Usdz,
}

impl Format {
    /// Every output with what writes it, for messages.
    pub const LIST: &'static str = ".npy, .obj, .ply or a folder (pose, bake), .exr (bake), \
        .glb, .gltf, .usda or .usdz (export)";

    /// The extension, without the dot ("" for a folder).
    pub fn extension(self) -> &'static str {
        match self {
            Format::Npy => "npy",
            Format::Obj => "obj",
            Format::Ply => "ply",
            Format::Folder => "",
            Format::Exr => "exr",
            Format::Glb => "glb",
            Format::Gltf => "gltf",
            Format::Usda => "usda",
            Format::Usdz => "usdz",
        }
    }

    /// True for the kinds that hold exactly one frame.
    pub fn single_frame(self) -> bool {
        matches!(self, Format::Obj | Format::Ply)
    }
}

/// An output path with its kind.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Output {
    /// The path as given.
    pub path: PathBuf,
    /// What its name asks for.
    pub format: Format,
}

impl Output {
    /// Parse `path`: the extension decides the kind.
    pub fn new(path: impl Into<PathBuf>) -> Result<Output> {
        let path = path.into();
        let text = path.to_string_lossy();
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        let format =
            if text.ends_with('/') || text.ends_with(std::path::MAIN_SEPARATOR) || path.is_dir() {
                Format::Folder
            } else {
                match ext.as_str() {
                    "" => Format::Folder,
                    "npy" => Format::Npy,
                    "obj" => Format::Obj,
                    "ply" => Format::Ply,
                    "exr" => Format::Exr,
                    "glb" => Format::Glb,
                    "gltf" => Format::Gltf,
                    "usda" => Format::Usda,
                    "usdz" => Format::Usdz,
                    "usdc" => {
                        return Err(Error::output(
                            &path,
                            "the binary .usdc is not written: write .usda and convert it with \
                         `usdcat body.usda -o body.usdc`",
                        ))
                    }
                    "fbx" => {
                        return Err(Error::output(
                            &path,
                            format!(
                                "FBX is not written: export .glb and import it with the bodyport \
                             Blender add-on, then use Blender's FBX exporter (outputs: {})",
                                Format::LIST
                            ),
                        ))
                    }
                    e => {
                        return Err(Error::output(
                            &path,
                            format!("'.{e}' is not an output bodyport writes ({})", Format::LIST),
                        ))
                    }
                }
            };
        Ok(Output { path, format })
    }

    /// The path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Refuse kinds that `command` does not write.
    pub fn expect(&self, command: &str, allowed: &[Format]) -> Result<()> {
        if allowed.contains(&self.format) {
            return Ok(());
        }
        let list: Vec<String> = allowed
            .iter()
            .map(|f| match f {
                Format::Folder => "a folder".to_string(),
                f => format!(".{}", f.extension()),
            })
            .collect();
        Err(Error::output(
            &self.path,
            format!(
                "{command} writes {}; this is {}",
                list.join(", "),
                match self.format {
                    Format::Folder => "a folder".to_string(),
                    f => format!("a .{} file", f.extension()),
                }
            ),
        ))
    }
}

impl FromStr for Output {
    type Err = Error;
    fn from_str(s: &str) -> Result<Output> {
        Output::new(s)
    }
}

impl fmt::Display for Output {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.path.display().fmt(f)
    }
}

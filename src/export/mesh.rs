//! Plain mesh outputs of one evaluated frame: `.obj`, `.ply` (folders of
//! OBJ frames and `.npy` arrays: [`super::frames`]).
//! Coordinates are written as given (the model's own axes, metres), with
//! the shortest decimal form that reads back to the same f32, so files are
//! byte-identical across runs.

use std::io::Write;
use std::path::Path;

use super::frames::MeshUvs;
use crate::error::Result;
use crate::io::{werr, write_atomic};

/// One mesh frame to write.
#[derive(Debug, Clone, Copy)]
pub struct MeshFrame<'a> {
    /// Vertices (V, 3).
    pub vertices: &'a [f64],
    /// Triangles.
    pub faces: &'a [[u32; 3]],
    /// Texture coordinates, if any.
    pub uvs: Option<MeshUvs<'a>>,
}

/// Write a Wavefront OBJ (with `vt` and `f v/vt` when UVs exist).
pub fn write_obj(path: &Path, m: &MeshFrame) -> Result<()> {
    write_atomic(path, |w| {
        let e = werr(path);
        writeln!(w, "# written by bodyport {}", env!("CARGO_PKG_VERSION")).map_err(&e)?;
        for p in m.vertices.chunks_exact(3) {
            writeln!(w, "v {} {} {}", p[0] as f32, p[1] as f32, p[2] as f32).map_err(&e)?;
        }
        match m.uvs {
            Some(uv) => {
                for t in uv.vt {
                    writeln!(w, "vt {} {}", t[0] as f32, t[1] as f32).map_err(&e)?;
                }
                for (f, t) in m.faces.iter().zip(uv.ft) {
                    writeln!(
                        w,
                        "f {}/{} {}/{} {}/{}",
                        f[0] + 1,
                        t[0] + 1,
                        f[1] + 1,
                        t[1] + 1,
                        f[2] + 1,
                        t[2] + 1
                    )
                    .map_err(&e)?;
                }
            }
            None => {
                for f in m.faces {
                    writeln!(w, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1).map_err(&e)?;
                }
            }
        }
        Ok(())
    })
}

/// Write a binary little-endian PLY with float vertices and int faces.
pub fn write_ply(path: &Path, m: &MeshFrame) -> Result<()> {
    write_atomic(path, |w| {
        let e = werr(path);
        let nv = m.vertices.len() / 3;
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment written by bodyport\n\
             element vertex {nv}\nproperty float x\nproperty float y\nproperty float z\n\
             element face {}\nproperty list uchar int vertex_indices\nend_header\n",
            m.faces.len()
        )
        .map_err(&e)?;
        for x in m.vertices {
            w.write_all(&(*x as f32).to_le_bytes()).map_err(&e)?;
        }
        for f in m.faces {
            w.write_all(&[3u8]).map_err(&e)?;
            for &i in f {
                w.write_all(&(i as i32).to_le_bytes()).map_err(&e)?;
            }
        }
        Ok(())
    })
}

//! Vertex maps between topologies: a sparse matrix M (V_model × V_source)
//! that expresses each model vertex from source vertices, `v = M · s`.
//!
//! File layout: exactly what `scipy.sparse.save_npz` writes for a CSR
//! matrix, so `scipy.sparse.load_npz` reads it: `format` = "csr", `shape`
//! (2,) int64 = (V_model, V_source), `data` (nnz,) float64, `indices`
//! (nnz,) int32 (source vertex of each entry), `indptr` (V_model + 1,)
//! int32. `bodyport map` adds `distance` (V_model,) float64, the distance
//! from each model vertex to the source surface point it was projected on.

use std::path::Path;

use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::model::arrays::shape_str;
use crate::model::npy::NpzWriter;

/// A vertex map in CSR form.
#[derive(Debug, Clone, PartialEq)]
pub struct VertexMap {
    /// Model vertices (rows).
    pub rows: usize,
    /// Source vertices (columns).
    pub cols: usize,
    /// Row starts, rows + 1.
    pub indptr: Vec<usize>,
    /// Source vertex of each entry.
    pub indices: Vec<usize>,
    /// Weights.
    pub data: Vec<f64>,
    /// Projection distance per row, when computed by [`project`].
    pub distance: Option<Vec<f64>>,
}

impl VertexMap {
    /// `out = M · src`, both (·, 3) row-major.
    pub fn apply(&self, src: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; 3 * self.rows];
        for r in 0..self.rows {
            for e in self.indptr[r]..self.indptr[r + 1] {
                let (c, w) = (self.indices[e], self.data[e]);
                for d in 0..3 {
                    out[3 * r + d] += w * src[3 * c + d];
                }
            }
        }
        out
    }

    /// Write in the scipy CSR layout (module doc).
    pub fn write(&self, path: &Path) -> Result<()> {
        let mut w = NpzWriter::new();
        let to_i32 = |v: &[usize], what: &str| -> Result<Vec<i32>> {
            v.iter()
                .map(|&x| {
                    i32::try_from(x).map_err(|_| {
                        Error::Usage(format!("{}: {what} {x} exceeds int32", path.display()))
                    })
                })
                .collect()
        };
        w.add_f64("data", &[self.data.len()], &self.data);
        w.add_i32(
            "indices",
            &[self.indices.len()],
            &to_i32(&self.indices, "index")?,
        );
        w.add_i32(
            "indptr",
            &[self.indptr.len()],
            &to_i32(&self.indptr, "offset")?,
        );
        w.add_str("format", &[], &["csr".to_string()]);
        w.add_i64("shape", &[2], &[self.rows as i64, self.cols as i64]);
        if let Some(d) = &self.distance {
            w.add_f64("distance", &[d.len()], d);
        }
        w.write(path)
    }

    /// Read a map written by [`VertexMap::write`] or `scipy.sparse.save_npz`.
    pub fn read(path: &Path) -> Result<VertexMap> {
        let map = crate::model::npy::read_npz(path)?;
        if map.has("format") {
            let f = map.text("format", "\"csr\"")?;
            if f.trim() != "csr" {
                return Err(map.bad(
                    "format",
                    "\"csr\" (save a scipy matrix with .tocsr() first)",
                    format!("{f:?}"),
                ));
            }
        }
        let (_, shape) = map.ints("shape", "(2,) integers (rows, cols)", |s| s == [2])?;
        if shape.iter().any(|&x| x <= 0) {
            return Err(map.bad("shape", "positive (rows, cols)", format!("{shape:?}")));
        }
        let (rows, cols) = (shape[0] as usize, shape[1] as usize);
        let (_, data) = map.floats("data", "(nnz,) float weights", |s| s.len() == 1)?;
        let nnz = data.len();
        let (_, indices) = map.ints("indices", "(nnz,) column indices", |s| s == [nnz])?;
        let (_, indptr) = map.ints("indptr", "(rows + 1,) row offsets", |s| s == [rows + 1])?;
        let ok_ptr = indptr.first() == Some(&0)
            && indptr.last() == Some(&(nnz as i64))
            && indptr.windows(2).all(|w| w[0] <= w[1]);
        if !ok_ptr {
            return Err(map.bad(
                "indptr",
                format!("non-decreasing offsets from 0 to nnz = {nnz}"),
                "other values",
            ));
        }
        if let Some(&bad) = indices.iter().find(|&&c| c < 0 || c as usize >= cols) {
            return Err(map.bad(
                "indices",
                format!(
                    "column indices below {cols} (shape {})",
                    shape_str(&[rows, cols])
                ),
                format!("{bad}"),
            ));
        }
        Ok(VertexMap {
            rows,
            cols,
            indptr: indptr.iter().map(|&x| x as usize).collect(),
            indices: indices.iter().map(|&x| x as usize).collect(),
            data,
            distance: None,
        })
    }
}

/// Summary of a projection.
#[derive(Debug, Clone, Serialize)]
pub struct MapReport {
    /// Rows (destination vertices).
    pub rows: usize,
    /// Columns (source vertices).
    pub cols: usize,
    /// Largest projection distance, metres.
    pub max_distance_m: f64,
    /// Mean projection distance.
    pub mean_distance_m: f64,
    /// RMS projection distance.
    pub rms_distance_m: f64,
}

impl VertexMap {
    /// Distance statistics (zeros when unknown).
    pub fn report(&self) -> MapReport {
        let d = self.distance.as_deref().unwrap_or(&[]);
        let n = d.len().max(1) as f64;
        MapReport {
            rows: self.rows,
            cols: self.cols,
            max_distance_m: d.iter().copied().fold(0.0, f64::max),
            mean_distance_m: d.iter().sum::<f64>() / n,
            rms_distance_m: (d.iter().map(|x| x * x).sum::<f64>() / n).sqrt(),
        }
    }
}

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Closest point of triangle (a, b, c) to p, as barycentric weights
/// (Ericson, Real-Time Collision Detection §5.1.5, region by region).
pub fn closest_on_triangle(p: V3, a: V3, b: V3, c: V3) -> [f64; 3] {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return [1.0, 0.0, 0.0];
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return [0.0, 1.0, 0.0];
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return [1.0 - v, v, 0.0];
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return [0.0, 0.0, 1.0];
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return [1.0 - w, 0.0, w];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return [0.0, 1.0 - w, w];
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    [1.0 - v - w, v, w]
}

/// Project every point of `dst` (N, 3) onto the triangle surface
/// (`src` (M, 3), `faces`): each row holds the three barycentric weights
/// of the closest surface point.
pub fn project(dst: &[f64], src: &[f64], faces: &[[u32; 3]]) -> Result<VertexMap> {
    let m = src.len() / 3;
    if faces.is_empty() {
        return Err(Error::Usage(
            "the source model has no faces to project onto".into(),
        ));
    }
    let pt = |i: usize| -> V3 { [src[3 * i], src[3 * i + 1], src[3 * i + 2]] };
    // Uniform grid over the triangles' bounding boxes.
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut edge = 0.0;
    for f in faces {
        for (a, b) in [(0, 1), (1, 2), (2, 0)] {
            let d = sub(pt(f[a] as usize), pt(f[b] as usize));
            edge += dot(d, d).sqrt();
        }
    }
    for i in 0..m {
        for d in 0..3 {
            lo[d] = lo[d].min(src[3 * i + d]);
            hi[d] = hi[d].max(src[3 * i + d]);
        }
    }
    let h = (2.0 * edge / (3 * faces.len()) as f64).max(1e-9);
    let dims: [usize; 3] =
        std::array::from_fn(|d| (((hi[d] - lo[d]) / h).floor() as usize + 1).clamp(1, 512));
    let cell_of = |p: V3, d: usize| -> isize { ((p[d] - lo[d]) / h).floor() as isize };
    let idx = |c: [usize; 3]| (c[2] * dims[1] + c[1]) * dims[0] + c[0];
    let mut cells: Vec<Vec<u32>> = vec![Vec::new(); dims[0] * dims[1] * dims[2]];
    for (t, f) in faces.iter().enumerate() {
        let ps = [pt(f[0] as usize), pt(f[1] as usize), pt(f[2] as usize)];
        let mut a = [0usize; 3];
        let mut b = [0usize; 3];
        for d in 0..3 {
            let mn = ps.iter().map(|p| p[d]).fold(f64::INFINITY, f64::min);
            let mx = ps.iter().map(|p| p[d]).fold(f64::NEG_INFINITY, f64::max);
            a[d] = cell_of([mn; 3], d).clamp(0, dims[d] as isize - 1) as usize;
            b[d] = cell_of([mx; 3], d).clamp(0, dims[d] as isize - 1) as usize;
        }
        for z in a[2]..=b[2] {
            for y in a[1]..=b[1] {
                for x in a[0]..=b[0] {
                    cells[idx([x, y, z])].push(t as u32);
                }
            }
        }
    }
    let n = dst.len() / 3;
    let rows: Vec<([usize; 3], [f64; 3], f64)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let p = [dst[3 * i], dst[3 * i + 1], dst[3 * i + 2]];
            let home: [isize; 3] = std::array::from_fn(|d| cell_of(p, d));
            let mut best = (f64::INFINITY, 0usize, [1.0, 0.0, 0.0]);
            let mut seen = std::collections::HashSet::new();
            let max_r = dims.iter().copied().max().unwrap_or(1) as isize
                + home.iter().map(|x| x.abs()).max().unwrap_or(0);
            for r in 0..=max_r {
                for z in home[2] - r..=home[2] + r {
                    for y in home[1] - r..=home[1] + r {
                        for x in home[0] - r..=home[0] + r {
                            let shell = (x - home[0])
                                .abs()
                                .max((y - home[1]).abs())
                                .max((z - home[2]).abs());
                            if shell != r {
                                continue;
                            }
                            let c = [x, y, z];
                            if (0..3).any(|d| c[d] < 0 || c[d] >= dims[d] as isize) {
                                continue;
                            }
                            for &t in &cells[idx([x as usize, y as usize, z as usize])] {
                                if !seen.insert(t) {
                                    continue;
                                }
                                let f = faces[t as usize];
                                let (a, b, cc) =
                                    (pt(f[0] as usize), pt(f[1] as usize), pt(f[2] as usize));
                                let w = closest_on_triangle(p, a, b, cc);
                                let q: V3 = std::array::from_fn(|d| {
                                    w[0] * a[d] + w[1] * b[d] + w[2] * cc[d]
                                });
                                let dd = dot(sub(p, q), sub(p, q));
                                if dd < best.0 || (dd == best.0 && (t as usize) < best.1) {
                                    best = (dd, t as usize, w);
                                }
                            }
                        }
                    }
                }
                // Cells of later shells are at least r·h away.
                if best.0.is_finite() && best.0.sqrt() <= r as f64 * h {
                    break;
                }
            }
            let f = faces[best.1];
            (
                [f[0] as usize, f[1] as usize, f[2] as usize],
                best.2,
                best.0.sqrt(),
            )
        })
        .collect();
    let mut map = VertexMap {
        rows: n,
        cols: m,
        indptr: vec![0],
        indices: Vec::with_capacity(3 * n),
        data: Vec::with_capacity(3 * n),
        distance: Some(rows.iter().map(|r| r.2).collect()),
    };
    for (vs, w, _) in &rows {
        // Sorted columns, zero weights dropped, as scipy's canonical CSR.
        let mut e: Vec<(usize, f64)> = vs.iter().copied().zip(w.iter().copied()).collect();
        e.sort_by_key(|x| x.0);
        let mut merged: Vec<(usize, f64)> = Vec::new();
        for (c, x) in e {
            match merged.last_mut() {
                Some(l) if l.0 == c => l.1 += x,
                _ => merged.push((c, x)),
            }
        }
        for (c, x) in merged {
            if x != 0.0 {
                map.indices.push(c);
                map.data.push(x);
            }
        }
        map.indptr.push(map.indices.len());
    }
    Ok(map)
}

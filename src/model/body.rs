//! [`BodyModel`]: everything needed to evaluate M(θ, β), checked once when
//! it is built so that evaluation and writers never meet an inconsistent
//! model.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use serde::Serialize;

use super::arrays::{first_index, ArrayMap, CscMatrix, OwnedFloats};
use super::names;
use crate::error::{Error, Result};

/// Which member of the SMPL family a model is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Family {
    /// SMPL: 24 joints, 207 pose features.
    #[serde(rename = "SMPL")]
    Smpl,
    /// SMPL-H (SMPL + MANO hands): 52 joints, 459 pose features.
    #[serde(rename = "SMPL-H")]
    SmplH,
    /// SMPL-X: 55 joints, 486 pose features, expression space.
    #[serde(rename = "SMPL-X")]
    SmplX,
    /// MANO hand: 16 joints, 135 pose features.
    #[serde(rename = "MANO")]
    Mano,
    /// Any other skeleton evaluated the same way (e.g. the MakeHuman sample).
    #[serde(rename = "custom")]
    Custom,
}

impl Family {
    /// Display name, as in papers.
    pub fn name(self) -> &'static str {
        match self {
            Family::Smpl => "SMPL",
            Family::SmplH => "SMPL-H",
            Family::SmplX => "SMPL-X",
            Family::Mano => "MANO",
            Family::Custom => "custom",
        }
    }

    /// Parse a display name (case-insensitive, dash optional).
    pub fn parse(s: &str) -> Option<Family> {
        match s.to_ascii_lowercase().replace(['-', '_', '+'], "").as_str() {
            "smpl" => Some(Family::Smpl),
            "smplh" => Some(Family::SmplH),
            "smplx" => Some(Family::SmplX),
            "mano" => Some(Family::Mano),
            "custom" => Some(Family::Custom),
            _ => None,
        }
    }

    /// The family whose skeleton has `k` joints.
    pub fn from_joint_count(k: usize) -> Family {
        match k {
            24 => Family::Smpl,
            52 => Family::SmplH,
            55 => Family::SmplX,
            16 => Family::Mano,
            _ => Family::Custom,
        }
    }

    /// Standard joint names, when the family has them.
    pub fn joint_names(self) -> Option<Vec<String>> {
        match self {
            Family::Smpl => Some(names::smpl()),
            Family::SmplH => Some(names::smplh()),
            Family::SmplX => Some(names::smplx()),
            Family::Mano => Some(names::mano()),
            Family::Custom => None,
        }
    }
}

/// What a range of shape-basis columns controls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ShapeKind {
    /// Identity shape β.
    Shape,
    /// Facial expression ψ (SMPL-X).
    Expression,
    /// DMPL soft-tissue dynamics.
    Dmpl,
}

impl ShapeKind {
    /// Integer code used in the bodyport model file.
    pub fn code(self) -> i64 {
        match self {
            ShapeKind::Shape => 0,
            ShapeKind::Expression => 1,
            ShapeKind::Dmpl => 2,
        }
    }

    /// Inverse of [`ShapeKind::code`].
    pub fn from_code(c: i64) -> Option<ShapeKind> {
        match c {
            0 => Some(ShapeKind::Shape),
            1 => Some(ShapeKind::Expression),
            2 => Some(ShapeKind::Dmpl),
            _ => None,
        }
    }
}

/// A contiguous range of shape-basis components.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ShapeRange {
    /// What the components control.
    pub kind: ShapeKind,
    /// First component.
    pub start: usize,
    /// Number of components.
    pub len: usize,
}

/// A sparse matrix in compressed sparse row form.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseRows {
    /// Number of rows.
    pub rows: usize,
    /// Number of columns.
    pub cols: usize,
    /// Row start offsets, `rows + 1` of them.
    pub indptr: Vec<usize>,
    /// Column of each entry.
    pub indices: Vec<u32>,
    /// Value of each entry.
    pub values: Vec<f64>,
}

impl SparseRows {
    /// The entries of row `r` as (column, value).
    pub fn row(&self, r: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let (a, b) = (self.indptr[r], self.indptr[r + 1]);
        self.indices[a..b]
            .iter()
            .zip(&self.values[a..b])
            .map(|(&c, &v)| (c as usize, v))
    }

    /// The columns of row `r` whose value is positive (a vertex's weighting
    /// joints, for the skinning weights), in stored order.
    pub fn positive_columns(&self, r: usize) -> Vec<usize> {
        self.row(r)
            .filter(|&(_, w)| w > 0.0)
            .map(|(c, _)| c)
            .collect()
    }

    /// Number of stored entries in row `r`.
    pub fn row_len(&self, r: usize) -> usize {
        self.indptr[r + 1] - self.indptr[r]
    }

    /// Build from a dense row-major matrix, dropping exact zeros.
    pub fn from_dense(rows: usize, cols: usize, dense: &[f64]) -> SparseRows {
        let mut m = SparseRows {
            rows,
            cols,
            indptr: vec![0],
            indices: Vec::new(),
            values: Vec::new(),
        };
        for r in 0..rows {
            for c in 0..cols {
                let v = dense[r * cols + c];
                if v != 0.0 {
                    m.indices.push(c as u32);
                    m.values.push(v);
                }
            }
            m.indptr.push(m.values.len());
        }
        m
    }

    /// Dense row-major copy.
    pub fn to_dense(&self) -> Vec<f64> {
        let mut d = vec![0.0; self.rows * self.cols];
        for r in 0..self.rows {
            for (c, v) in self.row(r) {
                d[r * self.cols + c] += v;
            }
        }
        d
    }

    /// Convert a scipy CSC matrix, checking its index arrays.
    pub fn from_csc(m: &CscMatrix, path: &Path, key: &str) -> Result<SparseRows> {
        let (rows, cols) = m.shape;
        let bad = |what: String| {
            Error::bad(
                path,
                key,
                "a consistent CSC sparse matrix (indptr of cols+1 non-decreasing offsets, row indices < rows)",
                what,
            )
        };
        if m.indptr.len() != cols + 1 {
            return Err(bad(format!(
                "indptr of length {} for {cols} columns",
                m.indptr.len()
            )));
        }
        if m.indices.len() != m.data.len() {
            return Err(bad(format!(
                "{} indices for {} values",
                m.indices.len(),
                m.data.len()
            )));
        }
        let nnz = m.data.len() as i64;
        if m.indptr[0] != 0 || m.indptr[cols] != nnz || m.indptr.windows(2).any(|w| w[0] > w[1]) {
            return Err(bad("indptr not a non-decreasing run from 0 to nnz".into()));
        }
        if let Some(&r) = m.indices.iter().find(|&&r| r < 0 || r as usize >= rows) {
            return Err(bad(format!("row index {r} with {rows} rows")));
        }
        if let Some(v) = m.data.iter().find(|v| !v.is_finite()) {
            return Err(bad(format!("non-finite value {v}")));
        }
        // Transpose CSC -> CSR by counting entries per row.
        let mut counts = vec![0usize; rows + 1];
        for &r in &m.indices {
            counts[r as usize + 1] += 1;
        }
        for i in 0..rows {
            counts[i + 1] += counts[i];
        }
        let indptr = counts.clone();
        let mut next = counts;
        let mut indices = vec![0u32; m.data.len()];
        let mut values = vec![0.0; m.data.len()];
        for c in 0..cols {
            for j in m.indptr[c] as usize..m.indptr[c + 1] as usize {
                let r = m.indices[j] as usize;
                indices[next[r]] = c as u32;
                values[next[r]] = m.data[j];
                next[r] += 1;
            }
        }
        Ok(SparseRows {
            rows,
            cols,
            indptr,
            indices,
            values,
        })
    }
}

/// Texture coordinates with their own face indices (OBJ-style).
#[derive(Debug, Clone, PartialEq)]
pub struct Uvs {
    /// UV coordinates.
    pub vt: Vec<[f64; 2]>,
    /// Per-face UV indices, one triangle per mesh face.
    pub ft: Vec<[u32; 3]>,
}

/// PCA space of one hand's finger pose (15 joints × 3 axis-angle values).
#[derive(Debug, Clone, PartialEq)]
pub struct HandPca {
    /// Which side.
    pub side: HandSide,
    /// First of the 15 consecutive finger joints this hand drives.
    pub first_joint: usize,
    /// Components, row-major (n, 45).
    pub components: Vec<f64>,
    /// Mean finger pose (45), added under smplx's `flat_hand_mean=False`.
    pub mean: Vec<f64>,
}

impl HandPca {
    /// Number of PCA components.
    pub fn n_components(&self) -> usize {
        self.components.len() / 45
    }
}

/// Left or right hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum HandSide {
    /// Left hand.
    Left,
    /// Right hand.
    Right,
}

/// The raw parts of a model. Build a [`BodyModel`] from them with
/// [`BodyModel::new`], which checks every shape and index.
///
/// `B` is how the two bases are held: `Vec<f64>` (component-major) in parts
/// you build, [`Dirs`] in a checked model (which keeps a file's own layout
/// and precision and gives the same component-major f64 view on demand).
#[derive(Debug, Clone)]
pub struct ModelParts<B = Vec<f64>> {
    /// Family.
    pub family: Family,
    /// Gender, where the file says.
    pub gender: Option<String>,
    /// Rest-pose template T, (V, 3) row-major, metres.
    pub v_template: Vec<f64>,
    /// Triangles.
    pub faces: Vec<[u32; 3]>,
    /// Joint names, K of them.
    pub joint_names: Vec<String>,
    /// Parent of each joint; `None` only for joint 0. Parents come first.
    pub parents: Vec<Option<usize>>,
    /// Joint regressor 𝒥, (K, V).
    pub joint_regressor: SparseRows,
    /// Skinning weights W, (V, K); any number of influences per vertex.
    pub weights: SparseRows,
    /// Shape basis S, stored component-major: (S, V·3), row `s` holds the
    /// offsets of component `s` with column `3·v + c`.
    pub shapedirs: B,
    /// What each range of shape components controls; contiguous from 0.
    pub shape_ranges: Vec<ShapeRange>,
    /// Optional names of the shape components.
    pub shape_names: Option<Vec<String>>,
    /// Pose-corrective basis P, stored feature-major: (9·(K−1), V·3); may
    /// be empty (no correctives).
    pub posedirs: B,
    /// Texture coordinates.
    pub uvs: Option<Uvs>,
    /// Hand PCA spaces.
    pub hands: Vec<HandPca>,
}

impl<B> ModelParts<B> {
    /// The same parts with the bases converted by `f`.
    fn map_bases<C>(self, mut f: impl FnMut(B) -> C) -> ModelParts<C> {
        ModelParts {
            family: self.family,
            gender: self.gender,
            v_template: self.v_template,
            faces: self.faces,
            joint_names: self.joint_names,
            parents: self.parents,
            joint_regressor: self.joint_regressor,
            weights: self.weights,
            shapedirs: f(self.shapedirs),
            shape_ranges: self.shape_ranges,
            shape_names: self.shape_names,
            posedirs: f(self.posedirs),
            uvs: self.uvs,
            hands: self.hands,
        }
    }
}

/// How a [`Dirs`] basis is stored.
#[derive(Debug, Clone)]
enum DirsData {
    /// Component-major f64 (N, V·3), as [`ModelParts`] gives it.
    Components(Vec<f64>),
    /// A file's layout, vertex-major (V·3, N), f64.
    Vertices64(Vec<f64>),
    /// A file's layout, vertex-major (V·3, N), float32 as stored.
    Vertices32(Vec<f32>),
}

/// A blend basis (shape or pose-corrective) of a checked model, with N
/// components over V·3 coordinates.
///
/// It holds one copy in the layout and precision it came in (a file's
/// vertex-major (V·3, N), float32 or f64, or the component-major f64 of
/// [`ModelParts`]). The evaluation reads that copy directly
/// ([`Dirs::blend`], [`Dirs::f32_view`]); dereferencing gives the
/// component-major f64 view (N, V·3) that fitting and rigging index,
/// built on first use.
#[derive(Debug, Clone)]
pub struct Dirs {
    /// Coordinates per component (V·3).
    n3: usize,
    /// Number of components N.
    n: usize,
    data: DirsData,
    /// The component-major f64 view, when `data` is not already that.
    components: OnceLock<Vec<f64>>,
    /// A float32 copy for the corrective GEMM, when `data` is not float32.
    f32_copy: OnceLock<Vec<f32>>,
    /// Which components hold a non-zero value, found on first use.
    nonzero: OnceLock<Vec<bool>>,
}

impl PartialEq for Dirs {
    fn eq(&self, other: &Dirs) -> bool {
        (self.n3, self.n) == (other.n3, other.n) && **self == **other
    }
}

impl std::ops::Deref for Dirs {
    type Target = [f64];
    /// The component-major f64 view (N, V·3).
    fn deref(&self) -> &[f64] {
        match &self.data {
            DirsData::Components(c) => c,
            DirsData::Vertices64(d) => self
                .components
                .get_or_init(|| component_major(d, self.n3 / 3, self.n)),
            DirsData::Vertices32(d) => self
                .components
                .get_or_init(|| component_major(d, self.n3 / 3, self.n)),
        }
    }
}

impl<'a> IntoIterator for &'a Dirs {
    type Item = &'a f64;
    type IntoIter = std::slice::Iter<'a, f64>;
    /// The component-major f64 view's values, as `&Vec<f64>` iterates.
    fn into_iter(self) -> Self::IntoIter {
        (**self).iter()
    }
}

impl Dirs {
    /// A component-major f64 basis over `n3` coordinates.
    fn from_components(data: Vec<f64>, n3: usize) -> Dirs {
        let n = data.len().checked_div(n3).unwrap_or(0);
        Dirs {
            n3,
            n,
            data: DirsData::Components(data),
            components: OnceLock::new(),
            f32_copy: OnceLock::new(),
            nonzero: OnceLock::new(),
        }
    }

    /// A file's vertex-major (V·3, N) basis, kept as stored.
    fn from_vertices(data: OwnedFloats, n3: usize, n: usize) -> Dirs {
        let data = match data {
            OwnedFloats::F32(d) => DirsData::Vertices32(d),
            OwnedFloats::F64(d) => DirsData::Vertices64(d),
        };
        Dirs {
            n3,
            n,
            data,
            components: OnceLock::new(),
            f32_copy: OnceLock::new(),
            nonzero: OnceLock::new(),
        }
    }

    /// Number of values (N·V·3), without building a view.
    pub fn len(&self) -> usize {
        self.n * self.n3
    }

    /// True when the basis has no components.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of components N.
    pub fn n_components(&self) -> usize {
        self.n
    }

    /// The component-major f64 values (N, V·3) as a `Vec`.
    pub fn to_components(&self) -> Vec<f64> {
        match &self.data {
            DirsData::Components(c) => c.clone(),
            _ => (**self).to_vec(),
        }
    }

    /// Index of the first non-finite value in storage order, with the value.
    fn first_non_finite(&self) -> Option<(usize, f64)> {
        match &self.data {
            DirsData::Components(d) | DirsData::Vertices64(d) => {
                first_index(d, |x| x.is_finite()).map(|i| (i, d[i]))
            }
            DirsData::Vertices32(d) => first_index(d, |x| x.is_finite()).map(|i| (i, d[i] as f64)),
        }
    }

    /// `out = base + Σ_s coeffs[s]·basis_s` (length V·3), from the stored
    /// copy; the same sums in the same order (components ascending, zero
    /// coefficients skipped) in every layout, so the result does not depend
    /// on how the basis is held.
    pub fn blend(&self, base: &[f64], coeffs: &[f64], out: &mut [f64]) {
        use rayon::prelude::*;
        assert!(
            coeffs.len() <= self.n,
            "at most one coefficient per component"
        );
        assert_eq!(base.len(), self.n3, "base of V·3 values");
        let nz: Vec<(usize, f64)> = coeffs
            .iter()
            .copied()
            .enumerate()
            .filter(|&(_, c)| c != 0.0)
            .collect();
        let n = self.n;
        match &self.data {
            DirsData::Components(d) => {
                out.copy_from_slice(base);
                for &(s, c) in &nz {
                    let row = &d[s * self.n3..(s + 1) * self.n3];
                    for (o, &b) in out.iter_mut().zip(row) {
                        *o += c * b;
                    }
                }
            }
            DirsData::Vertices64(d) => {
                out.par_iter_mut()
                    .zip(base.par_iter())
                    .enumerate()
                    .for_each(|(i, (o, &b))| {
                        let row = &d[i * n..(i + 1) * n];
                        *o = nz.iter().fold(b, |acc, &(s, c)| acc + c * row[s]);
                    });
            }
            DirsData::Vertices32(d) => {
                out.par_iter_mut()
                    .zip(base.par_iter())
                    .enumerate()
                    .for_each(|(i, (o, &b))| {
                        let row = &d[i * n..(i + 1) * n];
                        *o = nz.iter().fold(b, |acc, &(s, c)| acc + c * row[s] as f64);
                    });
            }
        }
    }

    /// The basis as a float32 (N × V·3) matrix for a GEMM: the values with
    /// the row (component) and column (coordinate) strides. A float32 file
    /// is used as stored; otherwise a float32 copy in the same layout is
    /// made once (offsets are a few cm, so float32 keeps them within 1e-9 m
    /// and halves the product's cost).
    pub fn f32_view(&self) -> (&[f32], usize, usize) {
        use rayon::prelude::*;
        let (rs, cs) = match self.data {
            DirsData::Components(_) => (self.n3, 1),
            _ => (1, self.n),
        };
        let data: &[f32] = match &self.data {
            DirsData::Vertices32(d) => d,
            DirsData::Components(d) | DirsData::Vertices64(d) => self.f32_copy.get_or_init(|| {
                let mut v = crate::io::fresh_vec(d.len());
                v.par_iter_mut().zip(d).for_each(|(o, &x)| *o = x as f32);
                v
            }),
        };
        (data, rs, cs)
    }
}

/// Components per band of [`Dirs::bands`].
const BAND: usize = DirsBand::WIDTH;

/// The stored values a [`DirsBand`] reads.
#[derive(Clone, Copy)]
enum Stored<'a> {
    F64(&'a [f64]),
    F32(&'a [f32]),
}

/// Up to 16 components of a [`Dirs`] basis, read in place from its stored
/// copy (no component-major view is built).
pub struct DirsBand<'a> {
    data: Stored<'a>,
    comps: &'a [usize],
    /// Stride of a coordinate and of a component in `data`.
    strides: (usize, usize),
    /// The first component when the band's components are consecutive and
    /// adjacent in `data` (a file's vertex-major layout): each coordinate
    /// is then one contiguous run.
    run: Option<usize>,
}

impl DirsBand<'_> {
    /// Most components in one band: 16 float32 values are one 64-byte
    /// cache line of a stored (V·3, N) row.
    pub const WIDTH: usize = 16;

    /// The components of the band, in the order given to [`Dirs::bands`].
    pub fn components(&self) -> &[usize] {
        self.comps
    }

    /// Coordinate `i` (3·vertex + axis) of each of the band's components,
    /// widened to f64 (exactly), into `out[j]` for component `comps[j]`.
    #[inline]
    pub fn coordinate(&self, i: usize, out: &mut [f64]) {
        let (ri, rc) = self.strides;
        let base = i * ri;
        if let Some(c0) = self.run {
            let w = self.comps.len();
            match self.data {
                Stored::F64(d) => out[..w].copy_from_slice(&d[base + c0..base + c0 + w]),
                Stored::F32(d) => {
                    for (o, &x) in out.iter_mut().zip(&d[base + c0..base + c0 + w]) {
                        *o = x as f64;
                    }
                }
            }
            return;
        }
        match self.data {
            Stored::F64(d) => {
                for (o, &c) in out.iter_mut().zip(self.comps) {
                    *o = d[base + c * rc];
                }
            }
            Stored::F32(d) => {
                for (o, &c) in out.iter_mut().zip(self.comps) {
                    *o = d[base + c * rc] as f64;
                }
            }
        }
    }
}

impl Dirs {
    /// `f` of each band of `comps` (consecutive runs of up to 16 of them,
    /// bands in parallel), the results concatenated in band order. The
    /// bands read the stored copy in place, so exports gather morph targets
    /// without the component-major f64 view.
    pub fn bands<R: Send>(
        &self,
        comps: &[usize],
        f: impl Fn(&DirsBand<'_>) -> Vec<R> + Sync,
    ) -> Vec<R> {
        use rayon::prelude::*;
        assert!(
            comps.iter().all(|&c| c < self.n),
            "components within the basis"
        );
        let (data, strides) = match &self.data {
            DirsData::Components(d) => (Stored::F64(d), (1, self.n3)),
            DirsData::Vertices64(d) => (Stored::F64(d), (self.n, 1)),
            DirsData::Vertices32(d) => (Stored::F32(d), (self.n, 1)),
        };
        comps
            .par_chunks(BAND)
            .flat_map_iter(|band| {
                let consecutive = band.windows(2).all(|p| p[1] == p[0] + 1);
                f(&DirsBand {
                    data,
                    comps: band,
                    strides,
                    run: (strides.1 == 1 && consecutive).then(|| band[0]),
                })
            })
            .collect()
    }

    /// For each component, whether any of its values is non-zero: one
    /// pass over the stored copy (no view is built), on the first call.
    pub fn nonzero_components(&self) -> &[bool] {
        self.nonzero.get_or_init(|| {
            let mut nz = vec![false; self.n];
            fn mark<T: Copy + Into<f64>>(d: &[T], n: usize, nz: &mut [bool]) {
                for row in d.chunks_exact(n.max(1)) {
                    for (z, &x) in nz.iter_mut().zip(row) {
                        *z |= x.into() != 0.0;
                    }
                }
            }
            match &self.data {
                DirsData::Components(d) => {
                    for (z, comp) in nz.iter_mut().zip(d.chunks_exact(self.n3.max(1))) {
                        *z = comp.iter().any(|&x| x != 0.0);
                    }
                }
                DirsData::Vertices64(d) => mark(d, self.n, &mut nz),
                DirsData::Vertices32(d) => mark(d, self.n, &mut nz),
            }
            nz
        })
    }

    /// True when every value is exactly zero (no view is built).
    pub fn all_zero(&self) -> bool {
        !self.nonzero_components().contains(&true)
    }
}

/// A checked body model. Read one with [`crate::model::load`].
#[derive(Debug, Clone)]
pub struct BodyModel {
    parts: ModelParts<Dirs>,
    source: PathBuf,
}

impl std::ops::Deref for BodyModel {
    type Target = ModelParts<Dirs>;
    // Read-only access to the checked parts; mutation goes through `new`.
    fn deref(&self) -> &ModelParts<Dirs> {
        &self.parts
    }
}

impl BodyModel {
    /// Check `parts` and build a model. `source` names the file in errors.
    pub fn new(parts: ModelParts, source: &Path) -> Result<BodyModel> {
        let n3 = 3 * (parts.v_template.len() / 3);
        BodyModel::check(parts.map_bases(|b| Dirs::from_components(b, n3)), source)
    }

    /// Check parts whose bases are already held as [`Dirs`].
    fn check(parts: ModelParts<Dirs>, source: &Path) -> Result<BodyModel> {
        let bad =
            |key: &str, expected: String, found: String| Error::bad(source, key, expected, found);
        let p = &parts;
        if p.v_template.is_empty() || p.v_template.len() % 3 != 0 {
            return Err(bad(
                "v_template",
                "a non-empty (V, 3) array".into(),
                format!("{} values", p.v_template.len()),
            ));
        }
        let v = p.v_template.len() / 3;
        let k = p.parents.len();
        if k == 0 {
            return Err(bad(
                "kintree_table",
                "at least one joint".into(),
                "none".into(),
            ));
        }
        if let Some(f) = p.faces.iter().find(|f| f.iter().any(|&i| i as usize >= v)) {
            return Err(bad(
                "f",
                format!("vertex indices < {v}"),
                format!("face {f:?}"),
            ));
        }
        for (j, parent) in p.parents.iter().enumerate() {
            let ok = match (j, parent) {
                (0, None) => true,
                (0, Some(_)) | (_, None) => false,
                (_, Some(q)) => *q < j,
            };
            if !ok {
                return Err(bad(
                    "kintree_table",
                    "joint 0 as the only root and every parent listed before its child".into(),
                    format!("joint {j} with parent {parent:?}"),
                ));
            }
        }
        if p.joint_names.len() != k {
            return Err(bad(
                "joint_names",
                format!("{k} names"),
                format!("{}", p.joint_names.len()),
            ));
        }
        let mut sorted = p.joint_names.clone();
        sorted.sort();
        if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
            return Err(bad(
                "joint_names",
                "unique names".into(),
                format!("'{}' twice", w[0]),
            ));
        }
        let jr = &p.joint_regressor;
        if (jr.rows, jr.cols) != (k, v) {
            return Err(bad(
                "J_regressor",
                format!("shape ({k}, {v})"),
                format!("({}, {})", jr.rows, jr.cols),
            ));
        }
        let w = &p.weights;
        if (w.rows, w.cols) != (v, k) {
            return Err(bad(
                "weights",
                format!("shape ({v}, {k})"),
                format!("({}, {})", w.rows, w.cols),
            ));
        }
        if let Some(x) = w.values.iter().find(|x| !x.is_finite() || **x < 0.0) {
            return Err(bad(
                "weights",
                "finite non-negative weights".into(),
                format!("{x}"),
            ));
        }
        if let Some(r) = (0..v).find(|&r| w.row_len(r) == 0) {
            return Err(bad(
                "weights",
                "at least one influence per vertex".into(),
                format!("vertex {r} without weights"),
            ));
        }
        let n_shape: usize = p.shape_ranges.iter().map(|r| r.len).sum();
        if p.shapedirs.len() != n_shape * 3 * v {
            return Err(bad(
                "shapedirs",
                format!("shape ({v}, 3, {n_shape})"),
                format!("{} values", p.shapedirs.len()),
            ));
        }
        let mut at = 0;
        for (i, r) in p.shape_ranges.iter().enumerate() {
            let dup = p.shape_ranges[..i].iter().any(|q| q.kind == r.kind);
            if r.start != at || dup {
                return Err(bad(
                    "shapedirs",
                    "contiguous shape / expression / DMPL ranges, each kind once".into(),
                    format!("{:?}", p.shape_ranges),
                ));
            }
            at += r.len;
        }
        if let Some(names) = &p.shape_names {
            if names.len() != n_shape {
                return Err(bad(
                    "shape_names",
                    format!("{n_shape} names"),
                    format!("{}", names.len()),
                ));
            }
        }
        let p_feat = 9 * (k - 1);
        if !(p.posedirs.is_empty() || p.posedirs.len() == p_feat * 3 * v) {
            return Err(bad(
                "posedirs",
                format!("shape ({v}, 3, {p_feat}) (9 per non-root joint) or none"),
                format!("{} values", p.posedirs.len()),
            ));
        }
        if let Some(uv) = &p.uvs {
            if uv.ft.len() != p.faces.len() {
                return Err(bad(
                    "ft",
                    format!("{} UV faces, one per face", p.faces.len()),
                    format!("{}", uv.ft.len()),
                ));
            }
            let n = uv.vt.len();
            if let Some(f) = uv.ft.iter().find(|f| f.iter().any(|&i| i as usize >= n)) {
                return Err(bad("ft", format!("UV indices < {n}"), format!("{f:?}")));
            }
        }
        for h in &p.hands {
            if h.first_joint + 15 > k || h.components.len() % 45 != 0 || h.mean.len() != 45 {
                return Err(bad(
                    "hands_components",
                    format!("(n, 45) components, a 45-vector mean and 15 finger joints within {k}"),
                    format!(
                        "{} component values, {} mean values, first joint {}",
                        h.components.len(),
                        h.mean.len(),
                        h.first_joint
                    ),
                ));
            }
        }
        if let Some(i) = first_index(&p.v_template, |x| x.is_finite()) {
            return Err(bad(
                "v_template",
                "finite values".into(),
                format!("{} at flat index {i}", p.v_template[i]),
            ));
        }
        for (key, dirs) in [("shapedirs", &p.shapedirs), ("posedirs", &p.posedirs)] {
            // The index is in the stored order (the file's, for a loaded model).
            if let Some((i, x)) = dirs.first_non_finite() {
                return Err(bad(
                    key,
                    "finite values".into(),
                    format!("{x} at flat index {i}"),
                ));
            }
        }
        Ok(BodyModel {
            parts,
            source: source.to_path_buf(),
        })
    }

    /// The file this model was read from.
    pub fn source(&self) -> &Path {
        &self.source
    }

    /// A copy of the checked parts with the bases component-major f64,
    /// e.g. to change them and check again.
    pub fn parts(&self) -> ModelParts {
        self.parts.clone().map_bases(|d| d.to_components())
    }

    /// Give the parts back (bases component-major f64), e.g. to extend them
    /// and check again.
    pub fn into_parts(self) -> ModelParts {
        self.parts.map_bases(|d| d.to_components())
    }

    /// Number of vertices V.
    pub fn n_verts(&self) -> usize {
        self.parts.v_template.len() / 3
    }

    /// Number of joints K.
    pub fn n_joints(&self) -> usize {
        self.parts.parents.len()
    }

    /// Total number of shape-basis components (shape + expression + DMPL).
    pub fn n_shape_total(&self) -> usize {
        self.parts.shape_ranges.iter().map(|r| r.len).sum()
    }

    /// The range of `kind`, if the model has one.
    pub fn range(&self, kind: ShapeKind) -> Option<ShapeRange> {
        self.parts
            .shape_ranges
            .iter()
            .copied()
            .find(|r| r.kind == kind)
    }

    /// Number of components of `kind` (0 if absent).
    pub fn n_of(&self, kind: ShapeKind) -> usize {
        self.range(kind).map_or(0, |r| r.len)
    }

    /// Number of pose features (0 when the model has no correctives).
    pub fn n_pose_features(&self) -> usize {
        if self.parts.posedirs.is_empty() {
            0
        } else {
            9 * (self.n_joints() - 1)
        }
    }

    /// Append DMPL components (`eigvec`, stored (V, 3, N) like shapedirs)
    /// read from `path`.
    pub fn with_dmpl(self, map: &ArrayMap) -> Result<BodyModel> {
        let v = self.n_verts();
        if self.range(ShapeKind::Dmpl).is_some() {
            return Err(Error::Usage(format!(
                "{}: the model already has DMPL components",
                self.source.display()
            )));
        }
        let (shape, eig) =
            map.floats("eigvec", &format!("(V={v}, 3, N) DMPL components"), |s| {
                s.len() == 3 && s[0] == v && s[1] == 3
            })?;
        let n = shape[2];
        let source = self.source.clone();
        let mut parts = self.into_parts();
        let start: usize = parts.shape_ranges.iter().map(|r| r.len).sum();
        parts.shapedirs.extend(component_major(&eig, v, n));
        parts.shape_ranges.push(ShapeRange {
            kind: ShapeKind::Dmpl,
            start,
            len: n,
        });
        if let Some(names) = &mut parts.shape_names {
            names.extend((0..n).map(|i| format!("dmpl_{i}")));
        }
        BodyModel::new(parts, &source)
    }

    /// Build a model from the arrays of a SMPL-family file (pkl or npz, or
    /// a bodyport model file, whose extra keys are honoured).
    pub fn from_arrays(map: &ArrayMap) -> Result<BodyModel> {
        BodyModel::build(&mut map.clone())
    }

    /// [`BodyModel::from_arrays`] taking the map, so the bases move into
    /// the model in the file's layout and precision (no copy, no widening).
    pub fn from_arrays_owned(mut map: ArrayMap) -> Result<BodyModel> {
        BodyModel::build(&mut map)
    }

    /// The builder; the bases are taken out of `map`.
    fn build(map: &mut ArrayMap) -> Result<BodyModel> {
        let path = map.path().to_path_buf();
        let (vs, v_template) = map.floats("v_template", "a (V, 3) float array", |s| {
            s.len() == 2 && s[1] == 3 && s[0] > 0
        })?;
        let v = vs[0];
        let (_, f) = map.ints("f", "a (F, 3) integer array of vertex indices", |s| {
            s.len() == 2 && s[1] == 3
        })?;
        if let Some(x) = f.iter().find(|&&x| x < 0 || x as usize >= v) {
            return Err(map.bad(
                "f",
                format!("vertex indices in 0..{v}"),
                format!("index {x}"),
            ));
        }
        let faces: Vec<[u32; 3]> = f
            .chunks_exact(3)
            .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
            .collect();

        let (ks, kt) = map.ints("kintree_table", "a (2, K) integer array", |s| {
            s.len() == 2 && s[0] == 2 && s[1] > 0
        })?;
        let k = ks[1];
        for (j, &id) in kt[k..].iter().enumerate() {
            if id != j as i64 {
                return Err(map.bad(
                    "kintree_table",
                    "row 1 equal to 0..K (joint ids in file order)",
                    format!("id {id} at column {j}"),
                ));
            }
        }
        let parents: Vec<Option<usize>> = kt[..k]
            .iter()
            .enumerate()
            .map(|(j, &p)| {
                // The root is stored as 4294967295 (u32 -1) or -1.
                if j == 0 && (p < 0 || p >= u32::MAX as i64) {
                    Ok(None)
                } else if p >= 0 && (p as usize) < j {
                    Ok(Some(p as usize))
                } else {
                    Err(map.bad(
                        "kintree_table",
                        "row 0 = parents, root first (stored as -1 or 4294967295), parents before children",
                        format!("parent {p} for joint {j}"),
                    ))
                }
            })
            .collect::<Result<_>>()?;

        let jr = map.sparse("J_regressor", &format!("a ({k}, {v}) joint regressor"))?;
        if jr.shape != (k, v) {
            return Err(map.bad(
                "J_regressor",
                format!("shape ({k}, {v})"),
                format!("({}, {})", jr.shape.0, jr.shape.1),
            ));
        }
        let joint_regressor = SparseRows::from_csc(&jr, &path, "J_regressor")?;

        let weights = match map.get("weights", "skinning weights")? {
            super::arrays::Entry::Sparse(m) => {
                if m.shape != (v, k) {
                    return Err(map.bad(
                        "weights",
                        format!("shape ({v}, {k})"),
                        format!("({}, {})", m.shape.0, m.shape.1),
                    ));
                }
                SparseRows::from_csc(m, &path, "weights")?
            }
            _ => {
                let (_, w) =
                    map.floats_view("weights", &format!("a ({v}, {k}) float array"), |s| {
                        s == [v, k]
                    })?;
                SparseRows::from_dense(v, k, &w)
            }
        };

        let (ss, sd) =
            map.take_floats("shapedirs", &format!("a ({v}, 3, S) float array"), |s| {
                s.len() == 3 && s[0] == v && s[1] == 3
            })?;
        let n_sd = ss[2];
        let shapedirs = Dirs::from_vertices(sd, 3 * v, n_sd);

        let (posedirs, p_width) = match map.has("posedirs") {
            true => {
                let (ps, pd) =
                    map.take_floats("posedirs", &format!("a ({v}, 3, P) float array"), |s| {
                        s.len() == 3 && s[0] == v && s[1] == 3
                    })?;
                (Dirs::from_vertices(pd, 3 * v, ps[2]), ps[2])
            }
            false => (Dirs::from_components(Vec::new(), 3 * v), 0),
        };
        if p_width != 0 && p_width != 9 * (k - 1) {
            return Err(map.bad(
                "posedirs",
                format!(
                    "9·(K−1) = {} pose features for the {k} joints of kintree_table",
                    9 * (k - 1)
                ),
                format!("{p_width}"),
            ));
        }

        let family = if map.has("family") {
            let name = map.text(
                "family",
                "a family name (SMPL, SMPL-H, SMPL-X, MANO, custom)",
            )?;
            Family::parse(&name).ok_or_else(|| {
                map.bad(
                    "family",
                    "SMPL, SMPL-H, SMPL-X, MANO or custom",
                    format!("{name:?}"),
                )
            })?
        } else {
            let fam = Family::from_joint_count(k);
            // posedirs width and joint count must agree with the family.
            let expect_p = match fam {
                Family::Smpl => 207,
                Family::SmplH => 459,
                Family::SmplX => 486,
                Family::Mano => 135,
                Family::Custom => p_width,
            };
            if p_width != 0 && p_width != expect_p {
                return Err(map.bad(
                    "posedirs",
                    format!("{expect_p} pose features"),
                    format!("{p_width}"),
                ));
            }
            fam
        };

        let shape_ranges = if map.has("shape_ranges") {
            let (_, r) = map.ints(
                "shape_ranges",
                "an (R, 3) array of (kind, start, len)",
                |s| s.len() == 2 && s[1] == 3,
            )?;
            r.chunks_exact(3)
                .map(|c| {
                    let kind = ShapeKind::from_code(c[0]).ok_or_else(|| {
                        map.bad(
                            "shape_ranges",
                            "kind 0 (shape), 1 (expression) or 2 (DMPL)",
                            format!("{}", c[0]),
                        )
                    })?;
                    if c[1] < 0 || c[2] < 0 {
                        return Err(map.bad(
                            "shape_ranges",
                            "non-negative start and length",
                            format!("{c:?}"),
                        ));
                    }
                    Ok(ShapeRange {
                        kind,
                        start: c[1] as usize,
                        len: c[2] as usize,
                    })
                })
                .collect::<Result<Vec<_>>>()?
        } else if family == Family::SmplX && n_sd > 10 {
            // smplx: 300 shape + expression when there are at least 300
            // columns, else the older 10 shape + 10 expression layout.
            let n_shape = if n_sd >= 300 { 300 } else { 10 };
            vec![
                ShapeRange {
                    kind: ShapeKind::Shape,
                    start: 0,
                    len: n_shape,
                },
                ShapeRange {
                    kind: ShapeKind::Expression,
                    start: n_shape,
                    len: n_sd - n_shape,
                },
            ]
        } else {
            vec![ShapeRange {
                kind: ShapeKind::Shape,
                start: 0,
                len: n_sd,
            }]
        };
        let total: usize = shape_ranges.iter().map(|r| r.len).sum();
        if total != n_sd {
            return Err(map.bad(
                "shape_ranges",
                format!("ranges covering the {n_sd} shapedirs columns"),
                format!("{total} columns"),
            ));
        }

        let joint_names = if map.has("joint_names") {
            match map.get("joint_names", "")? {
                super::arrays::Entry::Dense(super::arrays::Array {
                    data: super::arrays::ArrayData::Text(t),
                    ..
                }) => t.clone(),
                other => {
                    return Err(map.bad(
                        "joint_names",
                        format!("{k} strings"),
                        format!("{other:?}").chars().take(60).collect::<String>(),
                    ))
                }
            }
        } else {
            family.joint_names().unwrap_or_else(|| names::generic(k))
        };
        let shape_names = if map.has("shape_names") {
            match map.get("shape_names", "")? {
                super::arrays::Entry::Dense(super::arrays::Array {
                    data: super::arrays::ArrayData::Text(t),
                    ..
                }) => Some(t.clone()),
                _ => return Err(map.bad("shape_names", "an array of strings", "another type")),
            }
        } else {
            None
        };

        let uvs = match (map.has("vt"), map.has("ft")) {
            (true, true) => {
                let (_, vt) =
                    map.floats("vt", "a (N, 2) float array", |s| s.len() == 2 && s[1] == 2)?;
                let (_, ft) = map.ints("ft", "a (F, 3) integer array", |s| {
                    s.len() == 2 && s[1] == 3
                })?;
                if let Some(x) = ft.iter().find(|&&x| x < 0 || x as usize >= vt.len() / 2) {
                    return Err(map.bad(
                        "ft",
                        format!("UV indices < {}", vt.len() / 2),
                        format!("{x}"),
                    ));
                }
                Some(Uvs {
                    vt: vt.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
                    ft: ft
                        .chunks_exact(3)
                        .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
                        .collect(),
                })
            }
            _ => None,
        };

        let hands = read_hands(map, family)?;
        let gender = if map.has("gender") {
            Some(map.text("gender", "a string")?)
        } else {
            None
        };

        let parts = ModelParts {
            family,
            gender,
            v_template,
            faces,
            joint_names,
            parents,
            joint_regressor,
            weights,
            shapedirs,
            shape_ranges,
            shape_names,
            posedirs,
            uvs,
            hands,
        };
        BodyModel::check(parts, &path)
    }
}

/// Hand PCA: SMPL-H / SMPL-X store `hands_components{l,r}` and
/// `hands_mean{l,r}`; MANO stores `hands_components` and `hands_mean`.
fn read_hands(map: &ArrayMap, family: Family) -> Result<Vec<HandPca>> {
    let mut hands = Vec::new();
    let sides: Vec<(&str, HandSide, usize)> = match family {
        Family::SmplH => vec![("l", HandSide::Left, 22), ("r", HandSide::Right, 37)],
        Family::SmplX => vec![("l", HandSide::Left, 25), ("r", HandSide::Right, 40)],
        // MANO files do not say which hand; the right hand is the common one.
        Family::Mano => vec![("", HandSide::Right, 1)],
        _ => vec![],
    };
    for (suffix, side, first_joint) in sides {
        let ck = format!("hands_components{suffix}");
        let mk = format!("hands_mean{suffix}");
        if !map.has(&ck) && !map.has(&mk) {
            continue;
        }
        let (_, components) = map.floats(&ck, "an (n, 45) float array", |s| {
            s.len() == 2 && s[1] == 45
        })?;
        let (_, mean) = map.floats(&mk, "a (45,) float array", |s| {
            s.iter().product::<usize>() == 45
        })?;
        hands.push(HandPca {
            side,
            first_joint,
            components,
            mean,
        });
    }
    Ok(hands)
}

/// (V, 3, N) row-major → (N, V·3) row-major.
///
/// The transpose of the big bases (SMPL-X: 31,425 × 486) is the largest
/// step of a load after reading: a plain double loop writes every value to
/// another page. Here each task owns a band of `BAND` output rows (written
/// in order, so a few pages are live at once) and reads the matching
/// `BAND` consecutive values of every input row (one or two cache lines);
/// the bands run in parallel.
pub(crate) fn component_major<T: Copy + Into<f64> + Sync>(
    data: &[T],
    v: usize,
    n: usize,
) -> Vec<f64> {
    use rayon::prelude::*;
    // not a tolerance: output rows per task (32 f64 = four cache lines per input row).
    const BAND: usize = 32;
    let n3 = 3 * v;
    let mut out = vec![0.0; n * n3];
    if n3 == 0 {
        return out;
    }
    out.par_chunks_mut(BAND * n3)
        .enumerate()
        .for_each(|(band, rows)| {
            let s0 = band * BAND;
            let width = rows.len() / n3;
            for (row, src) in data.chunks_exact(n).enumerate() {
                for (i, &x) in src[s0..s0 + width].iter().enumerate() {
                    rows[i * n3 + row] = x.into();
                }
            }
        });
    out
}

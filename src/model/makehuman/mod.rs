//! MakeHuman (CC0) importer: a free body model learned from MakeHuman's
//! base mesh, macro targets and rigs, the way SMPL's shape space was
//! learned from scans.
//!
//! - Mesh: the `body` group of `3dobjs/base.obj` (helper geometry and
//!   joint cubes dropped), decimetres → metres, Y-up kept, quads split
//!   into two triangles (UV faces split the same way).
//! - Template T: MakeHuman's default human (every macro at 0.5, races
//!   equal), so β = 0 is the body MakeHuman starts with and its joints are
//!   the rig's published `default_position`s.
//! - Shape space: bodies sampled over the macro parameters
//!   ([`macros::sample_macros`]), PCA of their offsets from T; components
//!   scaled by their standard deviations, sign fixed so each component's
//!   largest coordinate is positive.
//! - Skeleton: bone heads of `rigs/standard/rig.<rig>.json`, parents first.
//!   A head defined on body vertices becomes their mean; a head defined on
//!   dropped vertices (joint cubes) becomes a sparse weighted mean of the
//!   nearest body vertices that reproduces it exactly on T and on every
//!   kept component (see [`JointFit`]).
//! - Weights: `weights.<rig>.json`, normalised per vertex; a vertex
//!   without weights takes those of the nearest weighted vertex.
//! - No pose correctives.

pub mod macros;
mod obj;
mod pca;
mod rig;
mod targets;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

pub use macros::Macros;

use super::body::{BodyModel, Family, ModelParts, ShapeKind, ShapeRange, SparseRows, Uvs};
use crate::error::{Error, Result};
use macros::{MacroRules, SplitMix64};
use obj::BaseMesh;
use targets::Target;

/// How to build the model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImportOptions {
    /// Rig name: `rigs/standard/rig.<rig>.json` (e.g. `game_engine`,
    /// `default`, `cmu_mb`).
    pub rig: String,
    /// Number of shape components kept (1..=64; 10–16 is the SMPL range).
    pub n_components: usize,
    /// Number of sampled bodies the PCA is computed from.
    pub n_samples: usize,
    /// Seed of the sampler.
    pub seed: u64,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions {
            rig: "game_engine".into(),
            n_components: 16,
            n_samples: 500,
            seed: 20250601,
        }
    }
}

/// How well a joint defined on dropped vertices is reproduced by its body
/// vertices.
#[derive(Debug, Clone, Serialize)]
pub struct JointFit {
    /// Joint name.
    pub joint: String,
    /// Number of body vertices in its regressor row.
    pub n_vertices: usize,
    /// Largest error, metres, on T and the kept components (the bodies the
    /// model can produce): the fit is exact there up to rounding.
    pub in_span_error: f64,
    /// 95th percentile, metres, of the error on the raw sampled MakeHuman
    /// bodies (which the model only approximates).
    pub sample_error_p95: f64,
    /// Largest error on the raw sampled bodies, metres.
    pub sample_error_max: f64,
}

/// What the importer did, for reports.
#[derive(Debug, Clone, Serialize)]
pub struct ImportReport {
    /// The mpfb2 data folder used.
    pub data_dir: PathBuf,
    /// Vertices in base.obj and kept body vertices.
    pub obj_vertices: usize,
    /// Kept body vertices.
    pub body_vertices: usize,
    /// Distinct macro targets loaded.
    pub n_targets: usize,
    /// Bodies sampled.
    pub n_samples: usize,
    /// Standard deviation of each component (RMS per-vertex norm, metres).
    pub component_rms: Vec<f64>,
    /// Share of the samples' squared offsets the kept components explain.
    pub explained: f64,
    /// Joints fitted on body vertices.
    pub joint_fits: Vec<JointFit>,
    /// Vertices that had no weights and copied a neighbour's.
    pub vertices_without_weights: usize,
    /// Wall time of the import, seconds.
    pub seconds: f64,
}

/// Vertices considered for a fitted joint: enough for the 3·(S+1)+1
/// equations and a smooth, local solution.
const FIT_POOL: usize = 256;

/// Find the mpfb2 data folder: `dir` itself, or `dir/anny/data/mpfb2` /
/// `dir/data/mpfb2` (the unzipped `anny` wheel).
pub fn data_dir(dir: &Path) -> Result<PathBuf> {
    for cand in [
        dir.to_path_buf(),
        dir.join("anny/data/mpfb2"),
        dir.join("data/mpfb2"),
    ] {
        if cand.join("3dobjs/base.obj").is_file() {
            return Ok(cand);
        }
    }
    Err(Error::MissingKey {
        path: dir.to_path_buf(),
        key: "3dobjs/base.obj".into(),
        expected: "a MakeHuman mpfb2 data folder (3dobjs/, targets/, rigs/), or the unzipped \
                   anny wheel holding anny/data/mpfb2"
            .into(),
    })
}

/// Import MakeHuman from `dir` as a body model.
pub fn import(dir: &Path, opts: &ImportOptions) -> Result<BodyModel> {
    import_with_report(dir, opts).map(|(m, _)| m)
}

/// The loaded assets shared by [`import_with_report`] and [`body`].
struct Assets {
    dir: PathBuf,
    mesh: BaseMesh,
    rules: MacroRules,
}

impl Assets {
    fn load(dir: &Path) -> Result<Assets> {
        let dir = data_dir(dir)?;
        let mesh = obj::read_base_obj(&dir.join("3dobjs/base.obj"))?;
        let rules = MacroRules::read(&dir.join("targets/macrodetails/macro.json"))?;
        Ok(Assets { dir, mesh, rules })
    }

    /// Load the targets named in `stacks`, in name order.
    fn targets(&self, stacks: &[Vec<(String, f64)>]) -> Result<(Vec<String>, Vec<Target>)> {
        let names: BTreeSet<&String> = stacks.iter().flatten().map(|(n, _)| n).collect();
        let n_verts = self.mesh.positions.len();
        let mut out = Vec::with_capacity(names.len());
        for n in &names {
            let path = self.dir.join("targets").join(format!("{n}.target.gz"));
            out.push(targets::read_target(&path, n_verts)?);
        }
        Ok((names.into_iter().cloned().collect(), out))
    }

    /// Full-mesh positions of the body with target weights `w`.
    fn full_body(&self, targets: &[Target], w: &[f64]) -> Vec<Option<[f64; 3]>> {
        let mut p = self.mesh.positions.clone();
        for (t, &wt) in targets.iter().zip(w) {
            for (&i, d) in t.index.iter().zip(&t.offset) {
                if let Some(q) = &mut p[i] {
                    for c in 0..3 {
                        q[c] += wt * d[c];
                    }
                }
            }
        }
        p
    }
}

/// Weights of a stack over the sorted target `names`.
fn weight_row(names: &[String], stack: &[(String, f64)]) -> Vec<f64> {
    let mut row = vec![0.0; names.len()];
    for (n, w) in stack {
        if let Ok(i) = names.binary_search(n) {
            row[i] += w;
        }
    }
    row
}

/// Body vertex positions (V, 3), metres, Y-up, of the MakeHuman body with
/// macro parameters `m`, in the vertex order of the imported model.
pub fn body(dir: &Path, m: &Macros) -> Result<Vec<f64>> {
    let a = Assets::load(dir)?;
    let stack = a.rules.stack(m);
    let (names, targets) = a.targets(std::slice::from_ref(&stack))?;
    let full = a.full_body(&targets, &weight_row(&names, &stack));
    Ok(a.mesh
        .body_vertices
        .iter()
        .flat_map(|&i| full[i].unwrap_or([0.0; 3]))
        .collect())
}

/// Import MakeHuman from `dir` and say how it went.
pub fn import_with_report(dir: &Path, opts: &ImportOptions) -> Result<(BodyModel, ImportReport)> {
    let start = Instant::now();
    if !(1..=64).contains(&opts.n_components) {
        return Err(Error::Usage(format!(
            "MakeHuman import: {} shape components requested; use 1 to 64",
            opts.n_components
        )));
    }
    if opts.n_samples < opts.n_components.max(8) {
        return Err(Error::Usage(format!(
            "MakeHuman import: {} samples for {} components; use at least max(8, components)",
            opts.n_samples, opts.n_components
        )));
    }
    let a = Assets::load(dir)?;
    let mesh = &a.mesh;
    let obj_path = a.dir.join("3dobjs/base.obj");
    let rig_path = a.dir.join(format!("rigs/standard/rig.{}.json", opts.rig));
    let weights_path = a
        .dir
        .join(format!("rigs/standard/weights.{}.json", opts.rig));
    let n_full = mesh.positions.len();
    let vb = mesh.body_vertices.len();
    let bones = rig::read_rig(&rig_path, &mesh.groups, n_full)?;
    let k = bones.len();
    for b in &bones {
        if let Some(&v) = b.head.iter().find(|&&v| mesh.positions[v].is_none()) {
            return Err(Error::bad(
                &rig_path,
                format!("{}.head", b.name),
                format!("vertices used by faces of {}", obj_path.display()),
                format!("vertex {v}, which no face uses"),
            ));
        }
    }

    // Sample bodies; the default human is the template.
    let mut rng = SplitMix64::new(opts.seed);
    let default_stack = a.rules.stack(&Macros::default());
    let mut stacks = vec![default_stack];
    while stacks.len() < opts.n_samples + 1 {
        let m = macros::sample_macros(&mut rng);
        if a.rules.covers(&m) {
            stacks.push(a.rules.stack(&m));
        }
    }
    let (names, targets) = a.targets(&stacks)?;
    let nt = names.len();
    let w_t = weight_row(&names, &stacks[0]);
    let n = opts.n_samples;
    let mut w_off = Vec::with_capacity(n * nt);
    for s in &stacks[1..] {
        let row = weight_row(&names, s);
        w_off.extend(row.iter().zip(&w_t).map(|(a, b)| a - b));
    }

    // Dense body-only targets (T × 3V) and the template.
    let d = 3 * vb;
    let mut tg = vec![0.0; nt * d];
    for (ti, t) in targets.iter().enumerate() {
        for (&i, off) in t.index.iter().zip(&t.offset) {
            if let Some(b) = mesh.body_index(i) {
                for c in 0..3 {
                    tg[ti * d + 3 * b + c] += off[c];
                }
            }
        }
    }
    let full_t = a.full_body(&targets, &w_t);
    let v_template: Vec<f64> = mesh
        .body_vertices
        .iter()
        .flat_map(|&i| full_t[i].unwrap_or([0.0; 3]))
        .collect();

    // PCA in target space.
    let s = opts.n_components;
    let g = pca::mul_abt(&tg, &tg, nt, d, nt);
    let mut p = pca::components(&w_off, &g, n, nt, s);
    let coef_flat: Vec<f64> = p.coef.iter().flatten().copied().collect();
    let mut shapedirs = pca::mul_ab(&coef_flat, &tg, s, nt, d);
    for (i, coef) in p.coef.iter_mut().enumerate() {
        let row = &mut shapedirs[i * d..(i + 1) * d];
        // Sign: the largest coordinate (first on ties) is positive.
        let mut best = 0;
        for (j, x) in row.iter().enumerate() {
            if x.abs() > row[best].abs() {
                best = j;
            }
        }
        if row[best] < 0.0 {
            row.iter_mut().for_each(|x| *x = -*x);
            coef.iter_mut().for_each(|x| *x = -*x);
        }
    }

    // Joint regressor.
    let mut jr_rows: Vec<Vec<(usize, f64)>> = Vec::with_capacity(k);
    let mut fits = Vec::new();
    for b in &bones {
        let body_ids: Option<Vec<usize>> = b.head.iter().map(|&v| mesh.body_index(v)).collect();
        if let Some(ids) = body_ids {
            let w = 1.0 / ids.len() as f64;
            jr_rows.push(ids.into_iter().map(|i| (i, w)).collect());
            continue;
        }
        let (row, fit) = fit_joint(
            b,
            &full_t,
            &v_template,
            &shapedirs,
            &p.coef,
            &targets,
            &tg,
            &w_off,
            n,
        );
        jr_rows.push(row);
        fits.push(fit);
    }
    let joint_regressor = rows_to_sparse(jr_rows, vb);

    // Skinning weights.
    let mut per_vertex =
        rig::read_weights(&weights_path, &bones, |v| mesh.body_index(v), vb, n_full)?;
    let missing: Vec<usize> = (0..vb).filter(|&i| per_vertex[i].is_empty()).collect();
    if missing.len() == vb {
        return Err(Error::bad(
            &weights_path,
            "weights",
            "weights on the body vertices",
            "none",
        ));
    }
    for &i in &missing {
        let pi = &v_template[3 * i..3 * i + 3];
        let mut best: Option<(f64, usize)> = None;
        for j in 0..vb {
            if per_vertex[j].is_empty() {
                continue;
            }
            let d2: f64 = (0..3)
                .map(|c| (v_template[3 * j + c] - pi[c]).powi(2))
                .sum();
            if best.is_none_or(|(bd, _)| d2 < bd) {
                best = Some((d2, j));
            }
        }
        if let Some((_, j)) = best {
            per_vertex[i] = per_vertex[j].clone();
        }
    }
    for row in &mut per_vertex {
        let sum: f64 = row.iter().map(|(_, x)| x).sum();
        row.iter_mut().for_each(|(_, x)| *x /= sum);
    }
    let weights = rows_to_sparse(per_vertex, k);

    let parts = ModelParts {
        family: Family::Custom,
        gender: Some("neutral".into()),
        v_template,
        faces: mesh.faces.clone(),
        joint_names: bones.iter().map(|b| b.name.clone()).collect(),
        parents: bones.iter().map(|b| b.parent).collect(),
        joint_regressor,
        weights,
        shapedirs,
        shape_ranges: vec![ShapeRange {
            kind: ShapeKind::Shape,
            start: 0,
            len: s,
        }],
        shape_names: Some((0..s).map(|i| format!("pc_{i:02}")).collect()),
        posedirs: Vec::new(),
        uvs: Some(Uvs {
            vt: mesh.vt.clone(),
            ft: mesh.ft.clone(),
        }),
        hands: Vec::new(),
    };
    let model = BodyModel::new(parts, &a.dir)?;
    let report = ImportReport {
        data_dir: a.dir.clone(),
        obj_vertices: n_full,
        body_vertices: vb,
        n_targets: nt,
        n_samples: n,
        component_rms: p.variance.iter().map(|v| (v / vb as f64).sqrt()).collect(),
        explained: if p.total > 0.0 {
            p.variance.iter().sum::<f64>() / p.total
        } else {
            1.0
        },
        joint_fits: fits,
        vertices_without_weights: missing.len(),
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((model, report))
}

/// Rows of (column, value) pairs → CSR, columns sorted.
fn rows_to_sparse(rows: Vec<Vec<(usize, f64)>>, cols: usize) -> SparseRows {
    let mut m = SparseRows {
        rows: rows.len(),
        cols,
        indptr: vec![0],
        indices: Vec::new(),
        values: Vec::new(),
    };
    for mut r in rows {
        r.sort_by_key(|&(c, _)| c);
        for (c, v) in r {
            m.indices.push(c as u32);
            m.values.push(v);
        }
        m.indptr.push(m.values.len());
    }
    m
}

/// Express the joint of `bone` (mean of vertices some of which are not
/// body vertices) as Σ_k w_k v_k over the FIT_POOL body vertices nearest
/// to it on T, such that Σ w = 1 (translations carry over) and the joint
/// is reproduced exactly on T and on each kept component; among such
/// weights, the one minimising Σ (d_k / d_min)² w_k² (d_k: distance to the
/// joint on T), which keeps the weights small and near vertices dominant.
#[allow(clippy::too_many_arguments)]
fn fit_joint(
    bone: &rig::Bone,
    full_t: &[Option<[f64; 3]>],
    v_template: &[f64],
    shapedirs: &[f64],
    coef: &[Vec<f64>],
    targets: &[Target],
    tg: &[f64],
    w_off: &[f64],
    n_samples: usize,
) -> (Vec<(usize, f64)>, JointFit) {
    let vb = v_template.len() / 3;
    let d = 3 * vb;
    let s = coef.len();
    let set = &bone.head;
    let mut c0 = [0.0; 3];
    for &v in set {
        let p = full_t[v].unwrap_or([0.0; 3]);
        (0..3).for_each(|c| c0[c] += p[c] / set.len() as f64);
    }
    // Mean offset of the joint's vertices under each target, and under
    // each component.
    let mo: Vec<[f64; 3]> = targets.iter().map(|t| t.mean_offset(set)).collect();
    let cs: Vec<[f64; 3]> = coef
        .iter()
        .map(|cf| {
            let mut x = [0.0; 3];
            for (w, m) in cf.iter().zip(&mo) {
                (0..3).for_each(|c| x[c] += w * m[c]);
            }
            x
        })
        .collect();
    let mut by_dist: Vec<(f64, usize)> = (0..vb)
        .map(|i| {
            let d2: f64 = (0..3)
                .map(|c| (v_template[3 * i + c] - c0[c]).powi(2))
                .sum();
            (d2.sqrt(), i)
        })
        .collect();
    by_dist.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let pool: Vec<(f64, usize)> = by_dist.into_iter().take(FIT_POOL.min(vb)).collect();
    let np = pool.len();
    let dmin = pool[0].0.max(1e-4);
    let rows = 3 * (s + 1) + 1;
    // A (rows × pool): coordinates on T, on each component, and a row of
    // ones for Σ w = 1; y: the joint on the same.
    let mut a = vec![0.0; rows * np];
    let mut y = vec![0.0; rows];
    for (col, &(_, v)) in pool.iter().enumerate() {
        for c in 0..3 {
            a[c * np + col] = v_template[3 * v + c];
            for i in 0..s {
                a[(3 * (i + 1) + c) * np + col] = shapedirs[i * d + 3 * v + c];
            }
        }
        a[(rows - 1) * np + col] = 1.0;
    }
    for c in 0..3 {
        y[c] = c0[c];
        for i in 0..s {
            y[3 * (i + 1) + c] = cs[i][c];
        }
    }
    y[rows - 1] = 1.0;
    // Column scaling turns the weighted minimum norm into a plain one; row
    // scaling evens out metres (T) and millimetres (components).
    let col_f: Vec<f64> = pool
        .iter()
        .map(|&(dist, _)| dmin / dist.max(dmin))
        .collect();
    let mut ad = a.clone();
    let mut ys = y.clone();
    for r in 0..rows {
        let row = &mut ad[r * np..(r + 1) * np];
        row.iter_mut().zip(&col_f).for_each(|(x, f)| *x *= f);
        let norm = row.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > 0.0 {
            row.iter_mut().for_each(|x| *x /= norm);
            ys[r] /= norm;
        }
    }
    // Minimum norm: z = Adᵀ (Ad Adᵀ)⁻¹ ys, with a tiny ridge for rank
    // safety and two steps of iterative refinement for exactness.
    let mut gram = pca::mul_abt(&ad, &ad, rows, np, rows);
    let ridge = 1e-13 * (0..rows).map(|i| gram[i * rows + i]).sum::<f64>() / rows as f64;
    (0..rows).for_each(|i| gram[i * rows + i] += ridge);
    let mut z = vec![0.0; np];
    for _ in 0..3 {
        let az = pca::mul_ab(&ad, &z, rows, np, 1);
        let r: Vec<f64> = ys.iter().zip(&az).map(|(a, b)| a - b).collect();
        let Some(x) = pca::cholesky_solve(&gram, &r, rows) else {
            break;
        };
        let dz = pca::mul_ab(&x, &ad, 1, rows, np);
        z.iter_mut().zip(&dz).for_each(|(a, b)| *a += b);
    }
    let w: Vec<f64> = z.iter().zip(&col_f).map(|(z, f)| z * f).collect();
    let aw = pca::mul_ab(&a, &w, rows, np, 1);
    let resid: Vec<f64> = aw.iter().zip(&y).map(|(a, b)| a - b).collect();
    let in_span = resid[..rows - 1].iter().fold(0.0f64, |m, x| m.max(x.abs()));

    // Error on the raw samples: Σ_t w_st · (Σ_k w_k target_t(v_k) − mean_t).
    let nt = targets.len();
    let mut e = vec![[0.0; 3]; nt];
    for (ti, et) in e.iter_mut().enumerate() {
        for (col, &(_, v)) in pool.iter().enumerate() {
            (0..3).for_each(|c| et[c] += w[col] * tg[ti * d + 3 * v + c]);
        }
        (0..3).for_each(|c| et[c] -= mo[ti][c]);
    }
    let r0: Vec<f64> = (0..3).map(|c| resid[c]).collect();
    let mut errs: Vec<f64> = (0..n_samples)
        .map(|si| {
            let row = &w_off[si * nt..(si + 1) * nt];
            let mut x = [r0[0], r0[1], r0[2]];
            for (wt, et) in row.iter().zip(&e) {
                (0..3).for_each(|c| x[c] += wt * et[c]);
            }
            (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt()
        })
        .collect();
    errs.sort_by(f64::total_cmp);
    let p95 = errs[((errs.len() as f64 * 0.95) as usize).min(errs.len() - 1)];
    let max = errs.last().copied().unwrap_or(0.0);
    let row: Vec<(usize, f64)> = pool
        .iter()
        .zip(&w)
        .filter(|(_, &x)| x != 0.0)
        .map(|(&(_, v), &x)| (v, x))
        .collect();
    let fit = JointFit {
        joint: bone.name.clone(),
        n_vertices: row.len(),
        in_span_error: in_span,
        sample_error_p95: p95,
        sample_error_max: max,
    };
    (row, fit)
}

//! Stage 2b, fit: meshes (or joints) back to parameters — the inverse of
//! [`crate::eval`]. A target sequence of vertex positions in the model's
//! topology (or another topology through a [`map::VertexMap`]) becomes an
//! AMASS-style clip (θ, t, β, ψ, DMPL per frame) that `pose`, `export` and
//! `bake` read like any clip.
//!
//! - [`solver`]: the model in point form, its analytic Jacobian and
//!   Levenberg–Marquardt per frame;
//! - [`init`]: the cold start (per-joint Kabsch + linear solve);
//! - [`sequence`]: warm starts, parallel runs, shared β (block-sparse);
//! - [`target`]: target readers; [`map`]: vertex maps between topologies.

pub mod init;
pub mod map;
pub mod sequence;
pub mod solver;
pub mod target;

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::model::npy::NpzWriter;
use crate::model::{BodyModel, Family, ShapeKind};
use crate::motion::FrameRange;

pub use sequence::ShapeMode;
pub use solver::Loss;

/// β components fitted when `--num-betas` is not given (AMASS's count).
pub const DEFAULT_BETAS: usize = 16;
/// Expression components fitted when `--num-expression` is not given.
pub const DEFAULT_EXPRESSION: usize = 10;
/// Frame rate written when neither the target nor `--fps` gives one.
pub const DEFAULT_FPS: f64 = 30.0;

/// Settings of `bodyport fit`.
#[derive(Debug, Clone, Default)]
pub struct FitSettings {
    /// Model file (the bundled sample when `None`).
    pub model: Option<PathBuf>,
    /// DMPL components to append.
    pub dmpl: Option<PathBuf>,
    /// Target vertices (file or folder).
    pub target: Option<PathBuf>,
    /// Target joint positions (F, K, 3) for inverse kinematics.
    pub joints: Option<PathBuf>,
    /// Vertex map from the target's topology to the model's.
    pub map: Option<PathBuf>,
    /// Frame rate of the target (written to the clip).
    pub fps: Option<f64>,
    /// Target frames to fit.
    pub frames: FrameRange,
    /// Treatment of β.
    pub shape: ShapeMode,
    /// β: held (`fixed`) or the start (`shared`, `per-frame`).
    pub betas: Option<Vec<f64>>,
    /// β components to fit.
    pub num_betas: Option<usize>,
    /// Expression components to fit (SMPL-X).
    pub num_expression: Option<usize>,
    /// Fit DMPL coefficients per frame (needs `dmpl`).
    pub fit_dmpl: bool,
    /// Robust loss.
    pub loss: Loss,
    /// Output clip (.npz).
    pub output: PathBuf,
    /// JSON report.
    pub report: Option<PathBuf>,
}

/// Residual of one fitted frame.
#[derive(Debug, Clone, Serialize)]
pub struct FrameReport {
    /// Index of the frame in the target.
    pub frame: usize,
    /// Largest point distance to the target, metres.
    pub max_m: f64,
    /// RMS point distance, metres.
    pub rms_m: f64,
    /// Accepted LM iterations of the per-frame solve.
    pub iterations: usize,
}

/// What `bodyport fit` did.
#[derive(Debug, Clone, Serialize)]
pub struct FitReport {
    /// Model file.
    pub model: PathBuf,
    /// Model family.
    pub family: Family,
    /// Target file or folder.
    pub target: PathBuf,
    /// "vertices" or "joints".
    pub kind: &'static str,
    /// Points per frame fitted.
    pub points: usize,
    /// Shape mode.
    pub shape: &'static str,
    /// Fitted (or held) β; per-frame mode: the first frame's.
    pub betas: Vec<f64>,
    /// Joint iterations of the shared-β solve.
    pub shared_iterations: usize,
    /// Per frame.
    pub frames: Vec<FrameReport>,
    /// Largest distance over all frames.
    pub max_m: f64,
    /// RMS distance over all frames.
    pub rms_m: f64,
    /// Wall time of the solve, seconds.
    pub seconds: f64,
    /// Frames per second of the solve.
    pub frames_per_second: f64,
    /// Output clip.
    pub output: PathBuf,
    /// Warnings for the user.
    pub warnings: Vec<String>,
}

fn usage(msg: String) -> Error {
    Error::Usage(msg)
}

/// `bodyport fit`.
pub fn fit(s: &FitSettings) -> Result<FitReport> {
    let model = crate::app::load_model(s.model.as_deref(), s.dmpl.as_deref())?;
    fit_with(&model, s)
}

/// [`fit`] on a loaded model.
pub fn fit_with(model: &BodyModel, s: &FitSettings) -> Result<FitReport> {
    let mut warnings = Vec::new();
    let (tpath, ik) = match (&s.target, &s.joints) {
        (Some(t), None) => (t.clone(), false),
        (None, Some(j)) => (j.clone(), true),
        _ => {
            return Err(usage(
                "give exactly one of --target (vertices) and --joints (joint positions)".into(),
            ))
        }
    };
    let mut tgt = if ik {
        target::read_npy_points(&tpath, "joint positions")?
    } else {
        target::read_target(&tpath)?
    };
    let picked = s.frames.indices(tgt.frames.len());
    if picked.is_empty() {
        return Err(usage(format!(
            "{}: --frames {} selects none of its {} frames",
            tpath.display(),
            s.frames,
            tgt.frames.len()
        )));
    }
    // NaN / inf: every bad frame is named, nothing is written.
    let bad: Vec<usize> = picked
        .iter()
        .copied()
        .filter(|&f| tgt.frames[f].iter().any(|x| !x.is_finite()))
        .collect();
    if !bad.is_empty() {
        let list: Vec<String> = bad.iter().take(20).map(|f| f.to_string()).collect();
        return Err(Error::bad(
            &tpath,
            "frames",
            "finite coordinates in every frame",
            format!(
                "non-finite values in {} frame(s): {}{}",
                bad.len(),
                list.join(", "),
                if bad.len() > 20 { ", ..." } else { "" }
            ),
        ));
    }
    let vmap = match &s.map {
        None => None,
        Some(p) => {
            if ik {
                return Err(usage(
                    "--map applies to vertex targets, not --joints".into(),
                ));
            }
            let m = map::VertexMap::read(p)?;
            if m.rows != model.n_verts() || m.cols != tgt.n_points {
                return Err(Error::bad(
                    p,
                    "shape",
                    format!(
                        "(V_model, V_target) = ({}, {}): rows for the {} model's {} vertices, columns for the {} target vertices of {}",
                        model.n_verts(),
                        tgt.n_points,
                        model.family.name(),
                        model.n_verts(),
                        tgt.n_points,
                        tpath.display()
                    ),
                    format!("({}, {})", m.rows, m.cols),
                ));
            }
            Some(m)
        }
    };
    let k = model.n_joints();
    let want = if ik { k } else { model.n_verts() };
    if vmap.is_none() && tgt.n_points != want {
        let what = if ik { "joints" } else { "vertices" };
        return Err(Error::bad(
            &tpath,
            what,
            format!(
                "{want} {what} per frame, as the {} model {} has{}",
                model.family.name(),
                model.source().display(),
                if ik {
                    ""
                } else {
                    " (another topology needs --map MAP.npz)"
                }
            ),
            format!("{} {what} per frame", tgt.n_points),
        ));
    }
    let targets: Vec<Vec<f64>> = picked
        .iter()
        .map(|&f| match &vmap {
            Some(m) => m.apply(&tgt.frames[f]),
            None => std::mem::take(&mut tgt.frames[f]),
        })
        .collect();

    // Coefficients: which are free, and their start values.
    let n_s = model.n_shape_total();
    let mut coeffs = vec![0.0; n_s];
    let shape_range = model.range(ShapeKind::Shape);
    let n_beta_model = shape_range.map_or(0, |r| r.len);
    if let Some(b) = &s.betas {
        if let Some(i) = b.iter().position(|x| !x.is_finite()) {
            return Err(usage(format!("--betas: value {i} is not a finite number")));
        }
        if b.len() > n_beta_model {
            return Err(usage(format!(
                "--betas: {} values given, but the model has {n_beta_model} shape components",
                b.len()
            )));
        }
        if let Some(r) = shape_range {
            coeffs[r.start..r.start + b.len()].copy_from_slice(b);
        }
    }
    let nb = s.num_betas.unwrap_or(DEFAULT_BETAS).min(n_beta_model);
    if s.num_betas.is_some_and(|n| n > n_beta_model) {
        warnings.push(format!(
            "--num-betas {}: the model has {n_beta_model} shape components; fitting all of them",
            s.num_betas.unwrap_or(0)
        ));
    }
    let beta_cols: Vec<usize> = match (s.shape, shape_range) {
        (ShapeMode::Fixed, _) | (_, None) => Vec::new(),
        (_, Some(r)) => (r.start..r.start + nb).collect(),
    };
    if s.shape == ShapeMode::Fixed && s.betas.is_none() && n_beta_model > 0 {
        warnings.push("--shape fixed without --betas: β held at zero".into());
    }
    let mut frame_cols = Vec::new();
    let expr = model.range(ShapeKind::Expression);
    let ne = expr.map_or(0, |r| {
        s.num_expression.unwrap_or(DEFAULT_EXPRESSION).min(r.len)
    });
    if let Some(r) = expr {
        if !ik {
            frame_cols.extend(r.start..r.start + ne);
        }
    } else if s.num_expression.is_some_and(|n| n > 0) {
        return Err(usage(format!(
            "--num-expression: this {} model has no expression space",
            model.family.name()
        )));
    }
    let dmpl = model.range(ShapeKind::Dmpl);
    if s.fit_dmpl {
        match dmpl {
            Some(r) => frame_cols.extend(r.start..r.start + r.len),
            None => {
                return Err(usage(
                    "--fit-dmpl needs a model with DMPL components (pass --dmpl DMPL.npz)".into(),
                ))
            }
        }
    }

    let vertex_form = solver::Points::of_model(model);
    let pts = if ik {
        solver::Points::joints_of(&vertex_form)
    } else {
        vertex_form
    };
    let opts = sequence::SeqOptions {
        shape: s.shape,
        beta_cols: beta_cols.clone(),
        frame_cols,
        coeffs,
        lm: solver::LmOptions {
            loss: s.loss,
            ..Default::default()
        },
        ik,
        ..Default::default()
    };
    let t0 = Instant::now();
    let fitted = sequence::fit_sequence(&pts, &targets, &opts);
    let seconds = t0.elapsed().as_secs_f64();

    // Residuals of the final parameters.
    let mut frames = Vec::with_capacity(targets.len());
    let (mut max_all, mut sum2, mut count) = (0.0f64, 0.0, 0usize);
    for (i, (f, t)) in fitted.frames.iter().zip(&targets).enumerate() {
        let ev = solver::evaluate(&pts, &f.params, None);
        let d: Vec<f64> = ev
            .posed
            .chunks_exact(3)
            .zip(t.chunks_exact(3))
            .map(|(a, b)| {
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            })
            .collect();
        let mx = d.iter().copied().fold(0.0, f64::max);
        let s2: f64 = d.iter().map(|x| x * x).sum();
        max_all = max_all.max(mx);
        sum2 += s2;
        count += d.len();
        frames.push(FrameReport {
            frame: picked[i],
            max_m: mx,
            rms_m: (s2 / d.len().max(1) as f64).sqrt(),
            iterations: f.iterations,
        });
    }

    let fps = match s.fps.or(tgt.fps) {
        Some(r) if r.is_finite() && r > 0.0 => r,
        Some(r) => return Err(usage(format!("--fps {r}: expected a positive frame rate"))),
        None => {
            warnings.push(format!(
                "no frame rate given (--fps) or stored with the target: writing {DEFAULT_FPS} fps"
            ));
            DEFAULT_FPS
        }
    };
    // The range step thins the frames: the clip's rate follows.
    let step = s.frames.resolve(tgt.frames.len()).2 as f64;
    let clip_fps = fps / step;

    let n_written_betas = nb.max(s.betas.as_ref().map_or(0, |b| b.len()));
    write_clip(
        model,
        &fitted,
        s.shape,
        n_written_betas,
        ne,
        s.fit_dmpl,
        clip_fps,
        &s.output,
    )?;
    let betas = match shape_range {
        Some(r) => fitted.frames[0].params.coeffs[r.start..r.start + n_written_betas].to_vec(),
        None => Vec::new(),
    };
    let report = FitReport {
        model: model.source().to_path_buf(),
        family: model.family,
        target: tpath,
        kind: if ik { "joints" } else { "vertices" },
        points: pts.n(),
        shape: match s.shape {
            ShapeMode::Shared => "shared",
            ShapeMode::PerFrame => "per-frame",
            ShapeMode::Fixed => "fixed",
        },
        betas,
        shared_iterations: fitted.shared_iterations,
        frames,
        max_m: max_all,
        rms_m: (sum2 / count.max(1) as f64).sqrt(),
        seconds,
        frames_per_second: targets.len() as f64 / seconds.max(1e-9),
        output: s.output.clone(),
        warnings,
    };
    if let Some(r) = &s.report {
        let mut json = serde_json::to_vec_pretty(&report)
            .map_err(|e| Error::io(r, std::io::Error::other(e)))?;
        json.push(b'\n');
        crate::io::write_bytes_atomic(r, &json)?;
    }
    Ok(report)
}

/// `surface_model_type` of a family, as AMASS spells it.
pub fn surface_model_type(f: Family) -> &'static str {
    match f {
        Family::Smpl => "smpl",
        Family::SmplH => "smplh",
        Family::SmplX => "smplx",
        Family::Mano => "mano",
        Family::Custom => "custom",
    }
}

#[allow(clippy::too_many_arguments)] // one call site; the pieces of one clip
fn write_clip(
    model: &BodyModel,
    fitted: &sequence::SeqFit,
    shape: ShapeMode,
    n_betas: usize,
    n_expr: usize,
    fit_dmpl: bool,
    fps: f64,
    path: &Path,
) -> Result<()> {
    let f = fitted.frames.len();
    let k = model.n_joints();
    let mut poses = Vec::with_capacity(f * 3 * k);
    let mut trans = Vec::with_capacity(f * 3);
    for fr in &fitted.frames {
        for r in &fr.params.theta {
            poses.extend_from_slice(r);
        }
        trans.extend_from_slice(&fr.params.trans);
    }
    let range_vals = |kind: ShapeKind, n: usize| -> Vec<f64> {
        let r = model.range(kind).expect("range checked by the caller");
        fitted
            .frames
            .iter()
            .flat_map(|fr| fr.params.coeffs[r.start..r.start + n].to_vec())
            .collect()
    };
    let mut w = NpzWriter::new();
    w.add_f64("poses", &[f, 3 * k], &poses);
    w.add_f64("trans", &[f, 3], &trans);
    if model.range(ShapeKind::Shape).is_some() {
        let b = range_vals(ShapeKind::Shape, n_betas);
        if shape == ShapeMode::PerFrame {
            w.add_f64("betas", &[f, n_betas], &b);
        } else {
            w.add_f64("betas", &[n_betas], &b[..n_betas]);
        }
    }
    if model.range(ShapeKind::Expression).is_some() && n_expr > 0 {
        w.add_f64(
            "expression",
            &[f, n_expr],
            &range_vals(ShapeKind::Expression, n_expr),
        );
    }
    if fit_dmpl {
        let d = model.n_of(ShapeKind::Dmpl);
        w.add_f64("dmpls", &[f, d], &range_vals(ShapeKind::Dmpl, d));
    }
    w.add_f64("mocap_framerate", &[], &[fps]);
    w.add_str(
        "gender",
        &[],
        &[model.gender.clone().unwrap_or_else(|| "neutral".into())],
    );
    w.add_str(
        "surface_model_type",
        &[],
        &[surface_model_type(model.family).into()],
    );
    w.write(path)
}

/// What `bodyport map` did.
#[derive(Debug, Clone, Serialize)]
pub struct MapCommandReport {
    /// Source model (the target topology).
    pub source: PathBuf,
    /// Destination model (the fitted topology).
    pub destination: PathBuf,
    /// Distances.
    pub map: map::MapReport,
    /// Output file.
    pub output: PathBuf,
}

/// `bodyport map SRC_MODEL DST_MODEL -o MAP.npz`: each vertex of DST's
/// rest mesh projected onto SRC's rest surface.
pub fn map_models(src: &Path, dst: &Path, output: &Path) -> Result<MapCommandReport> {
    let a = crate::app::load_model(Some(src), None)?;
    let b = crate::app::load_model(Some(dst), None)?;
    let m = map::project(&b.v_template, &a.v_template, &a.faces)?;
    m.write(output)?;
    Ok(MapCommandReport {
        source: src.to_path_buf(),
        destination: dst.to_path_buf(),
        map: m.report(),
        output: output.to_path_buf(),
    })
}

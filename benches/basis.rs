//! Benchmark: error against target count for the eigen-corrective basis
//! (issue 11), held out: each factorisation is fitted on one clip's poses
//! and the error is measured on another clip's. Side by side:
//! - plain: the truncated SVD of the corrective matrix P (all features alike);
//! - clip-weighted: weighted by the fitting clip's second moment alone (λ = 0);
//! - weighted: what `--basis-poses` of the fitting clip does, the clip's
//!   second moment plus λ = `PRIOR_LAMBDA` × the default pose set's
//!   (`rig::basis::Weighting`); a sweep over λ follows each table;
//! - per-joint: the same with only each joint's 9 × 9 block of the clip's
//!   moment (`Weighting::per_joint`: without how the clip coordinates the
//!   joints);
//! - strongest: only the N per-joint corrective targets with the largest
//!   ‖column of P‖ × RMS of their feature on the fitting clip (what a runtime
//!   that caps the correctives does, e.g. Unity's SMPL package);
//! - drop: no correctives (what MHR's exporter does).
//!
//! A second table per model: the weighted and per-joint bases with the
//! minimax reweighting (`Factorisation::minimax`, on the fitting clip:
//! its max error before → after, then held out); the oracle, a basis fitted
//! on the held-out clip itself (λ = 0, same N; plain and minimax); and the
//! distribution, a basis fitted on 3000 poses of ten more clips of the same
//! generator (λ = 0), what a basis reaches when it must hold for any clip
//! of that kind rather than for the frames it was fitted on; and that
//! distribution basis with the minimax reweighting on its 3000 poses
//! ("distribution + minimax").
//!
//! Errors are max and RMS vertex distance of the corrective offset from the
//! full correctives' (`rig::basis`: it bounds the posed vertex error).
//!
//! Models (the real SMPL-family files are licensed and never used here):
//! SMPL, SMPL-H and SMPL-X sized structured synthetic bodies (vertices
//! around the bones of the family's skeleton, smooth skin weights blending
//! neighbouring bones, [`structured`] and [`skin_weights`]) whose
//! correctives are learned by bodyport's learner against dual-quaternion
//! skinning ([`learned`]: `learn::learn`, as `bodyport learn-correctives`),
//! like real correctives are learned; with `--random-fields` also the same
//! bodies with nine independent smooth random fields per joint as
//! correctives (the incompressible worst case); and the bundled MakeHuman
//! sample with its 162 learned correctives (fitted on
//! samples/makehuman_walk.npz, measured on samples/makehuman_reach.npz).
//!
//! Last, the SMPL-X case within 256 morph targets: 10 shape + 100
//! expression targets + the basis, through the library's `export` with
//! `--morph-budget 256`; the report line is printed.
//!
//! `cargo bench --bench basis` (add `--quick` to skip the SMPL-X export,
//! `--random-fields` for the random-field tables, `--no-learned` to skip
//! the learner's bodies and the SMPL-X export: the smallest run, the
//! sample's table and, with `--random-fields`, the random-field ones;
//! `--cache` keeps the learned correctives in `target/bench-cache/` and
//! reads them back on the next run instead of learning again — [`learned`]).

#![allow(clippy::needless_range_loop)] // index loops over parallel arrays read best here

use std::path::Path;
use std::time::Instant;

use bodyport::eval::kernels::rodrigues;
use bodyport::learn::poses::Poses;
use bodyport::model::{BodyModel, Family, ModelParts, ShapeKind, ShapeRange, SparseRows};
use bodyport::rig::basis::{
    subset_error, ErrorFigures, Factorisation, PoseSet, Weighting, PRIOR_LAMBDA,
};

/// splitmix64 in [0, 1).
struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
}

/// The 22 SMPL body joints: (parent, rest position in metres, Y up, limb radius).
const BODY: [(i64, [f64; 3], f64); 22] = [
    (-1, [0.0, 0.0, 0.0], 0.12),
    (0, [0.06, -0.09, 0.0], 0.08),
    (0, [-0.06, -0.09, 0.0], 0.08),
    (0, [0.0, 0.11, 0.0], 0.12),
    (1, [0.1, -0.47, 0.0], 0.06),
    (2, [-0.1, -0.47, 0.0], 0.06),
    (3, [0.0, 0.24, 0.0], 0.12),
    (4, [0.09, -0.87, -0.04], 0.045),
    (5, [-0.09, -0.87, -0.04], 0.045),
    (6, [0.0, 0.29, 0.0], 0.12),
    (7, [0.11, -0.93, 0.08], 0.035),
    (8, [-0.11, -0.93, 0.08], 0.035),
    (9, [0.0, 0.5, 0.0], 0.05),
    (9, [0.08, 0.41, 0.0], 0.06),
    (9, [-0.08, 0.41, 0.0], 0.06),
    (12, [0.0, 0.6, 0.03], 0.09),
    (13, [0.18, 0.44, 0.0], 0.05),
    (14, [-0.18, 0.44, 0.0], 0.05),
    (16, [0.44, 0.42, 0.0], 0.04),
    (17, [-0.44, 0.42, 0.0], 0.04),
    (18, [0.7, 0.42, 0.0], 0.03),
    (19, [-0.7, 0.42, 0.0], 0.03),
];

/// Joints of a family: parents, rest positions, radii, and the amplitude
/// (rad) the synthetic clips move each with.
struct Skeleton {
    parents: Vec<Option<usize>>,
    pos: Vec<[f64; 3]>,
    radius: Vec<f64>,
    amp: Vec<f64>,
}

impl Skeleton {
    fn add(&mut self, p: i64, x: [f64; 3], r: f64, a: f64) {
        self.parents.push((p >= 0).then_some(p as usize));
        self.pos.push(x);
        self.radius.push(r);
        self.amp.push(a);
    }

    /// Five three-joint fingers on each wrist (joints 20 and 21).
    fn hands(&mut self) {
        for (wrist, side) in [(20usize, 1.0), (21, -1.0)] {
            for finger in 0..5 {
                let mut parent = wrist as i64;
                for seg in 0..3 {
                    let w = self.pos[wrist];
                    let x = [
                        w[0] + side * (0.04 + 0.028 * seg as f64),
                        w[1] - 0.005 * seg as f64,
                        w[2] + 0.02 * (finger as f64 - 2.0),
                    ];
                    let j = self.pos.len() as i64;
                    self.add(parent, x, 0.01, 0.6);
                    parent = j;
                }
            }
        }
    }
}

fn skeleton(family: Family) -> Skeleton {
    let mut s = Skeleton {
        parents: vec![],
        pos: vec![],
        radius: vec![],
        amp: vec![],
    };
    for (j, &(p, x, r)) in BODY.iter().enumerate() {
        // limbs swing most, the spine and collars less
        let a = match j {
            1 | 2 | 4 | 5 | 16..=19 => 0.8,
            7 | 8 | 20 | 21 => 0.5,
            _ => 0.25,
        };
        s.add(p, x, r, a);
    }
    match family {
        Family::Smpl => {
            s.add(20, [0.78, 0.42, 0.0], 0.03, 0.3);
            s.add(21, [-0.78, 0.42, 0.0], 0.03, 0.3);
        }
        Family::SmplH => s.hands(),
        _ => {
            s.add(15, [0.0, 0.56, 0.06], 0.04, 0.2);
            s.add(15, [0.03, 0.64, 0.08], 0.012, 0.2);
            s.add(15, [-0.03, 0.64, 0.08], 0.012, 0.2);
            s.hands();
        }
    }
    s
}

/// A body of `v` vertices around the bones of `family` with structured
/// correctives: joint j's nine targets move the vertices within a few limb
/// radii of the joint (Gaussian falloff, σ = 1.5 radius + 2 cm, zero below
/// 1e-3 of the peak) by a smooth field g(x)·(M(x − J) + b), M and b random
/// per target (M entries ±0.15, b ±1 cm scaled by the radius) — smooth and
/// local, as learned correctives are. Skinning: each vertex to its bone.
fn structured(family: Family, v: usize, seed: u64) -> BodyModel {
    let sk = skeleton(family);
    let k = sk.parents.len();
    let mut rng = Rng(seed);
    // vertices: per joint, around the bone from its parent (or itself)
    let size: Vec<f64> = (0..k)
        .map(|j| {
            let len = sk.parents[j].map_or(0.1, |p| dist(sk.pos[j], sk.pos[p]).max(0.02));
            len * sk.radius[j]
        })
        .collect();
    let total: f64 = size.iter().sum();
    let mut owner = Vec::with_capacity(v);
    let mut xyz = Vec::with_capacity(3 * v);
    for j in 0..k {
        let n = if j + 1 == k {
            v - owner.len()
        } else {
            ((size[j] / total) * v as f64).round() as usize
        };
        let a = sk.parents[j].map_or(sk.pos[j], |p| sk.pos[p]);
        for _ in 0..n.min(v - owner.len()) {
            let t = rng.uniform();
            let r = sk.radius[j];
            for c in 0..3 {
                xyz.push(a[c] + t * (sk.pos[j][c] - a[c]) + rng.range(-r, r));
            }
            owner.push(j);
        }
    }
    let v = owner.len();
    let f = 9 * (k - 1);
    let mut posedirs = vec![0.0; f * 3 * v];
    for j in 1..k {
        let jp = sk.pos[j];
        let sigma = 1.5 * sk.radius[j] + 0.02;
        for e in 0..9 {
            let m: Vec<f64> = (0..9).map(|_| rng.range(-0.15, 0.15)).collect();
            let b: Vec<f64> = (0..3)
                .map(|_| rng.range(-0.01, 0.01) * sk.radius[j] / 0.05)
                .collect();
            let row = &mut posedirs[((j - 1) * 9 + e) * 3 * v..((j - 1) * 9 + e + 1) * 3 * v];
            for vi in 0..v {
                let d = [
                    xyz[3 * vi] - jp[0],
                    xyz[3 * vi + 1] - jp[1],
                    xyz[3 * vi + 2] - jp[2],
                ];
                let g = (-(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) / (2.0 * sigma * sigma)).exp();
                if g < 1e-3 {
                    continue;
                }
                for c in 0..3 {
                    row[3 * vi + c] =
                        g * (m[3 * c] * d[0] + m[3 * c + 1] * d[1] + m[3 * c + 2] * d[2] + b[c]);
                }
            }
        }
    }
    let w = skin_weights(&sk, &xyz, &owner);
    // each joint regressed from its 16 nearest vertices (their mean is near it)
    let mut reg = vec![0.0; k * v];
    for j in 0..k {
        let mut near: Vec<(f64, usize)> = (0..v)
            .map(|vi| {
                (
                    dist([xyz[3 * vi], xyz[3 * vi + 1], xyz[3 * vi + 2]], sk.pos[j]),
                    vi,
                )
            })
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for &(_, vi) in near.iter().take(16) {
            reg[j * v + vi] = 1.0 / 16.0;
        }
    }
    let parts = ModelParts {
        family,
        gender: None,
        v_template: xyz,
        faces: (0..v as u32 - 2).map(|i| [i, i + 1, i + 2]).collect(),
        joint_names: (0..k).map(|j| format!("joint_{j}")).collect(),
        parents: sk.parents.clone(),
        joint_regressor: SparseRows::from_dense(k, v, &reg),
        weights: SparseRows::from_dense(v, k, &w),
        shapedirs: vec![0.0; 3 * v],
        shape_ranges: vec![ShapeRange {
            kind: ShapeKind::Shape,
            start: 0,
            len: 1,
        }],
        shape_names: None,
        posedirs,
        uvs: None,
        hands: vec![],
    };
    BodyModel::new(parts, Path::new("structured synthetic")).expect("valid model")
}

/// Smooth skin weights, as tests/python/fixtures.py's: each joint's bone is
/// the segments to its children (a leaf: 0.6 of its parent bone onwards);
/// a vertex weighs joint k by exp(−½((d_k − d_min)/σ)²), σ = 0.45 × the
/// limb radius of the vertex's bone + 4 mm, at most 4 influences, none
/// below 2 % of the largest, normalised. Vertices near a joint blend the
/// two bones, so LBS and DQS differ there, as on a real body.
fn skin_weights(sk: &Skeleton, xyz: &[f64], owner: &[usize]) -> Vec<f64> {
    let k = sk.parents.len();
    let v = owner.len();
    let mut segs: Vec<Vec<([f64; 3], [f64; 3])>> = vec![vec![]; k];
    for c in 0..k {
        if let Some(p) = sk.parents[c] {
            segs[p].push((sk.pos[p], sk.pos[c]));
        }
    }
    for j in 0..k {
        if segs[j].is_empty() {
            let a = sk.pos[j];
            let d = sk.parents[j].map_or([0.0, 0.1, 0.0], |p| {
                [0, 1, 2].map(|c| 0.6 * (a[c] - sk.pos[p][c]))
            });
            segs[j].push((a, [a[0] + d[0], a[1] + d[1], a[2] + d[2]]));
        }
    }
    let seg_dist = |x: [f64; 3], (a, b): ([f64; 3], [f64; 3])| {
        let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let len2 = (ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]).max(1e-12);
        let t = (((x[0] - a[0]) * ab[0] + (x[1] - a[1]) * ab[1] + (x[2] - a[2]) * ab[2]) / len2)
            .clamp(0.0, 1.0);
        dist(x, [a[0] + t * ab[0], a[1] + t * ab[1], a[2] + t * ab[2]])
    };
    let mut w = vec![0.0; v * k];
    for vi in 0..v {
        let x = [xyz[3 * vi], xyz[3 * vi + 1], xyz[3 * vi + 2]];
        let d: Vec<f64> = (0..k)
            .map(|j| {
                segs[j]
                    .iter()
                    .map(|&s| seg_dist(x, s))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let dmin = d.iter().copied().fold(f64::INFINITY, f64::min);
        let sigma = 0.45 * sk.radius[owner[vi]] + 0.004;
        let mut cand: Vec<(f64, usize)> = (0..k)
            .map(|j| ((-0.5 * ((d[j] - dmin) / sigma).powi(2)).exp(), j))
            .collect();
        cand.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let top = cand[0].0;
        let kept: Vec<(f64, usize)> = cand
            .into_iter()
            .take(4)
            .filter(|c| c.0 >= 0.02 * top)
            .collect();
        let sum: f64 = kept.iter().map(|c| c.0).sum();
        for (x, j) in kept {
            w[vi * k + j] = x / sum;
        }
    }
    w
}

/// The structured body of [`structured`] with its correctives replaced by
/// ones bodyport's learner (`learn::learn`, what `bodyport
/// learn-correctives` runs) fits to dual-quaternion skinning of the same
/// mesh and skin, from the fitting clip's frames plus the learner's
/// default 1500 random poses — the way the bundled sample's were made.
///
/// With `cache` (`--cache`), the learned correctives are read from
/// `target/bench-cache/basis-learned-<family>.bin` when that file's key
/// (a hash of the base body, the clip and the learner's options) matches,
/// and written there after learning otherwise. The key cannot see changes
/// to the learner's code: delete the directory after editing `src/learn/`.
/// Without `--cache` the learner always runs (the README's figures).
fn learned(family: Family, v: usize, train: &Poses, cache: bool) -> (BodyModel, f64) {
    let base = structured(family, v, 11);
    let opts = bodyport::learn::LearnOptions {
        n_test: 16,
        ..Default::default()
    };
    let key = cache_key(&base, train, &opts);
    let file = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("target/bench-cache")
        .join(format!("basis-learned-{family:?}.bin").to_lowercase());
    if cache {
        if let Some((posedirs, secs)) = read_cache(&file, key, base.posedirs.len()) {
            let mut parts = base.parts();
            parts.posedirs = posedirs;
            let model = BodyModel::new(parts, Path::new("structured synthetic")).expect("valid");
            eprintln!("learned correctives from {}", file.display());
            return (model, secs);
        }
    }
    let t0 = Instant::now();
    let (model, _) = bodyport::learn::learn(&base, std::slice::from_ref(train), &[], &opts)
        .expect("learned correctives");
    let secs = t0.elapsed().as_secs_f64();
    if cache {
        write_cache(&file, key, &model.posedirs, secs);
    }
    (model, secs)
}

/// FNV-1a over the bytes the learner's result depends on (besides its code).
fn cache_key(base: &BodyModel, train: &Poses, opts: &bodyport::learn::LearnOptions) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    };
    let p = base.parts();
    for x in p.v_template.iter().chain(&p.posedirs) {
        eat(&x.to_le_bytes());
    }
    for r in &train.rotations {
        for x in r.iter() {
            eat(&x.to_le_bytes());
        }
    }
    eat(format!("{:?} {:?}", p.weights, opts).as_bytes());
    h
}

/// The cache file: key, learner seconds, then the posedirs (f64 LE).
fn read_cache(file: &Path, key: u64, len: usize) -> Option<(Vec<f64>, f64)> {
    let bytes = std::fs::read(file).ok()?;
    if bytes.len() != 16 + 8 * len || bytes[..8] != key.to_le_bytes() {
        return None;
    }
    let f = |c: &[u8]| f64::from_le_bytes(c.try_into().unwrap());
    let secs = f(&bytes[8..16]);
    Some((bytes[16..].chunks_exact(8).map(f).collect(), secs))
}

fn write_cache(file: &Path, key: u64, posedirs: &[f64], secs: f64) {
    let mut out = Vec::with_capacity(16 + 8 * posedirs.len());
    out.extend_from_slice(&key.to_le_bytes());
    out.extend_from_slice(&secs.to_le_bytes());
    for x in posedirs {
        out.extend_from_slice(&x.to_le_bytes());
    }
    let tmp = file.with_extension("tmp");
    let ok = std::fs::create_dir_all(file.parent().unwrap()).is_ok()
        && std::fs::write(&tmp, &out).is_ok()
        && std::fs::rename(&tmp, file).is_ok();
    if !ok {
        eprintln!("could not write the cache {}", file.display());
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// A synthetic clip: every joint axis a sum of two sinusoids of random
/// phase, its amplitude the joint's (root at rest).
fn clip(amp: &[f64], frames: usize, seed: u64) -> Poses {
    let k = amp.len();
    let mut rng = Rng(seed);
    let params: Vec<[f64; 4]> = (0..3 * k)
        .map(|_| {
            [
                rng.range(0.5, 2.0),
                rng.range(0.0, 6.3),
                rng.range(1.5, 4.0),
                rng.range(0.0, 6.3),
            ]
        })
        .collect();
    let mut p = Poses::new(k);
    for fr in 0..frames {
        let t = fr as f64 / 30.0;
        for j in 0..k {
            let r: Vec<f64> = (0..3)
                .map(|c| {
                    let q = params[3 * j + c];
                    let a = if j == 0 { 0.0 } else { amp[j] };
                    a * (0.7 * (q[0] * t + q[1]).sin() + 0.3 * (q[2] * t + q[3]).sin())
                })
                .collect();
            p.rotations.push(rodrigues([r[0], r[1], r[2]]));
        }
    }
    p
}

/// λ values of the prior sweep (the held-out max error at each N).
const LAMBDAS: [f64; 6] = [0.0, 0.1, 0.25, 0.5, 1.0, 2.0];

/// One row per N: plain, weighted by the clip alone (λ = 0), weighted as
/// `--basis-poses` does (clip + λ·prior, λ = [`PRIOR_LAMBDA`]), per-joint
/// (the same with the clip's per-joint blocks), strongest, drop; then the
/// held-out max error of the weighted basis against λ.
fn table(name: &str, model: &BodyModel, train: &Poses, test: &Poses, many: Option<&Poses>) {
    let f = model.n_pose_features();
    let fit = PoseSet::of(train, "fit");
    let held = PoseSet::of(test, "held out");
    let prior = PoseSet::default_for(model);
    let t0 = Instant::now();
    let plain = Factorisation::new(&model.posedirs, f, None).unwrap();
    let t_plain = t0.elapsed().as_secs_f64();
    let weighting = |lambda: f64, per_joint: bool| {
        let w = Weighting {
            clip: &fit,
            prior: Some(&prior),
            lambda,
            per_joint,
        };
        Factorisation::new(&model.posedirs, f, Some(w)).unwrap()
    };
    let weighted = |lambda: f64| weighting(lambda, false);
    let clip_only = weighted(0.0);
    let shipped = weighted(PRIOR_LAMBDA);
    let per_joint = weighting(PRIOR_LAMBDA, true);
    let cp = plain.error_curve(&held);
    let cc = clip_only.error_curve(&held);
    let cw = shipped.error_curve(&held);
    let cj = per_joint.error_curve(&held);
    // per-joint targets by strength on the fitting clip
    let n3 = 3 * model.n_verts();
    let mut strength: Vec<(f64, usize)> = (0..f)
        .map(|c| {
            let col: f64 = model.posedirs[c * n3..(c + 1) * n3]
                .iter()
                .map(|x| x * x)
                .sum::<f64>()
                .sqrt();
            let rms = (fit
                .features
                .chunks_exact(f)
                .map(|r| r[c] * r[c])
                .sum::<f64>()
                / fit.n as f64)
                .sqrt();
            (col * rms, c)
        })
        .collect();
    strength.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mm = |e: ErrorFigures| format!("{:.2} / {:.3}", e.max_m * 1e3, e.rms_m * 1e3);
    println!(
        "\n{name}: {} vertices, {} joints, {f} corrective targets; plain rank {}, factorisation {:.2} s; fit {} poses, held out {} poses",
        model.n_verts(),
        model.n_joints(),
        plain.rank,
        t_plain,
        fit.n,
        held.n
    );
    println!("| N | plain max / rms (mm) | clip-weighted (λ = 0) | weighted (λ = {PRIOR_LAMBDA}) | per-joint (λ = {PRIOR_LAMBDA}) | N strongest | drop | weighted ÷ strongest / ÷ drop (max) | per-joint ÷ strongest / ÷ drop (max) |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let drop = cp[0];
    let ns: Vec<usize> = [16usize, 32, 64, 128, f]
        .into_iter()
        .filter(|&n| n <= f)
        .collect();
    for &n in &ns {
        let keep: Vec<usize> = strength.iter().take(n).map(|s| s.1).collect();
        let st = subset_error(&model.posedirs, f, &keep, &held);
        let (p, c, w, j) = (
            cp[n.min(plain.rank)],
            cc[n.min(clip_only.rank)],
            cw[n.min(shipped.rank)],
            cj[n.min(per_joint.rank)],
        );
        let ratios = |e: ErrorFigures| {
            format!(
                "{:.3} / {:.4}",
                e.max_m / st.max_m.max(1e-300),
                e.max_m / drop.max_m.max(1e-300)
            )
        };
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            if n == f {
                format!("{n} (full)")
            } else {
                n.to_string()
            },
            mm(p),
            mm(c),
            mm(w),
            mm(j),
            mm(st),
            mm(drop),
            ratios(w),
            ratios(j)
        );
    }
    let many = many.map(|p| PoseSet::of(p, "many clips"));
    minimax_table(model, &fit, &held, &prior, many.as_ref(), &ns, drop);
    // the choice of λ: held-out max error (mm) at each N
    let cols: Vec<usize> = ns.iter().copied().filter(|&n| n < f).collect();
    println!(
        "  λ sweep, held-out max (mm) at N = {}:",
        cols.iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(" / ")
    );
    for lambda in LAMBDAS {
        let fac = weighted(lambda);
        let c = fac.error_curve(&held);
        println!(
            "  λ = {lambda}: {}",
            cols.iter()
                .map(|&n| format!("{:.2}", c[n.min(fac.rank)].max_m * 1e3))
                .collect::<Vec<_>>()
                .join(" / ")
        );
    }
}

/// The minimax-leaning bases ([`Factorisation::minimax`], fitted on the
/// fitting clip: its max error before → after the reweighting, then the
/// held-out error) and the oracle: the basis fitted on the held-out clip
/// itself (λ = 0, same N; with the minimax reweighting on that clip too),
/// what a rank-N basis linear in R − I reaches on those poses when it
/// knows them.
fn minimax_table(
    model: &BodyModel,
    fit: &PoseSet,
    held: &PoseSet,
    prior: &PoseSet,
    many: Option<&PoseSet>,
    ns: &[usize],
    drop: ErrorFigures,
) {
    let f = model.n_pose_features();
    let pd = &model.posedirs;
    let w = |per_joint: bool| Weighting {
        clip: fit,
        prior: Some(prior),
        lambda: PRIOR_LAMBDA,
        per_joint,
    };
    let oracle = Factorisation::new(pd, f, Some(Weighting::clip(held))).unwrap();
    let co = oracle.error_curve(held);
    // the clips' distribution: many clips of the same generator
    let dist = many.map(|m| {
        let fac = Factorisation::new(pd, f, Some(Weighting::clip(m))).unwrap();
        (fac.error_curve(held), fac.rank)
    });
    let mm = |e: ErrorFigures| format!("{:.2} / {:.3}", e.max_m * 1e3, e.rms_m * 1e3);
    println!("\n| N | weighted minimax: fit max before → after (mm) | held out max / rms | per-joint minimax: fit before → after | held out | oracle (fitted on the held-out clip) | oracle minimax | distribution ({}) | distribution + minimax | ÷ drop (max): weighted minimax / per-joint minimax / oracle / oracle minimax / distribution / distribution + minimax |", many.map_or("—".to_string(), |m| format!("{} poses of 10 more clips", m.n)));
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let t0 = Instant::now();
    for &n in ns.iter().filter(|&&n| n < f) {
        let run = |w: Weighting, on: &PoseSet| {
            let (fac, maxes) = Factorisation::minimax(pd, f, Some(w), n, on).unwrap();
            (fac.measured_error(pd, n, held), maxes)
        };
        let (wm, wmx) = run(w(false), fit);
        let (jm, jmx) = run(w(true), fit);
        let (om, _) = run(Weighting::clip(held), held);
        let o = co[n.min(oracle.rank)];
        let di = dist.as_ref().map(|(c, r)| c[n.min(*r)]);
        // weighted by and reweighted on the distribution's poses
        let dm = many.map(|m| run(Weighting::clip(m), m).0);
        let best = |m: &[f64]| m.iter().copied().fold(f64::INFINITY, f64::min);
        let r = |e: ErrorFigures| format!("{:.4}", e.max_m / drop.max_m.max(1e-300));
        println!(
            "| {n} | {:.2} → {:.2} | {} | {:.2} → {:.2} | {} | {} | {} | {} | {} | {} / {} / {} / {} / {} / {} |",
            wmx[0] * 1e3,
            best(&wmx) * 1e3,
            mm(wm),
            jmx[0] * 1e3,
            best(&jmx) * 1e3,
            mm(jm),
            mm(o),
            mm(om),
            di.map_or("—".to_string(), mm),
            dm.map_or("—".to_string(), mm),
            r(wm),
            r(jm),
            r(o),
            r(om),
            di.map_or("—".to_string(), r),
            dm.map_or("—".to_string(), r)
        );
    }
    println!(
        "  (minimax rounds {}, γ = {}; {:.1} s)",
        bodyport::rig::basis::MINIMAX_ROUNDS,
        bodyport::rig::basis::MINIMAX_GAMMA,
        t0.elapsed().as_secs_f64()
    );
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let random_fields = std::env::args().any(|a| a == "--random-fields");
    let no_learned = std::env::args().any(|a| a == "--no-learned");
    let cache = std::env::args().any(|a| a == "--cache");
    println!("eigen-corrective basis, held-out error (fit on one clip, measured on another)");
    let mut smplx = None;
    for (name, family, v) in [
        ("SMPL", Family::Smpl, 6890),
        ("SMPL-H", Family::SmplH, 6890),
        ("SMPL-X", Family::SmplX, 10475),
    ] {
        let amp = skeleton(family).amp;
        let (train, test) = (clip(&amp, 300, 1), clip(&amp, 200, 2));
        // ten more clips of the same generator (other seeds): the clips' distribution
        let mut many = Poses::new(amp.len());
        for seed in 3..13 {
            many.rotations
                .extend_from_slice(&clip(&amp, 300, seed).rotations);
        }
        let learned = (!no_learned).then(|| learned(family, v, &train, cache));
        if let Some((model, secs)) = &learned {
            table(
                &format!("{name} (structured synthetic, learned correctives; learner {secs:.0} s)"),
                model,
                &train,
                &test,
                Some(&many),
            );
        }
        if random_fields {
            table(
                &format!("{name} (structured synthetic, random-field correctives)"),
                &structured(family, v, 11),
                &train,
                &test,
                Some(&many),
            );
        }
        if family == Family::SmplX {
            smplx = learned.map(|(m, _)| m);
        }
    }
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mh = bodyport::model::load(&repo.join("samples/makehuman.npz")).expect("bundled sample");
    let read = |n: &str| {
        let c = bodyport::motion::read_clip(&repo.join("samples").join(n)).expect("sample clip");
        Poses::from_clip(&mh, &c).expect("sample clip fits the sample")
    };
    table(
        "MakeHuman sample (learned correctives; walk -> reach)",
        &mh,
        &read("makehuman_walk.npz"),
        &read("makehuman_reach.npz"),
        None,
    );
    if let (false, Some(m)) = (quick, smplx) {
        smplx_within_256(&m);
    }
}

/// SMPL-X (structured, learned correctives, 300 shape + 100 expression
/// components) animated
/// with expression tracks within 256 morph targets.
fn smplx_within_256(base: &BodyModel) {
    use bodyport::app::{export_with, ExportSettings, Inputs};
    let mut parts = base.parts().clone();
    let v = base.n_verts();
    let mut rng = Rng(5);
    parts.shapedirs = (0..400 * 3 * v).map(|_| rng.range(-0.002, 0.002)).collect();
    parts.shape_ranges = vec![
        ShapeRange {
            kind: ShapeKind::Shape,
            start: 0,
            len: 300,
        },
        ShapeRange {
            kind: ShapeKind::Expression,
            start: 300,
            len: 100,
        },
    ];
    let model = BodyModel::new(parts, Path::new("structured SMPL-X")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let amp = skeleton(Family::SmplX).amp;
    let write = |name: &str, p: &Poses| {
        let path = dir.path().join(name);
        let n = p.len();
        let mut w = bodyport::model::npy::NpzWriter::new();
        let aa: Vec<f64> = p
            .rotations
            .iter()
            .flat_map(|r| {
                let v = nalgebra::Rotation3::from_matrix_unchecked(*r).scaled_axis();
                [v.x, v.y, v.z]
            })
            .collect();
        w.add_f64("poses", &[n, 165], &aa);
        w.add_f64("trans", &[n, 3], &vec![0.0; 3 * n]);
        w.add_f64("betas", &[10], &[0.0; 10]);
        let expr: Vec<f64> = (0..n * 10).map(|i| ((i as f64) * 0.1).sin()).collect();
        w.add_f64("expression", &[n, 10], &expr);
        w.add_f64("mocap_framerate", &[], &[30.0]);
        w.write(&path).unwrap();
        path
    };
    let train = write("train.npz", &clip(&amp, 300, 1));
    let test = write("held_out.npz", &clip(&amp, 120, 2));
    let out = dir.path().join("smplx.glb");
    let input = Inputs {
        motion: vec![test.clone()],
        ..Default::default()
    };
    let mut s = ExportSettings::new(input, out.to_str().unwrap().parse().unwrap());
    s.shape_morphs = "10".parse().unwrap();
    s.basis.morph_budget = Some(256);
    s.basis.basis_poses = vec![train.clone()];
    let t0 = Instant::now();
    match export_with(&model, &s) {
        Ok(r) => {
            println!("\nSMPL-X within 256 targets: bodyport export SMPLX.npz --motion held_out.npz --shape-morphs 10 --morph-budget 256 --basis-poses train.npz -o smplx.glb");
            println!(
                "  {} morph targets, {} bytes, {:.1} s",
                r.file.morph_targets,
                r.file.bytes,
                t0.elapsed().as_secs_f64()
            );
            if let Some(b) = &r.corrective_basis {
                println!("  {}", b.summary());
                // the same factorisation measured on the held-out clip's poses
                let read = |p: &Path| {
                    let c = bodyport::motion::read_clip(p).expect("clip");
                    PoseSet::of(&Poses::from_clip(&model, &c).expect("clip fits"), "")
                };
                let (fit, prior) = (read(&train), PoseSet::default_for(&model));
                let fac = Factorisation::new(
                    &model.posedirs,
                    model.n_pose_features(),
                    Some(Weighting::with_prior(&fit, &prior)),
                )
                .unwrap();
                let e = fac.measured_error(&model.posedirs, b.len(), &read(&test));
                println!(
                    "  held out (the exported clip's own frames): max {:.3} mm, rms {:.4} mm",
                    e.max_m * 1e3,
                    e.rms_m * 1e3
                );
            }
        }
        Err(e) => println!("\nSMPL-X within 256 targets failed: {e}"),
    }
}

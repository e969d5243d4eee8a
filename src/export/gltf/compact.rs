//! Compact glTF (`--compress`): KHR_mesh_quantization for the mesh and
//! EXT_meshopt_compression on top (docs/FORMATS.md, "Compact glTF").
//!
//! What is stored how, and the error each choice allows (`s` is the
//! position grid step, the largest extent of the rest mesh / 65535):
//!
//! | data | `quantize` | `meshopt` | bound |
//! |---|---|---|---|
//! | POSITION | u16, not normalised, grid `o + s·q` | same | √3·s/2 per vertex |
//! | NORMAL | i8 normalised | same | 1/254 per component |
//! | TEXCOORD_0 | u16 normalised (when in [0, 1]) | same | 1/131070 per component |
//! | morph deltas | i16 in the position grid | f32 in grid units, exponential filter, step s·2^−k_t per target | √3·step_t/2 · \|w_t\| per target |
//! | morph weight keys | as `none` | exponential filter, step 2^−k_w | \|Δw_t\| · max\|d_t\| per target |
//! | times, rotations, translations, joints, skin weights | as `none` | lossless meshopt | 0 |
//!
//! With meshopt, each target t gets its own delta step, inversely
//! proportional to the largest \|w_t\| of the written states (a target whose
//! weight stays small tolerates a coarser step): `k_t` is chosen so that
//! `max|w_t| · step_t ≤ E`, and E is the coarsest power of two whose measured
//! error over a sample of the written states stays within
//! [`DELTA_TARGET_M`]. The weight keys then get the coarsest step whose
//! measured error (deltas and weights as decoded) stays within
//! [`TOTAL_TARGET_M`]. Both are chosen on up to 16 evenly spaced written
//! states, then every written state (every key, every vertex) is measured
//! with those steps; states over [`BUDGET_M`] join the sample and the steps
//! are chosen again ([`choose_steps`]), so no key between the sampled ones
//! is left over the budget. The measured error over every written state and
//! the bound (the sum of the per-target terms above, at the worst state)
//! are reported. The quaternion filter is implemented but off ([`QUAT_FILTER`]).
//!
//! The skinned mesh's node transform is ignored by glTF, so the
//! dequantisation (scale `s`, offset `o`) goes into every inverse bind
//! matrix: `IBM'_j = IBM_j · T(o) · S(s)`; morph deltas live in the same
//! grid and are added before skinning. Vertices are never reordered (glTF
//! vertex i is the avatar's vertex i); only triangles are reordered for
//! the post-transform cache (meshopt). No fallback buffer is kept: the
//! compressed views decode into a placeholder buffer without data, so
//! EXT_meshopt_compression is in `extensionsRequired`.

use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};
use serde_json::json;

use crate::rig::{Avatar, FrameState};

/// How much smaller the glTF gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Compress {
    /// f32 throughout (the default).
    #[default]
    None,
    /// KHR_mesh_quantization: 16-bit positions and deltas, 8-bit normals.
    Quantize,
    /// EXT_meshopt_compression on top of the quantisation, for the mesh,
    /// morph targets and animations.
    Meshopt,
}

impl Compress {
    /// True when mesh attributes are quantised.
    pub fn quantized(self) -> bool {
        self != Compress::None
    }
    /// True when buffer views go through meshoptimizer's codecs.
    pub fn meshopt(self) -> bool {
        self == Compress::Meshopt
    }
    /// The option's spelling.
    pub fn name(self) -> &'static str {
        match self {
            Compress::None => "none",
            Compress::Quantize => "quantize",
            Compress::Meshopt => "meshopt",
        }
    }
}

/// Options of the glTF writer.
#[derive(Debug, Clone, Copy, Default)]
pub struct GltfOptions {
    /// `--compress`.
    pub compress: Compress,
}

/// Bits of the quaternion filter (the most it allows).
pub const QUAT_BITS: u32 = 16;
/// Rotations through the quaternion filter. Off: at 16 bits, read back as
/// i16 normalised (not unit length, not renormalised by three.js), the
/// rotation error accumulated along SMPL-X's chains reached 0.13 mm on a
/// 240-frame clip, over the 0.1 mm budget; rotations stay lossless f32.
pub const QUAT_FILTER: bool = false;
/// Target of the measured error when choosing the morph-delta steps (m):
/// half of the 0.1 mm budget.
pub const DELTA_TARGET_M: f64 = 5e-5;
/// Target of the measured error of deltas and weight keys together when
/// choosing the weight step (m): 0.07 mm on the sampled states; the check
/// of every state against [`BUDGET_M`] catches the keys between them.
pub const TOTAL_TARGET_M: f64 = 7e-5;
/// The error budget of `meshopt` files (m), issue 11's 0.1 mm: after the
/// steps are chosen on a sample of the written states, every state is
/// checked against it ([`choose_steps`]).
pub const BUDGET_M: f64 = 1e-4;
/// Over-budget states added to the sample per round of [`choose_steps`].
const ADDED_PER_ROUND: usize = 8;
/// Coarsest per-target delta exponent: step 8·s (about 0.2 mm per unit
/// weight), for targets whose weights stay near zero in the written states.
const DELTA_MIN_K: i32 = -3;
/// Finest and coarsest weight exponents tried (steps 2^−24 … 2^−6).
const WEIGHT_K: (i32, i32) = (6, 24);
/// Delta exponent when no written state bends a joint (a rest export that
/// a runtime will drive): step s/16, ≤ 0.044 mm at Σ|w| = 30.
const REST_K: i32 = 4;
/// Finest morph-delta step used with the exponential filter: s·2^−k.
const EXP_MAX_K: i32 = 8;

/// Quantisation bounds and the error measured on the written data.
#[derive(Debug, Clone)]
pub struct CompressionReport {
    /// `--compress` used.
    pub mode: Compress,
    /// Position grid step s (m).
    pub position_step: f64,
    /// Finest and coarsest morph-delta step over the targets (m).
    pub delta_steps: (f64, f64),
    /// Step of the animated morph weights (meshopt with a clip), else None
    /// (stored as f32).
    pub weight_step: Option<f64>,
    /// Per attribute: name and its error bound, in words.
    pub bounds: Vec<(String, String)>,
    /// Largest bound over the written states (m): √3·s/2 + Σ_t
    /// (√3·step_t/2·|ŵ_t| + |ŵ_t − w_t|·max|d_t|), ŵ the weight as stored.
    pub vertex_bound: f64,
    /// Largest distance (m) of a skinned, morphed vertex of the file from
    /// the exact f32 avatar, over the posed state or every animation key.
    pub measured_max_error: f64,
    /// How many states were measured.
    pub states: usize,
}

impl CompressionReport {
    /// The `compression` record of the map (`mesh.extras.bodyport`,
    /// docs/GUIDE.md): lengths in metres.
    pub fn json(&self) -> serde_json::Value {
        json!({
            "mode": self.mode.name(),
            "positionStep": self.position_step,
            "deltaStep": {"min": self.delta_steps.0, "max": self.delta_steps.1},
            "weightStep": self.weight_step,
            "bounds": self.bounds.iter().map(|(k, v)| json!({"attribute": k, "bound": v})).collect::<Vec<_>>(),
            "vertexBoundMetres": self.vertex_bound,
            "measuredMaxErrorMetres": self.measured_max_error,
            "states": self.states,
            "measuredAgainst": "the exact f32 avatar, skinned by the glTF rules, at the posed state or every animation key",
        })
    }
}

/// The position grid of a mesh: `p = offset + step · q`, q in 0..=65535.
#[derive(Debug, Clone, Copy)]
pub struct Grid {
    /// Offset o (the rest mesh's minimum corner).
    pub offset: [f64; 3],
    /// Step s (uniform on all axes, so the inverse binds stay similarities).
    pub step: f64,
}

impl Grid {
    /// The grid of `positions`.
    pub fn of(positions: &[[f32; 3]]) -> Grid {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in positions {
            for c in 0..3 {
                lo[c] = lo[c].min(p[c] as f64);
                hi[c] = hi[c].max(p[c] as f64);
            }
        }
        if positions.is_empty() {
            lo = [0.0; 3];
            hi = [0.0; 3];
        }
        let extent = (0..3).map(|c| hi[c] - lo[c]).fold(0.0, f64::max);
        // f32-representable so the matrix in the file is the grid used here
        let step = ((extent / 65535.0).max(1e-9) as f32) as f64;
        Grid {
            offset: lo.map(|x| (x as f32) as f64),
            step,
        }
    }

    /// Quantised position.
    pub fn quantize(&self, p: [f32; 3]) -> [u16; 3] {
        let mut q = [0u16; 3];
        for c in 0..3 {
            q[c] = ((p[c] as f64 - self.offset[c]) / self.step)
                .round()
                .clamp(0.0, 65535.0) as u16;
        }
        q
    }

    /// The model-space position a client computes from `q`.
    pub fn dequantize(&self, q: [u16; 3]) -> [f64; 3] {
        [0, 1, 2].map(|c| self.offset[c] + self.step * q[c] as f64)
    }

    /// T(o)·S(s), column-major.
    pub fn matrix(&self) -> Matrix4<f64> {
        let s = self.step;
        let o = self.offset;
        Matrix4::new(
            s, 0.0, 0.0, o[0], 0.0, s, 0.0, o[1], 0.0, 0.0, s, o[2], 0.0, 0.0, 0.0, 1.0,
        )
    }
}

/// i8 normalised normal (w = 0 pads the element to 4 bytes).
pub fn quantize_normal(n: [f32; 3]) -> [i8; 4] {
    let c = |x: f32| (x.clamp(-1.0, 1.0) * 127.0).round() as i8;
    [c(n[0]), c(n[1]), c(n[2]), 0]
}

/// u16 normalised texture coordinate.
pub fn quantize_unorm16(x: f32) -> u16 {
    (x.clamp(0.0, 1.0) * 65535.0).round() as u16
}

/// Morph deltas in the position grid for `quantize`: i16 grid units.
/// Returns None when a delta does not fit in 16 bits.
pub fn quantize_delta_i16(d: [f32; 3], grid: &Grid) -> Option<[i16; 3]> {
    let mut q = [0i16; 3];
    for c in 0..3 {
        let v = (d[c] as f64 / grid.step).round();
        if v.abs() > 32767.0 {
            return None;
        }
        q[c] = v as i16;
    }
    Some(q)
}

/// The exponent k of the exponential filter's fixed step s·2^−k: the
/// finest step (k ≤ 8) whose mantissas fit in 24 bits for every delta.
pub fn exp_delta_k(max_abs_grid_units: f64) -> i32 {
    let mut k = EXP_MAX_K;
    while k > -100 && max_abs_grid_units * 2f64.powi(k) >= 8_388_607.0 {
        k -= 1;
    }
    k
}

/// Deltas (m) as a client decodes them at exponent −k.
pub fn exp_decoded(offsets: &[[f32; 3]], grid: &Grid, k: i32) -> Vec<[f32; 3]> {
    offsets
        .iter()
        .map(|d| d.map(|x| (exp_encode(x as f64 / grid.step, k).1 as f64 * grid.step) as f32))
        .collect()
}

/// Up to 16 evenly spaced written states (the rest or posed state for an
/// export without clips): the sample the steps are chosen on.
fn sample_states(avatar: &Avatar) -> Vec<&FrameState> {
    let mut states: Vec<&FrameState> = Vec::new();
    if avatar.clips.is_empty() {
        states.push(avatar.pose.as_ref().unwrap_or(&avatar.rest));
    }
    for clip in &avatar.clips {
        let n = clip.frames.len();
        let step = n.div_ceil(16).max(1);
        states.extend(clip.frames.iter().step_by(step));
    }
    states
}

/// Every written state: the posed (or rest) state, or every animation key.
fn written_states(avatar: &Avatar) -> Vec<&FrameState> {
    let mut states: Vec<&FrameState> = Vec::new();
    if avatar.clips.is_empty() {
        states.push(avatar.pose.as_ref().unwrap_or(&avatar.rest));
    }
    for clip in &avatar.clips {
        states.extend(clip.frames.iter());
    }
    states
}

/// Quantised rest positions as a client reads them.
pub fn grid_positions(avatar: &Avatar, grid: &Grid) -> Vec<[f64; 3]> {
    avatar
        .mesh
        .positions
        .iter()
        .map(|&p| grid.dequantize(grid.quantize(p)))
        .collect()
}

/// The steps of a `meshopt` file: per-target delta exponents k_t (step
/// s·2^−k_t) and the weight exponent k_w (step 2^−k_w; None when no clip
/// keys morph weights).
#[derive(Debug, Clone, PartialEq)]
pub struct Steps {
    /// Delta exponent of every morph target.
    pub delta_ks: Vec<i32>,
    /// Weight-key exponent (animated exports with morph targets).
    pub weight_k: Option<i32>,
    /// Written states the steps were finally chosen on (the initial sample
    /// plus the keys the check over every key added).
    pub chosen_on: usize,
}

/// Every written state as a client decodes it with the steps `ks` / `wk`.
fn decoded_with(avatar: &Avatar, grid: &Grid, positions: &[[f64; 3]], ks: &[i32]) -> Decoded {
    Decoded {
        positions: positions.to_vec(),
        deltas: avatar
            .morphs
            .iter()
            .zip(ks)
            .map(|(m, &k)| exp_decoded(m.offsets.to_dense(), grid, k))
            .collect(),
        delta_steps: ks.iter().map(|&k| grid.step * 2f64.powi(-k)).collect(),
        rotations: Vec::new(),
        weights: Vec::new(),
    }
}

/// The weight keys of every clip as decoded at exponent −k.
fn decoded_weight_keys(avatar: &Avatar, k: i32) -> Vec<Vec<Vec<f64>>> {
    avatar
        .clips
        .iter()
        .map(|c| {
            c.frames
                .iter()
                .map(|f| decode_weights(&f.morph_weights, k))
                .collect()
        })
        .collect()
}

/// Choose the steps of a `meshopt` file: first on [`sample_states`]
/// ([`choose_delta_exponents`], then [`choose_weight_exponent`]), then
/// check every written state (every key, every vertex) as decoded with
/// those steps. While a state is over [`BUDGET_M`], the worst such states
/// (at most [`ADDED_PER_ROUND`] a round) join the sample and both choices
/// are made again on it: a key between the sampled ones that needs finer
/// steps gets them. Ends when every state is within the budget or every
/// state is in the sample (then the targets hold on every key).
/// `animated_weights`: the weight keys go through the exponential filter.
pub fn choose_steps(avatar: &Avatar, grid: &Grid, animated_weights: bool) -> Steps {
    let all = written_states(avatar);
    let mut states = sample_states(avatar);
    let positions = grid_positions(avatar, grid);
    loop {
        let delta_ks = choose_delta_exponents(avatar, grid, &positions, &states);
        let mut dec = decoded_with(avatar, grid, &positions, &delta_ks);
        let weight_k = animated_weights.then(|| choose_weight_exponent(avatar, &mut dec, &states));
        if let Some(k) = weight_k {
            dec.weights = decoded_weight_keys(avatar, k);
        }
        let steps = Steps {
            delta_ks,
            weight_k,
            chosen_on: states.len(),
        };
        if states.len() >= all.len() {
            return steps;
        }
        let errs = state_errors(avatar, &dec, &all);
        let mut over: Vec<(f64, usize)> = errs
            .iter()
            .enumerate()
            .filter(|&(i, e)| e.0 > BUDGET_M && !states.iter().any(|s| std::ptr::eq(*s, all[i])))
            .map(|(i, e)| (e.0, i))
            .collect();
        if over.is_empty() {
            return steps;
        }
        over.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        states.extend(over.iter().take(ADDED_PER_ROUND).map(|&(_, i)| all[i]));
    }
}

/// Per-target delta exponents k_t (step s·2^−k_t), deterministic. When no
/// written state has a non-zero weight (a rest export a runtime will
/// drive), every target gets [`REST_K`]. Otherwise k_t is the smallest with
/// `max|w_t| · s·2^−k_t ≤ E` (max over every written state; within
/// [`DELTA_MIN_K`] and the finest that fits the 24-bit mantissa), E the
/// coarsest power of two whose measured error over `states` stays within
/// [`DELTA_TARGET_M`]. `positions`: [`grid_positions`].
pub fn choose_delta_exponents(
    avatar: &Avatar,
    grid: &Grid,
    positions: &[[f64; 3]],
    states: &[&FrameState],
) -> Vec<i32> {
    let kmax: Vec<i32> = avatar
        .morphs
        .iter()
        .map(|m| {
            let d = m
                .offsets
                .values()
                .iter()
                .flatten()
                .fold(0.0f64, |a, &x| a.max((x as f64).abs()));
            exp_delta_k(d / grid.step)
        })
        .collect();
    let all = written_states(avatar);
    let wmax: Vec<f64> = (0..avatar.morphs.len())
        .map(|t| {
            all.iter()
                .map(|s| s.morph_weights[t].abs())
                .fold(0.0, f64::max)
        })
        .collect();
    if wmax.iter().all(|&w| w == 0.0) {
        return kmax.iter().map(|&k| REST_K.min(k)).collect();
    }
    let ks_for = |e: f64| -> Vec<i32> {
        wmax.iter()
            .zip(&kmax)
            .map(|(&w, &km)| {
                if w == 0.0 {
                    // not moved by the written states: the rest export's step
                    return REST_K.min(km);
                }
                // smallest k with w · s · 2^−k ≤ e
                let k = (w * grid.step / e).log2().ceil() as i32;
                k.clamp(DELTA_MIN_K.min(km), km)
            })
            .collect()
    };
    let error_at =
        |ks: &[i32]| measure_states(avatar, &decoded_with(avatar, grid, positions, ks), states).0;
    // E = s · 2^j: the coarsest j (bisection over j in [lo, hi]) within target
    let (mut lo, mut hi) = (-24i32, 8i32);
    if error_at(&ks_for(grid.step * 2f64.powi(hi))) <= DELTA_TARGET_M {
        return ks_for(grid.step * 2f64.powi(hi));
    }
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if error_at(&ks_for(grid.step * 2f64.powi(mid))) <= DELTA_TARGET_M {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    ks_for(grid.step * 2f64.powi(lo))
}

/// The exponent k_w of the animated morph weights (step 2^−k_w): the
/// coarsest whose measured error over `states`, with the positions and
/// deltas of `dec`, stays within [`TOTAL_TARGET_M`]. `dec.weights` is used
/// as scratch and left empty.
pub fn choose_weight_exponent(avatar: &Avatar, dec: &mut Decoded, states: &[&FrameState]) -> i32 {
    let (lo_k, hi_k) = WEIGHT_K;
    let mut ok = |k: i32| {
        dec.weights = decoded_weight_keys(avatar, k);
        measure_states(avatar, dec, states).0 <= TOTAL_TARGET_M
    };
    let k = if ok(lo_k) {
        lo_k
    } else {
        // bisection; the finest (2^−24, below f32's resolution near 1) is the fallback
        let (mut bad, mut good) = (lo_k, hi_k);
        while good - bad > 1 {
            let mid = (bad + good) / 2;
            if ok(mid) {
                good = mid;
            } else {
                bad = mid;
            }
        }
        good
    };
    dec.weights = Vec::new();
    k
}

/// Morph weights as a client decodes them from the exponential filter at
/// exponent −k (from the f32 value the track holds).
pub fn decode_weights(w: &[f64], k: i32) -> Vec<f64> {
    w.iter()
        .map(|&x| exp_encode(x as f32 as f64, k).1 as f64)
        .collect()
}

/// Exponential-filter encoding of `v` (grid units) with exponent −k:
/// returns the stored u32 and the value a decoder gets back.
pub fn exp_encode(v: f64, k: i32) -> (u32, f32) {
    let m = (v * 2f64.powi(k)).round() as i32;
    let e = (-k) as i8;
    let stored = ((e as u8 as u32) << 24) | (m as u32 & 0x00FF_FFFF);
    (stored, (m as f64 * 2f64.powi(-k)) as f32)
}

/// Quaternion-filter encoding of a unit quaternion (x, y, z, w) with
/// `QUAT_BITS` bits; returns the four stored i16 and the decoded value
/// (i16 normalised, as a client reads it, divided by 32767).
pub fn quat_encode(q: [f64; 4]) -> ([i16; 4], [f64; 4]) {
    let mut qi = 0;
    for i in 1..4 {
        if q[i].abs() > q[qi].abs() {
            qi = i;
        }
    }
    let sign = if q[qi] < 0.0 { -1.0 } else { 1.0 };
    let one = ((1i32 << (QUAT_BITS - 1)) - 1) as f64;
    let scale = one * std::f64::consts::SQRT_2;
    let comp = |i: usize| -> i16 { (q[(qi + i) % 4] * sign * scale).round() as i16 };
    let stored = [
        comp(1),
        comp(2),
        comp(3),
        ((one as i32 & !3) | qi as i32) as i16,
    ];
    (stored, quat_decode(stored))
}

/// The quaternion filter's decoder (EXT_meshopt_compression, Appendix B),
/// in f32 as the reference decoders compute it, then the i16-normalised
/// read of the output.
pub fn quat_decode(s: [i16; 4]) -> [f64; 4] {
    let range = 1.0f32 / 2f32.sqrt();
    let one = (s[3] | 3) as f32;
    let x = s[0] as f32 / one * range;
    let y = s[1] as f32 / one * range;
    let z = s[2] as f32 / one * range;
    let w = (1.0 - x * x - y * y - z * z).max(0.0).sqrt();
    let maxc = (s[3] & 3) as usize;
    let mut out = [0i16; 4];
    out[(maxc + 1) % 4] = (x * 32767.0).round() as i16;
    out[(maxc + 2) % 4] = (y * 32767.0).round() as i16;
    out[(maxc + 3) % 4] = (z * 32767.0).round() as i16;
    out[maxc] = (w * 32767.0).round() as i16;
    out.map(|c| (c as f64 / 32767.0).max(-1.0))
}

/// What a client reconstructs, for the error measurement.
pub struct Decoded {
    /// Model-space rest positions from the grid.
    pub positions: Vec<[f64; 3]>,
    /// Per morph target, the deltas as stored (m).
    pub deltas: Vec<Vec<[f32; 3]>>,
    /// Per morph target, its delta step (m), for the bound.
    pub delta_steps: Vec<f64>,
    /// Per clip, per frame, per joint: the rotation a client reads (x, y, z, w).
    pub rotations: Vec<Vec<Vec<[f64; 4]>>>,
    /// Per clip, per frame: the morph weights a client reads (empty: exact).
    pub weights: Vec<Vec<Vec<f64>>>,
}

/// Skinned positions of `base + Σ w·deltas` in model space (the glTF
/// rules: global joint transform × inverse bind, morphs before skinning).
/// `rot` overrides the state's rotations (quaternions taken as unit, as a
/// client's rotation matrix does).
fn skin(
    avatar: &Avatar,
    base: &[[f64; 3]],
    deltas: &[&[[f32; 3]]],
    state: &FrameState,
    rot: Option<&[[f64; 4]]>,
    wts: Option<&[f64]>,
) -> Vec<[f64; 3]> {
    let weights = wts.unwrap_or(&state.morph_weights);
    let k = avatar.skeleton.names.len();
    let mut global = vec![Matrix4::<f64>::identity(); k];
    for j in 0..k {
        let p = &state.joints[j];
        let q = match rot {
            Some(r) => {
                let c = r[j];
                UnitQuaternion::new_unchecked(Quaternion::new(c[3], c[0], c[1], c[2]))
            }
            None => p.rotation,
        };
        let mut local = q.to_homogeneous();
        local[(0, 3)] = p.translation.x;
        local[(1, 3)] = p.translation.y;
        local[(2, 3)] = p.translation.z;
        global[j] = match avatar.skeleton.parents[j] {
            Some(par) => global[par] * local,
            None => local,
        };
    }
    let mats: Vec<Matrix4<f64>> = (0..k)
        .map(|j| {
            let b = avatar.skeleton.bind_joints[j];
            global[j] * Matrix4::new_translation(&Vector3::new(-b.x, -b.y, -b.z))
        })
        .collect();
    let n = avatar.skin.influences;
    let mut out = Vec::with_capacity(base.len());
    for (v, b) in base.iter().enumerate() {
        let mut p = *b;
        for (t, d) in deltas.iter().enumerate() {
            let w = weights[t];
            if w != 0.0 {
                for c in 0..3 {
                    p[c] += w * d[v][c] as f64;
                }
            }
        }
        let hp = Vector4::new(p[0], p[1], p[2], 1.0);
        let mut acc = Vector4::zeros();
        for slot in 0..n {
            let w = avatar.skin.weights[v * n + slot] as f64;
            if w != 0.0 {
                acc += mats[avatar.skin.joints[v * n + slot] as usize] * hp * w;
            }
        }
        out.push([acc.x, acc.y, acc.z]);
    }
    out
}

/// Largest vertex distance between the exact avatar and what a client
/// reconstructs from `dec`, over the posed state (or the rest state) and
/// every animation key; with the number of states and the largest bound
/// (see [`CompressionReport::vertex_bound`]).
pub fn measure(avatar: &Avatar, dec: &Decoded) -> (f64, usize, f64) {
    measure_states(avatar, dec, &written_states(avatar))
}

/// [`measure`] over the given states (rotations and weights as written:
/// `dec.rotations` / `dec.weights` are used only when they hold every frame
/// of every clip).
fn measure_states(avatar: &Avatar, dec: &Decoded, states: &[&FrameState]) -> (f64, usize, f64) {
    let errs = state_errors(avatar, dec, states);
    let max = errs.iter().map(|e| e.0).fold(0.0, f64::max);
    let bound = errs.iter().map(|e| e.1).fold(0.0, f64::max);
    (max, states.len(), bound)
}

/// Per state of `states`: the largest vertex distance and the bound
/// (see [`measure_states`]).
fn state_errors(avatar: &Avatar, dec: &Decoded, states: &[&FrameState]) -> Vec<(f64, f64)> {
    use rayon::prelude::*;
    let exact_base: Vec<[f64; 3]> = avatar
        .mesh
        .positions
        .iter()
        .map(|p| p.map(|x| x as f64))
        .collect();
    let exact_d: Vec<&[[f32; 3]]> = avatar.morphs.iter().map(|m| m.offsets.to_dense()).collect();
    let quant_d: Vec<&[[f32; 3]]> = dec.deltas.iter().map(|d| &d[..]).collect();
    let dmax: Vec<f64> = avatar
        .morphs
        .iter()
        .map(|m| {
            m.offsets
                .values()
                .iter()
                .map(|d| d.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt())
                .fold(0.0, f64::max)
        })
        .collect();
    // what a client reads, by frame identity
    type Read<'a> = (Option<&'a [[f64; 4]]>, Option<&'a [f64]>);
    let mut read_of: Vec<(*const FrameState, Read)> = Vec::new();
    for (c, clip) in avatar.clips.iter().enumerate() {
        let rots = dec
            .rotations
            .get(c)
            .filter(|r| r.len() == clip.frames.len());
        let wts = dec.weights.get(c).filter(|w| w.len() == clip.frames.len());
        for (f, st) in clip.frames.iter().enumerate() {
            read_of.push((
                st as *const FrameState,
                (rots.map(|r| &r[f][..]), wts.map(|w| &w[f][..])),
            ));
        }
    }
    let states: Vec<(&FrameState, Read)> = states
        .iter()
        .map(|&st| {
            let r = read_of
                .iter()
                .find(|(p, _)| std::ptr::eq(*p, st))
                .map_or((None, None), |(_, r)| *r);
            (st, r)
        })
        .collect();
    let r3 = 3f64.sqrt();
    states
        .par_iter()
        .map(|(st, (rot, wts))| {
            let a = skin(avatar, &exact_base, &exact_d, st, None, None);
            let b = skin(avatar, &dec.positions, &quant_d, st, *rot, *wts);
            let e = a
                .iter()
                .zip(&b)
                .map(|(p, q)| {
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(0.0, f64::max);
            let read = wts.unwrap_or(&st.morph_weights);
            let bound: f64 = (0..avatar.morphs.len())
                .map(|t| {
                    let step = dec.delta_steps.get(t).copied().unwrap_or(0.0);
                    r3 * step / 2.0 * read[t].abs()
                        + (read[t] - st.morph_weights[t]).abs() * dmax[t]
                })
                .sum();
            (e, bound)
        })
        .collect()
}

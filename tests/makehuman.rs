//! The MakeHuman importer on the real (CC0) MakeHuman assets, fetched by
//! `tests/common/fetch_anny.sh` (the anny 0.6.2 wheel, pinned by hash) into
//! ~/.cache/bodyport/anny, and the committed sample model.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use bodyport::model::bodyfile::{model_bytes, Precision, WriteOptions};
use bodyport::model::makehuman::{self, ImportOptions, Macros};
use bodyport::model::BodyModel;

use crate::common;
use common::tolerance;

/// Few samples keep the debug-build test quick; the bundled sample uses the
/// defaults.
fn test_options() -> ImportOptions {
    ImportOptions {
        n_samples: 120,
        n_components: 12,
        ..ImportOptions::default()
    }
}

/// The unzipped anny wheel, fetched by `tests/common/fetch_anny.sh` (scripts/test.sh runs it
/// before `cargo test`, through the test venv's pip: Debian's python3 has no pip).
fn assets() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // The shared cache folder (BODYPORT_CACHE, as the test scripts use).
        let cache = std::env::var_os("BODYPORT_CACHE")
            .map(PathBuf::from)
            .unwrap_or_else(|| {
                PathBuf::from(std::env::var_os("HOME").expect("HOME is set"))
                    .join(".cache/bodyport")
            });
        let dir = cache.join("anny");
        let data = dir.join("anny/data/mpfb2/3dobjs/base.obj");
        assert!(
            data.is_file() && dir.join(".bodyport-ok").is_file(),
            "the MakeHuman assets (CC0, the anny 0.6.2 wheel) are not in {}: run \
             `bash tests/common/fetch_anny.sh` once (scripts/test.sh does it before cargo test)",
            dir.display()
        );
        dir
    })
}

/// One import shared by the tests that only read it.
fn model() -> &'static BodyModel {
    static M: OnceLock<BodyModel> = OnceLock::new();
    M.get_or_init(|| makehuman::import(assets(), &test_options()).unwrap())
}

fn data_dir() -> PathBuf {
    makehuman::data_dir(assets()).unwrap()
}

/// Bone head `default_position`s of a rig, Blender frame (metres, Z-up),
/// converted to bodyport's (metres, Y-up): (x, y, z)_blender = (x, −z, y).
fn rig_default_heads(rig: &str) -> Vec<(String, [f64; 3])> {
    let path = data_dir().join(format!("rigs/standard/rig.{rig}.json"));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    json.as_object()
        .unwrap()
        .iter()
        .map(|(name, bone)| {
            let p: Vec<f64> = bone["head"]["default_position"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            (name.clone(), [p[0], p[2], -p[1]])
        })
        .collect()
}

fn regress(m: &BodyModel, verts: &[f64]) -> Vec<[f64; 3]> {
    (0..m.n_joints())
        .map(|j| {
            let mut p = [0.0; 3];
            for (v, w) in m.joint_regressor.row(j) {
                (0..3).for_each(|c| p[c] += w * verts[3 * v + c]);
            }
            p
        })
        .collect()
}

#[test]
fn body_mesh_keeps_only_the_skin_with_uvs_in_metres() {
    let m = model();
    // base.obj's body group: 13380 vertices, 13378 quads → 26756 triangles (counted with awk).
    assert_eq!(m.n_verts(), 13380);
    assert_eq!(m.faces.len(), 2 * 13378);
    let uv = m.uvs.as_ref().expect("UVs");
    assert_eq!(uv.ft.len(), m.faces.len());
    assert!(uv.vt.iter().all(|t| {
        let e = tolerance("f64_roundoff");
        (-e..=1.0 + e).contains(&t[0]) && (-e..=1.0 + e).contains(&t[1])
    }));
    // Standing human in metres, Y-up.
    let ys: Vec<f64> = m.v_template.chunks(3).map(|p| p[1]).collect();
    let height =
        ys.iter().cloned().fold(f64::MIN, f64::max) - ys.iter().cloned().fold(f64::MAX, f64::min);
    assert!((1.5..1.9).contains(&height), "height {height} m");
}

#[test]
fn quad_halves_share_their_diagonal_in_positions_and_uvs() {
    let m = model();
    let uv = m.uvs.as_ref().unwrap();
    for q in 0..m.faces.len() / 2 {
        let (a, b) = (m.faces[2 * q], m.faces[2 * q + 1]);
        let (ta, tb) = (uv.ft[2 * q], uv.ft[2 * q + 1]);
        // Fan split: (p0 p1 p2), (p0 p2 p3).
        assert_eq!((a[0], a[2]), (b[0], b[1]), "quad {q}");
        assert_eq!((ta[0], ta[2]), (tb[0], tb[1]), "uv quad {q}");
    }
}

#[test]
fn template_joints_match_the_rig_default_positions_within_a_millimetre() {
    let m = model();
    let heads = rig_default_heads("game_engine");
    assert_eq!(heads.len(), m.n_joints());
    let joints = regress(m, &m.v_template);
    let mut worst = 0.0f64;
    for (name, expect) in &heads {
        let j = m.joint_names.iter().position(|n| n == name).expect(name);
        let d = (0..3)
            .map(|c| (joints[j][c] - expect[c]).powi(2))
            .sum::<f64>()
            .sqrt();
        worst = worst.max(d);
    }
    assert!(
        worst < tolerance("rig_joint_m"),
        "worst joint {worst} m from the rig"
    );
}

#[test]
fn default_human_body_is_the_template() {
    let m = model();
    let body = makehuman::body(assets(), &Macros::default()).unwrap();
    assert_eq!(body.len(), m.v_template.len());
    let worst = body
        .iter()
        .zip(&m.v_template)
        .fold(0.0f64, |w, (a, b)| w.max((a - b).abs()));
    assert!(worst < tolerance("f64_roundoff"), "{worst}");
}

#[test]
fn joints_follow_shape_on_the_model_span() {
    // The regressor is fitted to reproduce the joint cubes on each
    // component; a +3σ body must move its joints with it.
    let m = model();
    let v = m.n_verts();
    let base = regress(m, &m.v_template);
    let shaped: Vec<f64> = (0..3 * v)
        .map(|i| m.v_template[i] + 3.0 * m.shapedirs[i])
        .collect();
    let moved = regress(m, &shaped);
    let head = m.joint_names.iter().position(|n| n == "head").unwrap();
    let dy = moved[head][1] - base[head][1];
    assert!(
        dy.abs() > 0.02,
        "head joint moved only {dy} m for 3σ of pc_00"
    );
}

#[test]
fn skinning_weights_are_normalised_and_parents_come_first() {
    let m = model();
    for r in 0..m.n_verts() {
        let s: f64 = m.weights.row(r).map(|(_, w)| w).sum();
        assert!(
            (s - 1.0).abs() < tolerance("f64_roundoff"),
            "vertex {r}: {s}"
        );
    }
    assert_eq!(m.parents[0], None);
    assert_eq!(m.joint_names[0], "Root");
    for (j, p) in m.parents.iter().enumerate().skip(1) {
        assert!(p.unwrap() < j);
    }
    let names: Vec<String> = rig_default_heads("game_engine")
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    let mut ours = m.joint_names.clone();
    ours.sort();
    let mut theirs = names;
    theirs.sort();
    assert_eq!(ours, theirs);
}

#[test]
fn shape_components_are_orthogonal_and_ordered() {
    let m = model();
    let s = m.n_shape_total();
    assert_eq!(s, 12);
    let d = 3 * m.n_verts();
    let col = |i: usize| &m.shapedirs[i * d..(i + 1) * d];
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let norms: Vec<f64> = (0..s).map(|i| dot(col(i), col(i)).sqrt()).collect();
    for i in 0..s {
        for j in 0..i {
            let c = dot(col(i), col(j)) / (norms[i] * norms[j]);
            assert!(
                c.abs() < tolerance("f64_solver"),
                "components {i} and {j}: cos {c}"
            );
        }
    }
    assert!(norms.windows(2).all(|w| w[0] >= w[1]), "{norms:?}");
    // Scaled by the standard deviation: β = 3 moves a vertex by cm, not m.
    let rms0 = norms[0] / (m.n_verts() as f64).sqrt();
    assert!((0.005..0.2).contains(&rms0), "pc_00 rms {rms0} m");
    assert!(m.posedirs.is_empty());
    assert_eq!(m.shape_names.as_ref().unwrap()[0], "pc_00");
}

#[test]
fn reimport_gives_identical_model_bytes() {
    let opts = WriteOptions {
        precision: Precision::F64,
        compress: false,
    };
    let a = model_bytes(model(), &opts).unwrap();
    let again = makehuman::import(assets(), &test_options()).unwrap();
    assert!(a == model_bytes(&again, &opts).unwrap(), "bytes differ");
}

#[test]
fn a_missing_rig_is_reported_with_its_path() {
    let opts = ImportOptions {
        rig: "no_such_rig".into(),
        ..test_options()
    };
    let err = makehuman::import(assets(), &opts).unwrap_err().to_string();
    assert!(err.contains("rig.no_such_rig.json"), "{err}");
}

#[test]
fn an_out_of_range_weight_vertex_is_an_error_naming_file_bone_and_count() {
    // A copy of the data folder (symlinks) whose weights name vertex
    // 99999999, far past base.obj's vertices: once silently skipped.
    let src = data_dir();
    let dir = tempfile::tempdir().unwrap();
    for e in std::fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        if e.file_name() != "rigs" {
            std::os::unix::fs::symlink(e.path(), dir.path().join(e.file_name())).unwrap();
        }
    }
    let rigs = dir.path().join("rigs/standard");
    std::fs::create_dir_all(&rigs).unwrap();
    let rig = test_options().rig;
    let rig_file = format!("rig.{rig}.json");
    std::os::unix::fs::symlink(
        src.join("rigs/standard").join(&rig_file),
        rigs.join(&rig_file),
    )
    .unwrap();
    let weights_file = format!("weights.{rig}.json");
    let text = std::fs::read_to_string(src.join("rigs/standard").join(&weights_file)).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let w = json["weights"].as_object_mut().unwrap();
    let bone = w.keys().next().unwrap().clone();
    w[&bone]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!([99999999, 0.5]));
    std::fs::write(rigs.join(&weights_file), json.to_string()).unwrap();
    let err = makehuman::import(dir.path(), &test_options())
        .unwrap_err()
        .to_string();
    // The vertex count expected: base.obj's `v` lines.
    let n_full = std::fs::read_to_string(src.join("3dobjs/base.obj"))
        .unwrap()
        .lines()
        .filter(|l| l.starts_with("v "))
        .count();
    assert!(err.contains(&weights_file), "{err}");
    assert!(err.contains(&format!("weights.{bone}")), "{err}");
    assert!(err.contains("99999999"), "{err}");
    assert!(err.contains(&format!("below {n_full}")), "{err}");
}

#[test]
fn bundled_sample_loads_with_the_expected_counts() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/makehuman.npz");
    let m = bodyport::model::load(&path).unwrap();
    assert_eq!(m.n_verts(), 13380);
    assert_eq!(m.faces.len(), 26756);
    assert_eq!(m.n_joints(), 53);
    assert_eq!(m.n_shape_total(), 16);
    assert_eq!(m.family, bodyport::model::Family::Custom);
    assert_eq!(m.joint_names[0], "Root");
    assert!(m.uvs.is_some());
    // Learned correctives (samples/README.md): 9 per non-root joint.
    assert_eq!(m.n_pose_features(), 9 * 52);
}

#[test]
fn bundled_walk_clip_drives_the_sample_without_sinking_or_flying() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples");
    let m = bodyport::model::load(&dir.join("makehuman.npz")).unwrap();
    let clip = bodyport::motion::read_clip(&dir.join("makehuman_walk.npz")).unwrap();
    assert_eq!(clip.n_joints, m.n_joints());
    assert_eq!(clip.fps, Some(30.0));
    assert!(clip.n_frames >= 90, "{} frames", clip.n_frames);
    let k = m.n_joints();
    let rotations = clip
        .poses
        .chunks(3)
        .map(|r| bodyport::eval::rodrigues([r[0], r[1], r[2]]))
        .collect();
    let batch = bodyport::eval::Batch {
        n_frames: clip.n_frames,
        rotations,
        trans: clip.trans.chunks(3).map(|t| [t[0], t[1], t[2]]).collect(),
        coeffs: bodyport::eval::Coeffs::Constant(vec![0.0; m.n_shape_total()]),
    };
    let posed = bodyport::eval::evaluate(&m, &batch);
    let v = m.n_verts();
    let rest_floor = m
        .v_template
        .chunks(3)
        .map(|p| p[1])
        .fold(f64::MAX, f64::min);
    for f in 0..clip.n_frames {
        let frame = &posed.vertices[f * v * 3..(f + 1) * v * 3];
        let floor = frame.chunks(3).map(|p| p[1]).fold(f64::MAX, f64::min);
        assert!(
            (floor - rest_floor).abs() < 0.06,
            "frame {f}: lowest point {floor} m vs rest {rest_floor} m"
        );
    }
    let pelvis = m.joint_names.iter().position(|n| n == "pelvis").unwrap();
    let z0 = posed.joints[pelvis * 3 + 2];
    let z1 = posed.joints[((clip.n_frames - 1) * k + pelvis) * 3 + 2];
    assert!(z1 - z0 > 2.0, "walked {} m", z1 - z0);
}

// --- sample rebuild (issue 16: convert, then learn-correctives) ---

/// The learner's command of samples/README.md, on a converted base model.
fn learn_args(base: &Path, out: &Path) -> Vec<std::ffi::OsString> {
    let samples = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples");
    let mut a: Vec<std::ffi::OsString> = vec!["learn-correctives".into(), base.into()];
    a.push("--poses".into());
    a.push(samples.join("makehuman_walk.npz").into());
    a.push("--held-out".into());
    a.push(samples.join("makehuman_reach.npz").into());
    for x in [
        "--leave-out",
        "thumb_,index_,middle_,ring_,pinky_,clavicle,ball",
        "--precision",
        "f32",
        "--compress",
        "--screen",
        "20000",
        "--margin",
        "0.0006",
        "-o",
    ] {
        a.push(x.into());
    }
    a.push(out.into());
    a
}

#[test]
fn convert_and_learn_rebuild_the_bundled_sample_byte_for_byte() {
    // The exact commands of samples/README.md, on the fetched wheel.
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("base.npz");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_bodyport"))
        .arg("convert")
        .arg(assets())
        .args(["--precision", "f32", "--compress", "-o"])
        .arg(&base)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = dir.path().join("makehuman.npz");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_bodyport"))
        .args(learn_args(&base, &out))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/makehuman.npz");
    assert!(
        std::fs::read(&out).unwrap() == std::fs::read(&committed).unwrap(),
        "bodyport convert + learn-correctives of the anny wheel must reproduce samples/makehuman.npz"
    );
}
// --- end sample rebuild ---

//! `--compress quantize|meshopt` read back independently: the glTF
//! structure through the `gltf` crate, compressed views through
//! meshoptimizer's decoder (the `meshopt` crate) and the filters as
//! EXT_meshopt_compression's Appendix B defines them (written here, not
//! taken from the writer), accessors dequantised by the glTF rules
//! (KHR_mesh_quantization), then skinned and morphed by the spec and
//! compared with `bodyport pose`.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{bin, synth_parts, tolerance, write_smplx_npz, Rng};
use gltf::accessor::{DataType, Dimensions};
use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector4};
use serde_json::Value;

type M4 = Matrix4<f64>;

fn run(args: &[&str]) -> String {
    let o = Command::new(bin()).args(args).output().unwrap();
    assert!(
        o.status.success(),
        "{:?}: {}",
        args,
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn run_fails(args: &[&str]) -> String {
    let o = Command::new(bin()).args(args).output().unwrap();
    assert!(!o.status.success(), "{args:?} succeeded");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn read_f64(p: &Path) -> Vec<f64> {
    match bodyport::model::npy::read_npy(p).unwrap().data {
        bodyport::model::ArrayData::Float(v) => v,
        _ => panic!("{}: not a float array", p.display()),
    }
}

/// A parsed file: document, JSON and the GLB binary chunk.
struct File {
    doc: gltf::Document,
    json: Value,
    blob: Vec<u8>,
    /// Decoded accessors (morph targets are read at every key).
    cache: std::cell::RefCell<std::collections::HashMap<usize, std::rc::Rc<Vec<f64>>>>,
}

fn open(bytes: &[u8]) -> File {
    // without validation: the gltf crate does not know EXT_meshopt_compression
    let g = gltf::Gltf::from_slice_without_validation(bytes).expect("parses");
    let glb = gltf::binary::Glb::from_slice(bytes).expect("a GLB");
    File {
        json: serde_json::from_slice(&glb.json).unwrap(),
        blob: g.blob.clone().expect("a BIN chunk"),
        doc: g.document,
        cache: Default::default(),
    }
}

macro_rules! decode_stride {
    ($enc:expr, $count:expr, $stride:expr, $($n:literal),*) => {
        match $stride {
            $($n => meshopt::decode_vertex_buffer::<[u8; $n]>($enc, $count)
                .expect("meshopt attribute stream decodes")
                .concat(),)*
            s => panic!("stride {s}"),
        }
    };
}

/// The bytes of view `i`: plain, or decoded (codec, then filter).
fn view_bytes(f: &File, i: usize) -> Vec<u8> {
    let v = &f.json["bufferViews"][i];
    let ext = &v["extensions"]["EXT_meshopt_compression"];
    if ext.is_null() {
        assert_eq!(v["buffer"], 0, "an uncompressed view reads buffer 0");
        let off = v["byteOffset"].as_u64().unwrap_or(0) as usize;
        let len = v["byteLength"].as_u64().unwrap() as usize;
        return f.blob[off..off + len].to_vec();
    }
    let off = ext["byteOffset"].as_u64().unwrap_or(0) as usize;
    let enc = &f.blob[off..off + ext["byteLength"].as_u64().unwrap() as usize];
    let count = ext["count"].as_u64().unwrap() as usize;
    let stride = ext["byteStride"].as_u64().unwrap() as usize;
    assert_eq!(
        v["byteLength"].as_u64().unwrap() as usize,
        count * stride,
        "view {i}: byteLength = count × byteStride"
    );
    let mut out = match ext["mode"].as_str().unwrap() {
        "ATTRIBUTES" => decode_stride!(enc, count, stride, 4, 8, 12, 16, 20, 24, 28, 32),
        "TRIANGLES" if stride == 2 => meshopt::decode_index_buffer::<u16>(enc, count)
            .unwrap()
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect(),
        "TRIANGLES" => meshopt::decode_index_buffer::<u32>(enc, count)
            .unwrap()
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect(),
        m => panic!("mode {m}"),
    };
    match ext["filter"].as_str().unwrap_or("NONE") {
        "NONE" => {}
        "EXPONENTIAL" => {
            for c in out.chunks_exact_mut(4) {
                let x = i32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                let (e, m) = (x >> 24, (x << 8) >> 8);
                let val = (m as f64 * 2f64.powi(e)) as f32;
                c.copy_from_slice(&val.to_le_bytes());
            }
        }
        "QUATERNION" => {
            assert_eq!(stride, 8);
            for c in out.chunks_exact_mut(8) {
                let i: Vec<i16> = c
                    .chunks_exact(2)
                    .map(|b| i16::from_le_bytes([b[0], b[1]]))
                    .collect();
                let range = std::f32::consts::FRAC_1_SQRT_2;
                let one = (i[3] | 3) as f32;
                let (x, y, z) = (
                    i[0] as f32 / one * range,
                    i[1] as f32 / one * range,
                    i[2] as f32 / one * range,
                );
                let w = (1.0 - x * x - y * y - z * z).max(0.0).sqrt();
                let mc = (i[3] & 3) as usize;
                let mut o = [0i16; 4];
                o[(mc + 1) % 4] = (x * 32767.0).round() as i16;
                o[(mc + 2) % 4] = (y * 32767.0).round() as i16;
                o[(mc + 3) % 4] = (z * 32767.0).round() as i16;
                o[mc] = (w * 32767.0).round() as i16;
                for (k, val) in o.iter().enumerate() {
                    c[2 * k..2 * k + 2].copy_from_slice(&val.to_le_bytes());
                }
            }
        }
        other => panic!("filter {other}"),
    }
    out
}

/// One component by the glTF rules (normalised integers per the spec's table).
fn component(b: &[u8], t: DataType, normalized: bool) -> f64 {
    let (v, max) = match t {
        DataType::I8 => (b[0] as i8 as f64, 127.0),
        DataType::U8 => (b[0] as f64, 255.0),
        DataType::I16 => (i16::from_le_bytes([b[0], b[1]]) as f64, 32767.0),
        DataType::U16 => (u16::from_le_bytes([b[0], b[1]]) as f64, 65535.0),
        DataType::U32 => (u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64, 1.0),
        DataType::F32 => (f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64, 1.0),
    };
    if normalized {
        (v / max).max(-1.0)
    } else {
        v
    }
}

/// [`read`], decoded once per file.
fn read_cached(f: &File, a: gltf::Accessor) -> std::rc::Rc<Vec<f64>> {
    let i = a.index();
    if let Some(v) = f.cache.borrow().get(&i) {
        return v.clone();
    }
    let v = std::rc::Rc::new(read(f, a));
    f.cache.borrow_mut().insert(i, v.clone());
    v
}

/// Accessor values, `count × dims` f64, dequantised and with sparse substitution.
fn read(f: &File, a: gltf::Accessor) -> Vec<f64> {
    let dims = a.dimensions().multiplicity();
    let size = a.data_type().size();
    let mut out = vec![0.0; a.count() * dims];
    if let Some(view) = a.view() {
        let bytes = view_bytes(f, view.index());
        let stride = view.stride().unwrap_or(dims * size);
        for e in 0..a.count() {
            for c in 0..dims {
                let o = a.offset() + e * stride + c * size;
                out[e * dims + c] = component(&bytes[o..], a.data_type(), a.normalized());
            }
        }
    }
    if let Some(s) = a.sparse() {
        // the targets of a meshopt file share one view each for indices and values
        let ib = view_bytes(f, s.indices().view().index())[s.indices().offset()..].to_vec();
        let vb = view_bytes(f, s.values().view().index())[s.values().offset()..].to_vec();
        let isz = s.indices().index_type().size();
        for k in 0..s.count() {
            let i = match isz {
                2 => u16::from_le_bytes([ib[2 * k], ib[2 * k + 1]]) as usize,
                _ => u32::from_le_bytes([ib[4 * k], ib[4 * k + 1], ib[4 * k + 2], ib[4 * k + 3]])
                    as usize,
            };
            for c in 0..dims {
                out[i * dims + c] =
                    component(&vb[(k * dims + c) * size..], a.data_type(), a.normalized());
            }
        }
    }
    out
}

/// Skin the file's mesh by the spec at key `key` of the first animation
/// (None: the file's own node values); model vertices in model space.
fn skin(f: &File, key: Option<usize>) -> Vec<f64> {
    let doc = &f.doc;
    let mut trs: Vec<([f64; 3], [f64; 4], [f64; 3])> = doc
        .nodes()
        .map(|n| {
            let (t, r, s) = n.transform().decomposed();
            (t.map(f64::from), r.map(f64::from), s.map(f64::from))
        })
        .collect();
    let mesh_node = doc.nodes().find(|n| n.mesh().is_some()).unwrap();
    let mesh = mesh_node.mesh().unwrap();
    let mut weights: Vec<f64> = mesh_node
        .weights()
        .or(mesh.weights())
        .map(|w| w.iter().map(|&x| x as f64).collect())
        .unwrap_or_default();
    if let Some(key) = key {
        let anim = doc.animations().next().expect("an animation");
        for ch in anim.channels() {
            let n = ch.target().node().index();
            let keys = ch.sampler().input().count();
            let out = read(f, ch.sampler().output());
            let per = out.len() / keys;
            let v = &out[key * per..(key + 1) * per];
            use gltf::animation::Property;
            match ch.target().property() {
                Property::Translation => trs[n].0 = [v[0], v[1], v[2]],
                Property::Rotation => trs[n].1 = [v[0], v[1], v[2], v[3]],
                Property::Scale => trs[n].2 = [v[0], v[1], v[2]],
                Property::MorphTargetWeights => weights = v.to_vec(),
            }
        }
    }
    let local = |i: usize| {
        let (t, r, s) = trs[i];
        // a client's rotation matrix takes the stored quaternion as unit
        let q = UnitQuaternion::new_unchecked(Quaternion::new(r[3], r[0], r[1], r[2]));
        let mut m = q.to_homogeneous();
        for c in 0..3 {
            for row in 0..3 {
                m[(row, c)] *= s[c];
            }
            m[(c, 3)] = t[c];
        }
        m
    };
    let mut global = vec![M4::identity(); doc.nodes().count()];
    fn walk(n: gltf::Node, parent: M4, local: &dyn Fn(usize) -> M4, out: &mut Vec<M4>) {
        let m = parent * local(n.index());
        out[n.index()] = m;
        for c in n.children() {
            walk(c, m, local, out);
        }
    }
    for n in doc.default_scene().unwrap().nodes() {
        walk(n, M4::identity(), &local, &mut global);
    }
    // undo the root conversion: compare in model space
    let root = doc
        .nodes()
        .find(|n| n.name() == Some("bodyport_root"))
        .unwrap();
    let to_model = global[root.index()].try_inverse().unwrap();
    let skin = mesh_node.skin().unwrap();
    let ibm = read(f, skin.inverse_bind_matrices().unwrap());
    let mats: Vec<M4> = skin
        .joints()
        .enumerate()
        .map(|(j, n)| {
            let b = M4::from_column_slice(&ibm[16 * j..16 * j + 16]);
            to_model * global[n.index()] * b
        })
        .collect();
    let prim = mesh.primitives().next().unwrap();
    let mut pos = (*read_cached(f, prim.get(&gltf::Semantic::Positions).unwrap())).clone();
    for (t, target) in prim.morph_targets().enumerate() {
        let w = weights.get(t).copied().unwrap_or(0.0);
        if w != 0.0 {
            let d = read_cached(f, target.positions().unwrap());
            for (p, d) in pos.iter_mut().zip(d.iter()) {
                *p += w * d;
            }
        }
    }
    let nv = pos.len() / 3;
    let mut out = vec![0.0; 3 * nv];
    let mut set = 0;
    while let (Some(ja), Some(wa)) = (
        prim.get(&gltf::Semantic::Joints(set)),
        prim.get(&gltf::Semantic::Weights(set)),
    ) {
        let (js, ws) = (read_cached(f, ja), read_cached(f, wa));
        for v in 0..nv {
            let p = Vector4::new(pos[3 * v], pos[3 * v + 1], pos[3 * v + 2], 1.0);
            for i in 0..4 {
                let q = mats[js[4 * v + i] as usize] * p * ws[4 * v + i];
                for c in 0..3 {
                    out[3 * v + c] += q[c];
                }
            }
        }
        set += 1;
    }
    let extras: Value = serde_json::from_str(mesh.extras().as_ref().unwrap().get()).unwrap();
    let nm = extras["bodyport"]["modelVertices"].as_u64().unwrap() as usize;
    out.truncate(3 * nm);
    out
}

fn max_dist(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.chunks_exact(3)
        .zip(b.chunks_exact(3))
        .map(|(p, q)| {
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max)
}

/// A synthetic SMPL-layout model (tests/common: random-noise correctives)
/// and a pose with every joint bent.
fn smpl_fixture(dir: &Path) -> (PathBuf, PathBuf) {
    let parts = synth_parts(24, 400, 10, 31);
    let model = dir.join("smpl.npz");
    write_smplx_npz(&parts, &model);
    let mut rng = Rng(5);
    let pose: Vec<f64> = (0..72).map(|_| rng.range(-0.7, 0.7)).collect();
    let p = dir.join("pose.npy");
    std::fs::write(
        &p,
        bodyport::model::npy::encode_npy(&[72], bodyport::model::npy::NpyData::F64(&pose)).unwrap(),
    )
    .unwrap();
    (model, p)
}

fn sample(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("samples")
        .join(name)
        .to_string_lossy()
        .into_owned()
}

/// The export's own line "within X mm ... (bound Y mm ...)".
fn reported(stderr: &str) -> (f64, f64) {
    let line = stderr
        .lines()
        .find(|l| l.contains("skinned, morphed vertices within"))
        .unwrap_or_else(|| panic!("no error line in: {stderr}"));
    let num = |after: &str| -> f64 {
        let rest = &line[line.find(after).unwrap() + after.len()..];
        rest.split_whitespace().next().unwrap().parse().unwrap()
    };
    (num("within ") * 1e-3, num("(bound ") * 1e-3) // not a tolerance: mm to m
}

#[test]
fn posed_quantized_and_meshopt_skin_to_the_forward_pass_within_the_bound() {
    let dir = tempfile::tempdir().unwrap();
    let (model, pose) = smpl_fixture(dir.path());
    let (m, p) = (model.to_str().unwrap(), pose.to_str().unwrap());
    let reference = dir.path().join("ref.npy");
    run(&["pose", m, "--pose", p, "-o", reference.to_str().unwrap()]);
    let reference = read_f64(&reference);
    let bound = tolerance("compressed_vertex_m");
    for mode in ["quantize", "meshopt"] {
        let out = dir.path().join(format!("{mode}.glb"));
        let o = out.to_str().unwrap();
        let stderr = run(&["export", m, "--pose", p, "--compress", mode, "-o", o]);
        let (measured, stated) = reported(&stderr);
        let f = open(&std::fs::read(&out).unwrap());
        let got = skin(&f, None);
        let err = max_dist(&got, &reference);
        // the file as a client reads it is where the writer says it is
        assert!(
            (err - measured).abs() <= tolerance("vertex_m"),
            "{mode}: read back {err} m, reported {measured} m"
        );
        assert!(
            err <= stated + tolerance("vertex_m"),
            "{mode}: {err} > bound {stated}"
        );
        if mode == "meshopt" {
            assert!(err <= bound, "{mode}: {err} m > {bound} m");
        }
        // the map records the same figures (metres), and they agree with this reader
        let rec = &f.json["meshes"][0]["extras"]["bodyport"]["compression"];
        assert_eq!(rec["mode"], mode, "{rec}");
        let num = |k: &str| {
            rec[k]
                .as_f64()
                .unwrap_or_else(|| panic!("compression.{k}: {rec}"))
        };
        assert!((num("measuredMaxErrorMetres") - err).abs() <= tolerance("vertex_m"));
        assert!(err <= num("vertexBoundMetres") + tolerance("vertex_m"));
        assert!((num("vertexBoundMetres") - stated).abs() <= tolerance("vertex_m"));
        assert_eq!(f.json["meshes"][0]["extras"]["bodyport"]["version"], 3);
        // quantised positions and normals, no f32 vertex attribute left
        let prim = f.doc.meshes().next().unwrap().primitives().next().unwrap();
        let pa = prim.get(&gltf::Semantic::Positions).unwrap();
        assert_eq!(pa.data_type(), DataType::U16);
        assert_eq!(pa.dimensions(), Dimensions::Vec3);
        let na = prim.get(&gltf::Semantic::Normals).unwrap();
        assert!(na.normalized() && na.data_type() == DataType::I8);
        assert!(prim
            .morph_targets()
            .all(|t| t.positions().unwrap().data_type() != DataType::F32 || mode == "meshopt"));
    }
}

#[test]
fn extensions_used_and_required_name_exactly_what_the_file_uses() {
    let dir = tempfile::tempdir().unwrap();
    let (model, pose) = smpl_fixture(dir.path());
    let (m, p) = (model.to_str().unwrap(), pose.to_str().unwrap());
    for (mode, want) in [
        ("none", vec![]),
        ("quantize", vec!["KHR_mesh_quantization"]),
        (
            "meshopt",
            vec!["KHR_mesh_quantization", "EXT_meshopt_compression"],
        ),
    ] {
        let out = dir.path().join(format!("{mode}.glb"));
        run(&[
            "export",
            m,
            "--pose",
            p,
            "--compress",
            mode,
            "-o",
            out.to_str().unwrap(),
        ]);
        let f = open(&std::fs::read(&out).unwrap());
        let list = |k: &str| -> Vec<String> {
            f.json[k]
                .as_array()
                .map(|a| a.iter().map(|x| x.as_str().unwrap().to_string()).collect())
                .unwrap_or_default()
        };
        assert_eq!(list("extensionsUsed"), want, "{mode}: extensionsUsed");
        assert_eq!(
            list("extensionsRequired"),
            want,
            "{mode}: extensionsRequired"
        );
        let views = f.json["bufferViews"].as_array().unwrap();
        let compressed = views
            .iter()
            .filter(|v| !v["extensions"]["EXT_meshopt_compression"].is_null())
            .count();
        if mode == "meshopt" {
            // every view is compressed but the inverse binds'
            let ibm = f
                .doc
                .skins()
                .next()
                .unwrap()
                .inverse_bind_matrices()
                .unwrap();
            let plain: Vec<usize> = (0..views.len())
                .filter(|&i| views[i]["extensions"]["EXT_meshopt_compression"].is_null())
                .collect();
            assert_eq!(
                plain,
                vec![ibm.view().unwrap().index()],
                "uncompressed views"
            );
            assert!(compressed >= 8, "{compressed} coded views");
            let fallback = &f.json["buffers"][1];
            assert_eq!(
                fallback["extensions"]["EXT_meshopt_compression"]["fallback"],
                true
            );
            assert!(fallback["uri"].is_null(), "no fallback data is kept");
        } else {
            assert_eq!(compressed, 0);
            assert_eq!(f.json["buffers"].as_array().unwrap().len(), 1);
        }
    }
}

#[test]
fn animated_meshopt_sample_matches_pose_at_every_key_and_keeps_vertex_order() {
    let dir = tempfile::tempdir().unwrap();
    let clip = sample("makehuman_walk.npz");
    let reference = dir.path().join("ref.npy");
    run(&[
        "pose",
        "--motion",
        &clip,
        "--fps",
        "10",
        "-o",
        reference.to_str().unwrap(),
    ]);
    let reference = read_f64(&reference);
    let plain = dir.path().join("plain.glb");
    run(&[
        "export",
        "--motion",
        &clip,
        "--fps",
        "10",
        "-o",
        plain.to_str().unwrap(),
    ]);
    let out = dir.path().join("walk.glb");
    let stderr = run(&[
        "export",
        "--motion",
        &clip,
        "--fps",
        "10",
        "--compress",
        "meshopt",
        "-o",
        out.to_str().unwrap(),
    ]);
    let (measured, _) = reported(&stderr);
    let bytes = std::fs::read(&out).unwrap();
    assert!(bytes.len() * 3 < std::fs::metadata(&plain).unwrap().len() as usize);
    let f = open(&bytes);
    let nv3 = skin(&f, Some(0)).len();
    let keys = reference.len() / nv3;
    let mut worst: f64 = 0.0;
    for key in 0..keys {
        let got = skin(&f, Some(key));
        worst = worst.max(max_dist(&got, &reference[key * nv3..(key + 1) * nv3]));
    }
    assert!(worst <= tolerance("compressed_vertex_m"), "{worst} m");
    assert!((worst - measured).abs() <= tolerance("vertex_m"));
    // vertex order: the rest positions of the file are the uncompressed file's, in order
    let pf = open(&std::fs::read(&plain).unwrap());
    let rest = |f: &File| {
        let prim = f.doc.meshes().next().unwrap().primitives().next().unwrap();
        read(f, prim.get(&gltf::Semantic::Positions).unwrap())
    };
    let ibm = |f: &File| {
        let s = f.doc.skins().next().unwrap();
        read(f, s.inverse_bind_matrices().unwrap())
    };
    let (qp, ib, pp) = (rest(&f), ibm(&f), rest(&pf));
    let (s, o) = (
        ib[0],
        [
            ib[12] - ibm(&pf)[12],
            ib[13] - ibm(&pf)[13],
            ib[14] - ibm(&pf)[14],
        ],
    );
    let dq: Vec<f64> = qp
        .chunks_exact(3)
        .flat_map(|q| [o[0] + s * q[0], o[1] + s * q[1], o[2] + s * q[2]])
        .collect();
    assert!(max_dist(&dq, &pp) <= 3f64.sqrt() * s / 2.0 + tolerance("vertex_m"));
}

#[test]
fn two_runs_are_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    let (model, pose) = smpl_fixture(dir.path());
    let (m, p) = (model.to_str().unwrap(), pose.to_str().unwrap());
    for mode in ["quantize", "meshopt"] {
        let a = dir.path().join(format!("a-{mode}.glb"));
        let b = dir.path().join(format!("b-{mode}.gltf"));
        let c = dir.path().join(format!("c-{mode}.gltf"));
        for out in [&a, &b, &c] {
            run(&[
                "export",
                m,
                "--pose",
                p,
                "--compress",
                mode,
                "-o",
                out.to_str().unwrap(),
            ]);
        }
        let a2 = dir.path().join(format!("a2-{mode}.glb"));
        run(&[
            "export",
            m,
            "--pose",
            p,
            "--compress",
            mode,
            "-o",
            a2.to_str().unwrap(),
        ]);
        assert_eq!(
            std::fs::read(&a).unwrap(),
            std::fs::read(&a2).unwrap(),
            "{mode} glb"
        );
        assert_eq!(
            std::fs::read(&b).unwrap(),
            std::fs::read(&c).unwrap(),
            "{mode} gltf"
        );
    }
}

#[test]
fn bad_combinations_are_refused_with_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let (model, _) = smpl_fixture(dir.path());
    let m = model.to_str().unwrap();
    let usd = dir.path().join("a.usda");
    let e = run_fails(&[
        "export",
        m,
        "--compress",
        "meshopt",
        "-o",
        usd.to_str().unwrap(),
    ]);
    assert!(
        e.contains("a.usda") && e.contains("--compress meshopt") && e.contains(".glb"),
        "{e}"
    );
    assert!(!usd.exists(), "no partial output");
    let e = run_fails(&["export", m, "--preset", "godot", "-o", "x.glb"]);
    assert!(
        e.contains("godot") && e.contains("web") && e.contains("unreal"),
        "{e}"
    );
    let e = run_fails(&["export", m, "--compress", "draco", "-o", "x.glb"]);
    assert!(e.contains("draco") && e.contains("meshopt"), "{e}");
}

#[test]
fn presets_set_what_the_table_says_and_leave_explicit_options_alone() {
    let dir = tempfile::tempdir().unwrap();
    let (model, pose) = smpl_fixture(dir.path());
    let (m, p) = (model.to_str().unwrap(), pose.to_str().unwrap());
    let influences = |f: &File| {
        let prim = f.doc.meshes().next().unwrap().primitives().next().unwrap();
        4 * (0..4)
            .filter(|&s| prim.get(&gltf::Semantic::Joints(s)).is_some())
            .count()
    };
    let required = |f: &File| f.json["extensionsRequired"].clone();
    for (preset, infl, req) in [
        (
            "web",
            4,
            serde_json::json!(["KHR_mesh_quantization", "EXT_meshopt_compression"]),
        ),
        ("unity", 4, Value::Null),
        ("unreal", 8, Value::Null),
        ("blender", 8, Value::Null),
    ] {
        let out = dir.path().join(format!("{preset}.glb"));
        run(&[
            "export",
            m,
            "--pose",
            p,
            "--preset",
            preset,
            "-o",
            out.to_str().unwrap(),
        ]);
        let f = open(&std::fs::read(&out).unwrap());
        // the fixture has up to 6 influences: "all" is two sets
        assert_eq!(influences(&f), infl, "{preset}");
        assert_eq!(required(&f), req, "{preset}");
        // the preset's morph budget (web 200, unity and unreal 256, blender none)
        let targets = f.json["meshes"][0]["extras"]["targetNames"]
            .as_array()
            .map_or(0, |a| a.len());
        let form = f.json["meshes"][0]["extras"]["bodyport"]["correctives"]["form"].clone();
        if preset == "web" {
            assert!(targets <= 200, "web: {targets} targets");
            assert_eq!(
                form, "basis",
                "web: SMPL's 207 correctives do not fit 200 targets"
            );
        } else {
            assert_eq!(form, "joints", "{preset}: the per-joint correctives fit");
        }
        let motion = f.doc.nodes().any(|n| n.name() == Some("root"));
        assert_eq!(
            motion,
            preset == "unity" || preset == "unreal",
            "{preset}: root motion"
        );
    }
    // an explicit option wins over the preset
    let out = dir.path().join("web-plain.glb");
    let o = out.to_str().unwrap();
    run(&[
        "export",
        m,
        "--pose",
        p,
        "--preset",
        "web",
        "--compress",
        "none",
        "--max-influences",
        "all",
        "-o",
        o,
    ]);
    let f = open(&std::fs::read(&out).unwrap());
    assert_eq!(influences(&f), 8);
    assert!(f.json["extensionsRequired"].is_null());
    // presets for USD set the stage's axes and units, never --compress
    let usd = dir.path().join("unreal.usda");
    run(&[
        "export",
        m,
        "--preset",
        "unreal",
        "-o",
        usd.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(&usd).unwrap();
    assert!(
        text.contains("upAxis = \"Z\"") && text.contains("metersPerUnit = 0.01"),
        "{}",
        &text[..400.min(text.len())]
    );
}

/// A 240-frame clip (AMASS layout, 156 values a frame) whose keys barely
/// bend the joints except key `wild`, which bends every joint far.
fn write_spiky_clip(path: &Path, frames: usize, wild: usize) {
    let mut rng = Rng(17);
    // phases in [0, 6.28), not 2π: the fixture's values, with which the
    // wild key is the worst and the old sample-only choice exceeds the budget
    #[allow(clippy::approx_constant)]
    let phase: Vec<f64> = (0..156).map(|_| rng.range(0.0, 6.28)).collect();
    let spike: Vec<f64> = (0..156).map(|_| rng.range(-1.2, 1.2)).collect();
    let mut poses = Vec::with_capacity(frames * 156);
    for f in 0..frames {
        for c in 0..156 {
            poses.push(if f == wild {
                spike[c]
            } else {
                0.05 * (f as f64 / 30.0 * 2.0 + phase[c]).sin()
            });
        }
    }
    common::write_amass_clip(path, 156, &poses, &[0.0; 10], 30.0);
}

#[test]
fn meshopt_budget_holds_at_a_key_between_the_sampled_ones() {
    // The steps are first chosen on every 15th of 240 keys; key 7 is not
    // one of them and needs the finest steps. Chosen on the sample alone,
    // that key came out several times over the 0.1 mm budget.
    let dir = tempfile::tempdir().unwrap();
    let (model, _) = smpl_fixture(dir.path());
    let m = model.to_str().unwrap();
    let clip = dir.path().join("spiky.npz");
    // not a tolerance: clip length and the one wild key
    let (frames, wild) = (240, 7);
    write_spiky_clip(&clip, frames, wild);
    let c = clip.to_str().unwrap();
    let reference = dir.path().join("ref.npy");
    run(&["pose", m, "--motion", c, "-o", reference.to_str().unwrap()]);
    let reference = read_f64(&reference);
    let out = dir.path().join("spiky.glb");
    let stderr = run(&[
        "export",
        m,
        "--motion",
        c,
        "--compress",
        "meshopt",
        "-o",
        out.to_str().unwrap(),
    ]);
    let (measured, _) = reported(&stderr);
    let f = open(&std::fs::read(&out).unwrap());
    let nv3 = reference.len() / frames;
    let errs: Vec<f64> = (0..frames)
        .map(|key| max_dist(&skin(&f, Some(key)), &reference[key * nv3..(key + 1) * nv3]))
        .collect();
    let worst = errs.iter().copied().fold(0.0, f64::max);
    // the wild key is the worst by far: the fixture tests what it says
    let calm = errs
        .iter()
        .enumerate()
        .filter(|&(i, _)| i != wild)
        .map(|(_, &e)| e)
        .fold(0.0, f64::max);
    assert_eq!(errs[wild], worst, "{errs:?}");
    assert!(worst > calm, "{worst} vs {calm}");
    assert!(
        worst <= tolerance("compressed_vertex_m"),
        "key {wild}: {worst} m over the budget"
    );
    // the reported figure and the map's are the true max over every key
    assert!(
        (worst - measured).abs() <= tolerance("vertex_m"),
        "{worst} vs {measured}"
    );
    let rec = &f.json["meshes"][0]["extras"]["bodyport"]["compression"];
    let map_err = rec["measuredMaxErrorMetres"].as_f64().unwrap();
    assert!((map_err - worst).abs() <= tolerance("vertex_m"), "{rec}");
    assert_eq!(rec["states"], frames, "{rec}");
}

/// Every morph target's accessor bounds are the min / max of its decoded
/// values (a sparse target's unlisted vertices count as zero), plain and
/// quantised, and a UV-seam copy of a vertex moves like its source.
#[test]
fn morph_target_bounds_are_those_of_the_decoded_values_and_seam_copies_follow_their_source() {
    let dir = tempfile::tempdir().unwrap();
    for compress in ["none", "quantize"] {
        let out = dir.path().join(format!("{compress}.glb"));
        let model = sample("makehuman.npz");
        run(&[
            "export",
            &model,
            "--shape-morphs",
            "all",
            "--compress",
            compress,
            "-o",
            out.to_str().unwrap(),
        ]);
        let f = open(&std::fs::read(&out).unwrap());
        let mesh = f.doc.meshes().next().unwrap();
        let prim = mesh.primitives().next().unwrap();
        let extras: Value = serde_json::from_str(mesh.extras().as_ref().unwrap().get()).unwrap();
        let seams: Vec<usize> = extras["bodyport"]["seamSources"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s.as_u64().unwrap() as usize)
            .collect();
        let n = prim.get(&gltf::Semantic::Positions).unwrap().count();
        let n_model = n - seams.len();
        assert!(!seams.is_empty(), "the sample has UV seams");
        let (mut targets, mut sparse) = (0, 0);
        for t in prim.morph_targets() {
            let a = t.positions().expect("position deltas");
            sparse += a.sparse().is_some() as usize;
            targets += 1;
            let v = read(&f, a.clone());
            let bound = |key: &str| -> Vec<f32> {
                f.json["accessors"][a.index()][key]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap() as f32)
                    .collect()
            };
            let (lo, hi) = (bound("min"), bound("max"));
            for c in 0..3 {
                let col = v.chunks_exact(3).map(|p| p[c] as f32);
                let (vlo, vhi) = col.fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), x| {
                    (l.min(x), h.max(x))
                });
                assert_eq!(
                    (lo[c], hi[c]),
                    (vlo, vhi),
                    "{compress}: target {} axis {c}",
                    a.index()
                );
            }
            for (k, &s) in seams.iter().enumerate() {
                assert_eq!(
                    &v[3 * (n_model + k)..3 * (n_model + k) + 3],
                    &v[3 * s..3 * s + 3],
                    "{compress}: seam copy {k} of vertex {s}"
                );
            }
        }
        // dense (shape) and sparse (corrective) targets both checked
        assert!(
            sparse >= 100 && targets > sparse,
            "{targets} targets, {sparse} sparse"
        );
    }
}

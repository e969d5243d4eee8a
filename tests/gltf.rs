//! glTF export read back with the `gltf` crate (an independent parser):
//! the structure is as documented, and skinning the file by the glTF rules
//! (global joint transform × inverse bind, morphs before skinning)
//! reproduces bodyport's own forward pass.

mod common;

use std::path::Path;
use std::process::Command;

use bodyport::model::npy::{encode_npy, NpyData};
use common::{assert_close, bin, synth_parts, vertex_tolerance, Rng};
use nalgebra::{Matrix4, Vector4};

type M4 = Matrix4<f64>;

/// glTF matrices are column-major: `a[col][row]`.
fn m4(a: [[f32; 4]; 4]) -> M4 {
    M4::from_fn(|r, c| a[c][r] as f64)
}

fn write_model(parts: &bodyport::model::ModelParts, path: &Path) {
    // The bodyport test fixture layout (smplx keys), via the library's writer.
    let v = parts.v_template.len() / 3;
    let k = parts.parents.len();
    let mut w = bodyport::model::npy::NpzWriter::new();
    let vm = |b: &[f64], s: usize| {
        let mut out = vec![0.0; b.len()];
        for i in 0..s {
            for r in 0..3 * v {
                out[r * s + i] = b[i * 3 * v + r];
            }
        }
        out
    };
    w.add_f64("v_template", &[v, 3], &parts.v_template);
    w.add_f64("J_regressor", &[k, v], &parts.joint_regressor.to_dense());
    w.add_f64("weights", &[v, k], &parts.weights.to_dense());
    let s = parts.shapedirs.len() / (3 * v);
    w.add_f64("shapedirs", &[v, 3, s], &vm(&parts.shapedirs, s));
    let p = parts.posedirs.len() / (3 * v);
    w.add_f64("posedirs", &[v, 3, p], &vm(&parts.posedirs, p));
    let f: Vec<i64> = parts.faces.iter().flatten().map(|&i| i as i64).collect();
    w.add_i64("f", &[parts.faces.len(), 3], &f);
    let mut kt: Vec<i64> = parts
        .parents
        .iter()
        .map(|p| p.map_or(-1, |p| p as i64))
        .collect();
    kt.extend(0..k as i64);
    w.add_i64("kintree_table", &[2, k], &kt);
    w.write(path).unwrap();
}

/// Skin the first mesh of a glTF file by the spec's rules; returns model
/// vertex positions in file space (seam duplicates dropped).
fn skin_file(bytes: &[u8]) -> (Vec<f64>, gltf::Document) {
    let g = gltf::Gltf::from_slice(bytes).expect("parses");
    let blob = g.blob.clone();
    let doc = g.document;
    let buffers = |_: gltf::Buffer| blob.as_deref();
    // Global transforms of every node.
    let mut global = vec![M4::identity(); doc.nodes().count()];
    fn walk(n: gltf::Node, parent: M4, out: &mut Vec<M4>) {
        let m = parent * m4(n.transform().matrix());
        out[n.index()] = m;
        for c in n.children() {
            walk(c, m, out);
        }
    }
    for n in doc.default_scene().unwrap().nodes() {
        walk(n, M4::identity(), &mut global);
    }
    let node = doc.nodes().find(|n| n.mesh().is_some()).unwrap();
    let mesh = node.mesh().unwrap();
    let skin = node.skin().unwrap();
    let ibm: Vec<M4> = skin
        .reader(buffers)
        .read_inverse_bind_matrices()
        .unwrap()
        .map(m4)
        .collect();
    let joint_mats: Vec<M4> = skin
        .joints()
        .zip(&ibm)
        .map(|(j, b)| global[j.index()] * b)
        .collect();
    let prim = mesh.primitives().next().unwrap();
    let r = prim.reader(buffers);
    let mut pos: Vec<[f64; 3]> = r
        .read_positions()
        .unwrap()
        .map(|p| p.map(|x| x as f64))
        .collect();
    let weights: Vec<f32> = node
        .weights()
        .or(mesh.weights())
        .map(|w| w.to_vec())
        .unwrap_or_default();
    for (t, (mp, _, _)) in r.read_morph_targets().enumerate() {
        let w = weights.get(t).copied().unwrap_or(0.0) as f64;
        for (p, d) in pos.iter_mut().zip(mp.unwrap()) {
            for c in 0..3 {
                p[c] += w * d[c] as f64;
            }
        }
    }
    let mut out = vec![[0.0; 3]; pos.len()];
    let mut set = 0;
    while let (Some(js), Some(ws)) = (r.read_joints(set), r.read_weights(set)) {
        for (v, (j, w)) in js.into_u16().zip(ws.into_f32()).enumerate() {
            let p = Vector4::new(pos[v][0], pos[v][1], pos[v][2], 1.0);
            for i in 0..4 {
                let q = joint_mats[j[i] as usize] * p * w[i] as f64;
                for c in 0..3 {
                    out[v][c] += q[c];
                }
            }
        }
        set += 1;
    }
    let extras: serde_json::Value =
        serde_json::from_str(mesh.extras().as_ref().unwrap().get()).unwrap();
    let nm = extras["bodyport"]["modelVertices"].as_u64().unwrap() as usize;
    (out[..nm].iter().flatten().copied().collect(), doc)
}

fn run(args: &[&str]) {
    let o = Command::new(bin()).args(args).output().unwrap();
    assert!(
        o.status.success(),
        "{:?}: {}",
        args,
        String::from_utf8_lossy(&o.stderr)
    );
}

fn posed_reference(model: &Path, extra: &[&str], dir: &Path) -> Vec<f64> {
    let out = dir.join("ref.npy");
    let mut args = vec!["pose", model.to_str().unwrap(), "-o", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    run(&args);
    match bodyport::model::npy::read_npy(&out).unwrap().data {
        bodyport::model::ArrayData::Float(v) => v,
        _ => unreachable!(),
    }
}

/// Undo the file's root conversion (rotation then scale) to get model space.
fn to_model_space(p: &[f64], doc: &gltf::Document) -> Vec<f64> {
    let root = doc
        .nodes()
        .find(|n| n.name() == Some("bodyport_root"))
        .unwrap();
    let m = m4(root.transform().matrix());
    let inv = m.try_inverse().unwrap();
    p.chunks_exact(3)
        .flat_map(|c| {
            let q = inv * Vector4::new(c[0], c[1], c[2], 1.0);
            [q.x, q.y, q.z]
        })
        .collect()
}

#[test]
fn posed_export_skins_to_the_forward_pass_for_every_axis_setting() {
    let dir = tempfile::tempdir().unwrap();
    let parts = synth_parts(24, 300, 10, 31);
    let model = dir.path().join("m.npz");
    write_model(&parts, &model);
    let mut rng = Rng(4);
    let pose: Vec<f64> = (0..3 * 72).map(|_| rng.range(-0.8, 0.8)).collect();
    let pose_path = dir.path().join("pose.npy");
    std::fs::write(
        &pose_path,
        encode_npy(&[3, 72], NpyData::F64(&pose)).unwrap(),
    )
    .unwrap();
    let m = model.to_str().unwrap();
    let pp = pose_path.to_str().unwrap();
    for frame in 0..3 {
        let fs = frame.to_string();
        let reference = posed_reference(
            &model,
            &[
                "--pose",
                pp,
                "--frames",
                &fs,
                "--betas",
                "0.5,-1",
                "--trans",
                "0.1,0.2,-0.3",
            ],
            dir.path(),
        );
        for (up, units) in [("y", "m"), ("z", "cm"), ("z", "m")] {
            let glb = dir.path().join(format!("a_{frame}_{up}_{units}.glb"));
            run(&[
                "export",
                m,
                "--pose",
                pp,
                "--frame",
                &fs,
                "--betas",
                "0.5,-1",
                "--trans",
                "0.1,0.2,-0.3",
                "--up",
                up,
                "--units",
                units,
                "-o",
                glb.to_str().unwrap(),
            ]);
            let (skinned, doc) = skin_file(&std::fs::read(&glb).unwrap());
            let back = to_model_space(&skinned, &doc);
            assert_close(
                &back,
                &reference,
                vertex_tolerance(),
                &format!("frame {frame} up {up} units {units}"),
            );
        }
    }
}

#[test]
fn export_structure_is_as_documented() {
    let dir = tempfile::tempdir().unwrap();
    let parts = synth_parts(24, 200, 10, 5);
    let model = dir.path().join("m.npz");
    write_model(&parts, &model);
    let glb = dir.path().join("a.glb");
    run(&[
        "export",
        model.to_str().unwrap(),
        "--shape-morphs",
        "3",
        "--max-influences",
        "6",
        "-o",
        glb.to_str().unwrap(),
    ]);
    let bytes = std::fs::read(&glb).unwrap();
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    let body = bodyport::model::load(&model).unwrap();
    drop(parts);
    let mesh = g.meshes().next().unwrap();
    let extras: serde_json::Value =
        serde_json::from_str(mesh.extras().as_ref().unwrap().get()).unwrap();
    let names = extras["targetNames"].as_array().unwrap();
    assert_eq!(names.len(), 3 + 207, "3 shape + 23×9 corrective targets");
    assert_eq!(names[0], "shape_000");
    assert_eq!(names[3], format!("{}_r00", body.joint_names[1]));
    assert_eq!(
        mesh.primitives().next().unwrap().morph_targets().count(),
        names.len()
    );
    let bp = &extras["bodyport"];
    assert_eq!(bp["family"], "SMPL");
    let corr = bp["correctives"]["targets"].as_array().unwrap();
    assert_eq!(corr.len(), 207);
    assert_eq!(
        corr[10],
        serde_json::json!({"target": 13, "joint": 2, "row": 0, "col": 1})
    );
    // One node per joint, named as the model's joints, under the conversion root.
    let joint_nodes: Vec<usize> = bp["jointNodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap() as usize)
        .collect();
    let nodes: Vec<gltf::Node> = g.nodes().collect();
    for (j, &n) in joint_nodes.iter().enumerate() {
        assert_eq!(nodes[n].name(), Some(body.joint_names[j].as_str()));
        let (_, r, s) = nodes[n].transform().decomposed();
        assert_eq!(r, [0.0, 0.0, 0.0, 1.0], "rest rotation is identity");
        assert_eq!(s, [1.0, 1.0, 1.0]);
    }
    let skin = g.skins().next().unwrap();
    assert_eq!(
        skin.joints().map(|j| j.index()).collect::<Vec<_>>(),
        joint_nodes
    );
    let prim = mesh.primitives().next().unwrap();
    assert!(
        prim.get(&gltf::Semantic::Joints(1)).is_some(),
        "6 influences need a second set"
    );
    assert!(prim.get(&gltf::Semantic::Normals).is_some());
}

#[test]
fn dmpl_coefficients_that_move_the_joints_still_skin_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let parts = synth_parts(24, 300, 10, 77);
    let model = dir.path().join("m.npz");
    write_model(&parts, &model);
    let mut rng = Rng(9);
    // DMPL components large enough to move the regressed joints by cm.
    let eig: Vec<f64> = (0..300 * 3 * 8).map(|_| rng.range(-0.05, 0.05)).collect();
    let dmpl = dir.path().join("dmpls.npz");
    let mut w = bodyport::model::npy::NpzWriter::new();
    w.add_f64("eigvec", &[300, 3, 8], &eig);
    w.write(&dmpl).unwrap();
    let pose: Vec<f64> = (0..72).map(|_| rng.range(-0.8, 0.8)).collect();
    let pose_path = dir.path().join("pose.npy");
    std::fs::write(&pose_path, encode_npy(&[72], NpyData::F64(&pose)).unwrap()).unwrap();
    let common_args = [
        "--dmpl",
        dmpl.to_str().unwrap(),
        "--dmpl-coeffs",
        "1.5,-2,0.5,0,0,1,-1,2",
        "--pose",
        pose_path.to_str().unwrap(),
        "--betas",
        "1,1",
    ];
    let reference = posed_reference(&model, &common_args, dir.path());
    let glb = dir.path().join("d.glb");
    let mut args = vec![
        "export",
        model.to_str().unwrap(),
        "-o",
        glb.to_str().unwrap(),
    ];
    args.extend_from_slice(&common_args);
    run(&args);
    let (skinned, doc) = skin_file(&std::fs::read(&glb).unwrap());
    assert_close(
        &to_model_space(&skinned, &doc),
        &reference,
        vertex_tolerance(),
        "DMPL-posed export",
    );
}

//! Skinning a glTF file by the spec's rules, read with the `gltf` crate
//! (an independent parser): the one evaluation of written files the glTF
//! tests compare with `bodyport pose`.

use nalgebra::{Matrix4, Vector4};

type M4 = Matrix4<f64>;

/// glTF matrices are column-major: `a[col][row]`.
pub fn m4(a: [[f32; 4]; 4]) -> M4 {
    M4::from_fn(|r, c| a[c][r] as f64)
}

/// Local TRS of every node and the mesh weights at key `key` of the first
/// animation (the file's own values when `key` is None).
/// Local (translation, rotation xyzw, scale) of a node.
pub type Trs = ([f32; 3], [f32; 4], [f32; 3]);

/// Replacement morph weights from the document and every node's local TRS.
pub type WeightsFn<'a> = &'a dyn Fn(&gltf::Document, &[Trs]) -> Option<Vec<f32>>;

/// Skin the first mesh of a glTF file by the spec's rules (global joint
/// transform × inverse bind, morph targets before skinning) at key `key` of
/// the first animation (the file's own values when None); returns model
/// vertex positions in file space (seam duplicates dropped). `weights` may
/// replace the morph weights: it gets the document and every node's local
/// TRS at that key (a runtime's corrective driver, for instance).
pub fn skin_gltf(
    bytes: &[u8],
    key: Option<usize>,
    weights: WeightsFn,
) -> (Vec<f64>, gltf::Document) {
    use gltf::animation::util::ReadOutputs;
    let g = gltf::Gltf::from_slice(bytes).expect("parses");
    let blob = g.blob.clone();
    let doc = g.document;
    let buffers = |_: gltf::Buffer| blob.as_deref();
    let mut trs: Vec<Trs> = doc.nodes().map(|n| n.transform().decomposed()).collect();
    let mut anim_weights: Option<Vec<f32>> = None;
    if let Some(key) = key {
        let anim = doc.animations().next().expect("an animation");
        for ch in anim.channels() {
            let n = ch.target().node().index();
            let r = ch.reader(buffers);
            let keys = r.read_inputs().unwrap().count();
            match r.read_outputs().unwrap() {
                ReadOutputs::Translations(mut t) => trs[n].0 = t.nth(key).unwrap(),
                ReadOutputs::Rotations(q) => trs[n].1 = q.into_f32().nth(key).unwrap(),
                ReadOutputs::Scales(mut s) => trs[n].2 = s.nth(key).unwrap(),
                ReadOutputs::MorphTargetWeights(w) => {
                    let all: Vec<f32> = w.into_f32().collect();
                    let per = all.len() / keys;
                    anim_weights = Some(all[key * per..(key + 1) * per].to_vec());
                }
            }
        }
    }
    let local = |i: usize| {
        let (t, r, s) = trs[i];
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            r[3] as f64,
            r[0] as f64,
            r[1] as f64,
            r[2] as f64,
        ));
        let mut m = q.to_homogeneous();
        for c in 0..3 {
            for row in 0..3 {
                m[(row, c)] *= s[c] as f64;
            }
            m[(c, 3)] = t[c] as f64;
        }
        m
    };
    // Global transforms of every node.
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
    let weights: Vec<f32> = weights(&doc, &trs)
        .or(anim_weights)
        .or_else(|| node.weights().or(mesh.weights()).map(|w| w.to_vec()))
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

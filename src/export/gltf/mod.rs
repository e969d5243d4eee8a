//! glTF 2.0 writer: reads only the [`Avatar`] and builds the document
//! through `gltf_json::Root::push` (typed indices, no hand-computed
//! accessor numbers).
//!
//! Layout: a root node `bodyport_root` carries the axis/unit conversion;
//! below it, one node per joint (rest translation J_k − J_parent, identity
//! rest rotation); the skinned mesh node sits at the scene root with an
//! identity transform. Inverse binds are Translate(−J_k). Morph targets
//! and the map that drives them are named in `mesh.extras`.

mod buffer;
pub mod compact;
mod map;

use std::borrow::Cow;

use gltf_json::accessor::{sparse, IndexComponentType, Type};
use gltf_json::buffer::Target;
use gltf_json::mesh::{Mode, MorphTarget, Primitive, Semantic};
use gltf_json::scene::UnitQuaternion as GQuat;
use gltf_json::validation::{Checked, USize64};
use gltf_json::{Index, Node, Root};

use crate::error::{Error, Result};
use crate::rig::{Avatar, FrameState, Morph, Units};
use buffer::{accessor, bounds3, flat3, le_bytes, Bin, Codec, Elem};
pub use compact::{Compress, CompressionReport, GltfOptions};

/// Container of the written file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Container {
    /// Binary `.glb`.
    Glb,
    /// JSON `.gltf` with the buffer embedded as a data URI.
    Gltf,
}

/// What the writer produced.
#[derive(Debug, Clone)]
pub struct GltfReport {
    /// File size in bytes.
    pub bytes: usize,
    /// Morph targets written.
    pub morph_targets: usize,
    /// Morph targets stored as sparse accessors.
    pub sparse_targets: usize,
    /// Influences per vertex written.
    pub influences: usize,
    /// With `--compress quantize|meshopt`: the bounds and the measured error.
    pub compression: Option<CompressionReport>,
}

/// Build the document and its binary buffer.
pub fn build(avatar: &Avatar) -> Result<(Root, Vec<u8>, GltfReport)> {
    build_with(avatar, GltfOptions::default())
}

/// Build the document and its binary buffer with writer options.
pub fn build_with(avatar: &Avatar, opts: GltfOptions) -> Result<(Root, Vec<u8>, GltfReport)> {
    let cmode = opts.compress;
    let attr = |filter: &'static str| {
        if cmode.meshopt() {
            Codec::Attributes(filter)
        } else {
            Codec::Plain
        }
    };
    let grid = compact::Grid::of(&avatar.mesh.positions);
    let mut root = Root {
        asset: gltf_json::Asset {
            generator: Some(format!("bodyport {}", env!("CARGO_PKG_VERSION"))),
            version: "2.0".into(),
            ..Default::default()
        },
        ..Default::default()
    };
    let mut bin = Bin::default();
    let mesh = &avatar.mesh;
    let nv = mesh.positions.len();

    // Vertex attributes.
    let mut attributes = std::collections::BTreeMap::new();
    let mut decoded_positions = Vec::new();
    let mut uv_quantized = false;
    if cmode.quantized() {
        // u16 grid positions, padded to 8-byte elements (vertex attributes align to 4)
        let q: Vec<[u16; 3]> = mesh.positions.iter().map(|&p| grid.quantize(p)).collect();
        decoded_positions = q.iter().map(|&c| grid.dequantize(c)).collect();
        let flat: Vec<u16> = q.iter().flat_map(|c| [c[0], c[1], c[2], 0]).collect();
        let view = bin.view_bytes(
            &mut root,
            &le_bytes(&flat),
            8,
            nv,
            Some(Target::ArrayBuffer),
            attr("NONE"),
        );
        let (mut lo, mut hi) = ([u16::MAX; 3], [0u16; 3]);
        for c in &q {
            for i in 0..3 {
                lo[i] = lo[i].min(c[i]);
                hi[i] = hi[i].max(c[i]);
            }
        }
        let bounds = (lo.map(f32::from).to_vec(), hi.map(f32::from).to_vec());
        let pos = accessor(
            &mut root,
            Some(view),
            nv,
            Elem::U16,
            Type::Vec3,
            Some(bounds),
        );
        attributes.insert(Checked::Valid(Semantic::Positions), root.push(pos));
        let n8: Vec<i8> = mesh
            .normals
            .iter()
            .flat_map(|&n| compact::quantize_normal(n))
            .collect();
        let view = bin.view_bytes(
            &mut root,
            &le_bytes(&n8),
            4,
            nv,
            Some(Target::ArrayBuffer),
            attr("NONE"),
        );
        let mut nrm = accessor(&mut root, Some(view), nv, Elem::I8, Type::Vec3, None);
        nrm.normalized = true;
        attributes.insert(Checked::Valid(Semantic::Normals), root.push(nrm));
    } else {
        let pos_view = bin.view_of(
            &mut root,
            &flat3(&mesh.positions),
            Some(Target::ArrayBuffer),
        );
        let pos = accessor(
            &mut root,
            Some(pos_view),
            nv,
            Elem::F32,
            Type::Vec3,
            Some(bounds3(&mesh.positions)),
        );
        attributes.insert(Checked::Valid(Semantic::Positions), root.push(pos));
        let nrm_view = bin.view_of(&mut root, &flat3(&mesh.normals), Some(Target::ArrayBuffer));
        let nrm = accessor(&mut root, Some(nrm_view), nv, Elem::F32, Type::Vec3, None);
        attributes.insert(Checked::Valid(Semantic::Normals), root.push(nrm));
    }
    if let Some(uv) = &mesh.uvs {
        let unit = uv.iter().flatten().all(|x| (0.0..=1.0).contains(x));
        let acc = if cmode.quantized() && unit {
            uv_quantized = true;
            let q: Vec<u16> = uv
                .iter()
                .flatten()
                .map(|&x| compact::quantize_unorm16(x))
                .collect();
            let view = bin.view_bytes(
                &mut root,
                &le_bytes(&q),
                4,
                nv,
                Some(Target::ArrayBuffer),
                attr("NONE"),
            );
            let mut a = accessor(&mut root, Some(view), nv, Elem::U16, Type::Vec2, None);
            a.normalized = true;
            a
        } else {
            let flat: Vec<f32> = uv.iter().flatten().copied().collect();
            let view = bin.view_bytes(
                &mut root,
                &le_bytes(&flat),
                8,
                nv,
                Some(Target::ArrayBuffer),
                attr("NONE"),
            );
            accessor(&mut root, Some(view), nv, Elem::F32, Type::Vec2, None)
        };
        attributes.insert(Checked::Valid(Semantic::TexCoords(0)), root.push(acc));
    }

    // Skinning weights, in sets of four.
    let skin = &avatar.skin;
    let n = skin.influences;
    let sets = n.div_ceil(4);
    let k = avatar.skeleton.names.len();
    for set in 0..sets {
        let mut joints16 = Vec::with_capacity(nv * 4);
        let mut weights = Vec::with_capacity(nv * 4);
        for v in 0..nv {
            for slot in 4 * set..4 * set + 4 {
                if slot < n {
                    joints16.push(skin.joints[v * n + slot]);
                    weights.push(skin.weights[v * n + slot]);
                } else {
                    joints16.push(0);
                    weights.push(0.0);
                }
            }
        }
        let (jview, elem) = if k <= 256 {
            let j8: Vec<u8> = joints16.iter().map(|&j| j as u8).collect();
            (
                bin.view_bytes(
                    &mut root,
                    &j8,
                    4,
                    nv,
                    Some(Target::ArrayBuffer),
                    attr("NONE"),
                ),
                Elem::U8,
            )
        } else {
            (
                bin.view_bytes(
                    &mut root,
                    &le_bytes(&joints16),
                    8,
                    nv,
                    Some(Target::ArrayBuffer),
                    attr("NONE"),
                ),
                Elem::U16,
            )
        };
        let jacc = accessor(&mut root, Some(jview), nv, elem, Type::Vec4, None);
        attributes.insert(
            Checked::Valid(Semantic::Joints(set as u32)),
            root.push(jacc),
        );
        let wview = bin.view_bytes(
            &mut root,
            &le_bytes(&weights),
            16,
            nv,
            Some(Target::ArrayBuffer),
            attr("NONE"),
        );
        let wacc = accessor(&mut root, Some(wview), nv, Elem::F32, Type::Vec4, None);
        attributes.insert(
            Checked::Valid(Semantic::Weights(set as u32)),
            root.push(wacc),
        );
    }

    // Indices: u16 when every index fits below the primitive-restart value.
    // meshopt: triangles reordered for the post-transform cache (vertices never are)
    let tri_order: Cow<[u32]> = if cmode.meshopt() {
        Cow::Owned(meshopt::optimize_vertex_cache(&mesh.indices, nv))
    } else {
        Cow::Borrowed(&mesh.indices)
    };
    let icodec = if cmode.meshopt() {
        Codec::Triangles
    } else {
        Codec::Plain
    };
    let indices = if nv < 65535 {
        let i16: Vec<u16> = tri_order.iter().map(|&i| i as u16).collect();
        let view = bin.view_bytes(
            &mut root,
            &le_bytes(&i16),
            2,
            i16.len(),
            Some(Target::ElementArrayBuffer),
            icodec,
        );
        accessor(
            &mut root,
            Some(view),
            i16.len(),
            Elem::U16,
            Type::Scalar,
            None,
        )
    } else {
        let view = bin.view_bytes(
            &mut root,
            &le_bytes(&tri_order[..]),
            4,
            tri_order.len(),
            Some(Target::ElementArrayBuffer),
            icodec,
        );
        accessor(
            &mut root,
            Some(view),
            tri_order.len(),
            Elem::U32,
            Type::Scalar,
            None,
        )
    };
    let indices = root.push(indices);

    // Morph targets: sparse where that is smaller.
    let mut targets = Vec::with_capacity(avatar.morphs.len());
    let mut sparse_targets = 0;
    let mut decoded_deltas: Vec<Vec<[f32; 3]>> = Vec::new();
    // per-target delta exponents (meshopt), steps s·2^−k_t, and the weight
    // keys' exponent, checked against the budget at every written state
    let animated_weights = cmode.meshopt() && !avatar.clips.is_empty() && !avatar.morphs.is_empty();
    let steps = cmode
        .meshopt()
        .then(|| compact::choose_steps(avatar, &grid, animated_weights));
    let delta_ks: Vec<i32> = match &steps {
        Some(s) => s.delta_ks.clone(),
        None => vec![0; avatar.morphs.len()],
    };
    let delta_steps: Vec<f64> = delta_ks
        .iter()
        .map(|&k| grid.step * 2f64.powi(-k))
        .collect();
    if cmode.meshopt() {
        // f32 grid units through the exponential filter (fixed exponent −k),
        // sparse (u32 indices) where most vertices do not move; all targets
        // share three coded views (sparse indices, sparse values, dense values)
        struct Pending {
            sparse: bool,
            first: usize,
            rows: usize,
            lo: [f32; 3],
            hi: [f32; 3],
        }
        let (mut idx, mut vals, mut dense) = (Vec::new(), Vec::new(), Vec::new());
        let mut pending = Vec::with_capacity(avatar.morphs.len());
        for (m, &exp_k) in avatar.morphs.iter().zip(&delta_ks) {
            let offsets = m.offsets.to_dense();
            decoded_deltas.push(compact::exp_decoded(offsets, &grid, exp_k));
            let nz = m.offsets.moved_vertices().into_owned();
            let sparse = nz.len() * 16 < nv * 12;
            let rows: Vec<u32> = match (sparse, nz.is_empty()) {
                (true, true) => vec![0],
                (true, false) => nz,
                (false, _) => (0..nv as u32).collect(),
            };
            let (mut lo, mut hi) = if sparse {
                ([0f32; 3], [0f32; 3])
            } else {
                ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3])
            };
            let out = if sparse { &mut vals } else { &mut dense };
            let first = out.len() / 3;
            for &r in &rows {
                for c in 0..3 {
                    let (st, v) =
                        compact::exp_encode(offsets[r as usize][c] as f64 / grid.step, exp_k);
                    out.push(st);
                    lo[c] = lo[c].min(v);
                    hi[c] = hi[c].max(v);
                }
            }
            if sparse {
                idx.extend_from_slice(&rows);
                sparse_targets += 1;
            }
            pending.push(Pending {
                sparse,
                first,
                rows: rows.len(),
                lo,
                hi,
            });
        }
        let view = |bin: &mut Bin,
                    root: &mut Root,
                    data: &[u32],
                    stride: usize,
                    target: Option<Target>,
                    filter: &'static str| {
            (!data.is_empty()).then(|| {
                bin.view_bytes(
                    root,
                    &le_bytes(data),
                    stride,
                    data.len() * 4 / stride,
                    target,
                    Codec::Attributes(filter),
                )
            })
        };
        let iview = view(&mut bin, &mut root, &idx, 4, None, "NONE");
        let vview = view(&mut bin, &mut root, &vals, 12, None, "EXPONENTIAL");
        let dview = view(
            &mut bin,
            &mut root,
            &dense,
            12,
            Some(Target::ArrayBuffer),
            "EXPONENTIAL",
        );
        for p in pending {
            let bounds = Some((p.lo.to_vec(), p.hi.to_vec()));
            let acc = if p.sparse {
                let mut a = accessor(&mut root, None, nv, Elem::F32, Type::Vec3, bounds);
                a.sparse = Some(sparse::Sparse {
                    count: USize64(p.rows as u64),
                    indices: sparse::Indices {
                        buffer_view: iview.expect("sparse indices"),
                        byte_offset: USize64(4 * p.first as u64),
                        component_type: Checked::Valid(IndexComponentType(
                            gltf_json::accessor::ComponentType::U32,
                        )),
                        extensions: None,
                        extras: Default::default(),
                    },
                    values: sparse::Values {
                        buffer_view: vview.expect("sparse values"),
                        byte_offset: USize64(12 * p.first as u64),
                        extensions: None,
                        extras: Default::default(),
                    },
                    extensions: None,
                    extras: Default::default(),
                });
                a
            } else {
                let mut a = accessor(&mut root, dview, nv, Elem::F32, Type::Vec3, bounds);
                a.byte_offset = Some(USize64(12 * p.first as u64));
                a
            };
            targets.push(MorphTarget {
                positions: Some(root.push(acc)),
                normals: None,
                tangents: None,
            });
        }
    }
    // Each target's scans (quantising, its moved vertices, its bounds) in
    // parallel; the buffer views are then added in target order.
    struct Scanned<'m> {
        q16: Vec<[i16; 3]>,
        nz: std::borrow::Cow<'m, [u32]>,
        lo: Vec<f32>,
        hi: Vec<f32>,
    }
    let scanned: Vec<Result<Scanned>> = {
        use rayon::prelude::*;
        let morphs: &[Morph] = if cmode.meshopt() { &[] } else { &avatar.morphs };
        morphs
            .par_iter()
            .map(|m| {
                let q16: Vec<[i16; 3]> = if cmode.quantized() {
                    quantized_offsets(&m.offsets, &grid).ok_or_else(|| {
                            Error::Usage(format!(
                                "--compress quantize: morph target {} moves a vertex by more than 32767 \
                                 position steps ({:.3} m): use --compress none or meshopt",
                                m.name,
                                32767.0 * grid.step
                            ))
                        })?
                } else {
                    Vec::new()
                };
                let nz = m.offsets.moved_vertices();
                let (lo, hi) = if cmode.quantized() {
                    let (mut lo, mut hi) = ([i16::MAX; 3], [i16::MIN; 3]);
                    for q in &q16 {
                        for c in 0..3 {
                            lo[c] = lo[c].min(q[c]);
                            hi[c] = hi[c].max(q[c]);
                        }
                    }
                    (lo.map(f32::from).to_vec(), hi.map(f32::from).to_vec())
                } else {
                    offset_bounds(&m.offsets)
                };
                Ok(Scanned { q16, nz, lo, hi })
            })
            .collect()
    };
    let morphs: &[Morph] = if cmode.meshopt() { &[] } else { &avatar.morphs };
    for (m, scan) in morphs.iter().zip(scanned) {
        let Scanned { q16, nz, lo, hi } = scan?;
        if cmode.quantized() {
            decoded_deltas.push(
                q16.iter()
                    .map(|q| q.map(|x| (x as f64 * grid.step) as f32))
                    .collect(),
            );
        }
        let idx_size = if nv <= 65536 { 2 } else { 4 };
        let (value_size, elem) = if cmode.quantized() {
            (6, Elem::I16)
        } else {
            (12, Elem::F32)
        };
        let acc = if nz.len() * (value_size + idx_size) < nv * value_size {
            sparse_targets += 1;
            // An all-zero target still needs one sparse entry (count ≥ 1):
            // vertex 0, which does not move.
            let vview = if cmode.quantized() {
                let nz: &[u32] = if nz.is_empty() { &[0] } else { &nz };
                let values: Vec<i16> = nz.iter().flat_map(|&i| q16[i as usize]).collect();
                bin.view_of(&mut root, &values, None)
            } else if nz.is_empty() {
                bin.view_of(&mut root, &[0f32; 3], None)
            } else {
                bin.view_of(&mut root, m.offsets.moved_values(&nz).as_flattened(), None)
            };
            let nz = if nz.is_empty() { vec![0].into() } else { nz };
            let (iview, ielem) = if idx_size == 2 {
                let i16: Vec<u16> = nz.iter().map(|&i| i as u16).collect();
                (bin.view_of(&mut root, &i16, None), Elem::U16)
            } else {
                (bin.view_of(&mut root, &nz, None), Elem::U32)
            };
            let mut a = accessor(&mut root, None, nv, elem, Type::Vec3, Some((lo, hi)));
            a.sparse = Some(sparse::Sparse {
                count: USize64(nz.len() as u64),
                indices: sparse::Indices {
                    buffer_view: iview,
                    byte_offset: USize64(0),
                    component_type: Checked::Valid(IndexComponentType(match ielem {
                        Elem::U16 => gltf_json::accessor::ComponentType::U16,
                        _ => gltf_json::accessor::ComponentType::U32,
                    })),
                    extensions: None,
                    extras: Default::default(),
                },
                values: sparse::Values {
                    buffer_view: vview,
                    byte_offset: USize64(0),
                    extensions: None,
                    extras: Default::default(),
                },
                extensions: None,
                extras: Default::default(),
            });
            a
        } else if cmode.quantized() {
            let flat: Vec<i16> = q16.iter().flat_map(|q| [q[0], q[1], q[2], 0]).collect();
            let view = bin.view_bytes(
                &mut root,
                &le_bytes(&flat),
                8,
                nv,
                Some(Target::ArrayBuffer),
                Codec::Plain,
            );
            accessor(
                &mut root,
                Some(view),
                nv,
                Elem::I16,
                Type::Vec3,
                Some((lo, hi)),
            )
        } else {
            let view = bin.view_of(
                &mut root,
                m.offsets.to_dense().as_flattened(),
                Some(Target::ArrayBuffer),
            );
            accessor(
                &mut root,
                Some(view),
                nv,
                Elem::F32,
                Type::Vec3,
                Some((lo, hi)),
            )
        };
        targets.push(MorphTarget {
            positions: Some(root.push(acc)),
            normals: None,
            tangents: None,
        });
    }

    // Joint nodes: node index of joint k is first_joint + k.
    let root_index = root.push(Node {
        name: Some("bodyport_root".into()),
        ..empty_node()
    });
    let first_joint = root.nodes.len() as u32;
    let state = avatar.pose.as_ref().unwrap_or(&avatar.rest);
    for (j, name) in avatar.skeleton.names.iter().enumerate() {
        let mut node = empty_node();
        node.name = Some(name.clone());
        set_trs(&mut node, state, j);
        root.push(node);
    }
    // Root motion: a ground-level `root` joint after the model's joints
    // takes the horizontal part of the first joint's translation.
    let k = avatar.skeleton.names.len();
    let motion_node = avatar.root_motion.map(|up| {
        let (h, v) = crate::rig::split_root_motion(state.joints[0].translation, up);
        root.nodes[first_joint as usize].translation = Some([v.x as f32, v.y as f32, v.z as f32]);
        let node = root.push(Node {
            name: Some("root".into()),
            translation: Some([h.x as f32, h.y as f32, h.z as f32]),
            ..empty_node()
        });
        root.nodes[root_index.value()].children = Some(vec![node]);
        node
    });
    for (j, p) in avatar.skeleton.parents.iter().enumerate() {
        let child = Index::new(first_joint + j as u32);
        let parent = match (p, motion_node) {
            (Some(p), _) => first_joint + *p as u32,
            (None, Some(m)) => m.value() as u32,
            (None, None) => root_index.value() as u32,
        };
        root.nodes[parent as usize]
            .children
            .get_or_insert_with(Vec::new)
            .push(child);
    }
    let conv = &mut root.nodes[root_index.value()];
    let q = avatar.axes.rotation();
    if avatar.axes.rotation_x_degrees() != 0.0 {
        conv.rotation = Some(GQuat([q.i as f32, q.j as f32, q.k as f32, q.w as f32]));
    }
    if avatar.axes.units != Units::Metres {
        let s = avatar.axes.scale() as f32;
        conv.scale = Some([s, s, s]);
    }

    // Skin.
    let ibm: Vec<f32> = avatar
        .skeleton
        .bind_joints
        .iter()
        .flat_map(|j| {
            [
                1.0,
                0.0,
                0.0,
                0.0,
                0.0,
                1.0,
                0.0,
                0.0,
                0.0,
                0.0,
                1.0,
                0.0,
                -j.x as f32,
                -j.y as f32,
                -j.z as f32,
                1.0,
            ]
        })
        .collect();
    let mut ibm = ibm;
    // Quantised positions: the dequantisation T(o)·S(s) goes into every
    // inverse bind (the node transform of a skinned mesh is ignored).
    let dequant = |m: &mut [f32]| {
        if cmode.quantized() {
            let (s, o) = (grid.step as f32, grid.offset);
            for c in 0..3 {
                m[12 + c] += o[c] as f32;
                m[5 * c] *= s;
            }
        }
    };
    for m in ibm.chunks_exact_mut(16) {
        dequant(m);
    }
    let mut skin_joints: Vec<Index<Node>> =
        (0..k).map(|j| Index::new(first_joint + j as u32)).collect();
    if let Some(m) = motion_node {
        // The root-motion joint skins nothing; its bind is the identity.
        let mut id = [
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ];
        dequant(&mut id);
        ibm.extend(id);
        skin_joints.push(m);
    }
    let ibm_view = bin.view_of(&mut root, &ibm, None);
    let ibm_acc = accessor(
        &mut root,
        Some(ibm_view),
        skin_joints.len(),
        Elem::F32,
        Type::Mat4,
        None,
    );
    let ibm_acc = root.push(ibm_acc);
    let skin_index = root.push(gltf_json::Skin {
        extensions: None,
        extras: Default::default(),
        inverse_bind_matrices: Some(ibm_acc),
        joints: skin_joints,
        name: Some("body_skin".into()),
        skeleton: Some(motion_node.unwrap_or(Index::new(first_joint))),
    });

    // Mesh and its node.
    let weights: Option<Vec<f32>> = if avatar.morphs.is_empty() {
        None
    } else {
        Some(state.morph_weights.iter().map(|&w| w as f32).collect())
    };
    let extras = map::mesh_extras(avatar, first_joint, motion_node.map(|m| m.value()), None)?;
    let mesh_index = root.push(gltf_json::Mesh {
        extensions: None,
        extras: Some(extras),
        name: Some("body".into()),
        primitives: vec![Primitive {
            attributes,
            extensions: None,
            extras: Default::default(),
            indices: Some(indices),
            material: None,
            mode: Checked::Valid(Mode::Triangles),
            targets: if targets.is_empty() {
                None
            } else {
                Some(targets)
            },
        }],
        weights: weights.clone(),
    });
    let mesh_node = root.push(Node {
        name: Some("body".into()),
        mesh: Some(mesh_index),
        skin: Some(skin_index),
        weights,
        ..empty_node()
    });
    // meshopt: the weight keys through the exponential filter, at the
    // coarsest step that keeps the measured error within its target
    let weight_k = steps.as_ref().and_then(|s| s.weight_k);
    let mut dec = compact::Decoded {
        positions: decoded_positions,
        deltas: decoded_deltas,
        delta_steps: delta_steps.clone(),
        rotations: Vec::new(),
        weights: Vec::new(),
    };
    let mut decoded_rotations = Vec::new();
    let mut decoded_weights = Vec::new();
    for clip in &avatar.clips {
        let (anim, rots, wts) = animation(
            &mut root,
            &mut bin,
            avatar,
            clip,
            first_joint,
            mesh_node,
            motion_node,
            cmode,
            weight_k,
        );
        decoded_rotations.push(rots);
        decoded_weights.push(wts);
        root.push(anim);
    }
    let scene = root.push(gltf_json::Scene {
        extensions: None,
        extras: Default::default(),
        name: Some("bodyport".into()),
        nodes: vec![root_index, mesh_node],
    });
    root.scene = Some(scene);
    while bin.data.len() % 4 != 0 {
        bin.data.push(0);
    }
    root.push(gltf_json::Buffer {
        byte_length: USize64(bin.data.len() as u64),
        name: None,
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    if cmode.meshopt() {
        // The placeholder the compressed views decode into: no data, no
        // fallback for loaders without the extension (so it is required).
        let mut others = serde_json::Map::new();
        others.insert(
            "EXT_meshopt_compression".into(),
            serde_json::json!({"fallback": true}),
        );
        root.push(gltf_json::Buffer {
            byte_length: USize64(bin.decoded_len.max(4) as u64),
            name: None,
            uri: None,
            extensions: Some(gltf_json::extensions::buffer::Buffer { others }),
            extras: Default::default(),
        });
    }
    let compression = if cmode.quantized() {
        for ext in std::iter::once("KHR_mesh_quantization")
            .chain(cmode.meshopt().then_some("EXT_meshopt_compression"))
        {
            root.extensions_used.push(ext.into());
            root.extensions_required.push(ext.into());
        }
        if cmode.meshopt() {
            dec.rotations = decoded_rotations;
            if weight_k.is_some() {
                dec.weights = decoded_weights;
            }
        }
        let (measured, states, morph_bound) = compact::measure(avatar, &dec);
        let r3 = 3f64.sqrt();
        let mut bounds = vec![
            (
                "POSITION".to_string(),
                format!(
                    "u16 grid, step {:.3} µm: ≤ {:.3} µm per vertex",
                    grid.step * 1e6,
                    r3 * grid.step / 2.0 * 1e6
                ),
            ),
            (
                "NORMAL".into(),
                "i8 normalised: ≤ 1/254 per component (≤ 0.4°)".into(),
            ),
        ];
        if mesh.uvs.is_some() {
            bounds.push((
                "TEXCOORD_0".into(),
                if uv_quantized {
                    "u16 normalised: ≤ 1/131070 per component".into()
                } else {
                    "f32 (outside [0, 1]): exact".into()
                },
            ));
        }
        let step_range = (
            delta_steps.iter().copied().fold(f64::INFINITY, f64::min),
            delta_steps.iter().copied().fold(0.0, f64::max),
        );
        if !avatar.morphs.is_empty() {
            bounds.push((
                "morph deltas".into(),
                if cmode.meshopt() {
                    format!(
                        "f32 grid units, exponential filter, step {:.4}–{:.4} µm by target \
                         (coarser where the written weights stay small; chosen on {} of the {} written \
                         states, every state checked within {:.3} mm): ≤ √3·step_t/2·|w_t| per target",
                        step_range.0 * 1e6,
                        step_range.1 * 1e6,
                        steps.as_ref().map_or(0, |s| s.chosen_on),
                        states,
                        compact::BUDGET_M * 1e3
                    )
                } else {
                    format!(
                        "i16 in the position grid, step {:.4} µm: ≤ {:.4} µm per target and unit weight",
                        grid.step * 1e6,
                        r3 * grid.step / 2.0 * 1e6
                    )
                },
            ));
        }
        if let Some(k) = weight_k {
            bounds.push((
                "morph weight keys".into(),
                format!(
                    "exponential filter, step 2^-{k}: ≤ 2^-{} per weight, ≤ |Δw_t|·max|d_t| per target",
                    k + 1
                ),
            ));
        }
        if cmode.meshopt() && !avatar.clips.is_empty() {
            bounds.push((
                "rotations".into(),
                if compact::QUAT_FILTER {
                    format!(
                        "quaternion filter, {} bits, read as i16 normalised: in the measured error",
                        compact::QUAT_BITS
                    )
                } else {
                    "f32, lossless attribute codec: exact".into()
                },
            ));
        }
        let report = CompressionReport {
            mode: cmode,
            position_step: grid.step,
            delta_steps: if avatar.morphs.is_empty() {
                (0.0, 0.0)
            } else {
                step_range
            },
            weight_step: weight_k.map(|k| 2f64.powi(-k)),
            bounds,
            vertex_bound: r3 * grid.step / 2.0 + morph_bound,
            measured_max_error: measured,
            states,
        };
        // the map records the bounds and the measured error too
        root.meshes[mesh_index.value()].extras = Some(map::mesh_extras(
            avatar,
            first_joint,
            motion_node.map(|m| m.value()),
            Some(&report),
        )?);
        Some(report)
    } else {
        None
    };
    let report = GltfReport {
        bytes: 0,
        morph_targets: avatar.morphs.len(),
        sparse_targets,
        influences: n,
        compression,
    };
    Ok((root, bin.data, report))
}

/// An animation and what a client reads back of its lossy tracks: the
/// rotations (per frame, per joint) and the morph weights (per frame).
type AnimationOut = (gltf_json::Animation, Vec<Vec<[f64; 4]>>, Vec<Vec<f64>>);

/// One animation: a LINEAR key per output frame (docs/FORMATS.md §4: Blender
/// lerps quaternions, so keys at every frame keep it exact there), for
/// every joint's rotation, the translations that change, and the morph
/// weights. With meshopt, the tracks go through the attribute codec
/// (lossless; rotations through the quaternion filter when [`compact::QUAT_FILTER`]),
/// the morph weights through the exponential filter at step 2^−`weight_k`;
/// returns the rotations (per frame, per joint) and the weights (per frame)
/// a client reads back where they are lossy (empty otherwise).
// j indexes the joints' nodes, poses and decoded rotations alike
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn animation(
    root: &mut Root,
    bin: &mut Bin,
    avatar: &Avatar,
    clip: &crate::rig::AnimClip,
    first_joint: u32,
    mesh_node: Index<Node>,
    motion_node: Option<Index<Node>>,
    cmode: Compress,
    weight_k: Option<i32>,
) -> AnimationOut {
    use gltf_json::animation::{Channel, Interpolation, Property, Sampler, Target as ATarget};
    let nf = clip.frames.len();
    let times: Vec<f32> = clip.times.iter().map(|&t| t as f32).collect();
    let (t0, t1) = (times[0], times[nf - 1]);
    let codec = if cmode.meshopt() {
        Codec::Attributes("NONE")
    } else {
        Codec::Plain
    };
    let tview = bin.view_bytes(root, &le_bytes(&times), 4, nf, None, codec);
    let tacc = accessor(
        root,
        Some(tview),
        nf,
        Elem::F32,
        Type::Scalar,
        Some((vec![t0], vec![t1])),
    );
    let input = root.push(tacc);
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    let mut add = |root: &mut Root,
                   bin: &mut Bin,
                   values: Vec<f32>,
                   ty: Type,
                   count: usize,
                   node: Index<Node>,
                   path: Property| {
        // (bytes, stride, element, normalised, codec) of the output keys
        let (bytes, stride, elem, normalized, key_codec) =
            if cmode.meshopt() && path == Property::Rotation && compact::QUAT_FILTER {
                // quaternion filter: 4 x i16 per key, decoded to i16 normalised
                let stored: Vec<i16> = values
                    .chunks_exact(4)
                    .flat_map(|q| {
                        compact::quat_encode([q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64]).0
                    })
                    .collect();
                let c = Codec::Attributes("QUATERNION");
                (le_bytes(&stored), 8, Elem::I16, true, c)
            } else if let (Some(k), Property::MorphTargetWeights) = (weight_k, path) {
                // exponential filter at a fixed exponent: 4-byte fixed-point keys
                let stored: Vec<u32> = values
                    .iter()
                    .map(|&x| compact::exp_encode(x as f64, k).0)
                    .collect();
                let c = Codec::Attributes("EXPONENTIAL");
                (le_bytes(&stored), 4, Elem::F32, false, c)
            } else {
                let stride = 4 * values.len() / count.max(1);
                (le_bytes(&values), stride, Elem::F32, false, codec)
            };
        let view = bin.view_bytes(root, &bytes, stride, count, None, key_codec);
        let mut acc = accessor(root, Some(view), count, elem, ty, None);
        acc.normalized = normalized;
        let output = root.push(acc);
        channels.push(Channel {
            sampler: Index::new(samplers.len() as u32),
            target: ATarget {
                extensions: None,
                extras: Default::default(),
                node,
                path: Checked::Valid(path),
            },
            extensions: None,
            extras: Default::default(),
        });
        samplers.push(Sampler {
            extensions: None,
            extras: Default::default(),
            input,
            interpolation: Checked::Valid(Interpolation::Linear),
            output,
        });
    };
    let k = avatar.skeleton.names.len();
    let mut decoded = if cmode.meshopt() && compact::QUAT_FILTER {
        vec![vec![[0.0f64; 4]; k]; nf]
    } else {
        Vec::new()
    };
    for j in 0..k {
        let node = Index::new(first_joint + j as u32);
        // Keep consecutive keys in one hemisphere so interpolation takes the short arc.
        let mut prev = [0.0f64, 0.0, 0.0, 1.0];
        let mut rot = Vec::with_capacity(nf * 4);
        for f in &clip.frames {
            let q = f.joints[j].rotation;
            let mut c = [q.i, q.j, q.k, q.w];
            if c.iter().zip(&prev).map(|(a, b)| a * b).sum::<f64>() < 0.0 {
                c = c.map(|x| -x);
            }
            prev = c;
            rot.extend(c.iter().map(|&x| x as f32));
        }
        if cmode.meshopt() && compact::QUAT_FILTER {
            for (f, q) in rot.chunks_exact(4).enumerate() {
                decoded[f][j] =
                    compact::quat_encode([q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64]).1;
            }
        }
        add(root, bin, rot, Type::Vec4, nf, node, Property::Rotation);
        let tr: Vec<f32> = clip
            .frames
            .iter()
            .flat_map(|f| {
                let t = f.joints[j].translation;
                [t.x as f32, t.y as f32, t.z as f32]
            })
            .collect();
        if let (0, Some(m), Some(up)) = (j, motion_node, avatar.root_motion) {
            let (mut hs, mut vs) = (Vec::with_capacity(3 * nf), Vec::with_capacity(3 * nf));
            for f in &clip.frames {
                let (h, v) = crate::rig::split_root_motion(f.joints[0].translation, up);
                hs.extend([h.x as f32, h.y as f32, h.z as f32]);
                vs.extend([v.x as f32, v.y as f32, v.z as f32]);
            }
            add(root, bin, hs, Type::Vec3, nf, m, Property::Translation);
            add(root, bin, vs, Type::Vec3, nf, node, Property::Translation);
            continue;
        }
        let moves = tr.chunks_exact(3).any(|c| c != &tr[..3]);
        let rest = avatar.rest.joints[j].translation;
        let differs_from_rest = tr[..3] != [rest.x as f32, rest.y as f32, rest.z as f32];
        if j == 0 || moves || differs_from_rest {
            add(root, bin, tr, Type::Vec3, nf, node, Property::Translation);
        }
    }
    let mut decoded_weights = Vec::new();
    if !avatar.morphs.is_empty() {
        let w: Vec<f32> = clip
            .frames
            .iter()
            .flat_map(|f| f.morph_weights.iter().map(|&x| x as f32))
            .collect();
        if let Some(k) = weight_k {
            let t = avatar.morphs.len();
            decoded_weights = w
                .chunks_exact(t)
                .map(|f| {
                    f.iter()
                        .map(|&x| compact::exp_encode(x as f64, k).1 as f64)
                        .collect()
                })
                .collect();
        }
        let count = w.len();
        add(
            root,
            bin,
            w,
            Type::Scalar,
            count,
            mesh_node,
            Property::MorphTargetWeights,
        );
    }
    (
        gltf_json::Animation {
            extensions: None,
            extras: Default::default(),
            channels,
            name: Some(clip.name.clone()),
            samplers,
        },
        decoded,
        decoded_weights,
    )
}

fn empty_node() -> Node {
    Node {
        camera: None,
        children: None,
        extensions: None,
        extras: Default::default(),
        matrix: None,
        mesh: None,
        name: None,
        rotation: None,
        scale: None,
        translation: None,
        skin: None,
        weights: None,
    }
}

fn set_trs(node: &mut Node, state: &FrameState, j: usize) {
    let p = &state.joints[j];
    let t = p.translation;
    node.translation = Some([t.x as f32, t.y as f32, t.z as f32]);
    let q = p.rotation;
    if q.angle() != 0.0 {
        node.rotation = Some(GQuat([q.i as f32, q.j as f32, q.k as f32, q.w as f32]));
    }
}

/// Serialise to `.glb` or `.gltf` bytes.
pub fn to_bytes(avatar: &Avatar, container: Container) -> Result<(Vec<u8>, GltfReport)> {
    to_bytes_with(avatar, container, GltfOptions::default())
}

/// Serialise to `.glb` or `.gltf` bytes with writer options.
pub fn to_bytes_with(
    avatar: &Avatar,
    container: Container,
    opts: GltfOptions,
) -> Result<(Vec<u8>, GltfReport)> {
    let (mut root, bin, mut report) = build_with(avatar, opts)?;
    let ser =
        |e: gltf_json::Error| Error::Usage(format!("internal: glTF JSON did not serialise: {e}"));
    let bytes = match container {
        Container::Glb => {
            let json = root.to_vec().map_err(ser)?;
            let glb = gltf::binary::Glb {
                header: gltf::binary::Header {
                    magic: *b"glTF",
                    version: 2,
                    length: 0, // computed by to_vec
                },
                json: Cow::Owned(json),
                bin: Some(Cow::Owned(bin)),
            };
            glb.to_vec()
                .map_err(|e| Error::Usage(format!("internal: GLB did not serialise: {e}")))?
        }
        Container::Gltf => {
            use base64::Engine as _;
            let uri = format!(
                "data:application/octet-stream;base64,{}",
                base64::engine::general_purpose::STANDARD.encode(&bin)
            );
            root.buffers[0].uri = Some(uri);
            root.to_vec_pretty().map_err(ser)?
        }
    };
    report.bytes = bytes.len();
    Ok((bytes, report))
}

/// Write `avatar` to `.glb` or `.gltf`, atomically.
pub fn write(avatar: &Avatar, out: &crate::export::Output) -> Result<GltfReport> {
    write_with(avatar, out, GltfOptions::default())
}

/// Write `avatar` to `.glb` or `.gltf` with writer options, atomically.
pub fn write_with(
    avatar: &Avatar,
    out: &crate::export::Output,
    opts: GltfOptions,
) -> Result<GltfReport> {
    use crate::export::Format;
    let path = &out.path;
    let container = match out.format {
        Format::Glb => Container::Glb,
        Format::Gltf => Container::Gltf,
        _ => return Err(Error::output(path, "a glTF output is .glb or .gltf")),
    };
    let (bytes, report) = to_bytes_with(avatar, container, opts)?;
    crate::io::write_bytes_atomic(path, &bytes)?;
    Ok(report)
}

/// The accessor bounds of a morph target's offsets: over every vertex,
/// the vertices a sparse target does not list being (0, 0, 0).
fn offset_bounds(offsets: &crate::rig::Offsets) -> (Vec<f32>, Vec<f32>) {
    let (mut lo, mut hi) = bounds3(offsets.values());
    if offsets.values().len() < offsets.len() {
        for c in 0..3 {
            lo[c] = lo[c].min(0.0);
            hi[c] = hi[c].max(0.0);
        }
    }
    (lo, hi)
}

/// A morph target quantised to the position grid, one value per vertex
/// (the vertices a sparse target does not list are zero, which always
/// fits); `None` when an offset is beyond the grid's range.
fn quantized_offsets(offsets: &crate::rig::Offsets, grid: &compact::Grid) -> Option<Vec<[i16; 3]>> {
    match offsets.vertices() {
        None => offsets
            .values()
            .iter()
            .map(|&d| compact::quantize_delta_i16(d, grid))
            .collect(),
        Some(listed) => {
            let mut q = vec![[0i16; 3]; offsets.len()];
            for (&i, &d) in listed.iter().zip(offsets.values()) {
                q[i as usize] = compact::quantize_delta_i16(d, grid)?;
            }
            Some(q)
        }
    }
}

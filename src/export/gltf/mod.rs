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
mod map;

use std::borrow::Cow;

use gltf_json::accessor::{sparse, IndexComponentType, Type};
use gltf_json::buffer::Target;
use gltf_json::mesh::{Mode, MorphTarget, Primitive, Semantic};
use gltf_json::scene::UnitQuaternion as GQuat;
use gltf_json::validation::{Checked, USize64};
use gltf_json::{Index, Node, Root};

use crate::error::{Error, Result};
use crate::rig::{Avatar, FrameState, Units};
use buffer::{accessor, bounds3, flat3, Bin, Elem};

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
}

/// Build the document and its binary buffer.
pub fn build(avatar: &Avatar) -> Result<(Root, Vec<u8>, GltfReport)> {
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
    if let Some(uv) = &mesh.uvs {
        let flat: Vec<f32> = uv.iter().flatten().copied().collect();
        let view = bin.view_of(&mut root, &flat, Some(Target::ArrayBuffer));
        let acc = accessor(&mut root, Some(view), nv, Elem::F32, Type::Vec2, None);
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
                bin.view_of(&mut root, &j8, Some(Target::ArrayBuffer)),
                Elem::U8,
            )
        } else {
            (
                bin.view_of(&mut root, &joints16, Some(Target::ArrayBuffer)),
                Elem::U16,
            )
        };
        let jacc = accessor(&mut root, Some(jview), nv, elem, Type::Vec4, None);
        attributes.insert(
            Checked::Valid(Semantic::Joints(set as u32)),
            root.push(jacc),
        );
        let wview = bin.view_of(&mut root, &weights, Some(Target::ArrayBuffer));
        let wacc = accessor(&mut root, Some(wview), nv, Elem::F32, Type::Vec4, None);
        attributes.insert(
            Checked::Valid(Semantic::Weights(set as u32)),
            root.push(wacc),
        );
    }

    // Indices: u16 when every index fits below the primitive-restart value.
    let indices = if nv < 65535 {
        let i16: Vec<u16> = mesh.indices.iter().map(|&i| i as u16).collect();
        let view = bin.view_of(&mut root, &i16, Some(Target::ElementArrayBuffer));
        accessor(
            &mut root,
            Some(view),
            i16.len(),
            Elem::U16,
            Type::Scalar,
            None,
        )
    } else {
        let view = bin.view_of(&mut root, &mesh.indices, Some(Target::ElementArrayBuffer));
        accessor(
            &mut root,
            Some(view),
            mesh.indices.len(),
            Elem::U32,
            Type::Scalar,
            None,
        )
    };
    let indices = root.push(indices);

    // Morph targets: sparse where that is smaller.
    let mut targets = Vec::with_capacity(avatar.morphs.len());
    let mut sparse_targets = 0;
    for m in &avatar.morphs {
        let nz: Vec<u32> = m
            .offsets
            .iter()
            .enumerate()
            .filter(|(_, o)| o.iter().any(|&x| x != 0.0))
            .map(|(i, _)| i as u32)
            .collect();
        let idx_size = if nv <= 65536 { 2 } else { 4 };
        let (lo, hi) = bounds3(&m.offsets);
        let acc = if nz.len() * (12 + idx_size) < nv * 12 {
            sparse_targets += 1;
            // An all-zero target still needs one sparse entry (count ≥ 1).
            let nz = if nz.is_empty() { vec![0] } else { nz };
            let values: Vec<f32> = nz.iter().flat_map(|&i| m.offsets[i as usize]).collect();
            let (iview, ielem) = if idx_size == 2 {
                let i16: Vec<u16> = nz.iter().map(|&i| i as u16).collect();
                (bin.view_of(&mut root, &i16, None), Elem::U16)
            } else {
                (bin.view_of(&mut root, &nz, None), Elem::U32)
            };
            let vview = bin.view_of(&mut root, &values, None);
            let mut a = accessor(&mut root, None, nv, Elem::F32, Type::Vec3, Some((lo, hi)));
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
        } else {
            let view = bin.view_of(&mut root, &flat3(&m.offsets), Some(Target::ArrayBuffer));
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
    let mut skin_joints: Vec<Index<Node>> =
        (0..k).map(|j| Index::new(first_joint + j as u32)).collect();
    if let Some(m) = motion_node {
        // The root-motion joint skins nothing; its bind is the identity.
        ibm.extend([
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ]);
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
    let extras = map::mesh_extras(avatar, first_joint, motion_node.map(|m| m.value()))?;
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
    for clip in &avatar.clips {
        let anim = animation(
            &mut root,
            &mut bin,
            avatar,
            clip,
            first_joint,
            mesh_node,
            motion_node,
        );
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
    let report = GltfReport {
        bytes: 0,
        morph_targets: avatar.morphs.len(),
        sparse_targets,
        influences: n,
    };
    Ok((root, bin.data, report))
}

/// One animation: a LINEAR key per output frame (docs/FORMATS.md §4: Blender
/// lerps quaternions, so keys at every frame keep it exact there), for
/// every joint's rotation, the translations that change, and the morph
/// weights.
fn animation(
    root: &mut Root,
    bin: &mut Bin,
    avatar: &Avatar,
    clip: &crate::rig::AnimClip,
    first_joint: u32,
    mesh_node: Index<Node>,
    motion_node: Option<Index<Node>>,
) -> gltf_json::Animation {
    use gltf_json::animation::{Channel, Interpolation, Property, Sampler, Target as ATarget};
    let nf = clip.frames.len();
    let times: Vec<f32> = clip.times.iter().map(|&t| t as f32).collect();
    let (t0, t1) = (times[0], times[nf - 1]);
    let tview = bin.view_of(root, &times, None);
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
        let view = bin.view_of(root, &values, None);
        let acc = accessor(root, Some(view), count, Elem::F32, ty, None);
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
    if !avatar.morphs.is_empty() {
        let w: Vec<f32> = clip
            .frames
            .iter()
            .flat_map(|f| f.morph_weights.iter().map(|&x| x as f32))
            .collect();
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
    gltf_json::Animation {
        extensions: None,
        extras: Default::default(),
        channels,
        name: Some(clip.name.clone()),
        samplers,
    }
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
    let (mut root, bin, mut report) = build(avatar)?;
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
    use crate::export::Format;
    let path = &out.path;
    let container = match out.format {
        Format::Glb => Container::Glb,
        Format::Gltf => Container::Gltf,
        _ => return Err(Error::output(path, "a glTF output is .glb or .gltf")),
    };
    let (bytes, report) = to_bytes(avatar, container)?;
    crate::io::write_bytes_atomic(path, &bytes)?;
    Ok(report)
}

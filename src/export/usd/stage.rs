//! The UsdSkel stage as `.usda` text, built from the [`Avatar`] only.

use nalgebra::{UnitQuaternion, Vector3};

use super::names::{joint_paths, quote, unique_identifiers};
use super::text::Text;
use super::UsdReport;
use crate::error::{Error, Result};
use crate::rig::{Avatar, FrameState, MorphKind, Units, Up};

/// Name of the `SkelRoot` (and the stage's default prim).
pub const ROOT: &str = "Body";
/// Prim names below the root.
pub const SKELETON: &str = "Skeleton";
/// The skinned mesh.
pub const MESH: &str = "Mesh";
/// Scope holding the `SkelAnimation` prims.
pub const ANIMATIONS: &str = "Animations";

/// Store a blend shape sparsely when it touches fewer than this share of the points.
const SPARSE_SHARE: f64 = 0.75;

/// The stage text and what it holds.
pub fn usda(avatar: &Avatar) -> Result<(String, UsdReport)> {
    check_finite(avatar)?;
    let joints = joint_paths(&avatar.skeleton)?;
    let shape_names = unique_identifiers(avatar.morphs.iter().map(|m| m.name.as_str()));
    let clip_names = unique_identifiers(avatar.clips.iter().map(|c| c.name.as_str()));
    let mut t = Text::new();
    let mut report = UsdReport::default();

    // Stage metadata. The first clip sets the time code rate and range.
    t.line("#usda 1.0");
    t.open("(");
    t.open("customLayerData = {");
    t.line(&format!(
        "string generator = {}",
        quote(&format!("bodyport {}", env!("CARGO_PKG_VERSION")))
    ));
    t.close("}");
    t.line(&format!("defaultPrim = \"{ROOT}\""));
    if let Some(c) = avatar.clips.first() {
        let last = (c.frames.len().saturating_sub(1)) as f64;
        t.line(&format!("endTimeCode = {last}"));
        t.line(&format!("framesPerSecond = {}", c.fps));
    } else if avatar.pose.is_some() {
        // A pose is one time sample at 0.
        t.line("endTimeCode = 0");
    }
    t.line(&format!("metersPerUnit = {}", 1.0 / avatar.axes.scale()));
    if avatar.pose.is_some() || !avatar.clips.is_empty() {
        t.line("startTimeCode = 0");
    }
    if let Some(c) = avatar.clips.first() {
        t.line(&format!("timeCodesPerSecond = {}", c.fps));
    }
    t.line(&format!(
        "upAxis = \"{}\"",
        match avatar.axes.up {
            Up::Y => "Y",
            Up::Z => "Z",
        }
    ));
    t.close(")");
    t.line("");

    // SkelRoot: the one axis/unit conversion, above everything.
    t.open(&format!("def SkelRoot \"{ROOT}\" ("));
    custom_data(&mut t, avatar);
    t.close(")");
    t.open("{");
    let angle = avatar.axes.rotation_x_degrees();
    let (has_rot, has_scale) = (angle != 0.0, avatar.axes.units != Units::Metres);
    let mut order = Vec::new();
    if has_rot {
        // Takes the content's up axis to the file's (Axes::rotation): +90°
        // maps the model's +Y to +Z, −90° a Z-up clip's +Z to +Y.
        t.line(&format!("double xformOp:rotateX = {angle}"));
        order.push("\"xformOp:rotateX\"");
    }
    if has_scale {
        let s = avatar.axes.scale();
        t.line(&format!("double3 xformOp:scale = ({s}, {s}, {s})"));
        order.push("\"xformOp:scale\"");
    }
    if !order.is_empty() {
        t.line(&format!(
            "uniform token[] xformOpOrder = [{}]",
            order.join(", ")
        ));
    }
    t.line("");

    skeleton(&mut t, avatar, &joints, &clip_names);
    t.line("");
    mesh(&mut t, avatar, &shape_names, &mut report);

    let animated = avatar.pose.is_some() || !avatar.clips.is_empty();
    if animated {
        t.line("");
        t.line(&format!("def Scope \"{ANIMATIONS}\""));
        t.open("{");
        if let Some(pose) = &avatar.pose {
            let frames = Frames {
                states: std::slice::from_ref(pose),
                step: 1.0,
            };
            skel_animation(&mut t, avatar, "pose", &joints, &shape_names, frames);
        }
        let rate = avatar.clips.first().map_or(1.0, |c| c.fps);
        for (clip, name) in avatar.clips.iter().zip(&clip_names) {
            skel_animation(
                &mut t,
                avatar,
                name,
                &joints,
                &shape_names,
                Frames {
                    states: &clip.frames,
                    // Clips are uniformly sampled: frame i at i / fps seconds.
                    step: rate / clip.fps,
                },
            );
            report.time_samples += clip.frames.len();
        }
        t.close("}");
    }
    t.close("}");
    report.blend_shapes = avatar.morphs.len();
    report.animations = avatar.clips.len();
    report.joints = joints.len();
    report.points = avatar.mesh.n_model_verts();
    Ok((t.s, report))
}

/// Rest-pose joint transforms go in as written; non-finite values would
/// make an unreadable file, so they are refused up front.
fn check_finite(avatar: &Avatar) -> Result<()> {
    let bad = |what: &str| {
        Err(Error::Usage(format!(
            "internal: the avatar's {what} holds a non-finite number; nothing was written"
        )))
    };
    if !avatar
        .mesh
        .positions
        .iter()
        .flatten()
        .all(|x| x.is_finite())
    {
        return bad("mesh positions");
    }
    if !avatar
        .morphs
        .iter()
        .all(|m| m.offsets.values().iter().flatten().all(|x| x.is_finite()))
    {
        return bad("blend shapes");
    }
    let state_ok = |s: &FrameState| {
        s.morph_weights.iter().all(|w| w.is_finite())
            && s.joints.iter().all(|j| {
                j.translation.iter().all(|x| x.is_finite())
                    && j.rotation.coords.iter().all(|x| x.is_finite())
            })
    };
    let all_states = std::iter::once(&avatar.rest)
        .chain(avatar.pose.iter())
        .chain(avatar.clips.iter().flat_map(|c| c.frames.iter()));
    for s in all_states {
        if !state_ok(s) {
            return bad("joint transforms or blend-shape weights");
        }
    }
    Ok(())
}

/// Provenance and the meaning of each blend shape, for tools that drive them.
fn custom_data(t: &mut Text, avatar: &Avatar) {
    t.open("customData = {");
    t.open("dictionary bodyport = {");
    t.start("double[] betas = ");
    t.f64_array(avatar.betas.iter().copied());
    t.end("");
    t.line(&format!(
        "string correctiveFeature = {}",
        quote("R - I of the joint's local rotation, row-major")
    ));
    t.start("double[] expression = ");
    t.f64_array(avatar.expression.iter().copied());
    t.end("");
    t.line(&format!("string family = {}", quote(avatar.family.name())));
    // One entry per blend shape, in skel:blendShapes order.
    let kinds: Vec<String> = avatar
        .morphs
        .iter()
        .map(|m| match m.kind {
            MorphKind::Shape { component } => format!("shape {component}"),
            MorphKind::Expression { component } => format!("expression {component}"),
            MorphKind::Corrective { joint, row, col } => format!("corrective {joint} {row} {col}"),
            MorphKind::Dmpl { component } => format!("dmpl {component}"),
            MorphKind::Basis { component } => format!("basis {component}"),
        })
        .map(|s| quote(&s))
        .collect();
    t.line(&format!(
        "string[] blendShapeKinds = [{}]",
        kinds.join(", ")
    ));
    // --- basis (issue 11): weight of "basis i" = row i of A (F columns,
    // the pose features in model joint order) times the features.
    if let Some(b) = &avatar.corrective_basis {
        t.line(&format!("int correctiveBasisColumns = {}", b.n_features));
        t.start("float[] correctiveBasisMatrix = ");
        t.f32_array(b.matrix.iter().map(|&x| x as f32));
        t.end("");
        t.line(&format!(
            "double correctiveBasisMaxErrorMetres = {}",
            b.error.max_m
        ));
        t.line(&format!(
            "double correctiveBasisRmsErrorMetres = {}",
            b.error.rms_m
        ));
        t.line(&format!(
            "string correctiveBasisPoseSet = {}",
            quote(&b.pose_set)
        ));
        if let Some(w) = b.weighting {
            t.line(&format!(
                "string correctiveBasisWeighting = {}",
                quote(w.name())
            ));
        }
    }
    t.line(&format!(
        "int version = {}",
        if avatar.corrective_basis.is_some() {
            2
        } else {
            1
        }
    ));
    t.close("}");
    t.close("}");
}

fn token_array(names: &[String]) -> String {
    let q: Vec<String> = names.iter().map(|n| quote(n)).collect();
    format!("[{}]", q.join(", "))
}

fn skeleton(t: &mut Text, avatar: &Avatar, joints: &[String], clip_names: &[String]) {
    let sk = &avatar.skeleton;
    let source = |name: &str| format!("rel skel:animationSource = </{ROOT}/{ANIMATIONS}/{name}>");
    t.open(&format!("def Skeleton \"{SKELETON}\" ("));
    t.line("prepend apiSchemas = [\"SkelBindingAPI\"]");
    if clip_names.len() > 1 {
        t.line(&format!(
            "variants = {{ string clip = {} }}",
            quote(&clip_names[0])
        ));
        t.line("prepend variantSets = \"clip\"");
    }
    t.close(")");
    t.open("{");
    t.line(&format!("uniform token[] joints = {}", token_array(joints)));
    t.line(&format!(
        "uniform token[] jointNames = {}",
        token_array(&sk.names)
    ));
    // World (skeleton-space) bind transforms: the inverse of glTF's Translate(−J_k).
    t.start("uniform matrix4d[] bindTransforms = ");
    t.matrix_array(
        sk.bind_joints
            .iter()
            .map(|j| (UnitQuaternion::identity(), *j)),
    );
    t.end("");
    t.start("uniform matrix4d[] restTransforms = ");
    t.matrix_array(
        avatar
            .rest
            .joints
            .iter()
            .map(|p| (p.rotation, p.translation)),
    );
    t.end("");
    if avatar.pose.is_some() {
        t.line(&source("pose"));
    } else if clip_names.len() == 1 {
        t.line(&source(&clip_names[0]));
    } else if clip_names.len() > 1 {
        // One variant per clip, so a DCC can switch clips; the first is selected.
        t.line("");
        t.open("variantSet \"clip\" = {");
        for name in clip_names {
            t.open(&format!("{} {{", quote(name)));
            t.line(&source(name));
            t.close("}");
        }
        t.close("}");
    }
    t.close("}");
}

fn mesh(t: &mut Text, avatar: &Avatar, shape_names: &[String], report: &mut UsdReport) {
    let m = &avatar.mesh;
    // Model vertices only: seam duplicates become face-varying UVs instead.
    let nv = m.n_model_verts();
    let skin = &avatar.skin;
    let n = skin.influences;
    let shape_paths: Vec<String> = shape_names
        .iter()
        .map(|s| format!("</{ROOT}/{MESH}/{s}>"))
        .collect();
    t.open(&format!("def Mesh \"{MESH}\" ("));
    t.line("prepend apiSchemas = [\"SkelBindingAPI\"]");
    t.close(")");
    t.open("{");
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in &m.positions[..nv] {
        for c in 0..3 {
            lo[c] = lo[c].min(p[c]);
            hi[c] = hi[c].max(p[c]);
        }
    }
    if nv > 0 {
        t.start("float3[] extent = ");
        t.vec3_array([&lo, &hi]);
        t.end("");
    }
    t.start("int[] faceVertexCounts = ");
    t.int_array(std::iter::repeat_n(3, m.indices.len() / 3));
    t.end("");
    t.start("int[] faceVertexIndices = ");
    t.int_array(m.indices.iter().map(|&i| m.source[i as usize] as u64));
    t.end("");
    t.start("normal3f[] normals = ");
    t.vec3_array(&m.normals[..nv]);
    t.end(" (");
    t.line("    interpolation = \"vertex\"");
    t.line(")");
    t.start("point3f[] points = ");
    t.vec3_array(&m.positions[..nv]);
    t.end("");
    if let Some(uv) = &m.uvs {
        // The IR holds glTF UVs (v down); USD's st has v up.
        t.start("texCoord2f[] primvars:st = ");
        t.s.push('[');
        for (i, p) in uv.iter().enumerate() {
            if i > 0 {
                t.s.push_str(", ");
            }
            t.tuple_f32(&[p[0], 1.0 - p[1]]);
        }
        t.s.push(']');
        t.end(" (");
        t.line("    interpolation = \"faceVarying\"");
        t.line(")");
        t.start("int[] primvars:st:indices = ");
        t.int_array(m.indices.iter().map(|&i| i as u64));
        t.end("");
    }
    t.line("uniform token subdivisionScheme = \"none\"");
    t.line("matrix4d primvars:skel:geomBindTransform = ( (1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1) )");
    t.start("int[] primvars:skel:jointIndices = ");
    t.int_array(skin.joints[..nv * n].iter().map(|&j| j as u64));
    t.end(" (");
    t.line(&format!("    elementSize = {n}"));
    t.line("    interpolation = \"vertex\"");
    t.line(")");
    t.start("float[] primvars:skel:jointWeights = ");
    t.f32_array(skin.weights[..nv * n].iter().copied());
    t.end(" (");
    t.line(&format!("    elementSize = {n}"));
    t.line("    interpolation = \"vertex\"");
    t.line(")");
    if !avatar.morphs.is_empty() {
        t.line(&format!(
            "uniform token[] skel:blendShapes = {}",
            token_array(shape_names)
        ));
        t.line(&format!(
            "rel skel:blendShapeTargets = [{}]",
            shape_paths.join(", ")
        ));
    }
    t.line(&format!("rel skel:skeleton = </{ROOT}/{SKELETON}>"));
    for (morph, name) in avatar.morphs.iter().zip(shape_names) {
        t.line("");
        t.line(&format!("def BlendShape \"{name}\""));
        t.open("{");
        // The model's vertices only (the first nv of the avatar's).
        let moved = morph.offsets.moved_vertices();
        let n_moved = moved.partition_point(|&i| (i as usize) < nv);
        if (n_moved as f64) < SPARSE_SHARE * nv as f64 {
            report.sparse_blend_shapes += 1;
            // An all-zero target keeps one entry: empty arrays read as "dense".
            if n_moved == 0 {
                t.start("uniform vector3f[] offsets = ");
                t.vec3_array(std::iter::once(&[0.0f32; 3]));
                t.end("");
                t.start("uniform int[] pointIndices = ");
                t.int_array(std::iter::once(0));
                t.end("");
            } else {
                t.start("uniform vector3f[] offsets = ");
                t.vec3_array(morph.offsets.moved_values(&moved[..n_moved]).iter());
                t.end("");
                t.start("uniform int[] pointIndices = ");
                t.int_array(moved[..n_moved].iter().map(|&i| i as u64));
                t.end("");
            }
        } else {
            t.start("uniform vector3f[] offsets = ");
            t.vec3_array(morph.offsets.to_dense()[..nv].iter());
            t.end("");
        }
        t.close("}");
    }
    t.close("}");
}

/// The states one `SkelAnimation` holds, and the time code of each.
struct Frames<'a> {
    states: &'a [FrameState],
    /// Stage time codes per frame of this clip (1 for a clip at the stage rate).
    step: f64,
}

impl Frames<'_> {
    fn code(&self, i: usize) -> f64 {
        // Exact integers when the clip runs at the stage rate (step 1).
        i as f64 * self.step
    }
}

fn skel_animation(
    t: &mut Text,
    avatar: &Avatar,
    name: &str,
    joints: &[String],
    shape_names: &[String],
    frames: Frames,
) {
    let k = joints.len();
    t.line(&format!("def SkelAnimation \"{name}\""));
    t.open("{");
    t.line(&format!("uniform token[] joints = {}", token_array(joints)));
    t.start("half3[] scales = [");
    for j in 0..k {
        if j > 0 {
            t.s.push_str(", ");
        }
        t.s.push_str("(1, 1, 1)");
    }
    t.end("]");
    if !avatar.morphs.is_empty() {
        t.line(&format!(
            "uniform token[] blendShapes = {}",
            token_array(shape_names)
        ));
    }
    // Time samples even for a single pose: Blender's importer ignores untimed values.
    t.open("float3[] translations.timeSamples = {");
    for (i, s) in frames.states.iter().enumerate() {
        t.start(&format!("{}: [", frames.code(i)));
        for (j, p) in s.joints.iter().enumerate() {
            if j > 0 {
                t.s.push_str(", ");
            }
            let v: Vector3<f64> = p.translation;
            t.tuple_f32(&[v.x as f32, v.y as f32, v.z as f32]);
        }
        t.end("],");
    }
    t.close("}");
    t.open("quatf[] rotations.timeSamples = {");
    // Keep each joint's keys in one hemisphere, so interpolation takes the short arc.
    let mut prev = vec![[0.0f64, 0.0, 0.0, 1.0]; k];
    for (i, s) in frames.states.iter().enumerate() {
        t.start(&format!("{}: [", frames.code(i)));
        for (j, p) in s.joints.iter().enumerate() {
            if j > 0 {
                t.s.push_str(", ");
            }
            let q = p.rotation;
            let mut c = [q.i, q.j, q.k, q.w];
            if c.iter().zip(&prev[j]).map(|(a, b)| a * b).sum::<f64>() < 0.0 {
                c = c.map(|x| -x);
            }
            prev[j] = c;
            t.quatf(c);
        }
        t.end("],");
    }
    t.close("}");
    if !avatar.morphs.is_empty() {
        t.open("float[] blendShapeWeights.timeSamples = {");
        for (i, s) in frames.states.iter().enumerate() {
            t.start(&format!("{}: ", frames.code(i)));
            t.f32_array(s.morph_weights.iter().map(|&w| w as f32));
            t.end(",");
        }
        t.close("}");
    }
    t.close("}");
}

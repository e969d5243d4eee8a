//! Meshes for the corrective figures of samples/README.md: a twisted
//! forearm and a bent knee of the sample, each as LBS, the DQS target and
//! LBS + learned correctives (OBJ, model axes, metres):
//! `cargo run --release --example correctives_figure -- samples/makehuman.npz OUT_DIR`,
//! then `python samples/tools/render_correctives.py OUT_DIR docs` (bpy).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use bodyport::eval::{dqs, kernels, rest_joints, rodrigues};
use bodyport::model::BodyModel;

/// A joint name and its axis-angle rotation.
type JointRotation = (&'static str, [f64; 3]);

fn write_obj(path: &Path, model: &BodyModel, verts: &[f64]) -> anyhow::Result<()> {
    let mut s = String::new();
    for p in verts.chunks_exact(3) {
        writeln!(s, "v {:.6} {:.6} {:.6}", p[0], p[1], p[2])?;
    }
    for f in &model.faces {
        writeln!(s, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1)?;
    }
    std::fs::write(path, s)?;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [model, out] = args.as_slice() else {
        anyhow::bail!("usage: correctives_figure <model.npz with correctives> <out dir>");
    };
    let model = bodyport::model::load(&PathBuf::from(model))?;
    anyhow::ensure!(model.n_pose_features() > 0, "the model has no correctives");
    let out = PathBuf::from(out);
    std::fs::create_dir_all(&out)?;
    let k = model.n_joints();
    let find = |name: &str| {
        model
            .joint_names
            .iter()
            .position(|n| n == name)
            .ok_or_else(|| anyhow::anyhow!("no joint '{name}'"))
    };
    let j = rest_joints(&model, &vec![0.0; model.n_shape_total()]);
    let forearm = (j[find("hand_l")?] - j[find("lowerarm_l")?]).normalize() * 1.3;
    let poses: [(&str, Vec<JointRotation>); 2] = [
        (
            "forearm",
            vec![("hand_l", [forearm.x, forearm.y, forearm.z])],
        ),
        (
            "knee",
            vec![("thigh_l", [-1.2, 0.0, 0.0]), ("calf_l", [2.0, 0.0, 0.0])],
        ),
    ];
    for (name, joints) in poses {
        let mut rots = vec![nalgebra::Matrix3::identity(); k];
        for (jn, r) in joints {
            rots[find(jn)?] = rodrigues(r);
        }
        let (_, skin) = kernels::kinematic_chain(&model.parents, &rots, &j);
        let n3 = 3 * model.n_verts();
        let mut lbs = vec![0.0; n3];
        let mut tgt = vec![0.0; n3];
        kernels::skin_lbs(
            &model.weights,
            &skin,
            &model.v_template,
            &[],
            [0.0; 3],
            &mut lbs,
        );
        dqs::skin_dqs(&model.weights, &skin, &model.v_template, [0.0; 3], &mut tgt);
        let batch = bodyport::eval::Batch {
            n_frames: 1,
            rotations: rots.clone(),
            trans: vec![[0.0; 3]],
            coeffs: bodyport::eval::Coeffs::Constant(vec![0.0; model.n_shape_total()]),
        };
        let cor = bodyport::eval::evaluate(&model, &batch).vertices;
        let err = |a: &[f64]| {
            a.chunks_exact(3)
                .zip(tgt.chunks_exact(3))
                .map(|(p, q)| {
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(0.0f64, f64::max)
        };
        println!(
            "{name}: LBS max {:.1} mm from the target, LBS + correctives {:.1} mm",
            err(&lbs) * 1e3,
            err(&cor) * 1e3
        );
        write_obj(&out.join(format!("{name}_lbs.obj")), &model, &lbs)?;
        write_obj(&out.join(format!("{name}_target.obj")), &model, &tgt)?;
        write_obj(&out.join(format!("{name}_corrected.obj")), &model, &cor)?;
    }
    Ok(())
}

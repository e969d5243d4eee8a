//! The single path from the command line to the library: the output kind
//! parsed once, each setting checked once, messages that say what to do.

mod common;

use std::path::Path;
use std::process::{Command, Output};

use common::bin;

const WALK: &str = "samples/makehuman_walk.npz";

fn run_in(dir: &Path, args: &[&str]) -> Output {
    Command::new(bin())
        .args(args)
        .current_dir(dir)
        .output()
        .expect("run bodyport")
}

fn walk() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(WALK)
        .to_string_lossy()
        .into_owned()
}

/// Fails, says each of `needles`, and leaves `dir` empty.
fn refused(dir: &Path, args: &[&str], needles: &[&str]) -> String {
    let o = run_in(dir, args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "accepted {args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: message should say {n:?}: {err}");
    }
    let left: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "{args:?} left {left:?}");
    err
}

#[test]
fn fbx_output_lists_every_supported_output_and_the_blender_route() {
    let d = tempfile::tempdir().unwrap();
    for cmd in ["pose", "export", "bake"] {
        refused(
            d.path(),
            &[cmd, "--motion", &walk(), "-o", "body.fbx"],
            &[
                ".npy",
                ".obj",
                ".ply",
                "folder",
                ".exr",
                ".glb",
                ".gltf",
                ".usda",
                ".usdz",
                "Blender add-on",
            ],
        );
    }
}

#[test]
fn each_command_names_the_outputs_it_writes() {
    let d = tempfile::tempdir().unwrap();
    refused(
        d.path(),
        &["pose", "-o", "a.glb"],
        &["pose writes .npy, .obj, .ply, a folder"],
    );
    refused(
        d.path(),
        &["export", "-o", "a.npy"],
        &["export writes .glb, .gltf, .usda, .usdz"],
    );
    refused(
        d.path(),
        &["bake", "--motion", &walk(), "-o", "a.obj"],
        &["bake writes .exr, .npy, a folder"],
    );
}

#[test]
fn texture_options_on_a_non_exr_bake_are_an_error() {
    let d = tempfile::tempdir().unwrap();
    for opt in [
        &["--mode", "offsets"][..],
        &["--precision", "f16"],
        &["--normals"],
        &["--max-width", "64"],
        &["--compression", "zip"],
        &["--offset-base", "template"],
    ] {
        let w = walk();
        let mut args = vec!["bake", "--motion", &w, "--frames", "0:3", "-o", "v.npy"];
        args.extend_from_slice(opt);
        refused(d.path(), &args, &["apply to .exr outputs", "v.npy"]);
    }
}

#[test]
fn a_negative_fps_is_read_as_a_value_and_refused_by_the_one_rate_rule() {
    let d = tempfile::tempdir().unwrap();
    for cmd in ["pose", "bake", "export"] {
        let err = refused(
            d.path(),
            &[cmd, "--motion", &walk(), "--fps", "-30", "-o", "out.npy"],
            &["--fps", "-30", "(0, 1000]"],
        );
        assert!(!err.contains("unexpected argument"), "{err}");
    }
    // A pose file has no rate; the rule is the same for every command.
    refused(
        d.path(),
        &["pose", "--fps", "30", "-o", "a.npy"],
        &["--fps", "needs --motion"],
    );
    refused(
        d.path(),
        &["export", "--fps", "30", "-o", "a.glb"],
        &["--fps", "needs --motion"],
    );
}

#[test]
fn negative_lists_need_no_equals_sign() {
    let d = tempfile::tempdir().unwrap();
    let o = run_in(
        d.path(),
        &[
            "pose", "--betas", "-1,0.5", "--trans", "-1,0,0", "-o", "a.obj",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_joint_name_typo_suggests_the_nearest_names() {
    let d = tempfile::tempdir().unwrap();
    refused(
        d.path(),
        &["export", "--correctives", "lefthand", "-o", "a.glb"],
        &["no joint named 'lefthand'", "did you mean hand_l"],
    );
}

#[test]
fn a_batch_into_a_file_name_is_an_error_not_a_folder_named_like_a_file() {
    let d = tempfile::tempdir().unwrap();
    let clips = tempfile::tempdir().unwrap();
    std::fs::copy(walk(), clips.path().join("walk.npz")).unwrap();
    refused(
        d.path(),
        &[
            "export",
            "--motion",
            clips.path().to_str().unwrap(),
            "-o",
            "batch.glb",
        ],
        &["folder of clips", "-o must name an output folder"],
    );
}

#[test]
fn single_frame_outputs_refuse_a_clip_before_evaluating() {
    let d = tempfile::tempdir().unwrap();
    refused(
        d.path(),
        &["pose", "--motion", &walk(), "-o", "a.obj"],
        &["frames do not fit one mesh file", "--frames N"],
    );
}

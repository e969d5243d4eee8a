//! Hostile and unlucky inputs (issue 15): bounded memory, a batch that
//! cannot hang or collide, outputs that are never lost, never overwrite
//! an input and never hold non-finite numbers. Bombs are built here at
//! small scale and met with a lowered limit (`BODYPORT_MAX_DECODED_BYTES`).

use crate::common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use bodyport::model::npy::{read_npy, NpzWriter};
use bodyport::model::{ArrayData, ModelParts};
use common::{bin, synth_parts, tolerance};

fn vertex_major(basis: &[f64], v: usize, s: usize) -> Vec<f64> {
    let mut out = vec![0.0; basis.len()];
    for i in 0..s {
        for r in 0..3 * v {
            out[r * s + i] = basis[i * 3 * v + r];
        }
    }
    out
}

/// The model's arrays in the smplx layout, plus `extra` members.
fn model_writer(parts: &ModelParts) -> NpzWriter {
    let v = parts.v_template.len() / 3;
    let k = parts.parents.len();
    let mut w = NpzWriter::new();
    w.add_f64("v_template", &[v, 3], &parts.v_template);
    w.add_f64("J_regressor", &[k, v], &parts.joint_regressor.to_dense());
    w.add_f64("weights", &[v, k], &parts.weights.to_dense());
    let s = parts.shapedirs.len() / (3 * v);
    w.add_f64(
        "shapedirs",
        &[v, 3, s],
        &vertex_major(&parts.shapedirs, v, s),
    );
    let p = parts.posedirs.len() / (3 * v);
    w.add_f64("posedirs", &[v, 3, p], &vertex_major(&parts.posedirs, v, p));
    let f: Vec<i64> = parts.faces.iter().flatten().map(|&i| i as i64).collect();
    w.add_i64("f", &[parts.faces.len(), 3], &f);
    let mut kt: Vec<i64> = parts
        .parents
        .iter()
        .map(|p| p.map_or(4294967295, |p| p as i64))
        .collect();
    kt.extend(0..k as i64);
    w.add_i64("kintree_table", &[2, k], &kt);
    w
}

const V: usize = 300;

fn parts() -> ModelParts {
    synth_parts(24, V, 10, 15)
}

fn write_model(dir: &Path) -> (PathBuf, ModelParts) {
    let parts = parts();
    let path = dir.join("model.npz");
    model_writer(&parts).write(&path).unwrap();
    (path, parts)
}

/// An AMASS SMPL-H style clip of `frames` frames (zeros: deflates ~1000:1).
fn write_clip(path: &Path, frames: usize, compressed: bool) {
    let mut w = NpzWriter::new().compressed(compressed);
    w.add_f64("poses", &[frames, 156], &vec![0.0; frames * 156]);
    w.add_f64("trans", &[frames, 3], &vec![0.0; frames * 3]);
    w.add_f64("betas", &[16], &[0.0; 16]);
    w.add_f64("mocap_framerate", &[], &[120.0]);
    w.write(path).unwrap();
}

fn run_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(bin());
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("run bodyport")
}

fn run(args: &[&str]) -> Output {
    run_env(args, &[])
}

/// Run with a deadline; a hang is a test failure, not a stuck suite.
fn run_timeout(args: &[&str], limit: Duration) -> Output {
    let mut child = Command::new(bin())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "bodyport {args:?} did not finish within {limit:?}; stderr: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn assert_fails_with(o: &Output, needles: &[&str]) {
    let e = stderr(o);
    assert!(!o.status.success(), "expected a failure; stderr: {e}");
    for n in needles {
        assert!(e.contains(n), "stderr should mention {n:?}: {e}");
    }
    assert!(!e.contains("panicked"), "{e}");
}

// ---------------------------------------------------------------- 15.1 / 15.2 bombs

#[test]
fn npz_member_above_the_array_limit_is_refused_before_decoding() {
    let d = tempfile::tempdir().unwrap();
    let mut w = model_writer(&parts()).compressed(true);
    // An honestly declared 4 MB member of zeros: a few KB on disk.
    w.add_f64("padding", &[512 * 1024], &vec![0.0; 512 * 1024]);
    let path = d.path().join("bomb.npz");
    w.write(&path).unwrap();
    let base = d.path().join("base.npz");
    model_writer(&parts())
        .compressed(true)
        .write(&base)
        .unwrap();
    let size = |p: &Path| std::fs::metadata(p).unwrap().len();
    assert!(
        size(&path) - size(&base) < 50_000,
        "the padding is small on disk"
    );
    // Control: accepted under the default limits.
    let ok = run(&["info", s(&path)]);
    assert!(ok.status.success(), "{}", stderr(&ok));
    let o = run_env(&["info", s(&path)], &[("BODYPORT_MAX_DECODED_BYTES", "2M")]);
    assert_fails_with(&o, &["padding", "limit", "BODYPORT_MAX_DECODED_BYTES"]);
}

#[test]
fn npz_members_together_above_the_file_limit_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let mut w = model_writer(&parts()).compressed(true);
    for i in 0..4 {
        // 800 KB each: under a 1.5 MB array limit, 3.2 MB together.
        w.add_f64(&format!("pad{i}"), &[100 * 1024], &vec![0.0; 100 * 1024]);
    }
    let path = d.path().join("many.npz");
    w.write(&path).unwrap();
    let limits = bodyport::model::limits::Limits {
        array: 1536 << 10,
        file: 1536 << 10,
        text: 1 << 20,
    };
    match bodyport::model::npy::read_npz_with(&path, limits) {
        Err(bodyport::Error::Unsupported { detail, .. }) => {
            assert!(detail.contains("the file (with"), "{detail}")
        }
        other => panic!("expected the file limit, got {other:?}"),
    }
}

#[test]
fn integer_members_are_charged_their_widened_size() {
    // 1 MB of u8 decodes to 8 MB of i64: the budget counts the 8 MB.
    let d = tempfile::tempdir().unwrap();
    let bytes = {
        let n = 1 << 20;
        let mut npy = b"\x93NUMPY\x01\x00".to_vec();
        let mut h = format!("{{'descr': '|u1', 'fortran_order': False, 'shape': ({n},), }}");
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        npy.extend_from_slice(&(h.len() as u16).to_le_bytes());
        npy.extend_from_slice(h.as_bytes());
        npy.resize(npy.len() + n, 1);
        npy
    };
    let path = d.path().join("u1.npy");
    std::fs::write(&path, &bytes).unwrap();
    let limits = bodyport::model::limits::Limits::uniform(4 << 20);
    let r = bodyport::model::npy::parse_npy_with(&path, &bytes, limits);
    assert!(
        matches!(&r, Err(bodyport::Error::Unsupported { detail, .. }) if detail.contains("8388608")),
        "{r:?}"
    );
}

#[test]
fn clip_with_a_huge_frame_count_is_refused_by_the_reader() {
    let d = tempfile::tempdir().unwrap();
    let (model, _) = write_model(d.path());
    let clip = d.path().join("long.npz");
    // 20,000 frames (25 MB of poses) in about 30 KB.
    write_clip(&clip, 20_000, true);
    assert!(std::fs::metadata(&clip).unwrap().len() < 100_000);
    let out = d.path().join("x.obj");
    let o = run_env(
        &[
            "pose",
            s(&model),
            "--motion",
            s(&clip),
            "--frames",
            "0:1",
            "-o",
            s(&out),
        ],
        &[("BODYPORT_MAX_DECODED_BYTES", "8M")],
    );
    assert_fails_with(&o, &["long.npz", "poses", "limit"]);
    assert!(!out.exists());
}

#[test]
fn unparsable_limit_override_is_an_error() {
    let d = tempfile::tempdir().unwrap();
    let (model, _) = write_model(d.path());
    let o = run_env(
        &["info", s(&model)],
        &[("BODYPORT_MAX_DECODED_BYTES", "lots")],
    );
    assert_fails_with(&o, &["BODYPORT_MAX_DECODED_BYTES"]);
}

// ---------------------------------------------------------------- 15.3 batch folders

fn batch_dir(d: &Path) -> (PathBuf, PathBuf) {
    let (model, _) = write_model(d);
    let clips = d.join("clips");
    std::fs::create_dir_all(clips.join("sub")).unwrap();
    write_clip(&clips.join("sub/walk.npz"), 3, false);
    (model, clips)
}

#[cfg(unix)]
#[test]
fn batch_follows_no_directory_twice_through_symlink_loops() {
    let d = tempfile::tempdir().unwrap();
    let (model, clips) = batch_dir(d.path());
    std::os::unix::fs::symlink(".", clips.join("self")).unwrap();
    std::os::unix::fs::symlink("..", clips.join("sub/up")).unwrap();
    let out = d.path().join("out");
    let o = run_timeout(
        &["export", s(&model), "--motion", s(&clips), "-o", s(&out)],
        Duration::from_secs(60),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let mut glbs = Vec::new();
    let mut stack = vec![out.clone()];
    while let Some(p) = stack.pop() {
        for e in std::fs::read_dir(&p).unwrap() {
            let e = e.unwrap().path();
            if e.is_dir() {
                stack.push(e);
            } else {
                glbs.push(e);
            }
        }
    }
    assert_eq!(glbs, vec![out.join("sub/walk.glb")], "exactly one export");
}

#[cfg(unix)]
#[test]
fn batch_skips_and_reports_fifos_and_devices_named_like_clips() {
    let d = tempfile::tempdir().unwrap();
    let (model, clips) = batch_dir(d.path());
    let fifo = clips.join("x.npz");
    let made = Command::new("mkfifo").arg(&fifo).status().expect("mkfifo");
    assert!(made.success());
    std::os::unix::fs::symlink("/dev/zero", clips.join("zero.npz")).unwrap();
    let out = d.path().join("out");
    let o = run_timeout(
        &["export", s(&model), "--motion", s(&clips), "-o", s(&out)],
        Duration::from_secs(60),
    );
    // The good clip is converted; the two others are reported; status non-zero.
    assert!(out.join("sub/walk.glb").exists(), "{}", stderr(&o));
    assert_fails_with(&o, &["x.npz", "zero.npz", "not a regular file"]);
}

#[cfg(unix)]
#[test]
fn batch_skips_and_reports_an_unreadable_subfolder() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let d = tempfile::tempdir().unwrap();
    let (model, clips) = batch_dir(d.path());
    let locked = clips.join("locked");
    std::fs::create_dir(&locked).unwrap();
    write_clip(&locked.join("hidden.npz"), 3, false);
    let out = d.path().join("out");
    std::fs::create_dir(&out).unwrap();
    for (p, mode) in [(d.path(), 0o755), (&out, 0o777), (&locked, 0o000)] {
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(mode)).unwrap();
    }
    // Root reads any folder: run as an unprivileged user then.
    let root = std::fs::metadata("/proc/self").unwrap().uid() == 0;
    let mut c = if root {
        let mut c = Command::new("setpriv");
        c.args(["--reuid=65534", "--regid=65534", "--clear-groups"])
            .arg(bin());
        c
    } else {
        Command::new(bin())
    };
    let o = c
        .args(["export", s(&model), "--motion", s(&clips), "-o", s(&out)])
        .output()
        .expect("setpriv (util-linux) runs bodyport as nobody");
    std::fs::set_permissions(&locked, std::fs::Permissions::from_mode(0o755)).unwrap();
    assert!(out.join("sub/walk.glb").exists(), "{}", stderr(&o));
    assert_fails_with(&o, &["locked", "folder not read"]);
}

#[test]
fn walker_reports_what_it_skips_and_sorts_clips() {
    let d = tempfile::tempdir().unwrap();
    let (_, clips) = batch_dir(d.path());
    write_clip(&clips.join("a.smpl"), 2, false);
    std::fs::write(clips.join("shape.npz"), b"not a clip").unwrap();
    let w = bodyport::walk::find_clips(&clips).unwrap();
    assert_eq!(
        w.clips,
        vec![clips.join("a.smpl"), clips.join("sub/walk.npz")]
    );
    assert!(w.skipped.is_empty(), "{:?}", w.skipped);
}

// ---------------------------------------------------------------- 15.4 collisions

#[test]
fn two_clips_mapping_to_one_output_are_an_error_naming_both() {
    let d = tempfile::tempdir().unwrap();
    let (model, clips) = batch_dir(d.path());
    write_clip(&clips.join("sub/walk.smpl"), 3, false);
    let out = d.path().join("out");
    let o = run(&["export", s(&model), "--motion", s(&clips), "-o", s(&out)]);
    assert_fails_with(&o, &["walk.npz", "walk.smpl", "walk.glb"]);
    assert!(!out.join("sub/walk.glb").exists());
}

#[test]
fn concurrent_writes_to_one_output_never_share_a_temporary_file() {
    // Many threads writing one path: each write is whole (no torn or
    // missing file), which needs a temporary name per write.
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("a.bin");
    for round in 0..25 {
        std::thread::scope(|sc| {
            for t in 0..4u8 {
                let path = &path;
                sc.spawn(move || {
                    let data = vec![t; 200_000];
                    bodyport::io::write_bytes_atomic(path, &data).unwrap();
                });
            }
        });
        let got = std::fs::read(&path).unwrap();
        assert_eq!(got.len(), 200_000, "round {round}");
        assert!(got.iter().all(|&b| b == got[0]), "round {round}: torn file");
        let leftovers: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .filter(|n| n != "a.bin")
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
    }
}

// ---------------------------------------------------------------- 15.5 multi-file outputs

#[test]
fn failed_bake_keeps_the_previous_set_untouched() {
    let d = tempfile::tempdir().unwrap();
    let (model, _) = write_model(d.path());
    let clip = d.path().join("c.npz");
    write_clip(&clip, 4, false);
    let exr = d.path().join("v.exr");
    let o = run(&["bake", s(&model), "--motion", s(&clip), "-o", s(&exr)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rest = d.path().join("v.rest.obj");
    let json = d.path().join("v.json");
    let (old_exr, old_rest) = (std::fs::read(&exr).unwrap(), std::fs::read(&rest).unwrap());
    // The sidecar's place is taken by a folder: the new set cannot be committed.
    std::fs::remove_file(&json).unwrap();
    std::fs::create_dir(&json).unwrap();
    std::fs::write(json.join("keep"), b"x").unwrap();
    let clip2 = d.path().join("c2.npz");
    write_clip(&clip2, 7, false);
    let o = run(&["bake", s(&model), "--motion", s(&clip2), "-o", s(&exr)]);
    assert_fails_with(&o, &["v.json"]);
    assert_eq!(std::fs::read(&exr).unwrap(), old_exr, "old texture kept");
    assert_eq!(
        std::fs::read(&rest).unwrap(),
        old_rest,
        "old rest mesh kept"
    );
    assert!(json.join("keep").exists());
    let names: Vec<String> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(names.is_empty(), "temporaries left: {names:?}");
}

#[test]
fn output_set_commits_all_or_none() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a.txt");
    let b = d.path().join("b.txt");
    std::fs::write(&a, b"old a").unwrap();
    std::fs::write(&b, b"old b").unwrap();
    // A failing member: nothing changes.
    let mut set = bodyport::io::OutputSet::new();
    set.file(&a, |w| {
        w.write_all(b"new a").map_err(bodyport::io::werr(&a))
    })
    .unwrap();
    let r = set.file(&b, |_| Err(bodyport::Error::Usage("boom".into())));
    assert!(r.is_err());
    drop(set);
    assert_eq!(std::fs::read(&a).unwrap(), b"old a");
    assert_eq!(std::fs::read(&b).unwrap(), b"old b");
    // A complete set: both change.
    let mut set = bodyport::io::OutputSet::new();
    set.file(&a, |w| {
        w.write_all(b"new a").map_err(bodyport::io::werr(&a))
    })
    .unwrap();
    set.file(&b, |w| {
        w.write_all(b"new b").map_err(bodyport::io::werr(&b))
    })
    .unwrap();
    set.commit().unwrap();
    assert_eq!(std::fs::read(&a).unwrap(), b"new a");
    assert_eq!(std::fs::read(&b).unwrap(), b"new b");
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 2);
}

// ---------------------------------------------------------------- 15.6 inputs overwritten

fn write_pose_file(path: &Path, data: &[f64]) {
    let bytes =
        bodyport::model::npy::encode_npy(&[data.len()], bodyport::model::npy::NpyData::F64(data))
            .unwrap();
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn an_output_that_is_an_input_or_another_output_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let (model, _) = write_model(d.path());
    let p = d.path().join("p.npy");
    write_pose_file(&p, &[0.1; 72]);
    let before = std::fs::read(&p).unwrap();
    let o = run(&["pose", s(&model), "--pose", s(&p), "-o", s(&p)]);
    assert_fails_with(&o, &["p.npy", "--pose"]);
    let other = d.path().join("o.npy");
    let o = run(&[
        "pose",
        s(&model),
        "--pose",
        s(&p),
        "-o",
        s(&other),
        "--joints",
        s(&p),
    ]);
    assert_fails_with(&o, &["--joints", "--pose"]);
    assert_eq!(std::fs::read(&p).unwrap(), before, "input untouched");
    let o = run(&["pose", s(&model), "-o", s(&other), "--joints", s(&other)]);
    assert_fails_with(&o, &["two outputs"]);
    assert!(!other.exists());
    // Through another name of the same file (a hard link).
    let link = d.path().join("link.npz");
    std::fs::hard_link(&model, &link).unwrap();
    let o = run(&["convert", s(&model), "-o", s(&link)]);
    assert_fails_with(&o, &["link.npz", "SRC"]);
}

// ---------------------------------------------------------------- 15.7 interrupted writes

#[cfg(unix)]
#[test]
fn sigterm_removes_temporaries_and_exits_143() {
    let d = tempfile::tempdir().unwrap();
    let (model, _) = write_model(d.path());
    let clip = d.path().join("c.npz");
    write_clip(&clip, 3_000, false);
    let out = d.path().join("frames");
    let mut child = Command::new(bin())
        .args(["pose", s(&model), "--motion", s(&clip), "-o", s(&out)])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the staged folder to appear, then interrupt.
    let t0 = Instant::now();
    let staged = loop {
        let found = std::fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| {
                p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with(".frames.tmp-")
            });
        if let Some(f) = found {
            if std::fs::read_dir(&f).map(|r| r.count()).unwrap_or(0) > 2 {
                break f;
            }
        }
        if let Some(st) = child.try_wait().unwrap() {
            panic!("finished before it could be interrupted: {st}");
        }
        assert!(
            t0.elapsed() < Duration::from_secs(600),
            "no temporary folder appeared"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let st = child.wait().unwrap();
    assert_eq!(st.code(), Some(143), "exit status after SIGTERM");
    assert!(!staged.exists(), "temporary folder left behind: {staged:?}");
    assert!(!out.exists(), "no partial output");
}

#[test]
fn stale_temporaries_of_a_dead_run_are_removed_by_the_next_write() {
    let d = tempfile::tempdir().unwrap();
    let (model, _) = write_model(d.path());
    let out = d.path().join("v.npy");
    // A pid that is not running.
    let dead = (400_000u32..)
        .find(|p| !Path::new(&format!("/proc/{p}")).exists())
        .unwrap();
    let stale = d.path().join(format!(".v.npy.tmp-{dead}"));
    let stale2 = d.path().join(format!(".v.npy.tmp-{dead}-3"));
    let unrelated = d.path().join(format!(".w.npy.tmp-{dead}-3"));
    for p in [&stale, &stale2, &unrelated] {
        std::fs::write(p, b"partial").unwrap();
    }
    let o = run(&["pose", s(&model), "-o", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.exists());
    assert!(
        !stale.exists() && !stale2.exists(),
        "stale temporaries removed"
    );
    assert!(
        unrelated.exists(),
        "another output's temporaries are left alone"
    );
}

// ---------------------------------------------------------------- 15.8 finiteness

#[test]
fn huge_inputs_are_errors_naming_the_input_not_non_finite_outputs() {
    let d = tempfile::tempdir().unwrap();
    let (model, parts) = write_model(d.path());
    let out = d.path().join("o.npy");
    let p = d.path().join("p.npy");
    write_pose_file(&p, &[1e300; 72]);
    let o = run(&["pose", s(&model), "--pose", s(&p), "-o", s(&out)]);
    assert_fails_with(&o, &["p.npy", "pose"]);
    let o = run(&["pose", s(&model), "--betas", "1e300", "-o", s(&out)]);
    assert_fails_with(&o, &["--betas"]);
    let o = run(&["pose", s(&model), "--trans", "1e200,0,0", "-o", s(&out)]);
    assert_fails_with(&o, &["--trans"]);
    assert!(!out.exists());
    // A model value beyond float32.
    let mut big = parts.clone();
    big.v_template[5] = 1e200;
    let bad = d.path().join("big.npz");
    model_writer(&big).write(&bad).unwrap();
    let o = run(&["info", s(&bad)]);
    assert_fails_with(&o, &["big.npz", "v_template", "float32"]);
    // A frame rate that would give infinite key times.
    let clip = d.path().join("c.npz");
    write_clip(&clip, 4, false);
    let glb = d.path().join("a.glb");
    let o = run(&[
        "export",
        s(&model),
        "--motion",
        s(&clip),
        "--fps=1e-300",
        "-o",
        s(&glb),
    ]);
    assert_fails_with(&o, &["fps"]);
    assert!(!glb.exists());
}

#[test]
fn nan_texture_coordinates_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let (model, parts) = write_model(d.path());
    let obj = d.path().join("uv.obj");
    let mut text = String::new();
    for v in parts.v_template.chunks_exact(3) {
        text.push_str(&format!("v {} {} {}\n", v[0], v[1], v[2]));
    }
    text.push_str("vt nan 0.5\nvt 0 0\nvt 1 1\n");
    for f in &parts.faces {
        text.push_str(&format!("f {}/1 {}/2 {}/3\n", f[0] + 1, f[1] + 1, f[2] + 1));
    }
    std::fs::write(&obj, text).unwrap();
    let glb = d.path().join("a.glb");
    let o = run(&["export", s(&model), "--uv", s(&obj), "-o", s(&glb)]);
    assert_fails_with(&o, &["uv.obj", "vt"]);
    assert!(!glb.exists());
}

// ---------------------------------------------------------------- 15.9 smaller

#[test]
fn duplicate_npz_member_names_are_refused() {
    let mut w = NpzWriter::new();
    w.add_f64("aa", &[2], &[1.0, 2.0]);
    w.add_f64("ab", &[2], &[3.0, 4.0]);
    let mut bytes = w.to_bytes().unwrap();
    // Rename member "ab.npy" to "aa.npy" in the local and central headers.
    let mut i = 0;
    while let Some(at) = bytes[i..].windows(6).position(|x| x == b"ab.npy") {
        bytes[i + at + 1] = b'a';
        i += at + 6;
    }
    let r = bodyport::model::npy::parse_npz(Path::new("dup.npz"), &bytes);
    match r {
        Err(bodyport::Error::Corrupt { detail, .. }) => {
            assert!(
                detail.contains("aa.npy") && detail.contains("more than once"),
                "{detail}"
            )
        }
        other => panic!("expected a duplicate-name error, got {other:?}"),
    }
}

#[test]
fn obj_with_tabs_reads_and_face_index_zero_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let (model, parts) = write_model(d.path());
    let mut text = String::new();
    for v in parts.v_template.chunks_exact(3) {
        text.push_str(&format!("v\t{}\t{}\t{}\n", v[0], v[1], v[2]));
    }
    text.push_str("vt 0 0\nvt 1 0\nvt 1 1\n");
    for f in &parts.faces {
        text.push_str(&format!(
            "f\t{}/1 {}/2 {}/3\n",
            f[0] + 1,
            f[1] + 1,
            f[2] + 1
        ));
    }
    let obj = d.path().join("tabs.obj");
    std::fs::write(&obj, &text).unwrap();
    let glb = d.path().join("a.glb");
    let o = run(&["export", s(&model), "--uv", s(&obj), "-o", s(&glb)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let zero = d.path().join("zero.obj");
    std::fs::write(&zero, text.replacen("/1 ", "/0 ", 1)).unwrap();
    let o = run(&["export", s(&model), "--uv", s(&zero), "-o", s(&glb)]);
    assert_fails_with(&o, &["zero.obj", "index 0"]);
}

// ---------------------------------------------------------------- 15.10 guards that must bite

#[test]
fn npz_declared_size_bound_is_what_refuses_an_inflated_declaration() {
    let mut w = NpzWriter::new().compressed(true);
    w.add_f64("a", &[1000], &vec![0.0; 1000]);
    let mut bytes = w.to_bytes().unwrap();
    // Patch the central directory's uncompressed size of the member to
    // 2^31 (and the local header's), far above 1032 x the compressed size.
    let cd = bytes
        .windows(4)
        .rposition(|x| x == [0x50, 0x4b, 0x01, 0x02])
        .unwrap();
    bytes[cd + 24..cd + 28].copy_from_slice(&(1u32 << 31).to_le_bytes());
    bytes[22..26].copy_from_slice(&(1u32 << 31).to_le_bytes());
    match bodyport::model::npy::parse_npz(Path::new("lie.npz"), &bytes) {
        Err(bodyport::Error::Corrupt { detail, .. }) => assert!(
            detail.contains("declares 2147483648 uncompressed bytes from"),
            "{detail}"
        ),
        other => panic!("expected the declared-size bound, got {other:?}"),
    }
}

#[test]
fn max_influences_renormalises_weights_of_the_exported_skin() {
    let d = tempfile::tempdir().unwrap();
    let (model, _) = write_model(d.path());
    let glb = d.path().join("a.glb");
    let o = run(&["export", s(&model), "--max-influences", "2", "-o", s(&glb)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let g = gltf::Gltf::from_slice(&std::fs::read(&glb).unwrap()).unwrap();
    let blob = g.blob.clone();
    let mesh = g.document.meshes().next().unwrap();
    let tol = tolerance("f32_rel");
    let mut checked = 0;
    for prim in mesh.primitives() {
        let reader = prim.reader(|_| blob.as_deref());
        let mut sums: Vec<f64> = Vec::new();
        for set in 0..2 {
            if let Some(ws) = reader.read_weights(set) {
                for (i, w) in ws.into_f32().enumerate() {
                    let s: f64 = w.iter().map(|&x| f64::from(x)).sum();
                    if sums.len() <= i {
                        sums.push(0.0);
                    }
                    sums[i] += s;
                    assert!(w.iter().filter(|&&x| x > 0.0).count() <= 2 || set == 1);
                }
            }
        }
        for (i, s) in sums.iter().enumerate() {
            assert!((s - 1.0).abs() <= tol, "vertex {i}: weights sum to {s}");
            checked += 1;
        }
    }
    assert!(checked >= V, "checked {checked} vertices");
}

#[test]
fn dmpl_coefficients_move_the_rest_mesh_by_the_eigenvectors() {
    let d = tempfile::tempdir().unwrap();
    let (model, parts) = write_model(d.path());
    // DMPL components (V, 3, 2): component c moves vertex v by (c+1)·(v mod 7)·1 mm along y.
    let mut eig = vec![0.0; V * 3 * 2];
    for v in 0..V {
        for c in 0..2 {
            eig[(v * 3 + 1) * 2 + c] = (c + 1) as f64 * (v % 7) as f64 * 1e-3;
        }
    }
    let mut w = NpzWriter::new();
    w.add_f64("eigvec", &[V, 3, 2], &eig);
    let dmpl = d.path().join("dmpls.npz");
    w.write(&dmpl).unwrap();
    let out = d.path().join("o.npy");
    let o = run(&[
        "pose",
        s(&model),
        "--dmpl",
        s(&dmpl),
        "--dmpl-coeffs=2,0.5",
        "-o",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let a = read_npy(&out).unwrap();
    let ArrayData::Float(got) = a.data else {
        panic!()
    };
    // Rest pose, no translation: v = T + Σ_c eigvec_c · d_c (skinning is the identity).
    let tol = tolerance("vertex_m");
    let sig = tolerance("significant_m");
    let mut moved = 0.0f64;
    for v in 0..V {
        for k in 0..3 {
            let dv = eig[(v * 3 + k) * 2] * 2.0 + eig[(v * 3 + k) * 2 + 1] * 0.5;
            let want = parts.v_template[v * 3 + k] + dv;
            let e = (got[v * 3 + k] - want).abs();
            assert!(e <= tol, "vertex {v}.{k}: {} vs {want}", got[v * 3 + k]);
            moved = moved.max(dv.abs());
        }
    }
    assert!(moved > sig, "the fixture must move vertices measurably");
}

// ---------------------------------------------------------------- harden2: issue 15 leftovers

#[test]
fn a_huge_frame_index_is_out_of_range_not_wrapped() {
    let d = tempfile::tempdir().unwrap();
    let (model, _) = write_model(d.path());
    let clip = d.path().join("c.npz");
    write_clip(&clip, 10, false);
    let glb = d.path().join("a.glb");
    for f in ["18446744073709551615", "18446744073709551614", "10"] {
        let o = run(&[
            "export",
            s(&model),
            "--motion",
            s(&clip),
            "--frame",
            f,
            "-o",
            s(&glb),
        ]);
        // The option, the value and the clip's frame count.
        assert_fails_with(&o, &["--frame", f, "10 output frames"]);
        assert!(!glb.exists());
    }
    // The last frame is a frame.
    let o = run(&[
        "export",
        s(&model),
        "--motion",
        s(&clip),
        "--frame",
        "9",
        "-o",
        s(&glb),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn every_output_refuses_a_200000_frame_clip_it_cannot_hold_before_evaluating() {
    let d = tempfile::tempdir().unwrap();
    let (model, _) = write_model(d.path());
    let clip = d.path().join("long.npz");
    // not a tolerance: the frame count of issue 15's hostile clip.
    write_clip(&clip, 200_000, true);
    assert!(std::fs::metadata(&clip).unwrap().len() < 1_000_000);
    // One-frame files: refused from the frame count, nothing evaluated.
    for name in ["x.obj", "x.ply"] {
        let out = d.path().join(name);
        let o = run_timeout(
            &["pose", s(&model), "--motion", s(&clip), "-o", s(&out)],
            Duration::from_secs(120),
        );
        assert_fails_with(&o, &["200000 frames do not fit one mesh file"]);
        assert!(!out.exists());
    }
    // glTF / USD animations hold every keyframe in memory: bounded up front
    // (about 1.9 kB per frame here, 370 MB in all; the limit lowered to 64 MB).
    for name in ["x.glb", "x.gltf", "x.usda", "x.usdz"] {
        let out = d.path().join(name);
        let o = run_env(
            &["export", s(&model), "--motion", s(&clip), "-o", s(&out)],
            &[("BODYPORT_MAX_ANIMATION_BYTES", "64M")],
        );
        assert_fails_with(
            &o,
            &[
                name,
                "200000 frames",
                "limit of 67108864",
                "BODYPORT_MAX_ANIMATION_BYTES",
            ],
        );
        assert!(!out.exists());
    }
    // A selection within the bound goes through with the same limit.
    let out = d.path().join("part.glb");
    let o = run_env(
        &[
            "export",
            s(&model),
            "--motion",
            s(&clip),
            "--frames",
            "0:200",
            "-o",
            s(&out),
        ],
        &[("BODYPORT_MAX_ANIMATION_BYTES", "64M")],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run_env(
        &["export", s(&model), "--motion", s(&clip), "-o", s(&out)],
        &[("BODYPORT_MAX_ANIMATION_BYTES", "lots")],
    );
    assert_fails_with(&o, &["BODYPORT_MAX_ANIMATION_BYTES"]);
}

#[test]
fn a_closed_stdout_ends_quietly_with_the_sigpipe_status() {
    for args in [&["info", "--json"][..], &["info"][..]] {
        let mut child = Command::new(bin())
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // The reader goes away before bodyport writes (`| head -c 0`).
        drop(child.stdout.take());
        let o = child.wait_with_output().unwrap();
        let e = stderr(&o);
        assert!(!e.contains("panicked"), "{e}");
        assert!(e.is_empty(), "quiet: {e}");
        // not a tolerance: 128 + SIGPIPE, the status a shell reports.
        assert_eq!(o.status.code(), Some(141), "{args:?}: {e}");
    }
}

#[cfg(unix)]
#[test]
fn a_model_pkl_that_is_a_fifo_or_a_device_is_refused_without_reading_it() {
    // A .pkl goes through the same input checks as an .npz: a FIFO would
    // block a plain read forever, /dev/zero would never end.
    let d = tempfile::tempdir().unwrap();
    let fifo = d.path().join("SMPL_NEUTRAL.pkl");
    let made = Command::new("mkfifo").arg(&fifo).status().expect("mkfifo");
    assert!(made.success());
    let zero = d.path().join("zero.pkl");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    for model in [&fifo, &zero] {
        let out = d.path().join("out.obj");
        let o = run_timeout(&["pose", s(model), "-o", s(&out)], Duration::from_secs(60));
        let name = model.file_name().unwrap().to_str().unwrap();
        assert_fails_with(&o, &[name, "not a regular file"]);
        assert!(!out.exists(), "no output for a refused model");
    }
}

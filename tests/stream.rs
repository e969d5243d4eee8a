//! Streaming outputs: `pose` and `bake` evaluate and write a chunk of frames
//! at a time. A chunked run gives the same bytes as a one-chunk run, every
//! frame of a clip longer than a chunk (and not a multiple of it) is
//! written, the EXR blocks are the `exr` crate's own encoding, and a bad
//! value mid-stream leaves no output at all.

use crate::common;

use std::path::{Path, PathBuf};

use bodyport::app::{bake_chunked, pose_chunked, BakeSettings, Inputs, PoseSettings};
use bodyport::export::frames::{
    write_npy, write_obj_folder, Chunk, FrameSource, Frames, NpyField, Sink,
};
use bodyport::export::vat::{write_vat, VatCompression, VatOptions, VatPrecision};
use bodyport::export::Output;
use bodyport::model::npy::{read_npy, NpzWriter};
use bodyport::model::{ArrayData, ModelParts};
use common::{synth_parts, Rng};

const FRAMES: usize = 40;
const CHUNK: usize = 7;

fn write_model(parts: &ModelParts, path: &Path) {
    common::write_smplx_npz(parts, path);
}

/// A 24-joint model of 300 vertices and an AMASS-style clip of `frames`
/// frames; `bad` puts a translation of 1e300 (beyond float32) at that frame.
fn fixture(dir: &Path, frames: usize, bad: Option<usize>) -> (PathBuf, PathBuf) {
    let parts = synth_parts(24, 300, 10, 5);
    let model = dir.join("model.npz");
    write_model(&parts, &model);
    let mut rng = Rng(5);
    let poses: Vec<f64> = (0..frames * 156).map(|_| rng.range(-0.6, 0.6)).collect();
    let mut trans: Vec<f64> = (0..frames * 3).map(|_| rng.range(-1.0, 1.0)).collect();
    if let Some(b) = bad {
        trans[3 * b + 1] = 1e300;
    }
    let clip = dir.join("clip.npz");
    let mut w = NpzWriter::new();
    w.add_f64("poses", &[frames, 156], &poses);
    w.add_f64("trans", &[frames, 3], &trans);
    w.add_f64("betas", &[10], &[0.3; 10]);
    w.add_f64("mocap_framerate", &[], &[30.0]);
    w.write(&clip).unwrap();
    (model, clip)
}

fn inputs(model: &Path, clip: &Path) -> Inputs {
    Inputs {
        model: Some(model.to_path_buf()),
        motion: vec![clip.to_path_buf()],
        ..Default::default()
    }
}

fn out(p: PathBuf) -> Output {
    Output::new(p).unwrap()
}

/// Every file under `dir` (recursively) with its bytes, sorted by name.
fn tree(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                v.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    v.sort();
    v
}

#[test]
fn chunked_pose_and_bake_give_the_bytes_of_a_one_chunk_run() {
    let tmp = tempfile::tempdir().unwrap();
    let (model, clip) = fixture(tmp.path(), FRAMES, None);
    let mut trees = Vec::new();
    for chunk in [CHUNK, 1 << 20] {
        let d = tmp.path().join(format!("c{chunk}"));
        std::fs::create_dir(&d).unwrap();
        pose_chunked(
            &PoseSettings {
                input: inputs(&model, &clip),
                output: out(d.join("v.npy")),
                joints: Some(d.join("j.npy")),
            },
            chunk,
        )
        .unwrap();
        pose_chunked(
            &PoseSettings {
                input: inputs(&model, &clip),
                output: out(d.join("frames/")),
                joints: None,
            },
            chunk,
        )
        .unwrap();
        for (name, precision, compression, normals, width) in [
            ("a.exr", None, None, false, None),
            (
                "b.exr",
                Some(VatPrecision::F16),
                Some(VatCompression::Zip),
                true,
                Some(64),
            ),
            ("c.exr", None, Some(VatCompression::Zip), true, Some(7)),
        ] {
            let mut s = BakeSettings::new(inputs(&model, &clip), out(d.join(name)));
            s.precision = precision;
            s.compression = compression;
            s.normals = normals;
            s.max_width = width;
            bake_chunked(&s, chunk).unwrap();
        }
        bake_chunked(
            &BakeSettings::new(inputs(&model, &clip), out(d.join("b.npy"))),
            chunk,
        )
        .unwrap();
        trees.push(tree(&d));
    }
    assert_eq!(trees[0].len(), 2 + FRAMES + 3 + 4 + 4 + 1, "files written");
    let names: Vec<&String> = trees[0].iter().map(|(n, _)| n).collect();
    assert_eq!(names, trees[1].iter().map(|(n, _)| n).collect::<Vec<_>>());
    for ((name, a), (_, b)) in trees[0].iter().zip(&trees[1]) {
        assert!(a == b, "{name}: chunked and one-chunk runs differ");
    }
}

#[test]
fn a_clip_longer_than_a_chunk_writes_every_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let (model, clip) = fixture(tmp.path(), FRAMES, None);
    const { assert!(FRAMES > CHUNK && FRAMES % CHUNK != 0) };
    let v_npy = tmp.path().join("v.npy");
    pose_chunked(
        &PoseSettings {
            input: inputs(&model, &clip),
            output: out(v_npy.clone()),
            joints: None,
        },
        CHUNK,
    )
    .unwrap();
    let a = read_npy(&v_npy).unwrap();
    assert_eq!(a.shape, [FRAMES, 300, 3]);
    // Every frame is the library's evaluation of that frame.
    let (m, posed, _) = bodyport::app::pose_frames(&inputs(&model, &clip)).unwrap();
    assert_eq!(posed.n_frames, FRAMES);
    let ArrayData::Float(got) = a.data else {
        panic!("float array")
    };
    let want: Vec<f64> = posed.vertices.iter().map(|&x| x as f32 as f64).collect();
    assert!(got == want, "every frame, in order");
    let frames = tmp.path().join("frames");
    pose_chunked(
        &PoseSettings {
            input: inputs(&model, &clip),
            output: out(PathBuf::from(format!("{}/", frames.display()))),
            joints: None,
        },
        CHUNK,
    )
    .unwrap();
    assert_eq!(std::fs::read_dir(&frames).unwrap().count(), FRAMES);
    assert!(frames
        .join(format!("frame_{:05}.obj", FRAMES - 1))
        .is_file());
    let exr = tmp.path().join("v.exr");
    bake_chunked(
        &BakeSettings::new(inputs(&model, &clip), out(exr.clone())),
        CHUNK,
    )
    .unwrap();
    let img = exr::prelude::read_first_flat_layer_from_file(&exr).unwrap();
    assert_eq!(img.layer_data.size.1, FRAMES, "one row per frame");
    let _ = m;
}

#[test]
fn pose_joints_come_from_the_one_evaluation_of_the_vertices() {
    let tmp = tempfile::tempdir().unwrap();
    let (model, clip) = fixture(tmp.path(), FRAMES, None);
    let (_, posed, _) = bodyport::app::pose_frames(&inputs(&model, &clip)).unwrap();
    let want: Vec<f64> = posed.joints.iter().map(|&x| x as f32 as f64).collect();
    for (name, vertices) in [("npy", "v.npy"), ("folder", "frames/")] {
        let d = tmp.path().join(name);
        std::fs::create_dir(&d).unwrap();
        pose_chunked(
            &PoseSettings {
                input: inputs(&model, &clip),
                output: out(PathBuf::from(format!("{}/{vertices}", d.display()))),
                joints: Some(d.join("j.npy")),
            },
            CHUNK,
        )
        .unwrap();
        let a = read_npy(&d.join("j.npy")).unwrap();
        assert_eq!(a.shape, [FRAMES, 24, 3], "{name}");
        let ArrayData::Float(got) = a.data else {
            panic!("float array")
        };
        assert!(got == want, "{name}: joints of every frame, in order");
    }

    // The source behind the joints and the vertices runs once.
    struct Counted<'a>(&'a dyn FrameSource, std::cell::Cell<usize>);
    impl FrameSource for Counted<'_> {
        fn run(&self, normals: bool, sink: &mut Sink) -> bodyport::Result<()> {
            self.1.set(self.1.get() + 1);
            self.0.run(normals, sink)
        }
    }
    let inner = Poisoned {
        frames: FRAMES,
        chunk: CHUNK,
        bad: usize::MAX,
        value: f64::NAN,
    };
    let counted = Counted(&inner, std::cell::Cell::new(0));
    let rest = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    let frames = Frames {
        rest: &rest,
        faces: &[[0, 1, 2]],
        uvs: None,
        n_joints: 1,
        n_frames: FRAMES,
        fps: None,
        source: &counted,
    };
    let d = tmp.path().join("once");
    std::fs::create_dir(&d).unwrap();
    bodyport::export::frames::with_joints_npy(&frames, &d.join("j.npy"), |f| {
        write_npy(f, NpyField::Vertices, &d.join("v.npy"))
    })
    .unwrap();
    assert_eq!(counted.1.get(), 1, "one pass over the frames");
    assert_eq!(read_npy(&d.join("j.npy")).unwrap().shape, [FRAMES, 1, 3]);
}

#[test]
fn streamed_exr_blocks_are_the_exr_crates_own_encoding() {
    use exr::prelude::*;
    let tmp = tempfile::tempdir().unwrap();
    let (model, clip) = fixture(tmp.path(), FRAMES, None);
    for (name, zip) in [("plain.exr", false), ("zip.exr", true)] {
        let path = tmp.path().join(name);
        let mut s = BakeSettings::new(inputs(&model, &clip), out(path.clone()));
        s.max_width = Some(64);
        s.compression = zip.then_some(VatCompression::Zip);
        bake_chunked(&s, CHUNK).unwrap();
        let img = read_first_flat_layer_from_file(&path).unwrap();
        let layer = img.layer_data;
        let encoding = Encoding {
            compression: if zip {
                Compression::ZIP16
            } else {
                Compression::Uncompressed
            },
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        };
        let again = Image::from_layer(Layer::new(
            layer.size,
            LayerAttributes::default(),
            encoding,
            layer.channel_data,
        ));
        let mut bytes = std::io::Cursor::new(Vec::new());
        again
            .write()
            .non_parallel()
            .to_buffered(&mut bytes)
            .unwrap();
        assert!(
            bytes.into_inner() == std::fs::read(&path).unwrap(),
            "{name}"
        );
    }
}

/// Frames of a small mesh with `value` (NaN unless given) in frame `bad`,
/// in chunks of `chunk`.
struct Poisoned {
    frames: usize,
    chunk: usize,
    bad: usize,
    value: f64,
}

impl FrameSource for Poisoned {
    fn run(&self, normals: bool, sink: &mut Sink) -> bodyport::Result<()> {
        for first in (0..self.frames).step_by(self.chunk) {
            let n = self.chunk.min(self.frames - first);
            let mut v: Vec<f64> = (0..n * 9).map(|i| (i % 7) as f64 * 0.1).collect();
            if (first..first + n).contains(&self.bad) {
                v[(self.bad - first) * 9 + 4] = self.value;
            }
            let j = vec![0.0; n * 3];
            let nrm = vec![0.0; n * 9];
            sink(&Chunk {
                first,
                n,
                vertices: &v,
                joints: &j,
                normals: normals.then_some(&nrm[..]),
            })?;
        }
        Ok(())
    }
}

/// One triangle, one joint, `source.frames` frames of `source`.
fn triangle_frames(source: &Poisoned) -> Frames<'_> {
    const REST: [f64; 9] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    Frames {
        rest: &REST,
        faces: &[[0, 1, 2]],
        uvs: None,
        n_joints: 1,
        n_frames: source.frames,
        fps: Some(30.0),
        source,
    }
}

#[test]
fn a_nan_at_frame_700_leaves_no_output_file() {
    let tmp = tempfile::tempdir().unwrap();
    let source = Poisoned {
        frames: 1000,
        chunk: 256,
        bad: 700,
        value: f64::NAN,
    };
    let frames = triangle_frames(&source);
    let d = tmp.path();
    let e = write_npy(&frames, NpyField::Vertices, &d.join("v.npy")).unwrap_err();
    assert!(e.to_string().contains("frame 700"), "{e}");
    let e = write_obj_folder(&frames, &d.join("frames")).unwrap_err();
    assert!(e.to_string().contains("frame 700"), "{e}");
    let e = write_vat(&frames, &VatOptions::default(), &d.join("v.exr")).unwrap_err();
    assert!(e.to_string().contains("frame 700"), "{e}");
    let left: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

/// The `.npy` writer takes float32 vertices (`FrameSource::run_f32`); a
/// value beyond float32 is reported with its f64 value, not the float32
/// inf it rounds to.
#[test]
fn a_value_beyond_float32_is_named_by_its_f64_value() {
    let tmp = tempfile::tempdir().unwrap();
    let source = Poisoned {
        frames: 1000,
        chunk: 256,
        bad: 700,
        value: -1e300,
    };
    let frames = triangle_frames(&source);
    let path = tmp.path().join("v.npy");
    let e = write_npy(&frames, NpyField::Vertices, &path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame 700 holds -1000000000"), "{e}");
    assert!(!path.exists());
}

#[test]
fn a_value_beyond_float32_at_frame_700_of_a_clip_leaves_no_output() {
    let tmp = tempfile::tempdir().unwrap();
    let (model, clip) = fixture(tmp.path(), 800, Some(700));
    let outdir = tmp.path().join("out");
    std::fs::create_dir(&outdir).unwrap();
    let r = pose_chunked(
        &PoseSettings {
            input: inputs(&model, &clip),
            output: out(outdir.join("v.npy")),
            joints: Some(outdir.join("j.npy")),
        },
        256,
    );
    assert!(r.is_err());
    let r = bake_chunked(
        &BakeSettings::new(inputs(&model, &clip), out(outdir.join("v.exr"))),
        256,
    );
    assert!(r.is_err());
    let left: Vec<_> = std::fs::read_dir(&outdir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn the_npy_header_is_numpys() {
    // The streamed header equals the one the library's npy encoder writes.
    for shape in [[3usize, 6890, 3], [1, 1, 3], [10000, 10475, 3]] {
        let n: usize = shape.iter().product();
        let full = bodyport::model::npy::encode_npy(
            &shape,
            bodyport::model::npy::NpyData::F32(&vec![0.0; n.min(1 << 20)][..n.min(1 << 20)]),
        );
        let head = bodyport::export::frames::npy_f32_header(&shape);
        if let Ok(full) = full {
            assert_eq!(&full[..head.len()], &head[..], "{shape:?}");
        } else {
            // Too large to build in memory: check the layout rules instead.
            assert_eq!(head.len() % 64, 0);
            assert!(head.starts_with(b"\x93NUMPY\x01\x00"));
            assert!(String::from_utf8_lossy(&head)
                .contains(&format!("'shape': ({}, {}, 3)", shape[0], shape[1])));
        }
    }
}

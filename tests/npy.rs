//! `.npy` / `.npz` reading and writing: round trips through `NpzWriter`,
//! hand-built files for every header and dtype variant numpy produces, and
//! hostile inputs (truncation, lying sizes, garbage headers).

use std::io::{Cursor, Write};
use std::path::Path;

use bodyport::model::npy::{
    encode_npy, parse_npy, parse_npz, read_npy, read_npz, write_npy_f32, NpyData, NpzWriter,
};
use bodyport::model::{Array, ArrayData, Entry};
use bodyport::Error;
use zip::write::SimpleFileOptions;
use zip::CompressionMethod;

const FILE: &str = "fixture.npz";

/// A `.npy` file with the given version and header dict (not padded:
/// the reader must not depend on alignment).
fn npy(version: u8, header: &str, data: &[u8]) -> Vec<u8> {
    let mut out = b"\x93NUMPY".to_vec();
    out.extend_from_slice(&[version, 0]);
    let h = format!("{header}\n");
    if version == 1 {
        out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(h.len() as u32).to_le_bytes());
    }
    out.extend_from_slice(h.as_bytes());
    out.extend_from_slice(data);
    out
}

fn header(descr: &str, fortran: bool, shape: &str) -> String {
    let f = if fortran { "True" } else { "False" };
    format!("{{'descr': '{descr}', 'fortran_order': {f}, 'shape': {shape}, }}")
}

fn le_f64(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A zip archive of (member name, bytes, deflate?) built with the zip crate.
fn zip_of(members: &[(&str, &[u8], bool)]) -> Vec<u8> {
    let mut z = zip::ZipWriter::new(Cursor::new(Vec::new()));
    for (name, bytes, deflate) in members {
        let method = if *deflate {
            CompressionMethod::Deflated
        } else {
            CompressionMethod::Stored
        };
        z.start_file(
            *name,
            SimpleFileOptions::default().compression_method(method),
        )
        .unwrap();
        z.write_all(bytes).unwrap();
    }
    z.finish().unwrap().into_inner()
}

fn parse(bytes: &[u8]) -> Result<Array, Error> {
    parse_npy(Path::new("fixture.npy"), bytes)
}

fn floats(a: &Array) -> &[f64] {
    match &a.data {
        ArrayData::Float(v) => v,
        other => panic!("expected floats, got {other:?}"),
    }
}

fn ints(a: &Array) -> &[i64] {
    match &a.data {
        ArrayData::Int(v) => v,
        other => panic!("expected ints, got {other:?}"),
    }
}

fn texts(a: &Array) -> &[String] {
    match &a.data {
        ArrayData::Text(v) => v,
        other => panic!("expected text, got {other:?}"),
    }
}

fn dense<'a>(map: &'a bodyport::model::ArrayMap, key: &str) -> &'a Array {
    match map.entries.get(key) {
        Some(Entry::Dense(a)) => a,
        other => panic!("expected dense array '{key}', got {other:?}"),
    }
}

/// The detail of an `Error::Corrupt`, checking the file and format.
fn corrupt_detail(e: Error, file: &str, format: &str) -> String {
    match e {
        Error::Corrupt {
            path,
            format: f,
            detail,
        } => {
            assert_eq!(path, Path::new(file));
            assert_eq!(f, format);
            detail
        }
        other => panic!("expected Corrupt, got {other:?}"),
    }
}

fn unsupported_detail(e: Error) -> String {
    match e {
        Error::Unsupported { detail, .. } => detail,
        other => panic!("expected Unsupported, got {other:?}"),
    }
}

#[test]
fn npz_round_trip_preserves_every_written_type() {
    let mut w = NpzWriter::new();
    let f64s = [0.0, -1.5, 1e300, f64::MIN_POSITIVE, 3.25, -0.0];
    let f32s = [1.0f32, -2.5, 3.4e38, 1e-40];
    let i64s = [i64::MIN, -1, 0, i64::MAX];
    let i32s = [i32::MIN, 7, i32::MAX];
    let strs: Vec<String> = ["female", "", "é日本", "a\0b"].map(String::from).to_vec();
    w.add_f64("v_template", &[2, 3], &f64s);
    w.add_f32("poses", &[4], &f32s);
    w.add_i64("kintree", &[2, 2], &i64s);
    w.add_i32("f", &[3], &i32s);
    w.add_str("names", &[2, 2], &strs);
    w.add_str("gender", &[], &["male".to_string()]);
    w.add_f64("empty", &[0, 3], &[]);
    w.add_f64("mocap_framerate", &[], &[120.0]);
    let map = parse_npz(Path::new(FILE), &w.to_bytes().unwrap()).unwrap();
    assert_eq!(map.entries.len(), 8);

    let a = dense(&map, "v_template");
    assert_eq!(a.shape, [2, 3]);
    assert_eq!(
        floats(a).iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
        f64s.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
    );
    let a = dense(&map, "poses");
    assert_eq!(a.shape, [4]);
    assert_eq!(floats(a), f32s.map(f64::from));
    assert_eq!(ints(dense(&map, "kintree")), i64s);
    assert_eq!(ints(dense(&map, "f")), i32s.map(i64::from));
    let a = dense(&map, "names");
    assert_eq!(a.shape, [2, 2]);
    assert_eq!(texts(a), strs);
    assert_eq!(map.text("gender", "a gender").unwrap(), "male");
    assert_eq!(dense(&map, "gender").shape, Vec::<usize>::new());
    let a = dense(&map, "empty");
    assert_eq!((a.shape.as_slice(), a.len()), ([0, 3].as_slice(), 0));
    assert_eq!(map.scalar("mocap_framerate", "a rate").unwrap(), 120.0);
}

#[test]
fn npz_writer_is_deterministic_stored_dated_1980_and_in_insertion_order() {
    let build = || {
        let mut w = NpzWriter::new();
        w.add_f64("zeta", &[2], &[1.0, 2.0]);
        w.add_i32("alpha", &[1], &[3]);
        w.add_str("mid", &[1], &["x".to_string()]);
        w
    };
    let (a, b) = (build(), build());
    assert_eq!(a.to_bytes().unwrap(), b.to_bytes().unwrap());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("clip.npz");
    b.write(&out).unwrap();
    let a = a.to_bytes().unwrap();
    assert_eq!(std::fs::read(&out).unwrap(), a);
    let mut z = zip::ZipArchive::new(Cursor::new(&a)).unwrap();
    let names: Vec<String> = (0..z.len())
        .map(|i| z.by_index(i).unwrap().name().to_string())
        .collect();
    assert_eq!(names, ["zeta.npy", "alpha.npy", "mid.npy"]);
    for i in 0..z.len() {
        let f = z.by_index(i).unwrap();
        assert_eq!(f.compression(), CompressionMethod::Stored);
        let t = f.last_modified().unwrap();
        assert_eq!((t.year(), t.month(), t.day()), (1980, 1, 1));
    }
}

#[test]
fn npz_writer_reports_mismatched_shape_and_repeated_key_on_write() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bad.npz");
    let mut w = NpzWriter::new();
    w.add_f64("betas", &[2, 5], &[0.0; 9]);
    let e = w.write(&out).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, Error::Usage(_)), "{e:?}");
    assert!(
        msg.contains("betas") && msg.contains("10") && msg.contains('9'),
        "{msg}"
    );
    assert!(!out.exists());

    let mut w = NpzWriter::new();
    w.add_i64("f", &[1], &[1]);
    w.add_i64("f", &[1], &[2]);
    let msg = w.to_bytes().unwrap_err().to_string();
    assert!(msg.contains("'f'") && msg.contains("twice"), "{msg}");
}

#[test]
fn npz_write_then_read_npz_from_disk() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("model.npz");
    let mut w = NpzWriter::new();
    w.add_f64("shapedirs", &[1, 3, 2], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    w.write(&out).unwrap();
    let map = read_npz(&out).unwrap();
    assert_eq!(map.path(), out.as_path());
    let (shape, v) = map.floats("shapedirs", "x", |_| true).unwrap();
    assert_eq!(shape, [1, 3, 2]);
    assert_eq!(v, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    // Only the target remains: no temporary file left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn write_npy_f32_round_trips_with_64_byte_aligned_header() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("verts.npy");
    let data: Vec<f32> = (0..12).map(|i| i as f32 * 0.5 - 1.0).collect();
    write_npy_f32(&out, &[2, 2, 3], &data).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    assert_eq!((10 + header_len) % 64, 0);
    assert_eq!(bytes[10 + header_len - 1], b'\n');
    assert_eq!(bytes.len(), 10 + header_len + 12 * 4);
    let a = read_npy(&out).unwrap();
    assert_eq!(a.shape, [2, 2, 3]);
    assert_eq!(
        floats(&a),
        data.iter().map(|&x| f64::from(x)).collect::<Vec<_>>()
    );
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);

    let e = write_npy_f32(&dir.path().join("bad.npy"), &[2, 2], &data).unwrap_err();
    assert!(e.to_string().contains("bad.npy"), "{e}");
    assert!(!dir.path().join("bad.npy").exists());
}

#[test]
fn encode_npy_writes_unicode_width_of_longest_string() {
    let s: Vec<String> = vec!["ab".into(), "日本語x".into()];
    let bytes = encode_npy(&[2], NpyData::Str(&s)).unwrap();
    let text = String::from_utf8_lossy(&bytes);
    assert!(text.contains("'descr': '<U4'"), "{text}");
    // 2 strings x 4 code points x 4 bytes after the header.
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    assert_eq!(bytes.len() - 10 - header_len, 32);
    let a = parse(&bytes).unwrap();
    assert_eq!(texts(&a), s);
}

#[test]
fn headers_of_versions_1_2_and_3_read_the_same() {
    let data = le_f64(&[1.0, 2.0, 3.0]);
    let h = header("<f8", false, "(3,)");
    for version in [1, 2, 3] {
        let a = parse(&npy(version, &h, &data)).unwrap();
        assert_eq!(a.shape, [3], "version {version}");
        assert_eq!(floats(&a), [1.0, 2.0, 3.0], "version {version}");
    }
    let e = parse(&npy(4, &h, &data)).unwrap_err();
    assert!(unsupported_detail(e).contains("4.0"));
}

#[test]
fn header_keys_in_any_order_with_python2_long_dims_are_accepted() {
    let h = "{'shape': (2L, 1L), \"fortran_order\": False, 'descr': '<i4'}";
    let data: Vec<u8> = [5i32, -6].iter().flat_map(|x| x.to_le_bytes()).collect();
    let a = parse(&npy(1, h, &data)).unwrap();
    assert_eq!(a.shape, [2, 1]);
    assert_eq!(ints(&a), [5, -6]);
}

#[test]
fn big_endian_arrays_decode() {
    let f: Vec<u8> = [1.5f64, -2.0]
        .iter()
        .flat_map(|x| x.to_be_bytes())
        .collect();
    assert_eq!(
        floats(&parse(&npy(1, &header(">f8", false, "(2,)"), &f)).unwrap()),
        [1.5, -2.0]
    );
    let f: Vec<u8> = [0.25f32].iter().flat_map(|x| x.to_be_bytes()).collect();
    assert_eq!(
        floats(&parse(&npy(1, &header(">f4", false, "(1,)"), &f)).unwrap()),
        [0.25]
    );
    let i: Vec<u8> = [-3i16, 300].iter().flat_map(|x| x.to_be_bytes()).collect();
    assert_eq!(
        ints(&parse(&npy(1, &header(">i2", false, "(2,)"), &i)).unwrap()),
        [-3, 300]
    );
    let u: Vec<u8> = 4_000_000_000u32.to_be_bytes().to_vec();
    assert_eq!(
        ints(&parse(&npy(1, &header(">u4", false, "()"), &u)).unwrap()),
        [4_000_000_000]
    );
    let i: Vec<u8> = (-9_000_000_000i64).to_be_bytes().to_vec();
    assert_eq!(
        ints(&parse(&npy(1, &header(">i8", false, "()"), &i)).unwrap()),
        [-9_000_000_000]
    );
    let s: Vec<u8> = "hi"
        .chars()
        .flat_map(|c| (c as u32).to_be_bytes())
        .chain([0; 4])
        .collect();
    assert_eq!(
        texts(&parse(&npy(1, &header(">U3", false, "()"), &s)).unwrap()),
        ["hi"]
    );
    // '=' and '|' mean native order (little-endian on every supported target).
    let f = le_f64(&[7.0]);
    assert_eq!(
        floats(&parse(&npy(1, &header("=f8", false, "()"), &f)).unwrap()),
        [7.0]
    );
    assert_eq!(
        floats(&parse(&npy(1, &header("|f8", false, "()"), &f)).unwrap()),
        [7.0]
    );
}

#[test]
fn fortran_order_is_converted_to_c_order() {
    // C-order values v[i][j] = 10 i + j for shape (2, 3), stored column-major.
    let stored = le_f64(&[0.0, 10.0, 1.0, 11.0, 2.0, 12.0]);
    let a = parse(&npy(1, &header("<f8", true, "(2, 3)"), &stored)).unwrap();
    assert_eq!(a.shape, [2, 3]);
    assert_eq!(floats(&a), [0.0, 1.0, 2.0, 10.0, 11.0, 12.0]);

    // Three axes: element (i, j, k) sits at i + 2 j + 6 k in Fortran order.
    let (d0, d1, d2) = (2, 3, 4);
    let mut stored = vec![0i64; d0 * d1 * d2];
    for i in 0..d0 {
        for j in 0..d1 {
            for k in 0..d2 {
                stored[i + d0 * j + d0 * d1 * k] = (100 * i + 10 * j + k) as i64;
            }
        }
    }
    let bytes: Vec<u8> = stored.iter().flat_map(|x| x.to_le_bytes()).collect();
    let a = parse(&npy(1, &header("<i8", true, "(2, 3, 4)"), &bytes)).unwrap();
    let mut expected = Vec::new();
    for i in 0..d0 {
        for j in 0..d1 {
            for k in 0..d2 {
                expected.push((100 * i + 10 * j + k) as i64);
            }
        }
    }
    assert_eq!(ints(&a), expected);

    // Fortran order of a 1-d array is the same as C order.
    let a = parse(&npy(1, &header("<f8", true, "(2,)"), &le_f64(&[1.0, 2.0]))).unwrap();
    assert_eq!(floats(&a), [1.0, 2.0]);
}

#[test]
fn zero_d_float_has_one_element() {
    let a = parse(&npy(1, &header("<f8", false, "()"), &le_f64(&[59.94]))).unwrap();
    assert!(a.shape.is_empty());
    assert_eq!(floats(&a), [59.94]);
    let e = parse(&npy(1, &header("<f8", false, "()"), &[])).unwrap_err();
    let d = corrupt_detail(e, "fixture.npy", "npy");
    assert!(
        d.contains("needs 8 data bytes") && d.contains("has 0"),
        "{d}"
    );
}

#[test]
fn zero_d_gender_reads_as_unicode_or_bytes() {
    let unicode: Vec<u8> = "female"
        .chars()
        .flat_map(|c| (c as u32).to_le_bytes())
        .collect();
    let mut male_u: Vec<u8> = "male"
        .chars()
        .flat_map(|c| (c as u32).to_le_bytes())
        .collect();
    male_u.resize(24, 0);
    let z = zip_of(&[
        (
            "gender.npy",
            &npy(1, &header("<U6", false, "()"), &unicode),
            false,
        ),
        (
            "g2.npy",
            &npy(1, &header("<U6", false, "()"), &male_u),
            false,
        ),
        (
            "g3.npy",
            &npy(1, &header("|S6", false, "()"), b"male\0\0"),
            false,
        ),
        (
            "g4.npy",
            &npy(1, &header("|S6", false, "()"), b"female"),
            true,
        ),
        (
            "g5.npy",
            &npy(1, &header("|S4", false, "()"), b"caf\xe9"),
            false,
        ),
    ]);
    let map = parse_npz(Path::new(FILE), &z).unwrap();
    assert_eq!(map.text("gender", "g").unwrap(), "female");
    assert_eq!(map.text("g2", "g").unwrap(), "male");
    assert_eq!(map.text("g3", "g").unwrap(), "male");
    assert_eq!(map.text("g4", "g").unwrap(), "female");
    // Not UTF-8: decoded as Latin-1.
    assert_eq!(map.text("g5", "g").unwrap(), "café");
}

#[test]
fn bool_arrays_read_as_integers() {
    let a = parse(&npy(1, &header("|b1", false, "(3,)"), &[1, 0, 1])).unwrap();
    assert_eq!(ints(&a), [1, 0, 1]);
}

#[test]
fn u4_max_value_survives_as_integer() {
    let data: Vec<u8> = [4294967295u32, 0, 1]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let a = parse(&npy(1, &header("<u4", false, "(3,)"), &data)).unwrap();
    assert_eq!(ints(&a), [4294967295, 0, 1]);
}

#[test]
fn small_integer_dtypes_keep_their_sign() {
    let a = parse(&npy(1, &header("|i1", false, "(2,)"), &[0xff, 0x7f])).unwrap();
    assert_eq!(ints(&a), [-1, 127]);
    let a = parse(&npy(1, &header("|u1", false, "(2,)"), &[0xff, 0x7f])).unwrap();
    assert_eq!(ints(&a), [255, 127]);
    let d: Vec<u8> = [65535u16, 1].iter().flat_map(|x| x.to_le_bytes()).collect();
    assert_eq!(
        ints(&parse(&npy(1, &header("<u2", false, "(2,)"), &d)).unwrap()),
        [65535, 1]
    );
}

#[test]
fn u8_above_i64_max_is_rejected_and_below_is_kept() {
    let ok = (i64::MAX as u64).to_le_bytes();
    let a = parse(&npy(1, &header("<u8", false, "(1,)"), &ok)).unwrap();
    assert_eq!(ints(&a), [i64::MAX]);
    let big: Vec<u8> = [1u64, 1 << 63]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let z = zip_of(&[(
        "parents.npy",
        &npy(1, &header("<u8", false, "(2,)"), &big),
        false,
    )]);
    let d = unsupported_detail(parse_npz(Path::new(FILE), &z).unwrap_err());
    assert!(
        d.contains("member 'parents'") && d.contains("9223372036854775808"),
        "{d}"
    );
    assert!(d.contains("flat index 1"), "{d}");
}

#[test]
fn half_floats_decode_exactly() {
    let halves: [u16; 9] = [
        0x3C00, 0xC000, 0x3800, 0x7BFF, 0x0001, 0x0400, 0x7C00, 0xFC00, 0x8000,
    ];
    let data: Vec<u8> = halves.iter().flat_map(|x| x.to_le_bytes()).collect();
    let a = parse(&npy(1, &header("<f2", false, "(9,)"), &data)).unwrap();
    let expected = [
        1.0,
        -2.0,
        0.5,
        65504.0,
        2f64.powi(-24),
        2f64.powi(-14),
        f64::INFINITY,
        f64::NEG_INFINITY,
        -0.0,
    ];
    let got = floats(&a);
    for (g, e) in got.iter().zip(expected) {
        assert_eq!(g.to_bits(), e.to_bits(), "{g} vs {e}");
    }
    let nan = parse(&npy(1, &header(">f2", false, "()"), &[0x7E, 0x00])).unwrap();
    assert!(floats(&nan)[0].is_nan());
}

#[test]
fn object_arrays_are_skipped_in_npz_and_refused_in_npy() {
    // A pickled dict payload; it must never be interpreted.
    let pickle = b"\x80\x02}q\x00X\x06\x00\x00\x00pelvisq\x01K\x00s.";
    let object = npy(1, &header("|O", false, "()"), pickle);
    let z = zip_of(&[
        ("joint2num.npy", &object, false),
        (
            "v_template.npy",
            &npy(
                1,
                &header("<f8", false, "(1, 3)"),
                &le_f64(&[1.0, 2.0, 3.0]),
            ),
            true,
        ),
        ("part2num.npy", &object, true),
    ]);
    let map = parse_npz(Path::new(FILE), &z).unwrap();
    assert_eq!(map.entries.keys().collect::<Vec<_>>(), ["v_template"]);
    let d = unsupported_detail(parse(&object).unwrap_err());
    assert!(d.contains("'O'"), "{d}");
}

#[test]
fn truncated_npy_errors_at_every_cut_point() {
    let full = encode_npy(&[2, 2], NpyData::F64(&[1.0, 2.0, 3.0, 4.0])).unwrap();
    assert!(parse(&full).is_ok());
    for cut in 0..full.len() {
        match parse(&full[..cut]) {
            Err(Error::Corrupt { .. }) => {}
            other => panic!("cut at {cut}: expected Corrupt, got {other:?}"),
        }
    }
}

#[test]
fn truncated_npz_errors_at_every_cut_point() {
    let mut w = NpzWriter::new();
    w.add_f64("a", &[2], &[1.0, 2.0]);
    w.add_str("gender", &[], &["male".to_string()]);
    let full = w.to_bytes().unwrap();
    assert!(parse_npz(Path::new(FILE), &full).is_ok());
    for cut in 0..full.len() {
        match parse_npz(Path::new(FILE), &full[..cut]) {
            Err(Error::Corrupt { path, .. }) => assert_eq!(path, Path::new(FILE)),
            other => panic!("cut at {cut}: expected Corrupt, got {other:?}"),
        }
    }
}

#[test]
fn huge_declared_shape_with_tiny_data_is_rejected_before_allocating() {
    let bytes = npy(
        1,
        &header("<f8", false, "(1000000000, 1000000000)"),
        &[0; 8],
    );
    let d = corrupt_detail(parse(&bytes).unwrap_err(), "fixture.npy", "npy");
    assert!(
        d.contains("8000000000000000000") && d.contains("has 8"),
        "{d}"
    );
    // Overflowing the element count or the byte count is an error too.
    for shape in ["(4294967296, 4294967296, 2)", "(4611686018427387904, 4)"] {
        let bytes = npy(1, &header("<f8", false, shape), &[0; 8]);
        let d = corrupt_detail(parse(&bytes).unwrap_err(), "fixture.npy", "npy");
        assert!(d.contains("overflow") || d.contains("more elements"), "{d}");
    }
    // A zero dimension makes the array empty whatever the others say.
    let a = parse(&npy(1, &header("<f8", false, "(0, 1000000000000)"), &[])).unwrap();
    assert!(a.is_empty());
}

#[test]
fn bad_magic_is_corrupt() {
    let mut bytes = encode_npy(&[1], NpyData::F64(&[1.0])).unwrap();
    bytes[0] = b'P';
    let d = corrupt_detail(parse(&bytes).unwrap_err(), "fixture.npy", "npy");
    assert!(d.contains("magic"), "{d}");
    let z = zip_of(&[("x.npy", &bytes, false)]);
    let d = corrupt_detail(parse_npz(Path::new(FILE), &z).unwrap_err(), FILE, "npz");
    assert!(d.contains("member 'x'") && d.contains("magic"), "{d}");
}

#[test]
fn garbage_header_dicts_are_corrupt() {
    let data = le_f64(&[1.0]);
    let bad = [
        "not a dict",
        "{'descr': '<f8', 'fortran_order': False}",
        "{'descr': '<f8', 'shape': (1,)}",
        "{'fortran_order': False, 'shape': (1,)}",
        "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), 'extra': 1}",
        "{'descr': '<f8', 'descr': '<f8', 'fortran_order': False, 'shape': (1,)}",
        "{'descr': '<f8', 'fortran_order': False, 'shape': (1)}",
        "{'descr': '<f8', 'fortran_order': False, 'shape': [1]}",
        "{'descr': '<f8', 'fortran_order': 0, 'shape': (1,)}",
        "{'descr': '<f8', 'fortran_order': False, 'shape': (-1,)}",
        "{'descr': '<f8', 'fortran_order': False, 'shape': (99999999999999999999999,)}",
        "{'descr': '<f8, 'fortran_order': False, 'shape': (1,)}",
        "{'descr': '<f8' 'fortran_order': False, 'shape': (1,)}",
        "{'descr': '<f8', 'fortran_order': False, 'shape': (1,)} junk",
        "{'descr': '<f8', 'fortran_order': False, 'shape': (1,),,}",
        "{'descr': 'zz', 'fortran_order': False, 'shape': (1,)}",
        "{'descr': '', 'fortran_order': False, 'shape': (1,)}",
        "",
    ];
    for h in bad {
        match parse(&npy(1, h, &data)) {
            Err(Error::Corrupt { detail, .. }) => {
                assert!(
                    detail.contains("header") || detail.contains("dtype"),
                    "{h}: {detail}"
                )
            }
            Err(Error::Unsupported { .. }) if h.contains("zz") => {}
            other => panic!("{h:?}: expected Corrupt, got {other:?}"),
        }
    }
}

#[test]
fn unsupported_dtypes_name_the_member() {
    let complex = npy(1, &header("<c16", false, "(1,)"), &[0; 16]);
    let z = zip_of(&[("coeffs.npy", &complex, false)]);
    let d = unsupported_detail(parse_npz(Path::new(FILE), &z).unwrap_err());
    assert!(d.contains("member 'coeffs'") && d.contains("<c16"), "{d}");

    let structured = npy(
        1,
        "{'descr': [('x', '<f8')], 'fortran_order': False, 'shape': (1,), }",
        &[0; 8],
    );
    let z = zip_of(&[("rec.npy", &structured, false)]);
    let e = parse_npz(Path::new(FILE), &z).unwrap_err();
    assert!(
        e.to_string().contains("member 'rec'") && e.to_string().contains("structured"),
        "{e}"
    );
}

#[test]
fn npz_member_size_mismatch_names_file_member_and_byte_counts() {
    let bytes = npy(1, &header("<f8", false, "(10, 3)"), &le_f64(&[0.0; 29]));
    let z = zip_of(&[("poses.npy", &bytes, true)]);
    let d = corrupt_detail(parse_npz(Path::new(FILE), &z).unwrap_err(), FILE, "npz");
    assert!(d.contains("member 'poses'"), "{d}");
    assert!(d.contains("240") && d.contains("232"), "{d}");
}

#[test]
fn zip_member_not_ending_in_npy_is_rejected() {
    let z = zip_of(&[("readme.txt", b"hello", false)]);
    let d = corrupt_detail(parse_npz(Path::new(FILE), &z).unwrap_err(), FILE, "npz");
    assert!(d.contains("readme.txt"), "{d}");
}

#[test]
fn non_zip_bytes_are_corrupt_npz() {
    for bytes in [&b""[..], b"PK\x03\x04garbage", &[0u8; 100]] {
        corrupt_detail(parse_npz(Path::new(FILE), bytes).unwrap_err(), FILE, "npz");
    }
}

#[test]
fn zip_lying_about_uncompressed_size_is_corrupt() {
    let member = encode_npy(&[1], NpyData::F64(&[1.0])).unwrap();
    let honest = zip_of(&[("a.npy", &member, false)]);
    for lie in [
        u32::MAX - 1,
        member.len() as u32 + 1,
        member.len() as u32 - 1,
    ] {
        let mut z = honest.clone();
        // Rewrite the uncompressed size in the local and central headers.
        let sig_local = z.windows(4).position(|w| w == b"PK\x03\x04").unwrap();
        z[sig_local + 22..sig_local + 26].copy_from_slice(&lie.to_le_bytes());
        let sig_central = z.windows(4).position(|w| w == b"PK\x01\x02").unwrap();
        z[sig_central + 24..sig_central + 28].copy_from_slice(&lie.to_le_bytes());
        match parse_npz(Path::new(FILE), &z) {
            Err(Error::Corrupt { .. }) => {}
            other => panic!("size {lie}: expected Corrupt, got {other:?}"),
        }
    }
}

#[test]
fn read_npy_reports_missing_file_as_io_error() {
    let e = read_npy(Path::new("/nonexistent/dir/x.npy")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e:?}");
}

/// Deflated members are inflated whole by bodyport's own reader
/// (libdeflate), which checks the CRC-32 and the size the archive declares:
/// a damaged CRC and a damaged stream are corrupt files naming the member,
/// and an intact deflated member reads back exactly. Float64 members (C and
/// Fortran order) are inflated into their final buffer, other dtypes
/// through the general payload reader; both paths are checked.
#[test]
fn deflated_members_are_checked_against_their_crc_and_size() {
    let values: Vec<f64> = (0..5000).map(|i| (i as f64 * 0.37).sin()).collect();
    let ints: Vec<i64> = (0..5000).map(|i| (i * 7919) % 1000 - 500).collect();
    let le_i64: Vec<u8> = ints.iter().flat_map(|x| x.to_le_bytes()).collect();
    // C order, Fortran order (5000 = 50 x 100) and int64 (the general path).
    let c_order = encode_npy(&[5000], NpyData::F64(&values)).unwrap();
    let fortran = npy(1, &header("<f8", true, "(50, 100)"), &le_f64(&values));
    let int64 = npy(1, &header("<i8", false, "(5000,)"), &le_i64);
    let mut transposed = vec![0.0; 5000];
    for i in 0..50 {
        for j in 0..100 {
            transposed[i * 100 + j] = values[j * 50 + i];
        }
    }
    for (what, member, expect) in [
        ("float64", &c_order, ArrayData::Float(values.clone())),
        (
            "float64 Fortran order",
            &fortran,
            ArrayData::Float(transposed),
        ),
        ("int64", &int64, ArrayData::Int(ints.clone())),
    ] {
        let honest = zip_of(&[("a.npy", member, true)]);
        let map = parse_npz(Path::new(FILE), &honest).unwrap();
        match &map.entries["a"] {
            Entry::Dense(Array { data, .. }) => assert!(data == &expect, "{what}: values differ"),
            other => panic!("{what}: {other:?}"),
        }
        for (damage, z) in damaged(&honest) {
            match parse_npz(Path::new(FILE), &z) {
                Err(Error::Corrupt { detail, .. }) => {
                    assert!(detail.contains("'a'"), "{what}, {damage}: {detail}")
                }
                other => panic!("{what}, {damage}: expected Corrupt, got {other:?}"),
            }
        }
    }
}

/// Copies of a one-member zip with a damaged CRC-32 (in both headers) and
/// with damaged member data.
fn damaged(honest: &[u8]) -> Vec<(&'static str, Vec<u8>)> {
    let central = honest.windows(4).position(|w| w == b"PK\x01\x02").unwrap();
    let local = honest.windows(4).position(|w| w == b"PK\x03\x04").unwrap();
    // not a tolerance: offsets of the CRC-32 in the local and central headers.
    let (crc_local, crc_central) = (local + 14, central + 16);
    let mut bad_crc = honest.to_vec();
    for at in [crc_local, crc_central] {
        bad_crc[at] ^= 0xff;
    }
    // The member data starts after the 30-byte local header, the name and the extra field.
    let name_len = u16::from_le_bytes([honest[local + 26], honest[local + 27]]) as usize;
    let extra_len = u16::from_le_bytes([honest[local + 28], honest[local + 29]]) as usize;
    let data = local + 30 + name_len + extra_len;
    let mut bad_stream = honest.to_vec();
    for b in &mut bad_stream[data + 200..data + 260] {
        *b ^= 0x5a;
    }
    vec![("CRC", bad_crc), ("stream", bad_stream)]
}

/// Stored members are read by offset, straight into their final buffers
/// (from the file on Unix for `read_npz`, from memory for `parse_npz`),
/// with the CRC-32 the archive declares checked: they read back exactly,
/// and a damaged CRC or damaged data is a corrupt file naming the member,
/// both ways.
#[test]
fn stored_members_are_checked_against_their_crc_from_memory_and_from_the_file() {
    // not a tolerance: a small member, and one of 4.8 MB (read in parallel parts).
    for n in [5000, 600_000] {
        stored_member_is_checked(n);
    }
}

fn stored_member_is_checked(n: usize) {
    let values: Vec<f64> = (0..n).map(|i| (i as f64 * 0.23).sin()).collect();
    let member = encode_npy(&[n], NpyData::F64(&values)).unwrap();
    let honest = zip_of(&[("a.npy", &member, false)]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.npz");
    std::fs::write(&path, &honest).unwrap();
    for map in [
        parse_npz(Path::new(FILE), &honest).unwrap(),
        read_npz(&path).unwrap(),
    ] {
        match &map.entries["a"] {
            Entry::Dense(Array {
                data: ArrayData::Float(v),
                ..
            }) => assert!(v == &values, "values differ"),
            other => panic!("{other:?}"),
        }
    }
    for (damage, z) in damaged(&honest) {
        std::fs::write(&path, &z).unwrap();
        for (how, r) in [
            ("memory", parse_npz(Path::new(FILE), &z)),
            ("file", read_npz(&path)),
        ] {
            match r {
                Err(Error::Corrupt { detail, .. }) => {
                    assert!(detail.contains("'a'"), "{damage}, {how}: {detail}")
                }
                other => panic!("{damage}, {how}: expected Corrupt, got {other:?}"),
            }
        }
    }
}

/// A model file's float32 bases stay float32 (`read_npz_model`): a
/// float32 member, deflated or stored (small, or large enough to be read in
/// parallel parts), is read straight into its final buffer, read back
/// exactly, and a damaged CRC or member is a corrupt file naming it.
#[test]
fn float32_members_kept_as_stored_are_checked() {
    use bodyport::model::arrays::OwnedFloats;
    use bodyport::model::npy::read_npz_model;
    // not a tolerance: member sizes (the large one is 4.8 MB).
    for (deflate, n) in [(true, 6000), (false, 6000), (false, 1_200_000)] {
        let values: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
        let bytes: Vec<u8> = values.iter().flat_map(|x| x.to_le_bytes()).collect();
        let member = npy(1, &header("<f4", false, &format!("({}, 3)", n / 3)), &bytes);
        let honest = zip_of(&[("posedirs.npy", &member, deflate)]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.npz");
        std::fs::write(&path, &honest).unwrap();
        let mut map = read_npz_model(&path, &["posedirs"]).unwrap();
        let (shape, data) = map.take_floats("posedirs", "(V, 3)", |_| true).unwrap();
        assert_eq!(shape, [n / 3, 3]);
        match data {
            OwnedFloats::F32(v) => assert!(v == values, "{n}: values differ"),
            OwnedFloats::F64(_) => panic!("{n}: widened to f64"),
        }
        for (damage, z) in damaged(&honest) {
            std::fs::write(&path, &z).unwrap();
            match read_npz_model(&path, &["posedirs"]) {
                Err(Error::Corrupt { detail, .. }) => {
                    assert!(
                        detail.contains("'posedirs'"),
                        "{deflate} {n}, {damage}: {detail}"
                    )
                }
                other => panic!("{deflate} {n}, {damage}: expected Corrupt, got {other:?}"),
            }
        }
    }
}

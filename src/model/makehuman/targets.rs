//! MakeHuman shape targets (`*.target.gz`): gzip-compressed text, one
//! `index dx dy dz` line per moved vertex, in the base mesh's frame and
//! units (decimetres, Y-up), indexing the full OBJ mesh.

use std::io::Read;
use std::path::Path;

use super::obj::METRES_PER_UNIT;
use crate::error::{Error, Result};
use crate::model::limits::Limits;

/// A sparse vertex offset field over the full mesh, in metres.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Target {
    /// Full-mesh vertex indices, increasing (repeated lines are summed).
    pub index: Vec<usize>,
    /// Offset of each listed vertex.
    pub offset: Vec<[f64; 3]>,
}

/// Read one target; `n_verts` is the full mesh's vertex count. The
/// decompressed text is bounded by the text limit of
/// [`crate::model::limits`].
pub(crate) fn read_target(path: &Path, n_verts: usize) -> Result<Target> {
    read_target_with(path, n_verts, Limits::from_env()?)
}

/// [`read_target`] under explicit limits.
pub(crate) fn read_target_with(path: &Path, n_verts: usize, limits: Limits) -> Result<Target> {
    let bytes = crate::io::read_input(path, limits.file)?;
    let mut raw = Vec::new();
    flate2::read::GzDecoder::new(bytes.as_slice())
        .take(limits.text.saturating_add(1))
        .read_to_end(&mut raw)
        .map_err(|e| Error::Corrupt {
            path: path.to_path_buf(),
            format: "gzip target",
            detail: e.to_string(),
        })?;
    Limits::check(
        path,
        "the decompressed target",
        raw.len() as u64,
        limits.text,
    )?;
    let text = String::from_utf8(raw).map_err(|e| Error::Corrupt {
        path: path.to_path_buf(),
        format: "MakeHuman target",
        detail: format!("not UTF-8 text: {e}"),
    })?;
    parse_target(path, &text, n_verts)
}

/// Parse the text of a target; `path` names it in errors.
pub(crate) fn parse_target(path: &Path, text: &str, n_verts: usize) -> Result<Target> {
    let mut t = Target::default();
    for (lineno, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = || Error::Corrupt {
            path: path.to_path_buf(),
            format: "MakeHuman target",
            detail: format!(
                "line {}: expected 'index dx dy dz' with index < {n_verts}, found '{}'",
                lineno + 1,
                crate::model::npy::quote_short(line)
            ),
        };
        let mut it = line.split_whitespace();
        let idx: usize = it.next().and_then(|s| s.parse().ok()).ok_or_else(bad)?;
        let mut d = [0.0; 3];
        for c in &mut d {
            let x: f64 = it.next().and_then(|s| s.parse().ok()).ok_or_else(bad)?;
            if !x.is_finite() {
                return Err(bad());
            }
            *c = x * METRES_PER_UNIT;
        }
        if idx >= n_verts || it.next().is_some() {
            return Err(bad());
        }
        t.index.push(idx);
        t.offset.push(d);
    }
    if t.index.windows(2).any(|w| w[0] >= w[1]) {
        let mut pairs: Vec<(usize, [f64; 3])> = t.index.into_iter().zip(t.offset).collect();
        pairs.sort_by_key(|p| p.0);
        let mut merged = Target::default();
        for (i, d) in pairs {
            if merged.index.last() == Some(&i) {
                let last = merged.offset.len() - 1;
                (0..3).for_each(|c| merged.offset[last][c] += d[c]);
            } else {
                merged.index.push(i);
                merged.offset.push(d);
            }
        }
        t = merged;
    }
    Ok(t)
}

impl Target {
    /// Mean offset of the vertices `set` (full-mesh indices).
    pub fn mean_offset(&self, set: &[usize]) -> [f64; 3] {
        let mut s = [0.0; 3];
        if set.is_empty() {
            return s;
        }
        for v in set {
            if let Ok(k) = self.index.binary_search(v) {
                (0..3).for_each(|c| s[c] += self.offset[k][c]);
            }
        }
        s.map(|x| x / set.len() as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_lines_are_scaled_to_metres() {
        let t = parse_target(Path::new("t"), "# c\n3 1 -2 .5\n\n0 0 0 10\n", 4).unwrap();
        // Entries come out sorted by vertex.
        assert_eq!(t.index, vec![0, 3]);
        assert_eq!(t.offset[1], [0.1, -0.2, 0.05]);
        assert_eq!(t.offset[0], [0.0, 0.0, 1.0]);
    }

    #[test]
    fn target_entries_are_sorted_and_repeats_summed() {
        let t = parse_target(Path::new("t"), "3 1 0 0\n1 0 1 0\n3 1 0 0\n", 4).unwrap();
        assert_eq!(t.index, vec![1, 3]);
        assert!((t.offset[1][0] - 0.2).abs() < 1e-15);
        assert!((t.mean_offset(&[1, 3])[1] - 0.05).abs() < 1e-15);
    }

    #[test]
    fn target_bomb_is_refused_at_the_text_limit() {
        use std::io::Write;
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("bomb.target.gz");
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        for _ in 0..200_000 {
            gz.write_all(b"0 0.1 0.1 0.1\n").unwrap();
        }
        std::fs::write(&path, gz.finish().unwrap()).unwrap();
        let limits = Limits {
            text: 1 << 20,
            ..Limits::default()
        };
        match read_target_with(&path, 4, limits) {
            Err(Error::Unsupported { detail, .. }) => assert!(detail.contains("limit"), "{detail}"),
            other => panic!("expected the text limit, got {other:?}"),
        }
        // The same file under the default limits is read (and summed).
        let t = read_target_with(&path, 4, Limits::default()).unwrap();
        assert_eq!(t.index, vec![0]);
    }

    #[test]
    fn target_rejects_out_of_range_index_and_short_lines() {
        assert!(parse_target(Path::new("t"), "4 1 1 1\n", 4).is_err());
        assert!(parse_target(Path::new("t"), "1 1 1\n", 4).is_err());
        assert!(parse_target(Path::new("t"), "1 1 1 x\n", 4).is_err());
    }
}

//! USD names: prim identifiers and UsdSkel joint paths built from the
//! model's joint, morph and clip names, which may hold any characters.

use std::collections::HashSet;

use crate::error::{Error, Result};
use crate::rig::Skeleton;

/// A valid ASCII USD identifier (`[A-Za-z_][A-Za-z0-9_]*`) close to `name`.
pub fn identifier(name: &str) -> String {
    let mut s: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    if s.is_empty() || s.as_bytes()[0].is_ascii_digit() {
        s.insert(0, '_');
    }
    s
}

/// Identifiers for `names`, made unique by `_2`, `_3`, ... suffixes.
pub fn unique_identifiers<'a>(names: impl IntoIterator<Item = &'a str>) -> Vec<String> {
    let mut used = HashSet::new();
    names
        .into_iter()
        .map(|n| {
            let base = identifier(n);
            let mut id = base.clone();
            let mut i = 2;
            while !used.insert(id.clone()) {
                id = format!("{base}_{i}");
                i += 1;
            }
            id
        })
        .collect()
}

/// UsdSkel joint paths ("pelvis/left_hip/left_knee"), unique among
/// siblings; fails unless every parent comes before its children.
pub fn joint_paths(skeleton: &Skeleton) -> Result<Vec<String>> {
    let mut paths: Vec<String> = Vec::with_capacity(skeleton.names.len());
    let mut used = HashSet::new();
    for (k, (name, parent)) in skeleton.names.iter().zip(&skeleton.parents).enumerate() {
        let prefix = match *parent {
            None => String::new(),
            Some(p) if p < k => format!("{}/", paths[p]),
            Some(p) => {
                return Err(Error::Usage(format!(
                    "internal: joint {k} ('{name}') has parent {p}, which does not come before it \
                     (UsdSkel needs parents before children)"
                )))
            }
        };
        let base = identifier(name);
        let mut leaf = base.clone();
        let mut i = 2;
        while !used.insert(format!("{prefix}{leaf}")) {
            leaf = format!("{base}_{i}");
            i += 1;
        }
        paths.push(format!("{prefix}{leaf}"));
    }
    Ok(paths)
}

/// A USD string literal (quotes and backslashes escaped).
pub fn quote(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\x{:02x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn identifier_replaces_invalid_characters_and_leading_digits() {
        assert_eq!(identifier("upperarm01.L"), "upperarm01_L");
        assert_eq!(identifier("3rd joint"), "_3rd_joint");
        assert_eq!(identifier(""), "_");
        assert_eq!(identifier("pelvis"), "pelvis");
    }

    #[test]
    fn unique_identifiers_suffix_collisions() {
        assert_eq!(
            unique_identifiers(["a.b", "a_b", "a-b"]),
            vec!["a_b", "a_b_2", "a_b_3"]
        );
    }

    #[test]
    fn joint_paths_follow_parents_and_reject_children_first() {
        let sk = Skeleton {
            names: vec!["pelvis".into(), "hip".into(), "knee".into(), "hip".into()],
            parents: vec![None, Some(0), Some(1), Some(0)],
            bind_joints: vec![Vector3::zeros(); 4],
        };
        assert_eq!(
            joint_paths(&sk).unwrap(),
            vec!["pelvis", "pelvis/hip", "pelvis/hip/knee", "pelvis/hip_2"]
        );
        let bad = Skeleton {
            parents: vec![None, Some(2), Some(0), Some(0)],
            ..sk
        };
        assert!(joint_paths(&bad).is_err());
    }

    #[test]
    fn quote_escapes() {
        assert_eq!(quote("a\"b\\c"), "\"a\\\"b\\\\c\"");
    }
}

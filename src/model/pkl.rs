//! SMPL / SMPL-H / MANO `.pkl` files (chumpy pickles) into an [`ArrayMap`].
//!
//! The pickle is parsed by [`super::pickle`] (never executed); this module
//! gives the top-level dict's values their meaning:
//!
//! - NumPy arrays → [`Entry::Dense`] (object arrays are skipped);
//! - `chumpy.ch.Ch` → its `state['x']` as [`Entry::Dense`];
//! - `chumpy.reordering.Select` → `a.ravel()[idxs].reshape(preferred_shape)`
//!   as [`Entry::Dense`] (MANO's `shapedirs`);
//! - `scipy.sparse.csc_matrix` → [`Entry::Sparse`];
//! - `str` / `bytes` → [`Entry::Str`];
//! - numbers and (nested, rectangular) lists or tuples of numbers →
//!   [`Entry::Dense`];
//! - anything else (dicts such as `pose_training_info`, sets, `None`) is
//!   skipped, as are entries whose key is not a string.

use std::path::Path;

use super::arrays::{Array, ArrayData, ArrayMap, CscMatrix, Entry};
use super::pickle::{Global, NodeId, Pickle, Value, MAX_DEPTH};
use crate::error::Result;

/// Read the top-level dict of a model pickle as named arrays.
pub fn read_pkl(path: &Path) -> Result<ArrayMap> {
    let limits = super::limits::Limits::from_env()?;
    let bytes = crate::io::map_input(path, limits.file)?;
    pkl_from_bytes(path, &bytes)
}

/// Parse the bytes of a model pickle; `path` names the file in errors.
pub fn pkl_from_bytes(path: &Path, bytes: &[u8]) -> Result<ArrayMap> {
    let p = Pickle::parse(path, bytes)?;
    let Value::Dict(items) = p.get(p.root()) else {
        return Err(p.bad(
            "<top level>",
            "a dict of named arrays",
            p.get(p.root()).kind(),
        ));
    };
    let mut map = ArrayMap::new(path);
    for &(k, v) in items {
        let Some(key) = p.key_string(k) else {
            continue;
        };
        p.charge(key.len(), &key)?;
        // A later duplicate key replaces the earlier one, as in Python.
        match entry(&p, v, &key)? {
            Some(e) => {
                map.entries.insert(key, e);
            }
            None => {
                map.entries.remove(&key);
            }
        }
    }
    Ok(map)
}

/// The entry for one top-level value, or `None` to skip it.
fn entry(p: &Pickle, id: NodeId, key: &str) -> Result<Option<Entry>> {
    Ok(match p.get(id) {
        Value::Str(s) => {
            p.charge(s.len(), key)?;
            p.text(id).map(Entry::Str)
        }
        Value::Bytes(b) => {
            p.charge(b.len(), key)?;
            p.text(id).map(Entry::Str)
        }
        Value::Object {
            class: Global::CscMatrix,
            ..
        } => Some(Entry::Sparse(csc(p, id, key)?)),
        _ => dense(p, id, key, 0)?.map(Entry::Dense),
    })
}

/// A dense array from an ndarray, a chumpy object, a number or a list of
/// numbers; `None` for values that are not arrays (or are object arrays).
fn dense(p: &Pickle, id: NodeId, key: &str, depth: usize) -> Result<Option<Array>> {
    if depth > MAX_DEPTH {
        return Err(p.bad(
            key,
            format!("objects nested at most {MAX_DEPTH} deep"),
            "deeper nesting",
        ));
    }
    match p.get(id) {
        Value::Object {
            class: Global::Reconstruct | Global::Scalar | Global::FromBuffer,
            ..
        } => p.ndarray(id, key),
        Value::Object {
            class: Global::Ch,
            state,
            ..
        } => {
            let st = state_dict(p, *state, key, "chumpy.ch.Ch")?;
            let x = p
                .dict_get(st, "x")
                .ok_or_else(|| p.bad(key, "a chumpy Ch with its value 'x'", "a Ch without 'x'"))?;
            dense(p, x, key, depth + 1)
        }
        Value::Object {
            class: Global::Select,
            state,
            ..
        } => select(p, *state, key, depth).map(Some),
        Value::Int(_) | Value::Bool(_) | Value::Float(_) | Value::Tuple(_) | Value::List(_) => {
            numbers(p, id, key)
        }
        _ => Ok(None),
    }
}

/// The `BUILD` state of an object as a dict node. A `(dict, slots)` pair
/// counts as its dict.
fn state_dict(p: &Pickle, state: Option<NodeId>, key: &str, class: &str) -> Result<NodeId> {
    let expected = format!("a {class} object with a state dict");
    let s = state.ok_or_else(|| p.bad(key, &expected, "an object without state"))?;
    match p.get(s) {
        Value::Dict(_) => Ok(s),
        Value::Tuple(t) if t.len() == 2 && matches!(p.get(t[0]), Value::Dict(_)) => Ok(t[0]),
        other => Err(p.bad(key, expected, format!("state {}", other.kind()))),
    }
}

fn field(p: &Pickle, dict: NodeId, name: &str, key: &str, class: &str) -> Result<NodeId> {
    p.dict_get(dict, name).ok_or_else(|| {
        p.bad(
            key,
            format!("a {class} with '{name}' in its state"),
            format!("no '{name}'"),
        )
    })
}

/// `chumpy.reordering.Select`: `a.ravel()[idxs].reshape(preferred_shape)`.
fn select(p: &Pickle, state: Option<NodeId>, key: &str, depth: usize) -> Result<Array> {
    const CLASS: &str = "chumpy Select";
    let st = state_dict(p, state, key, CLASS)?;
    let a = field(p, st, "a", key, CLASS)?;
    let a = dense(p, a, key, depth + 1)?
        .ok_or_else(|| p.bad(key, "a Select of a numeric array", "a non-numeric 'a'"))?;
    let idxs = field(p, st, "idxs", key, CLASS)?;
    let idxs = int_array(p, idxs, key, depth, "Select 'idxs'")?;
    let shape = match p.dict_get(st, "preferred_shape") {
        Some(s) if *p.get(s) != Value::None => match p.get(s) {
            Value::Object { .. } => int_array(p, s, key, depth, "Select 'preferred_shape'")?
                .into_iter()
                .map(|d| usize::try_from(d).ok())
                .collect::<Option<Vec<_>>>()
                .ok_or_else(|| {
                    p.bad(
                        key,
                        "a non-negative preferred_shape",
                        "a negative dimension",
                    )
                })?,
            _ => p.shape(s, key)?,
        },
        // Without a preferred shape the selection stays flat.
        _ => vec![idxs.len()],
    };
    if shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d)) != Some(idxs.len()) {
        return Err(p.bad(
            key,
            format!(
                "a Select whose preferred_shape {} holds its {} indices",
                super::arrays::shape_str(&shape),
                idxs.len()
            ),
            "another element count",
        ));
    }
    let n = a.len();
    p.charge(idxs.len(), key)?;
    if let Some(&i) = idxs.iter().find(|&&i| i < 0 || i as usize >= n) {
        return Err(p.bad(
            key,
            format!("Select indices into the {n} elements of 'a'"),
            format!("index {i}"),
        ));
    }
    let data = match &a.data {
        ArrayData::Float(v) => ArrayData::Float(idxs.iter().map(|&i| v[i as usize]).collect()),
        ArrayData::Int(v) => ArrayData::Int(idxs.iter().map(|&i| v[i as usize]).collect()),
        ArrayData::Text(v) => {
            ArrayData::Text(idxs.iter().map(|&i| v[i as usize].clone()).collect())
        }
    };
    Ok(Array { shape, data })
}

/// An integer array (flattened) from any array-like value.
fn int_array(p: &Pickle, id: NodeId, key: &str, depth: usize, what: &str) -> Result<Vec<i64>> {
    match dense(p, id, key, depth + 1)? {
        Some(Array {
            data: ArrayData::Int(v),
            ..
        }) => Ok(v),
        Some(a) => Err(p.bad(key, format!("{what} as integers"), a.describe())),
        None => Err(p.bad(key, format!("{what} as an integer array"), p.get(id).kind())),
    }
}

/// `scipy.sparse.csc_matrix` from its `BUILD` state dict; unknown keys
/// (`maxprint`, `_has_sorted_indices`, ...) are ignored.
fn csc(p: &Pickle, id: NodeId, key: &str) -> Result<CscMatrix> {
    const CLASS: &str = "scipy csc_matrix";
    let Value::Object { state, .. } = p.get(id) else {
        return Err(p.bad(key, "a csc_matrix", p.get(id).kind()));
    };
    let st = state_dict(p, *state, key, CLASS)?;
    // Old SciPy kept the shape under 'shape'.
    let shape = p
        .dict_get(st, "_shape")
        .or_else(|| p.dict_get(st, "shape"))
        .ok_or_else(|| p.bad(key, "a csc_matrix with '_shape'", "no '_shape'"))?;
    let shape = match p.shape(shape, key)?[..] {
        [r, c] => (r, c),
        ref s => return Err(p.bad(key, "a 2-d csc_matrix shape", super::arrays::shape_str(s))),
    };
    let data = field(p, st, "data", key, CLASS)?;
    let data = match dense(p, data, key, 1)? {
        Some(Array {
            data: ArrayData::Float(v),
            ..
        }) => v,
        Some(Array {
            data: ArrayData::Int(v),
            ..
        }) => v.into_iter().map(|x| x as f64).collect(),
        _ => {
            return Err(p.bad(
                key,
                "csc_matrix 'data' as a numeric array",
                p.get(data).kind(),
            ))
        }
    };
    let indices = field(p, st, "indices", key, CLASS)?;
    let indices = int_array(p, indices, key, 0, "csc_matrix 'indices'")?;
    let indptr = field(p, st, "indptr", key, CLASS)?;
    let indptr = int_array(p, indptr, key, 0, "csc_matrix 'indptr'")?;
    if indptr.len() != shape.1 + 1 || indices.len() != data.len() {
        return Err(p.bad(
            key,
            format!(
                "a csc_matrix with {} column offsets and as many row indices as values",
                shape.1 + 1
            ),
            format!(
                "{} offsets, {} indices, {} values",
                indptr.len(),
                indices.len(),
                data.len()
            ),
        ));
    }
    Ok(CscMatrix {
        shape,
        data,
        indices,
        indptr,
    })
}

/// A number or a rectangular nest of lists/tuples of numbers as an array
/// (floats if any element is a float). `None` when the value is not such a
/// nest (ragged, or holding non-numbers).
fn numbers(p: &Pickle, id: NodeId, key: &str) -> Result<Option<Array>> {
    struct Walk<'p, 'a> {
        p: &'p Pickle<'a>,
        shape: Vec<usize>,
        leaf_level: Option<usize>,
        ints: Vec<i64>,
        floats: Vec<f64>,
        any_float: bool,
        budget: usize,
    }
    impl Walk<'_, '_> {
        /// `Ok(false)`: not a rectangular nest of numbers.
        fn visit(&mut self, id: NodeId, level: usize) -> std::result::Result<bool, ()> {
            if self.budget == 0 {
                return Err(());
            }
            self.budget -= 1;
            let (i, f) = match self.p.get(id) {
                Value::Tuple(items) | Value::List(items) => {
                    if level >= MAX_DEPTH || self.leaf_level.is_some_and(|l| level >= l) {
                        return Ok(false);
                    }
                    match self.shape.get(level) {
                        Some(&n) if n != items.len() => return Ok(false),
                        Some(_) => {}
                        None => self.shape.push(items.len()),
                    }
                    for &item in items {
                        if !self.visit(item, level + 1)? {
                            return Ok(false);
                        }
                    }
                    if items.is_empty() && self.shape.len() > level + 1 {
                        return Ok(false);
                    }
                    return Ok(true);
                }
                Value::Int(i) => match i64::try_from(*i) {
                    Ok(i) => (i, i as f64),
                    Err(_) => return Ok(false),
                },
                Value::Bool(b) => (*b as i64, *b as i64 as f64),
                Value::Float(x) => {
                    self.any_float = true;
                    (0, *x)
                }
                _ => return Ok(false),
            };
            match self.leaf_level {
                None if level == self.shape.len() => self.leaf_level = Some(level),
                Some(l) if l == level => {}
                _ => return Ok(false),
            }
            self.ints.push(i);
            self.floats.push(f);
            Ok(true)
        }
    }
    let mut w = Walk {
        p,
        shape: Vec::new(),
        leaf_level: None,
        ints: Vec::new(),
        floats: Vec::new(),
        any_float: false,
        // Shared memo references could make a small pickle describe a huge
        // nest: the walk draws on the pickle's budget.
        budget: p.budget_left(),
    };
    let start = w.budget;
    let found = w.visit(id, 0);
    p.charge(start - w.budget, key)?;
    match found {
        Ok(true) => {}
        Ok(false) => return Ok(None),
        Err(()) => {
            return Err(p.bad(
                key,
                "a list of numbers that fits the file size",
                "shared references that expand to more",
            ))
        }
    }
    let data = if w.any_float || w.ints.is_empty() {
        ArrayData::Float(w.floats)
    } else {
        ArrayData::Int(w.ints)
    };
    Ok(Some(Array {
        shape: w.shape,
        data,
    }))
}

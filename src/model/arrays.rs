//! The neutral container every model and clip reader produces: named
//! arrays as they were stored, before any meaning is given to them.
//! Pickle and npz readers fill an [`ArrayMap`]; one builder
//! ([`crate::model::BodyModel::from_arrays`]) turns it into a model, so the
//! rules about keys and shapes live in one place.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Element data of a dense array, in C (row-major) order.
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayData {
    /// Any floating-point dtype, widened to f64.
    Float(Vec<f64>),
    /// Any integer or boolean dtype, widened to i64 (u64 values above
    /// `i64::MAX`, such as SMPL's root parent 4294967295 stored as u32, fit).
    Int(Vec<i64>),
    /// Fixed-width strings (`<U`, `|S`), one per element, decoded as
    /// UTF-8 or Latin-1.
    Text(Vec<String>),
}

/// A dense n-dimensional array in C order.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    /// Dimensions; empty for a 0-d array.
    pub shape: Vec<usize>,
    /// Elements, `shape.iter().product()` of them.
    pub data: ArrayData,
}

impl Array {
    /// Number of elements.
    pub fn len(&self) -> usize {
        match &self.data {
            ArrayData::Float(v) => v.len(),
            ArrayData::Int(v) => v.len(),
            ArrayData::Text(v) => v.len(),
        }
    }

    /// True when the array has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Short description for error messages, e.g. `float array (6890, 3)`.
    pub fn describe(&self) -> String {
        let kind = match self.data {
            ArrayData::Float(_) => "float",
            ArrayData::Int(_) => "integer",
            ArrayData::Text(_) => "text",
        };
        format!("{kind} array {}", shape_str(&self.shape))
    }
}

/// A sparse matrix in compressed sparse column form, as scipy stores it.
#[derive(Debug, Clone, PartialEq)]
pub struct CscMatrix {
    /// (rows, cols).
    pub shape: (usize, usize),
    /// Non-zero values.
    pub data: Vec<f64>,
    /// Row index of each value.
    pub indices: Vec<i64>,
    /// Column start offsets into `data`, `cols + 1` of them.
    pub indptr: Vec<i64>,
}

/// One stored value.
#[derive(Debug, Clone, PartialEq)]
pub enum Entry {
    /// A dense array.
    Dense(Array),
    /// A scipy sparse matrix.
    Sparse(CscMatrix),
    /// A plain string (pickled `str`/`bytes`, e.g. `bs_style`).
    Str(String),
}

impl Entry {
    fn describe(&self) -> String {
        match self {
            Entry::Dense(a) => a.describe(),
            Entry::Sparse(m) => format!("sparse matrix ({}, {})", m.shape.0, m.shape.1),
            Entry::Str(s) => format!("string {s:?}"),
        }
    }
}

/// f32 values widened to f64 (exactly), in parallel.
pub(crate) fn widen(data: &[f32]) -> Vec<f64> {
    use rayon::prelude::*;
    data.par_iter().map(|&x| x as f64).collect()
}

/// Index of the first value failing `ok`, scanning blocks in parallel (a
/// per-element parallel search costs more than the scan itself).
pub(crate) fn first_index<T: Sync>(vals: &[T], ok: impl Fn(&T) -> bool + Sync) -> Option<usize> {
    use rayon::prelude::*;
    // not a tolerance: values per parallel task.
    const BLOCK: usize = 1 << 16;
    vals.par_chunks(BLOCK)
        .enumerate()
        // A fold without early exit, so the block's test vectorises; the
        // position is looked for only in the first failing block.
        .find_first(|(_, c)| !c.iter().fold(true, |all, x| all & ok(x)))
        .and_then(|(b, c)| c.iter().position(|x| !ok(x)).map(|i| b * BLOCK + i))
}

/// Format a shape the way NumPy prints it.
pub fn shape_str(shape: &[usize]) -> String {
    match shape {
        [] => "()".to_string(),
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Named arrays read from one file; every accessor reports errors against
/// that file.
#[derive(Debug, Clone)]
pub struct ArrayMap {
    /// The file the entries came from.
    pub path: PathBuf,
    /// Entries by key. Readers leave out what they skip (object arrays).
    pub entries: BTreeMap<String, Entry>,
    /// float32 members the model reader keeps as stored (the bases, see
    /// [`crate::model::npy::read_npz_model`]); absent from `entries`, seen by
    /// [`ArrayMap::has`] and the float accessors (widened on request).
    float32: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

/// A float array taken out of an [`ArrayMap`] in its stored precision.
#[derive(Debug, Clone)]
pub enum OwnedFloats {
    /// Stored as float32 (kept, not widened).
    F32(Vec<f32>),
    /// Stored as float64 (or another dtype, widened).
    F64(Vec<f64>),
}

/// A borrowed float array with its shape.
#[derive(Debug, Clone, Copy)]
pub struct FloatView<'a> {
    /// Dimensions.
    pub shape: &'a [usize],
    /// Elements in C order.
    pub data: &'a [f64],
}

impl ArrayMap {
    /// An empty map for `path`.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        ArrayMap {
            path: path.into(),
            entries: BTreeMap::new(),
            float32: BTreeMap::new(),
        }
    }

    /// The file these entries came from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// True if `key` is present.
    pub fn has(&self, key: &str) -> bool {
        self.entries.contains_key(key) || self.float32.contains_key(key)
    }

    /// Keep a float32 member as stored (readers only).
    pub(crate) fn insert_f32(&mut self, key: String, shape: Vec<usize>, data: Vec<f32>) {
        self.float32.insert(key, (shape, data));
    }

    /// Take the float array `key` out of the map in its stored precision,
    /// checked like [`ArrayMap::floats`] (shape by `check`, every value
    /// finite and within float32's range). Integer arrays are converted.
    pub fn take_floats(
        &mut self,
        key: &str,
        expected: &str,
        check: impl Fn(&[usize]) -> bool,
    ) -> Result<(Vec<usize>, OwnedFloats)> {
        if let Some((shape, data)) = self.float32.remove(key) {
            self.check_floats(key, expected, &shape, &check, &data, |x| x.is_finite())?;
            return Ok((shape, OwnedFloats::F32(data)));
        }
        if let Some(Entry::Dense(Array {
            data: ArrayData::Float(_),
            ..
        })) = self.entries.get(key)
        {
            let Some(Entry::Dense(Array {
                shape,
                data: ArrayData::Float(data),
            })) = self.entries.remove(key)
            else {
                unreachable!("the entry was just seen")
            };
            self.check_floats(key, expected, &shape, &check, &data, |&x| {
                super::limits::fits_f32(x)
            })?;
            return Ok((shape, OwnedFloats::F64(data)));
        }
        let (shape, data) = self.floats(key, expected, check)?;
        Ok((shape, OwnedFloats::F64(data)))
    }

    /// The entry for `key`, or a [`Error::MissingKey`] saying what it should hold.
    pub fn get(&self, key: &str, expected: &str) -> Result<&Entry> {
        self.entries.get(key).ok_or_else(|| Error::MissingKey {
            path: self.path.clone(),
            key: key.to_string(),
            expected: expected.to_string(),
        })
    }

    /// A float array (integer arrays are converted), whose shape is checked
    /// by `check` (given the shape, returns whether it is acceptable).
    /// Non-finite values, and values beyond float32's range, are rejected.
    pub fn floats(
        &self,
        key: &str,
        expected: &str,
        check: impl Fn(&[usize]) -> bool,
    ) -> Result<(Vec<usize>, Vec<f64>)> {
        self.floats_view(key, expected, check)
            .map(|(s, d)| (s, d.into_owned()))
    }

    /// [`ArrayMap::floats`] without a copy: float arrays are borrowed.
    pub fn floats_view(
        &self,
        key: &str,
        expected: &str,
        check: impl Fn(&[usize]) -> bool,
    ) -> Result<(Vec<usize>, Cow<'_, [f64]>)> {
        if let Some((shape, data)) = self.float32.get(key) {
            self.check_floats(key, expected, shape, &check, data, |x| x.is_finite())?;
            return Ok((shape.clone(), Cow::Owned(widen(data))));
        }
        let entry = self.get(key, expected)?;
        let (shape, data): (Vec<usize>, Cow<'_, [f64]>) = match entry {
            Entry::Dense(Array {
                shape,
                data: ArrayData::Float(v),
            }) => (shape.clone(), Cow::Borrowed(v)),
            Entry::Dense(Array {
                shape,
                data: ArrayData::Int(v),
            }) => (
                shape.clone(),
                Cow::Owned(v.iter().map(|&x| x as f64).collect()),
            ),
            other => return Err(self.bad(key, expected, other.describe())),
        };
        // Every output holds f32: a value beyond its range would come out infinite.
        self.check_floats(key, expected, &shape, &check, &data, |&x| {
            super::limits::fits_f32(x)
        })?;
        Ok((shape, data))
    }

    /// Like [`ArrayMap::floats`] but `None` when the key is absent.
    pub fn floats_opt(
        &self,
        key: &str,
        expected: &str,
        check: impl Fn(&[usize]) -> bool,
    ) -> Result<Option<(Vec<usize>, Vec<f64>)>> {
        if self.has(key) {
            self.floats(key, expected, check).map(Some)
        } else {
            Ok(None)
        }
    }

    /// An integer array whose shape passes `check`. Float arrays holding
    /// whole numbers are accepted (some writers store faces as float).
    pub fn ints(
        &self,
        key: &str,
        expected: &str,
        check: impl Fn(&[usize]) -> bool,
    ) -> Result<(Vec<usize>, Vec<i64>)> {
        let entry = self.get(key, expected)?;
        let (shape, data) = match entry {
            Entry::Dense(Array {
                shape,
                data: ArrayData::Int(v),
            }) => (shape.clone(), v.clone()),
            Entry::Dense(Array {
                shape,
                data: ArrayData::Float(v),
            }) if v.iter().all(|x| x.fract() == 0.0 && x.is_finite()) => {
                (shape.clone(), v.iter().map(|&x| x as i64).collect())
            }
            other => return Err(self.bad(key, expected, other.describe())),
        };
        if !check(&shape) {
            return Err(self.bad(key, expected, format!("shape {}", shape_str(&shape))));
        }
        Ok((shape, data))
    }

    /// A string: a pickled string, or a 0-d / single-element text array
    /// (AMASS stores `gender` as either unicode or bytes).
    pub fn text(&self, key: &str, expected: &str) -> Result<String> {
        match self.get(key, expected)? {
            Entry::Str(s) => Ok(s.clone()),
            Entry::Dense(Array {
                data: ArrayData::Text(v),
                ..
            }) if v.len() == 1 => Ok(v[0].clone()),
            other => Err(self.bad(key, expected, other.describe())),
        }
    }

    /// A single number: a 0-d or one-element numeric array.
    pub fn scalar(&self, key: &str, expected: &str) -> Result<f64> {
        let (_, v) = self.floats(key, expected, |s| s.iter().product::<usize>() == 1)?;
        Ok(v[0])
    }

    /// A sparse matrix; a dense 2-d array is accepted and converted.
    pub fn sparse(&self, key: &str, expected: &str) -> Result<CscMatrix> {
        match self.get(key, expected)? {
            Entry::Sparse(m) => Ok(m.clone()),
            Entry::Dense(a) if a.shape.len() == 2 => {
                let (_, v) = self.floats_view(key, expected, |s| s.len() == 2)?;
                let (rows, cols) = (a.shape[0], a.shape[1]);
                let mut m = CscMatrix {
                    shape: (rows, cols),
                    data: Vec::new(),
                    indices: Vec::new(),
                    indptr: vec![0],
                };
                for c in 0..cols {
                    for r in 0..rows {
                        let x = v[r * cols + c];
                        if x != 0.0 {
                            m.data.push(x);
                            m.indices.push(r as i64);
                        }
                    }
                    m.indptr.push(m.data.len() as i64);
                }
                Ok(m)
            }
            other => Err(self.bad(key, expected, other.describe())),
        }
    }

    /// A [`Error::BadValue`] against this map's file.
    pub fn bad(&self, key: &str, expected: impl Into<String>, found: impl Into<String>) -> Error {
        Error::bad(&self.path, key, expected, found)
    }

    /// The shape passes `check` and every value passes `ok` (finite, and
    /// within float32's range), or an error naming the first bad value.
    fn check_floats<T: Sync + std::fmt::Display>(
        &self,
        key: &str,
        expected: &str,
        shape: &[usize],
        check: &impl Fn(&[usize]) -> bool,
        data: &[T],
        ok: impl Fn(&T) -> bool + Sync,
    ) -> Result<()> {
        if !check(shape) {
            return Err(self.bad(key, expected, format!("shape {}", shape_str(shape))));
        }
        match first_index(data, ok) {
            Some(i) => Err(self.bad(
                key,
                format!("{expected} with finite values within float32's range"),
                format!("{} at flat index {i}", data[i]),
            )),
            None => Ok(()),
        }
    }
}

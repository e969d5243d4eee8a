//! A safe pickle parser: reads the opcode stream into values and never
//! executes anything. Only the globals listed in [`ALLOWED_GLOBALS`] are
//! recognised; any other is an error naming it.
//!
//! The parse is iterative (an explicit stack, no recursion), so deep
//! nesting cannot overflow the call stack. Values live in an arena
//! ([`Pickle`]) and refer to each other by [`NodeId`]: memo references
//! (`GET`, `DUP`) share a node instead of copying it, and a cyclic pickle
//! is just a cyclic graph. Every walk over that graph (numpy arrays, lists
//! of numbers) is bounded by [`MAX_DEPTH`].
//!
//! Opcodes: all of protocols 0–2, and those of protocols 3–5 that carry
//! plain data (`BINBYTES*`, `SHORT_BINUNICODE`, `BINUNICODE8`, `EMPTY_SET`,
//! `ADDITEMS`, `FROZENSET`, `NEWOBJ_EX`, `STACK_GLOBAL`, `MEMOIZE`,
//! `FRAME`, `BYTEARRAY8`). Persistent ids, the extension registry and
//! out-of-band buffers are rejected as unsupported; an unknown opcode is
//! reported with its byte and offset.
//!
//! Besides the globals of docs/FORMATS.md §1, the aliases that newer writers use
//! for the same things are accepted: `numpy._core.multiarray._reconstruct`
//! (NumPy 2), `scipy.sparse._csc.csc_matrix` (SciPy ≥ 1.8),
//! `builtins.set`, `numpy.core.multiarray.scalar` /
//! `numpy._core.multiarray.scalar` (NumPy scalars, read as 0-d arrays) and
//! `__builtin__.bytes` / `builtins.bytes` (Python 3 writes an empty `bytes`
//! as `bytes()` under protocol 2, e.g. for an empty array) and
//! `numpy.core.numeric._frombuffer` / `numpy._core.numeric._frombuffer`
//! (how NumPy pickles arrays under protocol 5).
//!
//! NumPy arrays are interpreted by [`Pickle::ndarray`]: float (`f2`, `f4`,
//! `f8`), signed and unsigned integers (1–8 bytes), booleans, `S` and `U`
//! strings, any byte order, C or Fortran order (returned in C order).
//! Object arrays (`dtype('O')`) are not interpreted: `ndarray` returns
//! `Ok(None)` and readers skip them.

use std::borrow::Cow;
use std::cell::Cell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::arrays::{Array, ArrayData};
use crate::error::{Error, Result};

/// Globals a SMPL-family pickle may reference (`module.name`).
pub const ALLOWED_GLOBALS: &[&str] = &[
    "numpy.core.multiarray._reconstruct",
    "numpy._core.multiarray._reconstruct",
    "numpy.core.numeric._frombuffer",
    "numpy._core.numeric._frombuffer",
    "numpy.ndarray",
    "numpy.dtype",
    "numpy.core.multiarray.scalar",
    "numpy._core.multiarray.scalar",
    "_codecs.encode",
    "chumpy.ch.Ch",
    "chumpy.reordering.Select",
    "scipy.sparse.csc.csc_matrix",
    "scipy.sparse._csc.csc_matrix",
    "__builtin__.set",
    "builtins.set",
    "__builtin__.bytes",
    "builtins.bytes",
];

/// Most memo entries a pickle may define.
pub const MAX_MEMO: usize = 1 << 22;
/// Most values the parse stack may hold at once.
pub const MAX_STACK: usize = 1 << 22;
/// Most open `MARK`s (nesting of tuples, lists and dicts being built).
pub const MAX_MARKS: usize = 1 << 14;
/// Deepest nesting followed when values are interpreted.
pub const MAX_DEPTH: usize = 64;

/// A recognised global (class or function) of [`ALLOWED_GLOBALS`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Global {
    /// `numpy.core.multiarray._reconstruct` (or NumPy 2's `numpy._core`).
    Reconstruct,
    /// `numpy.core.numeric._frombuffer(buf, dtype, shape, order)`: NumPy's
    /// array pickling under protocol 5.
    FromBuffer,
    /// `numpy.ndarray`.
    NdArray,
    /// `numpy.dtype`.
    Dtype,
    /// `numpy.core.multiarray.scalar`: a NumPy scalar from dtype and bytes.
    Scalar,
    /// `_codecs.encode`: how Python 3 stores `bytes` under protocol < 3.
    CodecsEncode,
    /// `builtins.bytes` (`__builtin__.bytes`): Python 3's empty `bytes`.
    Bytes,
    /// `chumpy.ch.Ch`.
    Ch,
    /// `chumpy.reordering.Select`.
    Select,
    /// `scipy.sparse.csc.csc_matrix` (or `scipy.sparse._csc`).
    CscMatrix,
    /// `builtins.set` (`__builtin__.set`).
    Set,
}

impl Global {
    /// The global named `module.name`, if it is one bodyport accepts.
    pub fn lookup(module: &str, name: &str) -> Option<Global> {
        Some(match (module, name) {
            ("numpy.core.multiarray" | "numpy._core.multiarray", "_reconstruct") => {
                Global::Reconstruct
            }
            ("numpy.core.numeric" | "numpy._core.numeric", "_frombuffer") => Global::FromBuffer,
            ("numpy", "ndarray") => Global::NdArray,
            ("numpy", "dtype") => Global::Dtype,
            ("numpy.core.multiarray" | "numpy._core.multiarray", "scalar") => Global::Scalar,
            ("_codecs", "encode") => Global::CodecsEncode,
            ("__builtin__" | "builtins", "bytes") => Global::Bytes,
            ("chumpy.ch", "Ch") => Global::Ch,
            ("chumpy.reordering", "Select") => Global::Select,
            ("scipy.sparse.csc" | "scipy.sparse._csc", "csc_matrix") => Global::CscMatrix,
            ("__builtin__" | "builtins", "set") => Global::Set,
            _ => return None,
        })
    }

    /// Canonical `module.name`, for messages.
    pub fn name(self) -> &'static str {
        match self {
            Global::Reconstruct => "numpy.core.multiarray._reconstruct",
            Global::FromBuffer => "numpy.core.numeric._frombuffer",
            Global::NdArray => "numpy.ndarray",
            Global::Dtype => "numpy.dtype",
            Global::Scalar => "numpy.core.multiarray.scalar",
            Global::CodecsEncode => "_codecs.encode",
            Global::Bytes => "builtins.bytes",
            Global::Ch => "chumpy.ch.Ch",
            Global::Select => "chumpy.reordering.Select",
            Global::CscMatrix => "scipy.sparse.csc.csc_matrix",
            Global::Set => "builtins.set",
        }
    }
}

/// Index of a value in a [`Pickle`]'s arena.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct NodeId(usize);

/// One pickled value. Containers refer to their items by [`NodeId`].
#[derive(Debug, Clone, PartialEq)]
pub enum Value<'a> {
    /// `None`.
    None,
    /// `True` / `False`.
    Bool(bool),
    /// An integer that fits 128 bits.
    Int(i128),
    /// An integer wider than 128 bits (its value is not kept).
    BigInt,
    /// A float.
    Float(f64),
    /// A text string (`unicode` in Python 2, `str` in Python 3).
    Str(String),
    /// A byte string: Python 3 `bytes`, or a Python 2 `str` (which is how
    /// Python 2 stores array data and dict keys).
    Bytes(Cow<'a, [u8]>),
    /// A tuple.
    Tuple(Vec<NodeId>),
    /// A list.
    List(Vec<NodeId>),
    /// A dict as (key, value) pairs in stream order (a later duplicate key
    /// wins, as in Python).
    Dict(Vec<(NodeId, NodeId)>),
    /// A set or frozenset.
    Set(Vec<NodeId>),
    /// A reference to a recognised global.
    Global(Global),
    /// An object made by calling or instantiating a global (`REDUCE`,
    /// `NEWOBJ`, `OBJ`, `INST`), with the state given by `BUILD`.
    Object {
        /// The global called.
        class: Global,
        /// The argument tuple (a [`Value::Tuple`]).
        args: NodeId,
        /// The `BUILD` state, if any.
        state: Option<NodeId>,
    },
}

impl Value<'_> {
    /// Short name of the kind of value, for error messages.
    pub fn kind(&self) -> String {
        match self {
            Value::None => "None".into(),
            Value::Bool(_) => "a bool".into(),
            Value::Int(_) | Value::BigInt => "an int".into(),
            Value::Float(_) => "a float".into(),
            Value::Str(_) => "a str".into(),
            Value::Bytes(_) => "bytes".into(),
            Value::Tuple(v) => format!("a tuple of {}", v.len()),
            Value::List(v) => format!("a list of {}", v.len()),
            Value::Dict(_) => "a dict".into(),
            Value::Set(_) => "a set".into(),
            Value::Global(g) => format!("the global {}", g.name()),
            Value::Object { class, .. } => format!("a {} object", class.name()),
        }
    }
}

/// A parsed pickle: the value arena and its root (the value before `STOP`).
#[derive(Debug, Clone)]
pub struct Pickle<'a> {
    path: PathBuf,
    nodes: Vec<Value<'a>>,
    root: NodeId,
    /// Values readers may still produce (see [`Pickle::charge`]).
    budget: Cell<usize>,
}

/// Element type of a NumPy array, from a `numpy.dtype` object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Dtype {
    /// NumPy kind character: `f`, `i`, `u`, `b`, `S`, `U`, `O`, ...
    kind: u8,
    /// Bytes per element.
    size: usize,
    big_endian: bool,
}

impl Dtype {
    fn describe(&self) -> String {
        let order = if self.size == 1 || self.kind == b'S' {
            '|'
        } else if self.big_endian {
            '>'
        } else {
            '<'
        };
        format!("{order}{}{}", self.kind as char, self.size)
    }
}

impl<'a> Pickle<'a> {
    /// Parse `bytes` (the whole pickle); `path` names the file in errors.
    pub fn parse(path: &Path, bytes: &'a [u8]) -> Result<Pickle<'a>> {
        Parser {
            path,
            data: bytes,
            pos: 0,
            nodes: Vec::new(),
            stack: Vec::new(),
            marks: Vec::new(),
            memo: HashMap::new(),
            copies: bytes.len().saturating_mul(2).saturating_add(1 << 16),
        }
        .run()
    }

    /// The file this pickle came from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The top-level value.
    pub fn root(&self) -> NodeId {
        self.root
    }

    /// The value of node `id`.
    pub fn get(&self, id: NodeId) -> &Value<'a> {
        // NodeIds are only made by the parser of this arena.
        &self.nodes[id.0]
    }

    /// Number of values in the arena.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// True when the arena is empty (never, for a parsed pickle).
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// Account for `n` values about to be produced while reading `key`.
    /// Memo references let a small pickle name one large value many times;
    /// the total a reader produces is bounded by the file size.
    pub fn charge(&self, n: usize, key: &str) -> Result<()> {
        match self.budget.get().checked_sub(n) {
            Some(left) => {
                self.budget.set(left);
                Ok(())
            }
            None => Err(self.bad(
                key,
                "values that fit the file size (about two per byte)",
                "shared references that expand to more",
            )),
        }
    }

    /// How many more values readers may produce.
    pub fn budget_left(&self) -> usize {
        self.budget.get()
    }

    /// A [`Error::BadValue`] for `key` of this file.
    pub fn bad(&self, key: &str, expected: impl Into<String>, found: impl Into<String>) -> Error {
        Error::bad(&self.path, key, expected, found)
    }

    /// Text of a dict key: a `str`, or a `bytes` (Python 2 `str`) decoded
    /// as Latin-1. Other keys give `None`.
    pub fn key_string(&self, id: NodeId) -> Option<String> {
        match self.get(id) {
            Value::Str(s) => Some(s.clone()),
            Value::Bytes(b) => Some(latin1(b)),
            _ => None,
        }
    }

    /// Text of a `str` or `bytes` value (bytes as UTF-8, else Latin-1).
    pub fn text(&self, id: NodeId) -> Option<String> {
        match self.get(id) {
            Value::Str(s) => Some(s.clone()),
            Value::Bytes(b) => Some(match std::str::from_utf8(b) {
                Ok(s) => s.to_string(),
                Err(_) => latin1(b),
            }),
            _ => None,
        }
    }

    /// The value stored under the text key `name` in the dict `dict`
    /// (`None` if `dict` is not a dict or has no such key).
    pub fn dict_get(&self, dict: NodeId, name: &str) -> Option<NodeId> {
        let Value::Dict(items) = self.get(dict) else {
            return None;
        };
        items
            .iter()
            .rev()
            .find(|(k, _)| match self.get(*k) {
                Value::Str(s) => s == name,
                Value::Bytes(b) => b.as_ref() == name.as_bytes(),
                _ => false,
            })
            .map(|&(_, v)| v)
    }

    /// Items of a tuple or list node.
    pub fn items(&self, id: NodeId) -> Option<&[NodeId]> {
        match self.get(id) {
            Value::Tuple(v) | Value::List(v) => Some(v),
            _ => None,
        }
    }

    /// An integer value (`bool` counts as 0/1), if it fits `i64`.
    pub fn int(&self, id: NodeId) -> Option<i64> {
        match self.get(id) {
            Value::Int(i) => i64::try_from(*i).ok(),
            Value::Bool(b) => Some(*b as i64),
            _ => None,
        }
    }

    /// A tuple or list of non-negative integers, as dimensions.
    pub fn shape(&self, id: NodeId, key: &str) -> Result<Vec<usize>> {
        let expected = "a shape (tuple of non-negative integers)";
        let items = match self.get(id) {
            // A bare integer is a 1-d shape, as NumPy accepts.
            Value::Int(_) => return Ok(vec![self.dim(id, key)?]),
            _ => self
                .items(id)
                .ok_or_else(|| self.bad(key, expected, self.get(id).kind()))?,
        };
        items.iter().map(|&d| self.dim(d, key)).collect()
    }

    fn dim(&self, id: NodeId, key: &str) -> Result<usize> {
        self.int(id)
            .and_then(|i| usize::try_from(i).ok())
            .ok_or_else(|| {
                self.bad(
                    key,
                    "a shape of non-negative integers",
                    format!("dimension {}", self.get(id).kind()),
                )
            })
    }

    /// Interpret node `id` as a NumPy array (`_reconstruct` + `BUILD`,
    /// protocol 5's `_frombuffer`, or a NumPy scalar as a 0-d array). `Ok(None)` for an object array, which
    /// callers skip. `key` names the value in errors.
    pub fn ndarray(&self, id: NodeId, key: &str) -> Result<Option<Array>> {
        let expected = "a numpy array (_reconstruct(ndarray, (0,), b'b') with its state)";
        let Value::Object { class, args, state } = self.get(id) else {
            return Err(self.bad(key, expected, self.get(id).kind()));
        };
        match class {
            Global::Reconstruct => {}
            Global::Scalar => return self.scalar(*args, key).map(Some),
            Global::FromBuffer => return self.frombuffer(*args, key),
            other => return Err(self.bad(key, expected, format!("a {} object", other.name()))),
        }
        let sub = self.items(*args).and_then(|a| a.first().copied());
        if !matches!(
            sub.map(|s| self.get(s)),
            Some(Value::Global(Global::NdArray))
        ) {
            return Err(self.bad(
                key,
                "an array of the class numpy.ndarray",
                "another class in _reconstruct",
            ));
        }
        let state = state.ok_or_else(|| self.bad(key, expected, "an array without state"))?;
        let st = self
            .items(state)
            .ok_or_else(|| self.bad(key, "an array state tuple", self.get(state).kind()))?;
        // NumPy writes (version, shape, dtype, is_fortran, data); very old
        // writers leave the version out.
        let (shape, dtype, fortran, raw) = match *st {
            [_, shape, dtype, fortran, raw] | [shape, dtype, fortran, raw] => {
                (shape, dtype, fortran, raw)
            }
            _ => {
                return Err(self.bad(
                    key,
                    "an array state (version, shape, dtype, is_fortran, data)",
                    format!("a state of {} items", st.len()),
                ))
            }
        };
        let shape = self.shape(shape, key)?;
        let dtype = self.dtype(dtype, key)?;
        let fortran = self
            .int(fortran)
            .ok_or_else(|| self.bad(key, "is_fortran as a bool", self.get(fortran).kind()))?
            != 0;
        if dtype.kind == b'O' {
            return Ok(None);
        }
        let raw = match self.get(raw) {
            Value::Bytes(b) => b.as_ref(),
            other => {
                return Err(self.bad(key, "array data as bytes", other.kind()));
            }
        };
        let array = self.decode(&shape, dtype, raw, key)?;
        Ok(Some(if fortran { fortran_to_c(array) } else { array }))
    }

    /// `_frombuffer(buf, dtype, shape, order)`: protocol 5's in-band array.
    fn frombuffer(&self, args: NodeId, key: &str) -> Result<Option<Array>> {
        let expected = "numpy _frombuffer arguments (buffer, dtype, shape, order)";
        let [buf, dtype, shape, order] = self.items(args).unwrap_or(&[]) else {
            return Err(self.bad(key, expected, self.get(args).kind()));
        };
        let dtype = self.dtype(*dtype, key)?;
        if dtype.kind == b'O' {
            return Ok(None);
        }
        let shape = self.shape(*shape, key)?;
        let fortran = match self.text(*order).as_deref() {
            Some("C") => false,
            Some("F") => true,
            _ => return Err(self.bad(key, "order 'C' or 'F'", self.get(*order).kind())),
        };
        let Value::Bytes(raw) = self.get(*buf) else {
            return Err(self.bad(key, "array data as bytes", self.get(*buf).kind()));
        };
        let array = self.decode(&shape, dtype, raw, key)?;
        Ok(Some(if fortran { fortran_to_c(array) } else { array }))
    }

    /// `numpy.core.multiarray.scalar(dtype, bytes)` as a 0-d array.
    fn scalar(&self, args: NodeId, key: &str) -> Result<Array> {
        let expected = "a numpy scalar (dtype, bytes)";
        let [dtype, raw] = self.items(args).unwrap_or(&[]) else {
            return Err(self.bad(key, expected, self.get(args).kind()));
        };
        let dtype = self.dtype(*dtype, key)?;
        match self.get(*raw) {
            Value::Bytes(b) if dtype.kind != b'O' => self.decode(&[], dtype, b, key),
            other => Err(self.bad(key, expected, other.kind())),
        }
    }

    /// Read a `numpy.dtype(descr, align, copy)` object with its state.
    fn dtype(&self, id: NodeId, key: &str) -> Result<Dtype> {
        let expected = "a numpy dtype";
        let Value::Object {
            class: Global::Dtype,
            args,
            state,
        } = self.get(id)
        else {
            return Err(self.bad(key, expected, self.get(id).kind()));
        };
        let descr = self
            .items(*args)
            .and_then(|a| a.first())
            .and_then(|&d| self.text(d))
            .ok_or_else(|| self.bad(key, "a dtype descriptor such as 'f8'", "none"))?;
        // State: (version, byteorder, subarray, names, fields, elsize, ...).
        let st: &[NodeId] = match state {
            Some(s) => self
                .items(*s)
                .ok_or_else(|| self.bad(key, "a dtype state tuple", self.get(*s).kind()))?,
            None => &[],
        };
        let order = st.get(1).and_then(|&o| self.text(o));
        for (i, what) in [(2, "subarray"), (3, "field names"), (4, "fields")] {
            if let Some(&n) = st.get(i) {
                if *self.get(n) != Value::None {
                    return Err(self.bad(
                        key,
                        "a plain numeric or string dtype",
                        format!("dtype '{descr}' with {what} (structured arrays are not read)"),
                    ));
                }
            }
        }
        let elsize = st.get(5).and_then(|&e| self.int(e));
        let body = descr.trim_start_matches(['<', '>', '|', '=']);
        let big_endian = match order.as_deref().or(descr.get(..1)) {
            Some(">") => true,
            // '=' (native) and '|' (not applicable) : NumPy writes '<' on every
            // little-endian machine, which is all bodyport runs on.
            _ => false,
        };
        let mut chars = body.chars();
        let kind = chars
            .next()
            .filter(|c| c.is_ascii_alphabetic())
            .ok_or_else(|| self.bad(key, "a dtype descriptor such as 'f8'", format!("'{descr}'")))?
            as u8;
        let digits = chars.as_str();
        let size = if digits.is_empty() {
            match kind {
                b'b' | b'?' => 1,
                b'O' => 8,
                _ => elsize.and_then(|e| usize::try_from(e).ok()).unwrap_or(0),
            }
        } else {
            let n: usize = digits.parse().map_err(|_| {
                self.bad(key, "a dtype descriptor such as 'f8'", format!("'{descr}'"))
            })?;
            // 'U5' counts characters of 4 bytes each.
            if kind == b'U' {
                n.checked_mul(4).ok_or_else(|| {
                    self.bad(key, "a dtype of sensible size", format!("'{descr}'"))
                })?
            } else {
                n
            }
        };
        let kind = if kind == b'?' { b'b' } else { kind };
        if size == 0 && kind != b'O' {
            return Err(self.bad(key, "a dtype of non-zero size", format!("dtype '{descr}'")));
        }
        let ok = match kind {
            b'f' => matches!(size, 2 | 4 | 8),
            b'i' | b'u' => matches!(size, 1 | 2 | 4 | 8),
            b'b' => size == 1,
            b'S' | b'U' | b'O' => true,
            _ => false,
        };
        if !ok {
            return Err(self.bad(
                key,
                "a float (f2/f4/f8), integer (i1..i8, u1..u8), bool or string dtype",
                format!("dtype '{descr}'"),
            ));
        }
        Ok(Dtype {
            kind,
            size,
            big_endian,
        })
    }

    /// Decode raw element bytes of `shape` and `dtype` (C order as stored).
    fn decode(&self, shape: &[usize], dtype: Dtype, raw: &[u8], key: &str) -> Result<Array> {
        // Checked before any allocation: the header must match the data.
        let need = shape
            .iter()
            .try_fold(dtype.size, |acc, &d| acc.checked_mul(d));
        if need != Some(raw.len()) {
            return Err(self.bad(
                key,
                format!(
                    "{} bytes of data for shape {} of {}",
                    need.map_or("too many".to_string(), |n| n.to_string()),
                    super::arrays::shape_str(shape),
                    dtype.describe()
                ),
                format!("{} bytes", raw.len()),
            ));
        }
        self.charge(raw.len() / dtype.size, key)?;
        // The one NumPy element decoder, shared with the npy reader.
        let shared =
            super::dtype::Dtype::from_code(dtype.kind as char, dtype.size, dtype.big_endian)
                .filter(|d| d.kind != super::dtype::Kind::Object)
                .ok_or_else(|| {
                    self.bad(
                        key,
                        "a readable dtype",
                        format!("dtype {}", dtype.describe()),
                    )
                })?;
        let data = super::dtype::decode_slice(shared, raw).map_err(|e| match e {
            super::dtype::PayloadError::Bad(m) => self.bad(key, "values bodyport can represent", m),
            super::dtype::PayloadError::Io(e) => {
                self.bad(key, "complete array data", e.to_string())
            }
        })?;
        Ok(Array {
            shape: shape.to_vec(),
            data,
        })
    }
}

/// Reorder an array whose data is in Fortran (column-major) order to C order.
fn fortran_to_c(a: Array) -> Array {
    fn reorder<T: Clone>(v: &[T], shape: &[usize]) -> Vec<T> {
        let n = shape.len();
        if n < 2 || v.is_empty() {
            return v.to_vec();
        }
        // Fortran strides: the first axis varies fastest.
        let mut fstride = vec![1usize; n];
        for k in 1..n {
            fstride[k] = fstride[k - 1] * shape[k - 1];
        }
        let mut idx = vec![0usize; n];
        let mut off = 0usize;
        let mut out = Vec::with_capacity(v.len());
        for _ in 0..v.len() {
            out.push(v[off].clone());
            // Advance the C-order index, last axis fastest.
            for k in (0..n).rev() {
                idx[k] += 1;
                off += fstride[k];
                if idx[k] < shape[k] {
                    break;
                }
                off -= fstride[k] * shape[k];
                idx[k] = 0;
            }
        }
        out
    }
    let data = match &a.data {
        ArrayData::Float(v) => ArrayData::Float(reorder(v, &a.shape)),
        ArrayData::Int(v) => ArrayData::Int(reorder(v, &a.shape)),
        ArrayData::Text(v) => ArrayData::Text(reorder(v, &a.shape)),
    };
    Array {
        shape: a.shape,
        data,
    }
}

/// Latin-1 bytes as text (every byte is the code point of the same value).
pub fn latin1(b: &[u8]) -> String {
    b.iter().map(|&c| c as char).collect()
}

/// The opcode interpreter (data only: calls are recorded, never made).
struct Parser<'p, 'a> {
    path: &'p Path,
    data: &'a [u8],
    pos: usize,
    nodes: Vec<Value<'a>>,
    stack: Vec<NodeId>,
    /// Stack lengths at each open `MARK`.
    marks: Vec<usize>,
    memo: HashMap<u64, NodeId>,
    /// Bytes or items the parse may still copy: memo references make a
    /// value cheap to repeat, so copies are bounded by the input size.
    copies: usize,
}

impl<'a> Parser<'_, 'a> {
    fn charge(&mut self, n: usize, at: usize) -> Result<()> {
        match self.copies.checked_sub(n) {
            Some(left) => {
                self.copies = left;
                Ok(())
            }
            None => Err(self.corrupt(
                at,
                "shared references expand to more data than twice the file size",
            )),
        }
    }

    fn corrupt(&self, at: usize, detail: impl std::fmt::Display) -> Error {
        Error::Corrupt {
            path: self.path.to_path_buf(),
            format: "pickle",
            detail: format!("{detail} (at byte offset {at})"),
        }
    }

    fn unsupported(&self, at: usize, what: &str) -> Error {
        Error::Unsupported {
            path: self.path.to_path_buf(),
            detail: format!("pickle opcode {what} at byte offset {at} (only plain data is read)"),
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let data: &'a [u8] = self.data;
        let end = self.pos.checked_add(n).filter(|&e| e <= data.len());
        match end {
            Some(end) => {
                let s = &data[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(self.corrupt(
                self.pos,
                format!(
                    "truncated: {n} bytes needed, {} left",
                    data.len() - self.pos
                ),
            )),
        }
    }

    fn arr<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    /// A length field checked against the bytes actually left.
    fn len(&mut self, n: u64) -> Result<usize> {
        let left = self.data.len() - self.pos;
        match usize::try_from(n) {
            Ok(n) if n <= left => Ok(n),
            _ => Err(self.corrupt(
                self.pos,
                format!("truncated: a length of {n} bytes with {left} left"),
            )),
        }
    }

    fn len_i32(&mut self) -> Result<usize> {
        let at = self.pos;
        let n = i32::from_le_bytes(self.arr()?);
        if n < 0 {
            return Err(self.corrupt(at, format!("negative length {n}")));
        }
        self.len(n as u64)
    }

    /// A `\n`-terminated line (protocol 0 text arguments), without the `\n`.
    fn line(&mut self) -> Result<&'a [u8]> {
        let data: &'a [u8] = self.data;
        let rest = &data[self.pos..];
        match rest.iter().position(|&b| b == b'\n') {
            Some(n) => {
                self.pos += n + 1;
                Ok(&rest[..n])
            }
            None => Err(self.corrupt(self.pos, "truncated: unterminated text line")),
        }
    }

    fn line_str(&mut self) -> Result<&'a str> {
        let at = self.pos;
        let l = self.line()?;
        std::str::from_utf8(l).map_err(|_| self.corrupt(at, "a text argument that is not UTF-8"))
    }

    fn utf8(&self, at: usize, b: &[u8]) -> Result<String> {
        String::from_utf8(b.to_vec()).map_err(|_| self.corrupt(at, "a string that is not UTF-8"))
    }

    fn new_node(&mut self, v: Value<'a>) -> NodeId {
        self.nodes.push(v);
        NodeId(self.nodes.len() - 1)
    }

    fn push_id(&mut self, id: NodeId, at: usize) -> Result<()> {
        if self.stack.len() >= MAX_STACK {
            return Err(self.corrupt(at, format!("more than {MAX_STACK} values on the stack")));
        }
        self.stack.push(id);
        Ok(())
    }

    fn push(&mut self, v: Value<'a>, at: usize) -> Result<()> {
        let id = self.new_node(v);
        self.push_id(id, at)
    }

    fn base(&self) -> usize {
        self.marks.last().copied().unwrap_or(0)
    }

    fn pop(&mut self, at: usize, op: &str) -> Result<NodeId> {
        if self.stack.len() <= self.base() {
            return Err(self.corrupt(at, format!("{op} on an empty stack")));
        }
        self.stack
            .pop()
            .ok_or_else(|| self.corrupt(at, format!("{op} on an empty stack")))
    }

    fn top(&self, at: usize, op: &str) -> Result<NodeId> {
        if self.stack.len() <= self.base() {
            return Err(self.corrupt(at, format!("{op} on an empty stack")));
        }
        self.stack
            .last()
            .copied()
            .ok_or_else(|| self.corrupt(at, format!("{op} on an empty stack")))
    }

    fn pop_mark(&mut self, at: usize, op: &str) -> Result<Vec<NodeId>> {
        let base = self
            .marks
            .pop()
            .ok_or_else(|| self.corrupt(at, format!("{op} without a MARK")))?;
        Ok(self.stack.split_off(base))
    }

    fn memo_put(&mut self, key: u64, at: usize) -> Result<()> {
        let top = self.top(at, "PUT")?;
        if self.memo.len() >= MAX_MEMO && !self.memo.contains_key(&key) {
            return Err(self.corrupt(at, format!("more than {MAX_MEMO} memo entries")));
        }
        self.memo.insert(key, top);
        Ok(())
    }

    fn memo_get(&mut self, key: u64, at: usize) -> Result<()> {
        let id = *self.memo.get(&key).ok_or_else(|| {
            self.corrupt(at, format!("memo entry {key} used before it is defined"))
        })?;
        self.push_id(id, at)
    }

    fn global(&self, module: &str, name: &str) -> Result<Global> {
        match Global::lookup(module, name) {
            Some(g) => Ok(g),
            None => {
                let mut global = format!("{module}.{name}");
                if global.len() > 200 {
                    let cut = (0..=200)
                        .rev()
                        .find(|&i| global.is_char_boundary(i))
                        .unwrap_or(0);
                    global.truncate(cut);
                    global.push('…');
                }
                Err(Error::ForbiddenGlobal {
                    path: self.path.to_path_buf(),
                    global,
                    allowed: ALLOWED_GLOBALS.join(", "),
                })
            }
        }
    }

    fn class_of(&self, id: NodeId, at: usize, op: &str) -> Result<Global> {
        match &self.nodes[id.0] {
            Value::Global(g) => Ok(*g),
            other => Err(self.corrupt(at, format!("{op} of {}, not of a class", other.kind()))),
        }
    }

    /// `REDUCE`: calls that make plain data are evaluated here (they are
    /// data constructors); all others become [`Value::Object`].
    fn reduce(&mut self, class: Global, args: NodeId, at: usize) -> Result<()> {
        let items: &[NodeId] = match &self.nodes[args.0] {
            Value::Tuple(v) => v,
            other => {
                return Err(self.corrupt(
                    at,
                    format!("REDUCE with {} as arguments, not a tuple", other.kind()),
                ))
            }
        };
        let value = match class {
            Global::CodecsEncode => self.codecs_encode(items, at)?,
            Global::Bytes => match items {
                [] => Value::Bytes(Cow::Borrowed(&[])),
                [b] if matches!(self.nodes[b.0], Value::Bytes(_)) => self.nodes[b.0].clone(),
                _ => return Err(self.corrupt(at, "bytes() with arguments other than bytes")),
            },
            Global::Set => match items {
                [] => Value::Set(Vec::new()),
                [x] => match &self.nodes[x.0] {
                    Value::List(v) | Value::Tuple(v) | Value::Set(v) => Value::Set(v.clone()),
                    other => return Err(self.corrupt(at, format!("set() of {}", other.kind()))),
                },
                _ => return Err(self.corrupt(at, "set() with more than one argument")),
            },
            _ => Value::Object {
                class,
                args,
                state: None,
            },
        };
        let copied = match &value {
            Value::Bytes(Cow::Owned(b)) => b.len(),
            Value::Set(v) => v.len(),
            _ => 0,
        };
        self.charge(copied, at)?;
        self.push(value, at)
    }

    /// `_codecs.encode(text, 'latin1')`: Python 3's protocol-2 `bytes`.
    fn codecs_encode(&self, items: &[NodeId], at: usize) -> Result<Value<'a>> {
        let text = match items.first().map(|i| &self.nodes[i.0]) {
            Some(Value::Str(s)) => s,
            Some(Value::Bytes(b)) => return Ok(Value::Bytes(b.clone())),
            _ => return Err(self.corrupt(at, "_codecs.encode without a str to encode")),
        };
        let encoding = match items.get(1).map(|i| &self.nodes[i.0]) {
            None => "utf-8".to_string(),
            Some(Value::Str(e)) => e.to_ascii_lowercase().replace('_', "-"),
            Some(other) => {
                return Err(self.corrupt(
                    at,
                    format!("_codecs.encode with {} as encoding", other.kind()),
                ))
            }
        };
        match encoding.as_str() {
            "latin1" | "latin-1" | "iso-8859-1" | "iso8859-1" | "l1" => text
                .chars()
                .map(|c| u8::try_from(c as u32).ok())
                .collect::<Option<Vec<u8>>>()
                .map(|b| Value::Bytes(Cow::Owned(b)))
                .ok_or_else(|| {
                    self.corrupt(
                        at,
                        "_codecs.encode: a character above U+00FF in Latin-1 text",
                    )
                }),
            "utf-8" | "utf8" | "ascii" => Ok(Value::Bytes(Cow::Owned(text.as_bytes().to_vec()))),
            other => Err(self.corrupt(
                at,
                format!("_codecs.encode with unsupported encoding '{other}'"),
            )),
        }
    }

    fn build(&mut self, at: usize) -> Result<()> {
        let state = self.pop(at, "BUILD")?;
        let obj = self.top(at, "BUILD")?;
        let kind = self.nodes[obj.0].kind();
        match &mut self.nodes[obj.0] {
            Value::Object { state: s, .. } => {
                *s = Some(state);
                Ok(())
            }
            _ => Err(self.corrupt(at, format!("BUILD on {kind}, not on an object"))),
        }
    }

    fn decimal(&self, at: usize, s: &str) -> Result<Value<'a>> {
        let t = s.trim();
        let t = t.strip_suffix('L').unwrap_or(t);
        match t.parse::<i128>() {
            Ok(i) => Ok(Value::Int(i)),
            Err(_)
                if !t.is_empty()
                    && t.trim_start_matches(['-', '+'])
                        .bytes()
                        .all(|b| b.is_ascii_digit()) =>
            {
                Ok(Value::BigInt)
            }
            Err(_) => Err(self.corrupt(at, format!("'{}' is not an integer", truncate(t)))),
        }
    }

    fn memo_key(&self, at: usize, s: &str) -> Result<u64> {
        s.trim()
            .parse()
            .map_err(|_| self.corrupt(at, format!("'{}' is not a memo index", truncate(s))))
    }

    fn run(mut self) -> Result<Pickle<'a>> {
        loop {
            let at = self.pos;
            let op = match self.take(1) {
                Ok(b) => b[0],
                Err(_) => return Err(self.corrupt(at, "truncated: the stream ends before STOP")),
            };
            match op {
                // PROTO
                0x80 => {
                    let v = self.u8()?;
                    if v > 5 {
                        return Err(Error::Unsupported {
                            path: self.path.to_path_buf(),
                            detail: format!("pickle protocol {v} (at most 5 is read)"),
                        });
                    }
                }
                // FRAME: a framing hint; its content follows inline.
                0x95 => {
                    let n = u64::from_le_bytes(self.arr()?);
                    self.len(n)?;
                }
                // STOP
                b'.' => {
                    let root = self.pop(at, "STOP")?;
                    // Readers may decode about two values per input byte
                    // (u1 arrays are one value a byte, shared once).
                    let budget = self.data.len().saturating_mul(2).saturating_add(1 << 20);
                    return Ok(Pickle {
                        path: self.path.to_path_buf(),
                        nodes: self.nodes,
                        root,
                        budget: Cell::new(budget),
                    });
                }
                // MARK
                b'(' => {
                    if self.marks.len() >= MAX_MARKS {
                        return Err(
                            self.corrupt(at, format!("nesting deeper than {MAX_MARKS} MARKs"))
                        );
                    }
                    self.marks.push(self.stack.len());
                }
                // POP: an item, or the mark when nothing lies above it.
                b'0' => {
                    if self.stack.len() > self.base() {
                        self.stack.pop();
                    } else {
                        self.pop_mark(at, "POP")?;
                    }
                }
                // POP_MARK
                b'1' => {
                    self.pop_mark(at, "POP_MARK")?;
                }
                // DUP
                b'2' => {
                    let t = self.top(at, "DUP")?;
                    self.push_id(t, at)?;
                }
                b'N' => self.push(Value::None, at)?,
                0x88 => self.push(Value::Bool(true), at)?,
                0x89 => self.push(Value::Bool(false), at)?,
                // INT: also Python 2's spelling of booleans.
                b'I' => {
                    let s = self.line_str()?;
                    let v = match s {
                        "00" => Value::Bool(false),
                        "01" => Value::Bool(true),
                        _ => self.decimal(at, s)?,
                    };
                    self.push(v, at)?;
                }
                // BININT
                b'J' => {
                    let v = i32::from_le_bytes(self.arr()?);
                    self.push(Value::Int(v as i128), at)?;
                }
                // BININT1
                b'K' => {
                    let v = self.u8()?;
                    self.push(Value::Int(v as i128), at)?;
                }
                // BININT2
                b'M' => {
                    let v = u16::from_le_bytes(self.arr()?);
                    self.push(Value::Int(v as i128), at)?;
                }
                // LONG
                b'L' => {
                    let s = self.line_str()?;
                    let v = self.decimal(at, s)?;
                    self.push(v, at)?;
                }
                // LONG1, LONG4: little-endian two's complement.
                0x8a | 0x8b => {
                    let n = if op == 0x8a {
                        self.u8()? as usize
                    } else {
                        self.len_i32()?
                    };
                    let b = self.take(n)?;
                    let v = if n > 16 {
                        Value::BigInt
                    } else if n == 0 {
                        Value::Int(0)
                    } else {
                        let mut w = [if b[n - 1] & 0x80 != 0 { 0xff } else { 0 }; 16];
                        w[..n].copy_from_slice(b);
                        Value::Int(i128::from_le_bytes(w))
                    };
                    self.push(v, at)?;
                }
                // FLOAT
                b'F' => {
                    let s = self.line_str()?;
                    let v: f64 = s.trim().parse().map_err(|_| {
                        self.corrupt(at, format!("'{}' is not a float", truncate(s)))
                    })?;
                    self.push(Value::Float(v), at)?;
                }
                // BINFLOAT: big-endian.
                b'G' => {
                    let v = f64::from_be_bytes(self.arr()?);
                    self.push(Value::Float(v), at)?;
                }
                // STRING: a quoted Python 2 str literal.
                b'S' => {
                    let l = self.line()?;
                    let l = trim_ascii_end(l);
                    let inner = match l {
                        [q, inner @ .., q2] if (*q == b'\'' || *q == b'"') && q == q2 => inner,
                        _ => {
                            return Err(self.corrupt(at, "STRING argument is not a quoted literal"))
                        }
                    };
                    let b = unescape_str(inner);
                    self.push(Value::Bytes(Cow::Owned(b)), at)?;
                }
                // BINSTRING, SHORT_BINSTRING: Python 2 str (bytes).
                b'T' | b'U' => {
                    let n = if op == b'T' {
                        self.len_i32()?
                    } else {
                        self.u8()? as usize
                    };
                    let b = self.take(n)?;
                    self.push(Value::Bytes(Cow::Borrowed(b)), at)?;
                }
                // BINBYTES, SHORT_BINBYTES, BINBYTES8, BYTEARRAY8
                b'B' | b'C' | 0x8e | 0x96 => {
                    let n = match op {
                        b'B' => u32::from_le_bytes(self.arr()?) as u64,
                        b'C' => self.u8()? as u64,
                        _ => u64::from_le_bytes(self.arr()?),
                    };
                    let n = self.len(n)?;
                    let b = self.take(n)?;
                    self.push(Value::Bytes(Cow::Borrowed(b)), at)?;
                }
                // UNICODE: raw-unicode-escape text line.
                b'V' => {
                    let l = self.line()?;
                    let s = raw_unicode_escape(l)
                        .ok_or_else(|| self.corrupt(at, "bad \\u escape in UNICODE"))?;
                    self.push(Value::Str(s), at)?;
                }
                // BINUNICODE, SHORT_BINUNICODE, BINUNICODE8
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => u32::from_le_bytes(self.arr()?) as u64,
                        0x8c => self.u8()? as u64,
                        _ => u64::from_le_bytes(self.arr()?),
                    };
                    let n = self.len(n)?;
                    let b = self.take(n)?;
                    let s = self.utf8(at, b)?;
                    self.push(Value::Str(s), at)?;
                }
                b')' => self.push(Value::Tuple(Vec::new()), at)?,
                b']' => self.push(Value::List(Vec::new()), at)?,
                b'}' => self.push(Value::Dict(Vec::new()), at)?,
                0x8f => self.push(Value::Set(Vec::new()), at)?,
                // TUPLE, LIST
                b't' | b'l' => {
                    let items = self.pop_mark(at, "TUPLE/LIST")?;
                    let v = if op == b't' {
                        Value::Tuple(items)
                    } else {
                        Value::List(items)
                    };
                    self.push(v, at)?;
                }
                // FROZENSET
                0x91 => {
                    let items = self.pop_mark(at, "FROZENSET")?;
                    self.push(Value::Set(items), at)?;
                }
                // TUPLE1..3
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if self.stack.len() < self.base() + n {
                        return Err(
                            self.corrupt(at, format!("TUPLE{n} with fewer than {n} values"))
                        );
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.push(Value::Tuple(items), at)?;
                }
                // DICT
                b'd' => {
                    let items = self.pop_mark(at, "DICT")?;
                    let pairs = self.pairs(items, at)?;
                    self.push(Value::Dict(pairs), at)?;
                }
                // APPEND, APPENDS
                b'a' | b'e' => {
                    let items = if op == b'a' {
                        vec![self.pop(at, "APPEND")?]
                    } else {
                        self.pop_mark(at, "APPENDS")?
                    };
                    let list = self.top(at, "APPEND")?;
                    let kind = self.nodes[list.0].kind();
                    match &mut self.nodes[list.0] {
                        Value::List(v) => v.extend(items),
                        _ => return Err(self.corrupt(at, format!("APPEND to {kind}, not a list"))),
                    }
                }
                // SETITEM, SETITEMS
                b's' | b'u' => {
                    let pairs = if op == b's' {
                        let v = self.pop(at, "SETITEM")?;
                        let k = self.pop(at, "SETITEM")?;
                        vec![(k, v)]
                    } else {
                        let items = self.pop_mark(at, "SETITEMS")?;
                        self.pairs(items, at)?
                    };
                    let dict = self.top(at, "SETITEM")?;
                    let kind = self.nodes[dict.0].kind();
                    match &mut self.nodes[dict.0] {
                        Value::Dict(v) => v.extend(pairs),
                        _ => return Err(self.corrupt(at, format!("SETITEM on {kind}, not a dict"))),
                    }
                }
                // ADDITEMS
                0x90 => {
                    let items = self.pop_mark(at, "ADDITEMS")?;
                    let set = self.top(at, "ADDITEMS")?;
                    let kind = self.nodes[set.0].kind();
                    match &mut self.nodes[set.0] {
                        Value::Set(v) => v.extend(items),
                        _ => return Err(self.corrupt(at, format!("ADDITEMS on {kind}, not a set"))),
                    }
                }
                // GET, BINGET, LONG_BINGET
                b'g' => {
                    let s = self.line_str()?;
                    let k = self.memo_key(at, s)?;
                    self.memo_get(k, at)?;
                }
                b'h' => {
                    let k = self.u8()? as u64;
                    self.memo_get(k, at)?;
                }
                b'j' => {
                    let k = u32::from_le_bytes(self.arr()?) as u64;
                    self.memo_get(k, at)?;
                }
                // PUT, BINPUT, LONG_BINPUT, MEMOIZE
                b'p' => {
                    let s = self.line_str()?;
                    let k = self.memo_key(at, s)?;
                    self.memo_put(k, at)?;
                }
                b'q' => {
                    let k = self.u8()? as u64;
                    self.memo_put(k, at)?;
                }
                b'r' => {
                    let k = u32::from_le_bytes(self.arr()?) as u64;
                    self.memo_put(k, at)?;
                }
                0x94 => {
                    let k = self.memo.len() as u64;
                    self.memo_put(k, at)?;
                }
                // GLOBAL
                b'c' => {
                    let module = self.line_str()?;
                    let name = self.line_str()?;
                    let g = self.global(module, name)?;
                    self.push(Value::Global(g), at)?;
                }
                // STACK_GLOBAL
                0x93 => {
                    let name = self.pop(at, "STACK_GLOBAL")?;
                    let module = self.pop(at, "STACK_GLOBAL")?;
                    match (&self.nodes[module.0], &self.nodes[name.0]) {
                        (Value::Str(m), Value::Str(n)) => {
                            let g = self.global(m, n)?;
                            self.push(Value::Global(g), at)?;
                        }
                        _ => return Err(self.corrupt(at, "STACK_GLOBAL of non-strings")),
                    }
                }
                // REDUCE
                b'R' => {
                    let args = self.pop(at, "REDUCE")?;
                    let f = self.pop(at, "REDUCE")?;
                    let class = self.class_of(f, at, "REDUCE")?;
                    self.reduce(class, args, at)?;
                }
                // NEWOBJ, NEWOBJ_EX (keyword arguments are not kept)
                0x81 | 0x92 => {
                    if op == 0x92 {
                        self.pop(at, "NEWOBJ_EX")?;
                    }
                    let args = self.pop(at, "NEWOBJ")?;
                    let c = self.pop(at, "NEWOBJ")?;
                    let class = self.class_of(c, at, "NEWOBJ")?;
                    if !matches!(self.nodes[args.0], Value::Tuple(_)) {
                        return Err(self.corrupt(at, "NEWOBJ with arguments that are not a tuple"));
                    }
                    self.push(
                        Value::Object {
                            class,
                            args,
                            state: None,
                        },
                        at,
                    )?;
                }
                // OBJ: class and arguments above a MARK.
                b'o' => {
                    let mut items = self.pop_mark(at, "OBJ")?;
                    if items.is_empty() {
                        return Err(self.corrupt(at, "OBJ without a class"));
                    }
                    let c = items.remove(0);
                    let class = self.class_of(c, at, "OBJ")?;
                    let args = self.new_node(Value::Tuple(items));
                    self.push(
                        Value::Object {
                            class,
                            args,
                            state: None,
                        },
                        at,
                    )?;
                }
                // INST: like GLOBAL + OBJ.
                b'i' => {
                    let module = self.line_str()?;
                    let name = self.line_str()?;
                    let class = self.global(module, name)?;
                    let items = self.pop_mark(at, "INST")?;
                    let args = self.new_node(Value::Tuple(items));
                    self.push(
                        Value::Object {
                            class,
                            args,
                            state: None,
                        },
                        at,
                    )?;
                }
                // BUILD
                b'b' => self.build(at)?,
                b'P' => return Err(self.unsupported(at, "PERSID (persistent id)")),
                b'Q' => return Err(self.unsupported(at, "BINPERSID (persistent id)")),
                0x82..=0x84 => return Err(self.unsupported(at, "EXT (extension registry)")),
                0x97 => return Err(self.unsupported(at, "NEXT_BUFFER (out-of-band data)")),
                0x98 => return Err(self.unsupported(at, "READONLY_BUFFER (out-of-band data)")),
                other => {
                    return Err(self.corrupt(at, format!("unknown opcode 0x{other:02x}")));
                }
            }
        }
    }

    fn pairs(&self, items: Vec<NodeId>, at: usize) -> Result<Vec<(NodeId, NodeId)>> {
        if items.len() % 2 != 0 {
            return Err(self.corrupt(at, "a dict with an odd number of keys and values"));
        }
        Ok(items.chunks_exact(2).map(|c| (c[0], c[1])).collect())
    }
}

fn truncate(s: &str) -> String {
    s.chars().take(40).collect()
}

fn trim_ascii_end(mut b: &[u8]) -> &[u8] {
    while let [rest @ .., last] = b {
        if last.is_ascii_whitespace() {
            b = rest;
        } else {
            break;
        }
    }
    b
}

/// Python 2 string-literal escapes (`\\`, `\'`, `\n`, `\xHH`, octal, ...).
fn unescape_str(s: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(s.len());
    let mut i = 0;
    while i < s.len() {
        let c = s[i];
        i += 1;
        if c != b'\\' || i >= s.len() {
            out.push(c);
            continue;
        }
        let e = s[i];
        i += 1;
        match e {
            b'n' => out.push(b'\n'),
            b't' => out.push(b'\t'),
            b'r' => out.push(b'\r'),
            b'a' => out.push(7),
            b'b' => out.push(8),
            b'f' => out.push(12),
            b'v' => out.push(11),
            b'\\' | b'\'' | b'"' => out.push(e),
            b'\n' => {}
            b'x' => {
                let hex = s.get(i..i + 2).and_then(|h| std::str::from_utf8(h).ok());
                match hex.and_then(|h| u8::from_str_radix(h, 16).ok()) {
                    Some(v) => {
                        out.push(v);
                        i += 2;
                    }
                    None => out.extend_from_slice(b"\\x"),
                }
            }
            b'0'..=b'7' => {
                let mut v = (e - b'0') as u32;
                let mut k = 0;
                while k < 2 && i < s.len() && (b'0'..=b'7').contains(&s[i]) {
                    v = v * 8 + (s[i] - b'0') as u32;
                    i += 1;
                    k += 1;
                }
                out.push((v & 0xff) as u8);
            }
            _ => {
                out.push(b'\\');
                out.push(e);
            }
        }
    }
    out
}

/// Python's `raw-unicode-escape`: `\uXXXX` and `\UXXXXXXXX`, every other
/// byte is a Latin-1 character.
fn raw_unicode_escape(s: &[u8]) -> Option<String> {
    let mut out = String::with_capacity(s.len());
    let mut i = 0;
    while i < s.len() {
        let c = s[i];
        let width = match s.get(i + 1) {
            Some(b'u') if c == b'\\' => 4,
            Some(b'U') if c == b'\\' => 8,
            _ => 0,
        };
        if width == 0 {
            out.push(c as char);
            i += 1;
            continue;
        }
        let hex = std::str::from_utf8(s.get(i + 2..i + 2 + width)?).ok()?;
        let v = u32::from_str_radix(hex, 16).ok()?;
        out.push(char::from_u32(v).unwrap_or(char::REPLACEMENT_CHARACTER));
        i += 2 + width;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(b: &[u8]) -> Result<Pickle<'_>> {
        Pickle::parse(Path::new("t.pkl"), b)
    }

    #[test]
    fn half_floats_decode_exactly() {
        use crate::model::dtype::f16_to_f64;
        assert_eq!(f16_to_f64(0x3c00), 1.0);
        assert_eq!(f16_to_f64(0xc000), -2.0);
        assert_eq!(f16_to_f64(0x0001), 2f64.powi(-24));
        assert_eq!(f16_to_f64(0x7c00), f64::INFINITY);
    }

    #[test]
    fn fortran_order_is_transposed_to_c_order() {
        // 2x3 [[0,1,2],[3,4,5]] stored column-major is 0,3,1,4,2,5.
        let a = Array {
            shape: vec![2, 3],
            data: ArrayData::Int(vec![0, 3, 1, 4, 2, 5]),
        };
        assert_eq!(fortran_to_c(a).data, ArrayData::Int(vec![0, 1, 2, 3, 4, 5]));
        // 2x2x2: F offset of (i,j,k) is i + 2j + 4k.
        let f: Vec<i64> = (0..8).collect();
        let c = fortran_to_c(Array {
            shape: vec![2, 2, 2],
            data: ArrayData::Int(f),
        });
        assert_eq!(c.data, ArrayData::Int(vec![0, 4, 2, 6, 1, 5, 3, 7]));
    }

    #[test]
    fn protocol_0_text_opcodes_parse() {
        // (dp0\nS'a'\np1\nI12\nsV\u00e9\np2\nF1.5\ns.
        let p = parse(b"(dp0\nS'a\\n'\np1\nI12\nsV\\u00e9\np2\nF1.5\nsL5L\n0.").unwrap();
        let Value::Dict(items) = p.get(p.root()) else {
            panic!("not a dict")
        };
        assert_eq!(items.len(), 2);
        assert_eq!(*p.get(items[0].0), Value::Bytes(Cow::Borrowed(b"a\n")));
        assert_eq!(*p.get(items[0].1), Value::Int(12));
        assert_eq!(*p.get(items[1].0), Value::Str("é".into()));
        assert_eq!(*p.get(items[1].1), Value::Float(1.5));
    }

    #[test]
    fn long1_sign_extends() {
        let p = parse(b"\x80\x02\x8a\x05\xff\xff\xff\xff\x00.").unwrap();
        assert_eq!(*p.get(p.root()), Value::Int(4294967295));
        let p = parse(b"\x80\x02\x8a\x01\xff.").unwrap();
        assert_eq!(*p.get(p.root()), Value::Int(-1));
    }

    #[test]
    fn memo_shares_and_mutation_is_visible() {
        // [] PUT 0, then GET 0 APPEND 1 to the shared list: ([1], [1]).
        let p = parse(b"\x80\x02]q\x00h\x00K\x01a\x86.").unwrap();
        let Value::Tuple(t) = p.get(p.root()) else {
            panic!()
        };
        assert_eq!(t[0], t[1]);
    }
}

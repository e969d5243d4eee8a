//! The binary buffer and its views and accessors, pushed into the document
//! through typed indices. Views are padded to 4 bytes.

use gltf_json::accessor::{ComponentType, GenericComponentType, Type};
use gltf_json::buffer::{Stride, Target, View};
use gltf_json::validation::{Checked, USize64};
use gltf_json::{Accessor, Index, Root, Value};

/// Collects the bytes of buffer 0 while accessors are added.
#[derive(Default)]
pub struct Bin {
    /// The bytes so far.
    pub data: Vec<u8>,
    /// Bytes of the placeholder buffer 1 that meshopt-compressed views
    /// decode into (EXT_meshopt_compression, no fallback data).
    pub decoded_len: usize,
}

/// EXT_meshopt_compression codec of one view.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    /// Stored as is in buffer 0.
    Plain,
    /// Mode ATTRIBUTES with a filter ("NONE", "QUATERNION", "EXPONENTIAL").
    Attributes(&'static str),
    /// Mode TRIANGLES (index data of a triangle list).
    Triangles,
}

/// Element type of an accessor.
#[derive(Clone, Copy)]
pub enum Elem {
    /// f32.
    F32,
    /// u8.
    U8,
    /// u16.
    U16,
    /// u32.
    U32,
    /// i8 (quantised normals).
    I8,
    /// i16 (quantised morph deltas, filtered rotations).
    I16,
}

impl Elem {
    fn component(self) -> ComponentType {
        match self {
            Elem::F32 => ComponentType::F32,
            Elem::U8 => ComponentType::U8,
            Elem::U16 => ComponentType::U16,
            Elem::U32 => ComponentType::U32,
            Elem::I8 => ComponentType::I8,
            Elem::I16 => ComponentType::I16,
        }
    }
}

/// Little-endian bytes of a slice of numbers.
pub trait LeBytes {
    /// Append the little-endian bytes.
    fn put(&self, out: &mut Vec<u8>);
}

macro_rules! le {
    ($($t:ty),*) => {$(
        impl LeBytes for [$t] {
            fn put(&self, out: &mut Vec<u8>) {
                out.reserve(self.len() * std::mem::size_of::<$t>());
                for x in self {
                    out.extend_from_slice(&x.to_le_bytes());
                }
            }
        }
    )*};
}
le!(f32, u8, u16, u32, i8, i16);

impl Bin {
    /// A new view holding `values`, encoded straight into the buffer.
    pub fn view_of<T>(
        &mut self,
        root: &mut Root,
        values: &[T],
        target: Option<Target>,
    ) -> Index<View>
    where
        [T]: LeBytes,
    {
        while self.data.len() % 4 != 0 {
            self.data.push(0);
        }
        let offset = self.data.len();
        values.put(&mut self.data);
        let len = self.data.len() - offset;
        root.push(View {
            buffer: Index::new(0),
            byte_length: USize64(len as u64),
            byte_offset: Some(USize64(offset as u64)),
            byte_stride: None,
            name: None,
            target: target.map(Checked::Valid),
            extensions: None,
            extras: Default::default(),
        })
    }
}

impl Bin {
    /// A view of raw little-endian `bytes` (`count` elements of `stride`
    /// bytes), stored plain or through meshoptimizer's codec. `byteStride`
    /// is written for vertex attributes only (glTF forbids it elsewhere).
    pub fn view_bytes(
        &mut self,
        root: &mut Root,
        bytes: &[u8],
        stride: usize,
        count: usize,
        target: Option<Target>,
        codec: Codec,
    ) -> Index<View> {
        debug_assert_eq!(bytes.len(), stride * count);
        let byte_stride = (target == Some(Target::ArrayBuffer)).then_some(Stride(stride));
        while self.data.len() % 4 != 0 {
            self.data.push(0);
        }
        let encoded = match codec {
            Codec::Plain => None,
            Codec::Attributes(filter) => {
                Some((encode_vertices(bytes, stride, count), "ATTRIBUTES", filter))
            }
            Codec::Triangles => Some((encode_triangles(bytes, stride), "TRIANGLES", "NONE")),
        };
        let Some((enc, mode, filter)) = encoded else {
            let offset = self.data.len();
            self.data.extend_from_slice(bytes);
            return root.push(View {
                buffer: Index::new(0),
                byte_length: USize64(bytes.len() as u64),
                byte_offset: Some(USize64(offset as u64)),
                byte_stride,
                name: None,
                target: target.map(Checked::Valid),
                extensions: None,
                extras: Default::default(),
            });
        };
        let offset = self.data.len();
        self.data.extend_from_slice(&enc);
        while self.decoded_len % 4 != 0 {
            self.decoded_len += 1;
        }
        let decoded_at = self.decoded_len;
        self.decoded_len += bytes.len();
        let mut ext = serde_json::json!({
            "buffer": 0,
            "byteOffset": offset,
            "byteLength": enc.len(),
            "byteStride": stride,
            "count": count,
            "mode": mode,
        });
        if filter != "NONE" {
            ext["filter"] = filter.into();
        }
        let mut others = serde_json::Map::new();
        others.insert("EXT_meshopt_compression".into(), ext);
        root.push(View {
            buffer: Index::new(1),
            byte_length: USize64(bytes.len() as u64),
            byte_offset: Some(USize64(decoded_at as u64)),
            byte_stride,
            name: None,
            target: target.map(Checked::Valid),
            extensions: Some(gltf_json::extensions::buffer::View { others }),
            extras: Default::default(),
        })
    }
}

/// meshoptimizer's attribute codec over elements of `stride` bytes.
fn encode_vertices(bytes: &[u8], stride: usize, count: usize) -> Vec<u8> {
    // The codec reads whole elements: copy into stride-sized chunks of a
    // type of that size (strides are multiples of 4 up to 256).
    macro_rules! enc {
        ($($n:literal),*) => {
            match stride {
                $($n => {
                    let el: Vec<[u8; $n]> = bytes
                        .chunks_exact($n)
                        .map(|c| <[u8; $n]>::try_from(c).expect("chunk of stride"))
                        .collect();
                    debug_assert_eq!(el.len(), count);
                    meshopt::encode_vertex_buffer(&el).expect("meshopt vertex encoding")
                })*
                _ => unreachable!("stride {stride} is not used"),
            }
        };
    }
    enc!(4, 8, 12, 16, 20, 24, 28, 32)
}

/// meshoptimizer's triangle codec; `stride` 2 or 4 is the decoded width.
fn encode_triangles(bytes: &[u8], stride: usize) -> Vec<u8> {
    let idx: Vec<u32> = match stride {
        2 => bytes
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]) as u32)
            .collect(),
        _ => bytes
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
    };
    let n = idx.iter().max().map_or(0, |&m| m as usize + 1);
    meshopt::encode_index_buffer(&idx, n).expect("meshopt index encoding")
}

/// Little-endian bytes of numbers.
pub fn le_bytes<T>(values: &[T]) -> Vec<u8>
where
    [T]: LeBytes,
{
    let mut out = Vec::new();
    values.put(&mut out);
    out
}

/// A plain accessor over a whole view.
pub fn accessor(
    root: &mut Root,
    view: Option<Index<View>>,
    count: usize,
    elem: Elem,
    ty: Type,
    minmax: Option<(Vec<f32>, Vec<f32>)>,
) -> Accessor {
    let (min, max) = match minmax {
        Some((lo, hi)) => (Some(Value::from(lo)), Some(Value::from(hi))),
        None => (None, None),
    };
    let _ = root;
    Accessor {
        buffer_view: view,
        byte_offset: view.map(|_| USize64(0)),
        count: USize64(count as u64),
        component_type: Checked::Valid(GenericComponentType(elem.component())),
        extensions: None,
        extras: Default::default(),
        type_: Checked::Valid(ty),
        min,
        max,
        name: None,
        normalized: false,
        sparse: None,
    }
}

/// Component-wise min and max of 3-vectors.
pub fn bounds3(v: &[[f32; 3]]) -> (Vec<f32>, Vec<f32>) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in v {
        for c in 0..3 {
            lo[c] = lo[c].min(p[c]);
            hi[c] = hi[c].max(p[c]);
        }
    }
    (lo.to_vec(), hi.to_vec())
}

/// Flatten 3-vectors.
pub fn flat3(v: &[[f32; 3]]) -> Vec<f32> {
    v.iter().flatten().copied().collect()
}

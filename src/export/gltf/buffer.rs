//! The binary buffer and its views and accessors, pushed into the document
//! through typed indices. Views are padded to 4 bytes.

use gltf_json::accessor::{ComponentType, GenericComponentType, Type};
use gltf_json::buffer::{Target, View};
use gltf_json::validation::{Checked, USize64};
use gltf_json::{Accessor, Index, Root, Value};

/// Collects the bytes of buffer 0 while accessors are added.
#[derive(Default)]
pub struct Bin {
    /// The bytes so far.
    pub data: Vec<u8>,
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
}

impl Elem {
    fn component(self) -> ComponentType {
        match self {
            Elem::F32 => ComponentType::F32,
            Elem::U8 => ComponentType::U8,
            Elem::U16 => ComponentType::U16,
            Elem::U32 => ComponentType::U32,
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
le!(f32, u8, u16, u32);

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

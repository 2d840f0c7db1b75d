//! Reading accessors into `f64` values with every offset and length checked against the
//! buffers (a malformed file gives an error, never a panic). Handles every component type,
//! `normalized`, `byteStride`, accessors without a buffer view (all zeros) and sparse
//! accessors.

use super::FileContext;
use crate::error::Result;
use gltf::accessor::{DataType, Dimensions};

/// Most elements of an accessor without a buffer view (its values are zeros, so its count is
/// not bounded by any buffer).
const MAX_BUFFERLESS_ELEMENTS: usize = 1 << 24;

/// The values of one accessor, `count × components`, row-major (element by element).
pub(crate) struct AccessorValues {
    /// Number of components per element (1 for SCALAR, 3 for VEC3, 16 for MAT4, ...).
    pub(crate) components: usize,
    /// `count × components` values.
    pub(crate) values: Vec<f64>,
}

impl AccessorValues {
    /// Number of elements.
    pub(crate) fn count(&self) -> usize {
        self.values.len().checked_div(self.components).unwrap_or(0)
    }
    /// Element `e` as a slice of `components` values.
    pub(crate) fn element(&self, e: usize) -> &[f64] {
        &self.values[e * self.components..(e + 1) * self.components]
    }
}

pub(crate) fn type_name(dims: Dimensions) -> &'static str {
    match dims {
        Dimensions::Scalar => "SCALAR",
        Dimensions::Vec2 => "VEC2",
        Dimensions::Vec3 => "VEC3",
        Dimensions::Vec4 => "VEC4",
        Dimensions::Mat2 => "MAT2",
        Dimensions::Mat3 => "MAT3",
        Dimensions::Mat4 => "MAT4",
    }
}

pub(crate) fn component_name(data_type: DataType) -> &'static str {
    match data_type {
        DataType::I8 => "BYTE",
        DataType::U8 => "UNSIGNED_BYTE",
        DataType::I16 => "SHORT",
        DataType::U16 => "UNSIGNED_SHORT",
        DataType::U32 => "UNSIGNED_INT",
        DataType::F32 => "FLOAT",
    }
}

fn decode(bytes: &[u8], data_type: DataType, normalized: bool) -> f64 {
    // `bytes` has exactly `data_type.size()` bytes (checked by the caller).
    let mut b4 = [0u8; 4];
    b4[..bytes.len()].copy_from_slice(bytes);
    match data_type {
        DataType::I8 => {
            let v = f64::from(i8::from_le_bytes([b4[0]]));
            if normalized { (v / 127.0).max(-1.0) } else { v }
        }
        DataType::U8 => {
            let v = f64::from(b4[0]);
            if normalized { v / 255.0 } else { v }
        }
        DataType::I16 => {
            let v = f64::from(i16::from_le_bytes([b4[0], b4[1]]));
            if normalized { (v / 32767.0).max(-1.0) } else { v }
        }
        DataType::U16 => {
            let v = f64::from(u16::from_le_bytes([b4[0], b4[1]]));
            if normalized { v / 65535.0 } else { v }
        }
        DataType::U32 => f64::from(u32::from_le_bytes(b4)),
        DataType::F32 => f64::from(f32::from_le_bytes(b4)),
    }
}

/// The bytes of a buffer view, checked against its buffer.
fn view_bytes<'b>(
    view: &gltf::buffer::View,
    buffers: &'b [Vec<u8>],
    ctx: &FileContext,
) -> Result<&'b [u8]> {
    let buffer = buffers.get(view.buffer().index()).ok_or_else(|| {
        ctx.error(format!("bufferView {} uses buffer {}, which does not exist", view.index(), view.buffer().index()))
    })?;
    let start = view.offset();
    let end = start.checked_add(view.length());
    match end {
        Some(end) if end <= buffer.len() => Ok(&buffer[start..end]),
        _ => Err(ctx.error(format!(
            "bufferView {} covers bytes {start}..{} of buffer {}, which has only {} bytes",
            view.index(),
            start.saturating_add(view.length()),
            view.buffer().index(),
            buffer.len()
        ))),
    }
}

/// Reads `count` elements of `components` values of `data_type` from `bytes`, element `e`
/// starting at `offset + e * stride`.
#[allow(clippy::too_many_arguments)]
fn read_strided(
    bytes: &[u8],
    offset: usize,
    stride: usize,
    count: usize,
    components: usize,
    data_type: DataType,
    normalized: bool,
    what: &str,
    ctx: &FileContext,
) -> Result<Vec<f64>> {
    let size = data_type.size();
    let element_bytes = size * components;
    if count > 0 {
        let last_end = (count - 1)
            .checked_mul(stride)
            .and_then(|x| x.checked_add(offset))
            .and_then(|x| x.checked_add(element_bytes));
        match last_end {
            Some(end) if end <= bytes.len() => {}
            _ => {
                return Err(ctx.error(format!(
                    "{what}: {count} elements of {element_bytes} bytes (stride {stride}, offset {offset}) \
                     do not fit in its buffer view of {} bytes; the accessor's count, byteOffset or the \
                     view's byteLength is wrong",
                    bytes.len()
                )))
            }
        }
    }
    let mut values = Vec::with_capacity(count * components);
    for e in 0..count {
        let base = offset + e * stride;
        for c in 0..components {
            let s = base + c * size;
            values.push(decode(&bytes[s..s + size], data_type, normalized));
        }
    }
    Ok(values)
}

/// Reads one accessor; `what` names it in errors (e.g. "POSITION of primitive 0 of mesh 0").
pub(crate) fn read_accessor(
    accessor: &gltf::Accessor,
    buffers: &[Vec<u8>],
    what: &str,
    ctx: &FileContext,
) -> Result<AccessorValues> {
    let what = format!("{what} (accessor {})", accessor.index());
    let dims = accessor.dimensions();
    let components = dims.multiplicity();
    let data_type = accessor.data_type();
    if matches!(dims, Dimensions::Mat2 | Dimensions::Mat3 | Dimensions::Mat4) && data_type != DataType::F32 {
        return Err(ctx.error(format!(
            "{what} is a {} matrix of {}; armo reads matrices only as FLOAT",
            type_name(dims),
            component_name(data_type)
        )));
    }
    let count = accessor.count();
    let normalized = accessor.normalized();
    let element_bytes = data_type.size() * components;
    let mut values = match accessor.view() {
        None => {
            // All zeros (then perhaps sparse); cap the size so a bogus count cannot exhaust memory.
            if count > MAX_BUFFERLESS_ELEMENTS {
                return Err(ctx.error(format!(
                    "{what} has no bufferView and count {count}; armo reads at most \
                     {MAX_BUFFERLESS_ELEMENTS} elements from such an accessor"
                )));
            }
            vec![0.0; count * components]
        }
        Some(view) => {
            let bytes = view_bytes(&view, buffers, ctx)?;
            let stride = view.stride().unwrap_or(element_bytes);
            if stride < element_bytes {
                return Err(ctx.error(format!(
                    "{what}: byteStride {stride} is smaller than one element ({element_bytes} bytes)"
                )));
            }
            read_strided(bytes, accessor.offset(), stride, count, components, data_type, normalized, &what, ctx)?
        }
    };
    if let Some(sparse) = accessor.sparse() {
        let n = sparse.count();
        let indices = sparse.indices();
        let index_type = match indices.index_type() {
            gltf::accessor::sparse::IndexType::U8 => DataType::U8,
            gltf::accessor::sparse::IndexType::U16 => DataType::U16,
            gltf::accessor::sparse::IndexType::U32 => DataType::U32,
        };
        let ibytes = view_bytes(&indices.view(), buffers, ctx)?;
        let idx = read_strided(
            ibytes,
            indices.offset(),
            index_type.size(),
            n,
            1,
            index_type,
            false,
            &format!("{what}, sparse indices"),
            ctx,
        )?;
        let sv = sparse.values();
        let vbytes = view_bytes(&sv.view(), buffers, ctx)?;
        let vals = read_strided(
            vbytes,
            sv.offset(),
            element_bytes,
            n,
            components,
            data_type,
            normalized,
            &format!("{what}, sparse values"),
            ctx,
        )?;
        for (s, &i) in idx.iter().enumerate() {
            let i = i as usize;
            if i >= count {
                return Err(ctx.error(format!(
                    "{what}: sparse index {i} is out of range (the accessor has {count} elements)"
                )));
            }
            values[i * components..(i + 1) * components]
                .copy_from_slice(&vals[s * components..(s + 1) * components]);
        }
    }
    Ok(AccessorValues { components, values })
}

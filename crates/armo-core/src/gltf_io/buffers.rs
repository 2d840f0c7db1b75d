//! Resolving a file's buffers: the GLB binary chunk, base64 `data:` URIs, or external files
//! (relative URIs, resolved against the model's folder).

use super::FileContext;
use crate::error::Result;
use base64::Engine as _;
use gltf::buffer::Source;
use std::io::Read as _;
use std::path::{Component, Path, PathBuf};

/// Decodes `%XX` escapes of a relative URI (`my%20model.bin` → `my model.bin`).
fn percent_decode(uri: &str) -> String {
    let bytes = uri.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' && i + 2 < bytes.len() {
            let hex = std::str::from_utf8(&bytes[i + 1..i + 3]).ok();
            if let Some(v) = hex.and_then(|h| u8::from_str_radix(h, 16).ok()) {
                out.push(v);
                i += 3;
                continue;
            }
        }
        out.push(bytes[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// The bytes of a `data:` URI (base64 only, as glTF requires).
fn decode_data_uri(uri: &str, buffer_index: usize, ctx: &FileContext) -> Result<Vec<u8>> {
    let (header, payload) = uri.split_once(',').ok_or_else(|| {
        ctx.error(format!("buffer {buffer_index} has a data URI without a ',' separating header and data"))
    })?;
    if !header.ends_with(";base64") {
        return Err(ctx.error(format!(
            "buffer {buffer_index} has a data URI that is not base64 ({header:?}); glTF needs \
             'data:application/octet-stream;base64,...'"
        )));
    }
    base64::engine::general_purpose::STANDARD
        .decode(payload.trim())
        .map_err(|e| ctx.error(format!("buffer {buffer_index}: invalid base64 data ({e})")))
}

/// Largest buffer accepted, bytes (a mouse model is a few MB; this bounds what a file can make
/// armo allocate).
pub(crate) const MAX_BUFFER_BYTES: usize = 1 << 30;

/// The relative path a buffer URI names inside the model's folder, or an error when it could
/// leave it: absolute paths, `..`, drive letters or URI schemes (`file:`, `http:`) are refused.
fn confined_relative_path(uri: &str, buffer_index: usize, ctx: &FileContext) -> Result<PathBuf> {
    let decoded = percent_decode(uri);
    let refuse = |why: &str| {
        ctx.error(format!(
            "buffer {buffer_index} names {uri:?}, {why}; external buffers must be relative paths \
             inside the model's folder"
        ))
    };
    if decoded.contains(':') {
        return Err(refuse("a URI scheme or drive letter"));
    }
    if decoded.starts_with('/') || decoded.starts_with('\\') {
        return Err(refuse("an absolute path"));
    }
    let relative = PathBuf::from(decoded.replace('\\', "/"));
    for part in relative.components() {
        match part {
            Component::Normal(_) | Component::CurDir => {}
            _ => return Err(refuse("a path leaving the model's folder")),
        }
    }
    Ok(relative)
}

/// Reads the `length` bytes of an external buffer: a regular file inside `folder` (after
/// resolving symbolic links), at least `length` bytes long; nothing beyond `length` is read.
fn read_external_buffer(folder: &Path, uri: &str, buffer_index: usize, length: usize, ctx: &FileContext) -> Result<Vec<u8>> {
    let relative = confined_relative_path(uri, buffer_index, ctx)?;
    let file = folder.join(&relative);
    let cannot = |e: std::io::Error| ctx.error(format!("cannot read buffer {buffer_index} from {}: {e}", file.display()));
    let real_folder = folder.canonicalize().map_err(cannot)?;
    let real_file = file.canonicalize().map_err(cannot)?;
    if !real_file.starts_with(&real_folder) {
        return Err(ctx.error(format!(
            "buffer {buffer_index} names {uri:?}, which links outside the model's folder"
        )));
    }
    let metadata = std::fs::metadata(&real_file).map_err(cannot)?;
    if !metadata.is_file() {
        return Err(ctx.error(format!(
            "buffer {buffer_index} names {}, which is not a regular file",
            file.display()
        )));
    }
    if length > MAX_BUFFER_BYTES {
        return Err(ctx.error(format!(
            "buffer {buffer_index} declares byteLength {length}, more than the {MAX_BUFFER_BYTES} bytes armo reads"
        )));
    }
    if metadata.len() < length as u64 {
        return Err(ctx.error(format!(
            "buffer {buffer_index} declares byteLength {length} but {} holds only {} bytes",
            file.display(),
            metadata.len()
        )));
    }
    let mut data = Vec::with_capacity(length);
    std::fs::File::open(&real_file)
        .and_then(|f| f.take(length as u64).read_to_end(&mut data))
        .map_err(cannot)?;
    Ok(data)
}

/// All buffers of `document`, each at least as long as its declared `byteLength`.
pub(crate) fn resolve_buffers(
    document: &gltf::Document,
    blob: Option<&[u8]>,
    folder: Option<&Path>,
    ctx: &FileContext,
) -> Result<Vec<Vec<u8>>> {
    let mut out = Vec::new();
    for buffer in document.buffers() {
        let i = buffer.index();
        let data = match buffer.source() {
            Source::Bin => blob
                .ok_or_else(|| {
                    ctx.error(format!(
                        "buffer {i} refers to the GLB binary chunk, but the file has none"
                    ))
                })?
                .to_vec(),
            Source::Uri(uri) if uri.starts_with("data:") => decode_data_uri(uri, i, ctx)?,
            Source::Uri(uri) => {
                let folder = folder.ok_or_else(|| {
                    ctx.error(format!(
                        "buffer {i} is the external file {uri:?}, but no folder was given to \
                         resolve it (read the model from its path, or embed the buffer)"
                    ))
                })?;
                read_external_buffer(folder, uri, i, buffer.length(), ctx)?
            }
        };
        if data.len() < buffer.length() {
            return Err(ctx.error(format!(
                "buffer {i} declares byteLength {} but holds only {} bytes",
                buffer.length(),
                data.len()
            )));
        }
        out.push(data);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::{confined_relative_path, percent_decode};
    use crate::gltf_io::FileContext;

    #[test]
    fn percent_decode_handles_escapes_and_stray_percent_signs() {
        assert_eq!(percent_decode("my%20model.bin"), "my model.bin");
        assert_eq!(percent_decode("a%2"), "a%2");
        assert_eq!(percent_decode("100%"), "100%");
        assert_eq!(percent_decode("plain.bin"), "plain.bin");
    }

    #[test]
    fn buffer_uris_cannot_leave_the_models_folder() {
        let ctx = FileContext { path: "model.gltf".into() };
        for uri in ["/etc/passwd", "../secret.bin", "a/../../b.bin", "file:///dev/zero", "C:/x.bin", "%2E%2E/x.bin", "\\\\server\\x"] {
            assert!(confined_relative_path(uri, 0, &ctx).is_err(), "{uri}");
        }
        for uri in ["model.bin", "sub/model.bin", "./model.bin", "my%20model.bin"] {
            assert!(confined_relative_path(uri, 0, &ctx).is_ok(), "{uri}");
        }
    }
}

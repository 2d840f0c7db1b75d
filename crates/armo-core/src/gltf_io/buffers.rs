//! Resolving a file's buffers: the GLB binary chunk, base64 `data:` URIs, or external files
//! (relative URIs, resolved against the model's folder).

use super::FileContext;
use crate::error::Result;
use base64::Engine as _;
use gltf::buffer::Source;
use std::path::Path;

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
                let file = folder.join(percent_decode(uri));
                std::fs::read(&file).map_err(|e| {
                    ctx.error(format!("cannot read buffer {i} from {}: {e}", file.display()))
                })?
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
    use super::percent_decode;

    #[test]
    fn percent_decode_handles_escapes_and_stray_percent_signs() {
        assert_eq!(percent_decode("my%20model.bin"), "my model.bin");
        assert_eq!(percent_decode("a%2"), "a%2");
        assert_eq!(percent_decode("100%"), "100%");
        assert_eq!(percent_decode("plain.bin"), "plain.bin");
    }
}

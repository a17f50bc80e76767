//! Reading a glTF file and its buffers: the glb's BIN chunk, data URIs and `.bin` files inside the asset's folder.

use std::path::{Path, PathBuf};

use t4d_runtime::NodeError;

/// Why a URI of a glTF file may not be read ([`resolve_uri`]).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum UriError {
    #[error("URI `{0}`: only relative file names inside the asset's folder and data: URIs are supported")]
    Scheme(String),
    #[error("URI `{0}` is not valid UTF-8")]
    NotUtf8(String),
    #[error("URI `{0}` climbs out of the asset's folder")]
    ClimbsOut(String),
    #[error("URI `{0}` is an absolute path; only files inside the asset's folder are read")]
    Absolute(String),
    #[error("URI `{0}` names no file")]
    NoFile(String),
}

/// Why a buffer of a glTF document could not be loaded ([`import_buffers`]); `buffer` is its index.
#[derive(Debug, thiserror::Error)]
pub enum BufferError {
    #[error("buffer {0} refers to the glb BIN chunk, which is missing")]
    NoBinChunk(usize),
    #[error("buffer {buffer}: bad data URI: {error}")]
    DataUri { buffer: usize, error: gltf::Error },
    #[error("buffer {buffer}: external file `{uri}` needs the asset's folder")]
    NoFolder { buffer: usize, uri: String },
    #[error("buffer {buffer}: {error}")]
    Uri { buffer: usize, error: UriError },
    #[error("buffer {buffer}: cannot open `{uri}` ({}): {error}", file.display())]
    Open {
        buffer: usize,
        uri: String,
        file: PathBuf,
        error: std::io::Error,
    },
    #[error("buffer {buffer}: `{uri}` ({}) leads out of the asset's folder through a link", file.display())]
    Link {
        buffer: usize,
        uri: String,
        file: PathBuf,
    },
    #[error("buffer {buffer}: `{uri}`: {error}")]
    Read {
        buffer: usize,
        uri: String,
        error: NodeError,
    },
    #[error("buffer {buffer}: `{uri}` ({}) has {len} bytes but byteLength is {byte_length}", file.display())]
    ShortFile {
        buffer: usize,
        uri: String,
        file: PathBuf,
        len: u64,
        byte_length: usize,
    },
    #[error("buffer {buffer} has {len} bytes but byteLength is {byte_length}")]
    Short {
        buffer: usize,
        len: usize,
        byte_length: usize,
    },
}

/// A glTF document with its buffers loaded (images are not decoded).
pub struct GltfAsset {
    pub doc: gltf::Document,
    pub buffers: Vec<gltf::buffer::Data>,
    pub path: PathBuf,
    /// External files read (or looked for) besides `path`: the `.bin` buffers.
    pub files: Vec<PathBuf>,
}

/// Open a `.gltf` or `.glb` file and load its buffers (embedded, `.bin` beside it, or data URIs).
pub fn open(path: &Path) -> Result<GltfAsset, NodeError> {
    let bytes = crate::load_mesh::read_regular_file(path)?;
    // gltf-json 1.4's validator indexes `accessors[POSITION]` before checking the index exists, so a file whose
    // POSITION names a missing accessor panics inside the crate (found by tests/tests/fuzz.rs): check that first
    // on the unvalidated JSON, and contain any other panic of the validator.
    if position_names_a_missing_accessor(&bytes) {
        return Err(NodeError::io(
            path,
            "not a valid glTF/glb file: a POSITION attribute names an accessor that does not exist",
        ));
    }
    let parsed = std::panic::catch_unwind(|| gltf::Gltf::from_slice(&bytes)).map_err(|_| {
        NodeError::io(
            path,
            "not a valid glTF/glb file: a POSITION attribute names an accessor that does not exist",
        )
    })?;
    let g = parsed.map_err(|e| NodeError::io(path, format!("not a valid glTF/glb file: {e}")))?;
    let mut files = Vec::new();
    let buffers = import_buffers(&g.document, path.parent(), g.blob, &mut files)
        .map_err(|m| NodeError::io(path, m))?;
    Ok(GltfAsset {
        doc: g.document,
        buffers,
        path: path.to_path_buf(),
        files,
    })
}

/// Whether some primitive's POSITION names an accessor index beyond the file's accessors (JSON not validated).
fn position_names_a_missing_accessor(bytes: &[u8]) -> bool {
    let json: std::borrow::Cow<'_, [u8]> = if bytes.starts_with(b"glTF") {
        match gltf::Glb::from_slice(bytes) {
            Ok(glb) => glb.json,
            Err(_) => return false,
        }
    } else {
        std::borrow::Cow::Borrowed(bytes)
    };
    let Ok(root) = gltf::json::Root::from_slice(&json) else {
        return false;
    };
    let positions = gltf::json::validation::Checked::Valid(gltf::json::mesh::Semantic::Positions);
    root.meshes.iter().flat_map(|m| &m.primitives).any(|p| {
        p.attributes
            .get(&positions)
            .is_some_and(|i| i.value() >= root.accessors.len())
    })
}

/// Decode `%XX` escapes of a URI reference (glTF URIs are percent-encoded).
fn percent_decode(uri: &str) -> Option<String> {
    let b = uri.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| (c as char).to_digit(16);
        match (
            b[i],
            b.get(i + 1).copied().and_then(hex),
            b.get(i + 2).copied().and_then(hex),
        ) {
            (b'%', Some(h), Some(l)) => {
                out.push((h * 16 + l) as u8);
                i += 3;
            }
            (c, _, _) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8(out).ok()
}

/// The file a relative URI names inside `base`, or why it may not be read: absolute paths, schemes other than
/// `data:`, and `..` climbing out of the asset's folder (also through symlinks) are refused.
pub fn resolve_uri(base: &Path, uri: &str) -> Result<PathBuf, UriError> {
    use std::path::Component;
    if uri.contains(':') {
        return Err(UriError::Scheme(uri.to_string()));
    }
    let rel = percent_decode(uri).ok_or_else(|| UriError::NotUtf8(uri.to_string()))?;
    let mut parts: Vec<&std::ffi::OsStr> = Vec::new();
    for c in Path::new(&rel).components() {
        match c {
            Component::Normal(n) => parts.push(n),
            Component::CurDir => {}
            Component::ParentDir => {
                if parts.pop().is_none() {
                    return Err(UriError::ClimbsOut(uri.to_string()));
                }
            }
            Component::RootDir | Component::Prefix(_) => {
                return Err(UriError::Absolute(uri.to_string()))
            }
        }
    }
    if parts.is_empty() {
        return Err(UriError::NoFile(uri.to_string()));
    }
    Ok(parts.iter().fold(base.to_path_buf(), |p, n| p.join(n)))
}

/// Load the buffers of a glTF document: the glb's BIN chunk, data URIs, or regular files inside `base` (the
/// asset's folder) holding at least the declared `byteLength`. Every external file is pushed on `files` before it
/// is read, found or not. The errors are for the asset's path to be added.
pub fn import_buffers(
    doc: &gltf::Document,
    base: Option<&Path>,
    mut blob: Option<Vec<u8>>,
    files: &mut Vec<PathBuf>,
) -> Result<Vec<gltf::buffer::Data>, BufferError> {
    let mut out = Vec::new();
    for buffer in doc.buffers() {
        let i = buffer.index();
        let mut data = match buffer.source() {
            gltf::buffer::Source::Bin => blob.take().ok_or(BufferError::NoBinChunk(i))?,
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                gltf::buffer::Data::from_source(buffer.source(), None)
                    .map_err(|error| BufferError::DataUri { buffer: i, error })?
                    .0
            }
            gltf::buffer::Source::Uri(uri) => {
                let base = base.ok_or_else(|| BufferError::NoFolder {
                    buffer: i,
                    uri: uri.to_string(),
                })?;
                let file = resolve_uri(base, uri)
                    .map_err(|error| BufferError::Uri { buffer: i, error })?;
                files.push(file.clone());
                let folder = if base.as_os_str().is_empty() {
                    Path::new(".")
                } else {
                    base
                };
                let inside = match (file.canonicalize(), folder.canonicalize()) {
                    (Ok(f), Ok(b)) => f.starts_with(b),
                    (Err(error), _) | (_, Err(error)) => {
                        return Err(BufferError::Open {
                            buffer: i,
                            uri: uri.to_string(),
                            file,
                            error,
                        })
                    }
                };
                if !inside {
                    return Err(BufferError::Link {
                        buffer: i,
                        uri: uri.to_string(),
                        file,
                    });
                }
                let read = |error| BufferError::Read {
                    buffer: i,
                    uri: uri.to_string(),
                    error,
                };
                let len = crate::load_mesh::regular_file_len(&file).map_err(read)?;
                if len < buffer.length() as u64 {
                    return Err(BufferError::ShortFile {
                        buffer: i,
                        uri: uri.to_string(),
                        file,
                        len,
                        byte_length: buffer.length(),
                    });
                }
                crate::load_mesh::read_regular_file(&file).map_err(read)?
            }
        };
        if data.len() < buffer.length() {
            return Err(BufferError::Short {
                buffer: i,
                len: data.len(),
                byte_length: buffer.length(),
            });
        }
        // As gltf::import_buffers does: pad to a multiple of 4.
        while data.len() % 4 != 0 {
            data.push(0);
        }
        out.push(gltf::buffer::Data(data));
    }
    Ok(out)
}

impl GltfAsset {
    pub(crate) fn err(&self, msg: impl std::fmt::Display) -> NodeError {
        NodeError::io(&self.path, msg)
    }
    /// Buffer lookup closure for gltf readers.
    pub fn buffer_data<'s>(&'s self) -> impl Clone + Fn(gltf::Buffer<'_>) -> Option<&'s [u8]> + 's {
        move |b: gltf::Buffer<'_>| self.buffers.get(b.index()).map(|d| &d.0[..])
    }
}

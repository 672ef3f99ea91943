//! Checkpoints: one safetensors file of named f32 tensors with metadata `config`
//! (JSON), `step` and a CRC-32 of the tensor data, the same bytes for the same model,
//! written atomically (a temp file in the same folder, synced, then renamed over the old
//! one), so a crash never leaves a broken checkpoint. Loading checks names, shapes, the checksum and
//! finiteness, and every error names the file and the tensor.

use crate::error::{Error, Result};
use safetensors::{Dtype, SafeTensors};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// A loaded checkpoint.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    pub path: PathBuf,
    /// The `config` metadata (at least the model's sizes).
    pub config: serde_json::Value,
    /// The `step` metadata.
    pub step: u64,
    /// Other metadata, as stored.
    pub metadata: HashMap<String, String>,
    /// Tensors by name: (shape, values).
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    /// The CRC-32 and length of the file's bytes as read (the very bytes the tensors came
    /// from, so an identity built from them cannot belong to a file swapped in later).
    pub file_crc32: u32,
    pub file_len: u64,
}

fn ferr(path: &Path, msg: impl Into<String>) -> Error {
    Error::File { path: path.display().to_string(), msg: msg.into() }
}

fn crc_of<'a>(tensors: impl Iterator<Item = (&'a str, &'a [u8])>) -> u32 {
    let mut h = crc32fast::Hasher::new();
    for (name, bytes) in tensors {
        h.update(name.as_bytes());
        h.update(bytes);
    }
    h.finalize()
}

/// Writes `tensors` (name, shape, values) with `config`, `step` and `extra` metadata to
/// `path` atomically. A non-finite value is refused, so a diverged run cannot
/// overwrite a good checkpoint.
pub fn save(
    path: &Path,
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    config: &serde_json::Value,
    step: u64,
    extra: &[(String, String)],
) -> Result<()> {
    let mut sorted: Vec<&(String, Vec<usize>, Vec<f32>)> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(&b.0));
    for (name, shape, v) in &sorted {
        if v.len() != shape.iter().product::<usize>() {
            return Err(ferr(path, format!("tensor `{name}`: {} values for shape {shape:?}", v.len())));
        }
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(ferr(path, format!("refusing to save: tensor `{name}` holds {} at index {i}", v[i])));
        }
    }
    let bytes: Vec<&[u8]> = sorted.iter().map(|t| bytemuck::cast_slice::<f32, u8>(&t.2)).collect();
    let crc = crc_of(sorted.iter().zip(&bytes).map(|(t, b)| (t.0.as_str(), *b)));
    let mut meta: BTreeMap<String, String> = extra.iter().cloned().collect();
    meta.insert("config".into(), config.to_string());
    meta.insert("step".into(), step.to_string());
    meta.insert("crc32".into(), format!("{crc:08x}"));
    let tensors: Vec<(&str, &[usize], &[u8])> =
        sorted.iter().zip(&bytes).map(|(t, b)| (t.0.as_str(), t.1.as_slice(), *b)).collect();
    let data = serialize(path, &tensors, &meta)?;
    write_atomic(path, &data)
}

/// The safetensors file of F32 `tensors` (sorted by name) with metadata `meta`, in the layout
/// `safetensors::serialize` writes (the header's length as 8 little-endian bytes, the JSON
/// header padded with spaces to a multiple of 8, the data in tensor order) but the same bytes
/// every time: safetensors takes the metadata as a HashMap, whose key order changes from map
/// to map, so two saves of one model would differ. Here the header's keys come in a fixed
/// order. The result is parsed back before it is returned.
fn serialize(path: &Path, tensors: &[(&str, &[usize], &[u8])], meta: &BTreeMap<String, String>) -> Result<Vec<u8>> {
    const METADATA: &str = "__metadata__";
    let mut header = serde_json::Map::new();
    header.insert(METADATA.into(), serde_json::json!(meta));
    let mut offset = 0;
    for &(name, shape, data) in tensors {
        if name == METADATA {
            return Err(ferr(path, format!("a tensor may not be named `{METADATA}`")));
        }
        let info = serde_json::json!({"dtype": "F32", "shape": shape, "data_offsets": [offset, offset + data.len()]});
        header.insert(name.to_string(), info);
        offset += data.len();
    }
    let mut header = serde_json::Value::Object(header).to_string().into_bytes();
    header.resize(header.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + header.len() + offset);
    out.extend_from_slice(&(header.len() as u64).to_le_bytes());
    out.extend_from_slice(&header);
    for &(_, _, data) in tensors {
        out.extend_from_slice(data);
    }
    SafeTensors::deserialize(&out).map_err(|e| ferr(path, format!("serialising: {e}")))?;
    Ok(out)
}

/// The PID in the name of a temp file of [`write_atomic`] (`.NAME.tmp-PID`), if `file_name` is one.
pub fn temp_file_pid(file_name: &str) -> Option<u32> {
    crate::output::atomic::temp_file_pid(file_name)
}

/// Writes `data` to a temp file beside `path` (`.NAME.tmp-PID`), syncs it, and renames it over
/// `path` ([`crate::output::write_atomic`], which every command's output files go through).
pub fn write_atomic(path: &Path, data: &[u8]) -> Result<()> {
    crate::output::write_atomic(path, data)
}

/// Reads and verifies a checkpoint.
pub fn load(path: &Path) -> Result<Checkpoint> {
    let bytes = std::fs::read(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => ferr(path, "no such checkpoint file"),
        _ => ferr(path, format!("cannot read: {e}")),
    })?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| ferr(path, format!("not a valid safetensors file (truncated or corrupted?): {e}")))?;
    let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| ferr(path, format!("bad header: {e}")))?;
    let metadata: HashMap<String, String> = header.metadata().clone().unwrap_or_default();
    let mut names: Vec<String> = st.names().into_iter().cloned().collect();
    names.sort();
    let mut tensors = BTreeMap::new();
    let mut hasher_input = Vec::new();
    for name in &names {
        let view = st.tensor(name).map_err(|e| ferr(path, format!("tensor `{name}`: {e}")))?;
        if view.dtype() != Dtype::F32 {
            return Err(ferr(path, format!("tensor `{name}` has dtype {:?}, expected F32", view.dtype())));
        }
        hasher_input.push((name.as_str(), view.data()));
        let v: Vec<f32> = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        tensors.insert(name.clone(), (view.shape().to_vec(), v));
    }
    if let Some(want) = metadata.get("crc32") {
        let got = format!("{:08x}", crc_of(hasher_input.into_iter()));
        if &got != want {
            return Err(ferr(path, format!("corrupted: tensor data checksum {got} does not match the stored {want}")));
        }
    }
    for (name, (_, v)) in &tensors {
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(ferr(path, format!("tensor `{name}` holds {} at index {i}", v[i])));
        }
    }
    let config = match metadata.get("config") {
        Some(c) => serde_json::from_str(c).map_err(|e| ferr(path, format!("metadata `config` is not JSON: {e}")))?,
        None => serde_json::Value::Null,
    };
    let step = match metadata.get("step") {
        Some(s) => s.parse().map_err(|_| ferr(path, format!("metadata `step` = {s:?} is not a number")))?,
        None => 0,
    };
    let (file_crc32, file_len) = (crc32fast::hash(&bytes), bytes.len() as u64);
    Ok(Checkpoint { path: path.to_path_buf(), config, step, metadata, tensors, file_crc32, file_len })
}

impl Checkpoint {
    /// The values of tensor `name`, which must have `shape`.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<&[f32]> {
        match self.tensors.get(name) {
            None => Err(ferr(&self.path, format!("missing tensor `{name}` (shape {shape:?})"))),
            Some((s, _)) if s != shape => {
                Err(ferr(&self.path, format!("tensor `{name}` has shape {s:?}, the model expects {shape:?}")))
            }
            Some((_, v)) => Ok(v),
        }
    }

    /// Whether tensor `name` is present.
    pub fn has(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }
}

//! Parameters saved as safetensors with metadata; written atomically, refused clearly when damaged.

use super::mlp::{Activation, Mlp};
use super::policy::{Head, Policy};
use safetensors::tensor::{Dtype, SafeTensors};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// File-system failure while reading.
    #[error("checkpoint {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// File-system failure while writing; the previous checkpoint at `path` is left as it was.
    #[error("checkpoint {path}: cannot write it: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    /// Not a readable safetensors file (truncated, corrupted, not safetensors).
    #[error("checkpoint {path}: not a valid safetensors file (truncated or corrupted?): {reason}")]
    Format { path: PathBuf, reason: String },
    /// Readable, but not what was asked for or internally inconsistent.
    #[error("checkpoint {path}: {reason}")]
    Mismatch { path: PathBuf, reason: String },
}

/// Named f32 tensors and string metadata, as read from a file.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// Tensors by name (1-D; shapes live in the metadata).
    pub tensors: HashMap<String, Vec<f32>>,
    /// String metadata.
    pub metadata: HashMap<String, String>,
}

/// Writes `tensors` and `metadata` to `path` atomically: a temporary file in the same folder,
/// synced, then renamed over the target, so a crash never leaves half a checkpoint.
pub fn save(
    path: &Path,
    tensors: &[(&str, &[f32])],
    metadata: HashMap<String, String>,
) -> Result<(), CheckpointError> {
    let data = encode(tensors, &metadata);
    let io = |source| CheckpointError::Write { path: path.into(), source };
    let tmp = path.with_extension("safetensors.tmp");
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(&data).map_err(io)?;
        f.sync_all().map_err(io)?;
    }
    std::fs::rename(&tmp, path).map_err(io)
}

/// The safetensors bytes of 1-D f32 `tensors` (in the order given) and `metadata` (sorted by
/// key): the same inputs give the same bytes, which `safetensors::serialize` does not promise
/// (it writes the metadata in a `HashMap`'s order).
fn encode(tensors: &[(&str, &[f32])], metadata: &HashMap<String, String>) -> Vec<u8> {
    let quote = |s: &str| serde_json::to_string(s).expect("a string serialises");
    let sorted: std::collections::BTreeMap<&String, &String> = metadata.iter().collect();
    let meta: Vec<String> = sorted.iter().map(|(k, v)| format!("{}:{}", quote(k), quote(v))).collect();
    let mut entries = vec![format!("\"__metadata__\":{{{}}}", meta.join(","))];
    let mut offset = 0usize;
    for (name, t) in tensors {
        let end = offset + 4 * t.len();
        entries.push(format!(
            "{}:{{\"dtype\":\"F32\",\"shape\":[{}],\"data_offsets\":[{offset},{end}]}}",
            quote(name),
            t.len()
        ));
        offset = end;
    }
    let mut header = format!("{{{}}}", entries.join(",")).into_bytes();
    // The data starts 8-aligned, as safetensors writes it: pad the header with spaces.
    header.resize(header.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + header.len() + offset);
    out.extend_from_slice(&(header.len() as u64).to_le_bytes());
    out.extend_from_slice(&header);
    for (_, t) in tensors {
        out.extend(t.iter().flat_map(|x| x.to_le_bytes()));
    }
    out
}

impl CheckpointError {
    /// Whether this is a write the file system refuses for lack of space or permission, which a
    /// restart cannot cure (as opposed to, say, an interrupted or transient I/O error).
    pub fn is_refused_write(&self) -> bool {
        use std::io::ErrorKind::*;
        matches!(self, Self::Write { source, .. }
            if matches!(source.kind(), StorageFull | QuotaExceeded | ReadOnlyFilesystem | PermissionDenied))
    }
}

/// Whether `err` or any error in its chain of sources is a [refused checkpoint
/// write](CheckpointError::is_refused_write).
pub fn refused_write_in(err: &(dyn std::error::Error + 'static)) -> bool {
    let mut next = Some(err);
    while let Some(e) = next {
        if e.downcast_ref::<CheckpointError>().is_some_and(CheckpointError::is_refused_write) {
            return true;
        }
        next = e.source();
    }
    false
}

/// Reads a checkpoint written by [`save`].
pub fn load(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let data = std::fs::read(path).map_err(|source| CheckpointError::Io { path: path.into(), source })?;
    let st = SafeTensors::deserialize(&data)
        .map_err(|e| CheckpointError::Format { path: path.into(), reason: e.to_string() })?;
    let (_, meta) = SafeTensors::read_metadata(&data)
        .map_err(|e| CheckpointError::Format { path: path.into(), reason: e.to_string() })?;
    let mut tensors = HashMap::new();
    for name in st.names() {
        let view = st
            .tensor(name)
            .map_err(|e| CheckpointError::Format { path: path.into(), reason: e.to_string() })?;
        if view.dtype() != Dtype::F32 {
            return Err(CheckpointError::Mismatch {
                path: path.into(),
                reason: format!("tensor `{name}` is {:?}, expected F32", view.dtype()),
            });
        }
        let v = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        tensors.insert(name.to_string(), v);
    }
    Ok(Checkpoint { tensors, metadata: meta.metadata().clone().unwrap_or_default() })
}

fn sizes_string(sizes: &[usize]) -> String {
    sizes.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(",")
}

/// Saves an MLP's flat parameters (plus `extra` trailing values, e.g. a policy's log-stds) with
/// its shape, a `kind` tag and a version number.
pub fn save_mlp(
    path: &Path,
    kind: &str,
    mlp: &Mlp,
    params: &[f32],
    version: u64,
) -> Result<(), CheckpointError> {
    let meta = HashMap::from([
        ("kind".to_string(), kind.to_string()),
        ("sizes".to_string(), sizes_string(&mlp.sizes)),
        ("activation".to_string(), mlp.activation.name().to_string()),
        ("version".to_string(), version.to_string()),
    ]);
    save(path, &[("params", params)], meta)
}

/// Loads what [`save_mlp`] wrote, checking the kind, the shape, the length (`mlp` parameters +
/// `extra(mlp)`) and that every value is finite.
pub fn load_mlp(path: &Path, kind: &str, extra: Extra) -> Result<(Mlp, Vec<f32>, u64), CheckpointError> {
    let (mlp, params, version, _) = load_mlp_of_kinds(path, &[(kind, extra)])?;
    Ok((mlp, params, version))
}

/// How many values follow an MLP's parameters in a checkpoint of some kind (e.g. log-stds).
type Extra = fn(&Mlp) -> usize;

/// [`load_mlp`] accepting any of `kinds` (each with its [`Extra`]); also returns the kind found.
fn load_mlp_of_kinds(
    path: &Path,
    kinds: &[(&str, Extra)],
) -> Result<(Mlp, Vec<f32>, u64, String), CheckpointError> {
    let mut ck = load(path)?;
    let bad = |reason: String| CheckpointError::Mismatch { path: path.into(), reason };
    let get = |k: &str| ck.metadata.get(k).cloned().ok_or_else(|| bad(format!("metadata `{k}` missing")));
    let kind = get("kind")?;
    let Some(&(_, extra)) = kinds.iter().find(|(k, _)| *k == kind) else {
        let expected: Vec<String> = kinds.iter().map(|(k, _)| format!("`{k}`")).collect();
        return Err(bad(format!("kind is `{kind}`, expected {}", expected.join(" or "))));
    };
    let sizes: Vec<usize> = get("sizes")?
        .split(',')
        .map(|s| s.parse().map_err(|_| bad(format!("bad layer size `{s}`"))))
        .collect::<Result<_, _>>()?;
    let activation = match get("activation")?.as_str() {
        "tanh" => Activation::Tanh,
        "relu" => Activation::Relu,
        other => return Err(bad(format!("unknown activation `{other}`"))),
    };
    let version = get("version")?.parse().map_err(|_| bad("version is not an integer".into()))?;
    if sizes.len() < 2 || sizes.contains(&0) {
        return Err(bad(format!("layer sizes {sizes:?} are not a network")));
    }
    let mlp = Mlp::new(&sizes, activation);
    let extra = extra(&mlp);
    let params = ck.tensors.remove("params").ok_or_else(|| bad("tensor `params` missing".into()))?;
    if params.len() != mlp.num_params() + extra {
        return Err(bad(format!(
            "`params` has {} values but layers {sizes:?} need {}",
            params.len(),
            mlp.num_params() + extra
        )));
    }
    if let Some(i) = params.iter().position(|x| !x.is_finite()) {
        return Err(bad(format!("params[{i}] is not finite")));
    }
    Ok((mlp, params, version, kind))
}

/// Checkpoint kind of a Gaussian policy (`[mean MLP | log σ]`).
const GAUSSIAN_KIND: &str = "gaussian_policy";
/// Checkpoint kind of a categorical policy (`[logits MLP]`).
const CATEGORICAL_KIND: &str = "categorical_policy";

/// Saves a policy's flat parameters with its shape, its head (as the kind: `gaussian_policy` or
/// `categorical_policy`) and a version number.
pub fn save_policy(
    path: &Path,
    policy: &Policy,
    params: &[f32],
    version: u64,
) -> Result<(), CheckpointError> {
    let kind = if policy.is_gaussian() { GAUSSIAN_KIND } else { CATEGORICAL_KIND };
    save_mlp(path, kind, &policy.mean, params, version)
}

/// Loads a policy saved by [`save_policy`] (either head): its shape, parameters and version.
pub fn load_policy(path: &Path) -> Result<(Policy, Vec<f32>, u64), CheckpointError> {
    // A Gaussian has one log-std per action dimension after the mean network; a categorical
    // has nothing after its logits network, and as many options as the network has outputs.
    let (mean, params, version, kind) =
        load_mlp_of_kinds(path, &[(GAUSSIAN_KIND, |m| m.output_dim()), (CATEGORICAL_KIND, |_| 0)])?;
    let outputs = mean.output_dim();
    let policy = if kind == GAUSSIAN_KIND {
        Policy { mean, act_dim: outputs, head: Head::Gaussian }
    } else {
        Policy { mean, act_dim: 1, head: Head::Categorical { classes: outputs } }
    };
    Ok((policy, params, version))
}

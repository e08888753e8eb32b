//! Small file helpers every crate's formats share: an atomic write (temporary file, fsync,
//! rename), pretty JSON read and written through it, and a content digest of files, each naming
//! the file in its errors.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{Error, Result};

/// The temporary file [`write_atomic`] writes before renaming: `path` with `.tmp` appended
/// (`agent.json` -> `agent.json.tmp`), beside it so that the rename stays on one file system.
fn temporary(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Writes `bytes` to `path` atomically: a reader sees the old file or the whole new one, never
/// a part (a temporary file beside it, fsync, rename).
///
/// # Errors
///
/// [`Error::Io`] naming the temporary file or `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temporary(path);
    let mut f = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    f.write_all(bytes).and_then(|()| f.sync_all()).map_err(|e| Error::io(&tmp, e))?;
    fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// Reads a JSON file into `T`.
///
/// # Errors
///
/// [`Error::Io`] if it cannot be read, [`Error::Json`] if it does not parse as `T`, both naming
/// `path`.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = fs::read(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_slice(&bytes).map_err(|reason| Error::Json { path: path.to_owned(), reason })
}

/// Writes `value` to `path` as pretty JSON and a newline, atomically ([`write_atomic`]).
///
/// # Errors
///
/// [`Error::Json`] if `value` does not serialise, [`Error::Io`] if the file cannot be written.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|reason| Error::Json { path: path.to_owned(), reason })?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// The SHA-256 of `paths`' contents, in the order given, hex: each file's name (its last
/// component) and length are hashed before its bytes, so the same bytes split differently
/// between files, or under other names, digest differently. Files are streamed, not read whole,
/// and each contributes the bytes it held when its length was read (a writer appending
/// meanwhile changes nothing).
///
/// # Errors
///
/// [`Error::Io`] naming the file that could not be read, or that shrank while read.
pub fn sha256_of_files<P: AsRef<Path>>(paths: impl IntoIterator<Item = P>) -> Result<String> {
    use sha2::Digest;
    let mut hasher = sha2::Sha256::new();
    for path in paths {
        let path = path.as_ref();
        let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
        let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        hasher.update((name.len() as u64).to_le_bytes());
        hasher.update(name.as_bytes());
        hasher.update(len.to_le_bytes());
        let copied =
            std::io::copy(&mut std::io::Read::take(&mut file, len), &mut hasher).map_err(|e| Error::io(path, e))?;
        if copied != len {
            return Err(Error::io(
                path,
                std::io::Error::other(format!("read {copied} of {len} bytes: the file shrank while read")),
            ));
        }
    }
    Ok(hasher.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// The SHA-256 of a directory's files (not its subdirectories), in name order, hex
/// ([`sha256_of_files`]): what a checkpoint's content is keyed by (its ranking, a kept
/// evaluation).
///
/// # Errors
///
/// [`Error::Io`] naming the directory or file that could not be read.
pub fn sha256_of_dir(dir: &Path) -> Result<String> {
    let mut files = Vec::new();
    for entry in fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        if entry.file_type().map_err(|e| Error::io(entry.path(), e))?.is_file() {
            files.push(entry.path());
        }
    }
    files.sort();
    sha256_of_files(&files)
}

/// The SHA-256 of one file's bytes, hex (the digest `sha256sum` prints), streamed.
///
/// # Errors
///
/// [`Error::Io`] naming the file.
pub fn sha256_of_file(path: &Path) -> Result<String> {
    use sha2::Digest;
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut hasher = sha2::Sha256::new();
    std::io::copy(&mut file, &mut hasher).map_err(|e| Error::io(path, e))?;
    Ok(hasher.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// [`StageMeta::schema`].
pub const STAGE_SCHEMA: &str = "minav.stage";

/// A stage's `meta.json`: which stage wrote the directory, with what configuration, from which
/// inputs (each file's SHA-256) and with which version of minav, so that any output can be
/// traced and made again.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageMeta {
    /// Always [`STAGE_SCHEMA`].
    pub schema: String,
    /// The stage's name (`collect`, `train`, ...).
    pub stage: String,
    /// The version of `minav-core` that wrote it.
    pub minav_version: String,
    /// The stage's configuration, as it serialises.
    pub config: serde_json::Value,
    /// Each input file's path, as given, and the SHA-256 of its bytes.
    pub inputs_sha256: std::collections::BTreeMap<String, String>,
}

impl StageMeta {
    /// The meta of `stage` run with `config` on the files `inputs`, hashing each.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] naming an input that cannot be read, [`Error::Json`] when `config` does
    /// not serialise.
    pub fn new<C: Serialize + ?Sized>(stage: &str, config: &C, inputs: &[&Path]) -> Result<Self> {
        let config = serde_json::to_value(config)
            .map_err(|reason| Error::Json { path: PathBuf::from(format!("<{stage} config>")), reason })?;
        let inputs_sha256 =
            inputs.iter().map(|p| Ok((p.display().to_string(), sha256_of_file(p)?))).collect::<Result<_>>()?;
        Ok(Self {
            schema: STAGE_SCHEMA.into(),
            stage: stage.into(),
            minav_version: crate::VERSION.into(),
            config,
            inputs_sha256,
        })
    }

    /// Writes `dir/meta.json`, atomically, creating `dir` if needed.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] naming the directory or file.
    pub fn write(&self, dir: &Path) -> Result<()> {
        fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        write_json(&dir.join("meta.json"), self)
    }

    /// Reads `dir/meta.json`.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] when it cannot be read, [`Error::Json`] when it is not a stage's meta,
    /// [`Error::Schema`] for another schema.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join("meta.json");
        let meta: Self = read_json(&path)?;
        if meta.schema != STAGE_SCHEMA {
            return Err(Error::Schema { path, found: meta.schema, expected: STAGE_SCHEMA.into() });
        }
        Ok(meta)
    }

    /// The inputs whose bytes differ from what was recorded, or that are gone.
    ///
    /// # Errors
    ///
    /// None for a missing input (it is listed); [`Error::Io`] for one that exists but cannot
    /// be read.
    pub fn changed_inputs(&self) -> Result<Vec<String>> {
        let mut changed = Vec::new();
        for (path, sha) in &self.inputs_sha256 {
            let p = Path::new(path);
            if !p.is_file() || sha256_of_file(p)? != *sha {
                changed.push(path.clone());
            }
        }
        Ok(changed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    struct Meta {
        name: String,
        steps: u64,
    }

    #[test]
    fn json_round_trips_and_leaves_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("meta.json");
        let meta = Meta { name: "run".into(), steps: 7 };
        write_json(&path, &meta).unwrap();
        assert_eq!(read_json::<Meta>(&path).unwrap(), meta);
        let text = fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("{\n") && text.ends_with("}\n"), "{text:?}");
        // Overwriting replaces the whole file.
        write_json(&path, &Meta { name: "r".into(), steps: 8 }).unwrap();
        assert_eq!(read_json::<Meta>(&path).unwrap().steps, 8);
        let names: Vec<_> = fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["meta.json"]);
    }

    #[test]
    fn a_stage_meta_round_trips_and_tells_which_inputs_changed() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.bin"), dir.path().join("b.bin"));
        fs::write(&a, b"abc").unwrap();
        fs::write(&b, b"").unwrap();
        let config = Meta { name: "run".into(), steps: 7 };
        let meta = StageMeta::new("train", &config, &[&a, &b]).unwrap();
        // `sha256sum` of "abc" and of nothing.
        assert_eq!(
            meta.inputs_sha256[&a.display().to_string()],
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(
            meta.inputs_sha256[&b.display().to_string()],
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
        let out = dir.path().join("stage");
        meta.write(&out).unwrap();
        let back = StageMeta::read(&out).unwrap();
        assert_eq!(back, meta);
        assert_eq!(serde_json::from_value::<Meta>(back.config).unwrap(), config);
        assert!(meta.changed_inputs().unwrap().is_empty());
        fs::write(&a, b"abd").unwrap();
        fs::remove_file(&b).unwrap();
        let changed = meta.changed_inputs().unwrap();
        assert_eq!(changed, [a.display().to_string(), b.display().to_string()]);
        // A missing input, another schema: errors that name the file.
        let e = StageMeta::new("train", &config, &[&b]).unwrap_err().to_string();
        assert!(e.contains("b.bin"), "{e}");
        let mut other = meta.clone();
        other.schema = "minav.other".into();
        write_json(&out.join("meta.json"), &other).unwrap();
        let e = StageMeta::read(&out).unwrap_err().to_string();
        assert!(e.contains("minav.other") && e.contains("meta.json"), "{e}");
    }

    #[test]
    fn a_directory_digest_follows_names_and_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        for d in [&a, &b] {
            fs::create_dir_all(d.join("sub")).unwrap();
            fs::write(d.join("agent.json"), b"{}").unwrap();
            fs::write(d.join("model.safetensors"), [1u8, 2, 3]).unwrap();
        }
        fs::write(b.join("sub/ignored"), b"x").unwrap();
        assert_eq!(sha256_of_dir(&a).unwrap(), sha256_of_dir(&b).unwrap());
        fs::write(b.join("model.safetensors"), [1u8, 2, 4]).unwrap();
        assert_ne!(sha256_of_dir(&a).unwrap(), sha256_of_dir(&b).unwrap());
        // The same bytes split differently between two files differ.
        fs::write(b.join("agent.json"), b"{}\x01").unwrap();
        fs::write(b.join("model.safetensors"), [2u8, 3]).unwrap();
        assert_ne!(sha256_of_dir(&a).unwrap(), sha256_of_dir(&b).unwrap());
        let e = sha256_of_dir(&dir.path().join("missing")).unwrap_err();
        assert!(matches!(e, Error::Io { .. }) && e.to_string().contains("missing"), "{e}");
    }

    #[test]
    fn errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("broken.json");
        fs::write(&path, b"{\"name\": \"run\", \"steps\": ").unwrap();
        let e = read_json::<Meta>(&path).unwrap_err();
        assert!(matches!(e, Error::Json { .. }) && e.to_string().contains("broken.json"), "{e}");
        // serde's reason is in the message once, and not again as a source: a chain reporter
        // (anyhow's `{:#}`) prints it once.
        assert!(e.to_string().contains("EOF while parsing") && std::error::Error::source(&e).is_none(), "{e}");
        let missing = dir.path().join("missing.json");
        let e = read_json::<Meta>(&missing).unwrap_err();
        assert!(matches!(e, Error::Io { .. }) && e.to_string().contains("missing.json"), "{e}");
        let e = write_json(&dir.path().join("no-such-dir").join("m.json"), &1).unwrap_err();
        assert!(e.to_string().contains("m.json.tmp"), "{e}");
    }

    proptest::proptest! {
        /// Every finite f64 (an FQE score, a timing) reads back as the same bits, so a result
        /// reused from disk reports exactly what was computed (serde_json's `float_roundtrip`).
        #[test]
        fn floats_read_back_bit_for_bit(bits in proptest::num::u64::ANY) {
            let x = f64::from_bits(bits);
            proptest::prop_assume!(x.is_finite());
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("x.json");
            write_json(&path, &x).unwrap();
            proptest::prop_assert_eq!(read_json::<f64>(&path).unwrap().to_bits(), bits);
        }
    }

    #[test]
    fn the_temporary_file_keeps_the_whole_name() {
        assert_eq!(temporary(Path::new("/a/model.safetensors")), Path::new("/a/model.safetensors.tmp"));
        assert_eq!(temporary(Path::new("agent.json")), Path::new("agent.json.tmp"));
    }
}

//! The records cache of `metapose eval`: the pipeline's records of one split, kept beside the
//! report as `<name>.jsonl` with the key they were made from in `<name>.key.json`.
//!
//! The key holds a SHA-256 digest of every file the records depend on (the model card, the
//! ONNX graphs it names, the meshes Meta Pose-Full renders, any detectors the pipeline applies)
//! and the pipeline's configuration, so that retrained weights under an unchanged card, or a
//! changed setting, re-run the pipeline instead of reusing stale records.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::digest::file_sha256;

use super::records::{read_records, write_records, Record, RecordsError};

/// What a split's records were made from; any difference re-runs the pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheKey {
    /// Version of metapose that made the records.
    pub metapose: String,
    /// Dataset root as given.
    pub dataset: String,
    /// Split.
    pub split: String,
    /// SHA-256 (hex) of each input file, by its path as given.
    pub files: BTreeMap<String, String>,
    /// The pipeline's configuration in a canonical text form
    /// ([`crate::pipeline::PipelineConfig::fingerprint`]).
    pub pipeline: String,
    /// Everything else that shapes the run (box noise, seed, image limit, …), by name.
    pub run: BTreeMap<String, String>,
}

impl CacheKey {
    /// A key for `dataset`/`split` over the given input files and settings.
    ///
    /// # Errors
    /// An I/O error naming the file that could not be read.
    pub fn new(
        dataset: &Path,
        split: &str,
        files: &[PathBuf],
        pipeline: String,
        run: BTreeMap<String, String>,
    ) -> Result<Self, std::io::Error> {
        let mut digests = BTreeMap::new();
        for f in files {
            let d = file_sha256(f).map_err(|e| {
                std::io::Error::new(e.kind(), format!("hashing {}: {e}", f.display()))
            })?;
            digests.insert(f.display().to_string(), d);
        }
        Ok(Self {
            metapose: env!("CARGO_PKG_VERSION").to_string(),
            dataset: dataset.display().to_string(),
            split: split.to_string(),
            files: digests,
            pipeline,
            run,
        })
    }

    /// The first field (dotted for maps) in which two keys differ.
    fn first_difference(&self, other: &Self) -> Option<String> {
        let a = serde_json::to_value(self).ok()?;
        let b = serde_json::to_value(other).ok()?;
        let (a, b) = (a.as_object()?, b.as_object()?);
        for (k, va) in a {
            let vb = b.get(k);
            if Some(va) == vb {
                continue;
            }
            if let (Some(ma), Some(mb)) = (va.as_object(), vb.and_then(|v| v.as_object())) {
                let sub = ma
                    .keys()
                    .chain(mb.keys())
                    .find(|s| ma.get(*s) != mb.get(*s))
                    .cloned()
                    .unwrap_or_default();
                return Some(format!("{k}.{sub}"));
            }
            return Some(k.clone());
        }
        None
    }
}

/// Why the cache could not serve a request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Miss {
    /// Asked to ignore the cache.
    Fresh,
    /// No cached records or no key under that name.
    Absent,
    /// A cached key exists but differs, first in this field.
    Changed(String),
    /// The cached key or records could not be read.
    Unreadable(String),
}

impl std::fmt::Display for Miss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Miss::Fresh => write!(f, "fresh run requested"),
            Miss::Absent => write!(f, "no cached records"),
            Miss::Changed(field) => write!(f, "{field} changed"),
            Miss::Unreadable(why) => write!(f, "cache unreadable: {why}"),
        }
    }
}

/// The outcome of a cache lookup.
#[derive(Debug)]
pub enum Lookup {
    /// The cached records, made from an equal key.
    Hit(Vec<Record>),
    /// They must be made again.
    Miss(Miss),
}

/// A folder of cached record sets, one per name.
#[derive(Debug, Clone)]
pub struct RecordsCache {
    dir: PathBuf,
}

impl RecordsCache {
    /// A cache in `dir` (made when the first record set is stored).
    pub fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
        }
    }

    fn paths(&self, name: &str) -> (PathBuf, PathBuf) {
        (
            self.dir.join(format!("{name}.jsonl")),
            self.dir.join(format!("{name}.key.json")),
        )
    }

    /// The records cached under `name` if they were made from `key`.
    pub fn lookup(&self, name: &str, key: &CacheKey) -> Lookup {
        let (records, key_path) = self.paths(name);
        let Ok(text) = std::fs::read_to_string(&key_path) else {
            return Lookup::Miss(Miss::Absent);
        };
        if !records.exists() {
            return Lookup::Miss(Miss::Absent);
        }
        let cached: CacheKey = match serde_json::from_str(&text) {
            Ok(k) => k,
            Err(e) => {
                return Lookup::Miss(Miss::Unreadable(format!("{}: {e}", key_path.display())))
            }
        };
        if let Some(field) = cached.first_difference(key) {
            return Lookup::Miss(Miss::Changed(field));
        }
        match read_records(&records) {
            Ok(r) => Lookup::Hit(r),
            Err(e) => Lookup::Miss(Miss::Unreadable(e.to_string())),
        }
    }

    /// Stores `records` under `name` with their key (records first, so that a key never names
    /// records that were not written).
    ///
    /// # Errors
    /// The records or the key cannot be written.
    pub fn store(
        &self,
        name: &str,
        key: &CacheKey,
        records: &[Record],
    ) -> Result<(), RecordsError> {
        let (path, key_path) = self.paths(name);
        std::fs::create_dir_all(&self.dir).map_err(|source| RecordsError::Io {
            path: self.dir.display().to_string(),
            source,
        })?;
        let _ = std::fs::remove_file(&key_path);
        write_records(&path, records)?;
        let text = serde_json::to_string_pretty(key).expect("a key serialises");
        std::fs::write(&key_path, text).map_err(|source| RecordsError::Io {
            path: key_path.display().to_string(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(dir: &Path, pipeline: &str, noise: &str) -> CacheKey {
        let files = [dir.join("keypoints.yaml"), dir.join("keypoints.onnx")];
        let run = BTreeMap::from([("box_centre_noise".to_string(), noise.to_string())]);
        CacheKey::new(dir, "test", &files, pipeline.into(), run).unwrap()
    }

    #[test]
    fn any_changed_input_misses_and_an_unchanged_one_hits() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("keypoints.yaml"), "model: keypoints.onnx\n").unwrap();
        std::fs::write(d.join("keypoints.onnx"), [1u8, 2, 3, 4]).unwrap();
        let cache = RecordsCache::new(d);
        let k0 = key(d, "min_confidence=0.3", "0.05");
        assert!(matches!(
            cache.lookup("records", &k0),
            Lookup::Miss(Miss::Absent)
        ));
        cache.store("records", &k0, &[]).unwrap();
        assert!(matches!(cache.lookup("records", &k0), Lookup::Hit(r) if r.is_empty()));

        // Retrained weights of the same size under an unchanged card.
        std::fs::write(d.join("keypoints.onnx"), [1u8, 2, 3, 5]).unwrap();
        let k1 = key(d, "min_confidence=0.3", "0.05");
        let onnx = format!("files.{}", d.join("keypoints.onnx").display());
        assert!(
            matches!(cache.lookup("records", &k1), Lookup::Miss(Miss::Changed(f)) if f == onnx)
        );
        cache.store("records", &k1, &[]).unwrap();
        assert!(matches!(cache.lookup("records", &k1), Lookup::Hit(_)));

        // The card, the pipeline configuration, a run setting.
        std::fs::write(d.join("keypoints.yaml"), "model: keypoints.onnx \n").unwrap();
        let yaml = format!("files.{}", d.join("keypoints.yaml").display());
        assert!(
            matches!(cache.lookup("records", &key(d, "min_confidence=0.3", "0.05")), Lookup::Miss(Miss::Changed(f)) if f == yaml)
        );
        let k2 = key(d, "min_confidence=0.3", "0.05");
        cache.store("records", &k2, &[]).unwrap();
        assert!(matches!(
            cache.lookup("records", &key(d, "min_confidence=0.4", "0.05")),
            Lookup::Miss(Miss::Changed(f)) if f == "pipeline"
        ));
        assert!(matches!(
            cache.lookup("records", &key(d, "min_confidence=0.3", "0.1")),
            Lookup::Miss(Miss::Changed(f)) if f == "run.box_centre_noise"
        ));
        assert!(matches!(cache.lookup("records", &k2), Lookup::Hit(_)));
    }
}

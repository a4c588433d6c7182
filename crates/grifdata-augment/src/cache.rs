//! The content-addressed paraphrase cache: one small JSON file per request set, written
//! atomically as soon as an instruction is done, so an interrupted run loses nothing.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{AugmentError, Result};

/// Everything that changes the answer. The API key is deliberately not part of it.
#[derive(Debug, Clone, Serialize)]
pub struct CacheKey<'a> {
    /// `offline` or `openai`.
    pub provider: &'a str,
    /// Host (and port) of the base URL; empty for offline.
    pub host: &'a str,
    /// Model name.
    pub model: &'a str,
    /// Hash of the prompt template.
    pub prompt_hash: &'a str,
    /// The instruction.
    pub instruction: &'a str,
    /// Paraphrases asked for.
    pub n: usize,
    /// Sampling temperature, as text so that the key is exact.
    pub temperature: String,
    /// Structured-output mode asked for (`auto`, `on`, `off`); `reply_mode` in the entry says
    /// which one produced the reply.
    pub structured: &'a str,
}

impl CacheKey<'_> {
    /// Hex SHA-256 of the key's canonical JSON.
    #[must_use]
    pub fn digest(&self) -> String {
        let json = serde_json::to_vec(self).unwrap_or_default();
        let hash = grifdata_format::content_hash(&json);
        hash.trim_start_matches("sha256:").to_owned()
    }
}

/// What is stored per instruction.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CachedParaphrases {
    /// The instruction.
    pub instruction: String,
    /// Kept paraphrases, possibly fewer than asked for.
    pub paraphrases: Vec<String>,
    /// Whether `paraphrases` reached the requested count.
    pub complete: bool,
    /// Requests (or rounds) spent.
    pub attempts: u64,
    /// Provider name.
    pub provider: String,
    /// Model name.
    pub model: String,
    /// Prompt template hash.
    pub prompt_hash: String,
    /// How the replies were asked for: `json_schema` (constrained decoding) or
    /// `numbered_list` (the prompt alone); empty in entries written before it was recorded.
    #[serde(default)]
    pub reply_mode: String,
}

/// A cache directory.
#[derive(Debug, Clone)]
pub struct Cache {
    dir: PathBuf,
}

impl Cache {
    /// A cache rooted at `dir` (created on first write).
    #[must_use]
    pub fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
        }
    }

    fn path(&self, digest: &str) -> PathBuf {
        self.dir.join(&digest[..2]).join(format!("{digest}.json"))
    }

    /// The cached entry for `key`, if any. An unreadable entry counts as missing.
    #[must_use]
    pub fn get(&self, key: &CacheKey<'_>) -> Option<CachedParaphrases> {
        let bytes = std::fs::read(self.path(&key.digest())).ok()?;
        serde_json::from_slice(&bytes).ok()
    }

    /// Stores `entry` for `key` (write to a temporary file, then rename).
    pub fn put(&self, key: &CacheKey<'_>, entry: &CachedParaphrases) -> Result<()> {
        let digest = key.digest();
        let path = self.path(&digest);
        let error = |e: std::io::Error| AugmentError::Cache(format!("{e} ({})", path.display()));
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(error)?;
        }
        let temporary = path.with_extension(format!("tmp-{}", std::process::id()));
        let bytes =
            serde_json::to_vec_pretty(entry).map_err(|e| AugmentError::Cache(e.to_string()))?;
        std::fs::write(&temporary, bytes).map_err(error)?;
        std::fs::rename(&temporary, &path).map_err(error)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(instruction: &str) -> CacheKey<'_> {
        CacheKey {
            provider: "openai",
            host: "127.0.0.1:8080",
            model: "m",
            prompt_hash: "sha256:ab",
            instruction,
            n: 5,
            temperature: "0.7".into(),
            structured: "auto",
        }
    }

    #[test]
    fn stores_and_finds_by_content() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::new(dir.path());
        assert!(cache.get(&key("open the drawer")).is_none());
        let entry = CachedParaphrases {
            instruction: "open the drawer".into(),
            paraphrases: vec!["pull the drawer open".into()],
            complete: false,
            attempts: 2,
            provider: "openai".into(),
            model: "m".into(),
            prompt_hash: "sha256:ab".into(),
            reply_mode: "json_schema".into(),
        };
        cache.put(&key("open the drawer"), &entry).unwrap();
        assert_eq!(cache.get(&key("open the drawer")), Some(entry));
        assert!(cache.get(&key("close the drawer")).is_none());
        let mut other = key("open the drawer");
        other.temperature = "1.0".into();
        assert!(
            cache.get(&other).is_none(),
            "temperature is part of the key"
        );
    }
}

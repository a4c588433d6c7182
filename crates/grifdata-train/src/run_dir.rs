//! A run directory ([`RunDir`]), the plumbing every trainer shares (`train`, `pretrain`,
//! `train-policy`): opened fresh or resumed (refused when it holds a run and resuming was
//! not asked for, or when the run it holds had other options), its files, its
//! `config.json`, its JSON-lines logs kept up to the resume point, and the two-tower model
//! and optimizer to start from (a policy run starts its own); and [`write_json`], which
//! writes a run's JSON files atomically.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::checkpoint;
use crate::error::{Result, TrainError, io};
use crate::model::Model;
use crate::optim::{AdamW, OptimConfig};

/// A run's directory, opened by [`RunDir::open`].
#[derive(Debug, Clone)]
pub(crate) struct RunDir {
    dir: PathBuf,
    resume: bool,
}

impl RunDir {
    /// Creates `out` when missing; refuses one whose `checkpoint.safetensors` exists unless
    /// `resume` (continuing it) was asked for.
    pub(crate) fn open(out: &Path, resume: bool) -> Result<Self> {
        std::fs::create_dir_all(out).map_err(io("create", out))?;
        let run = RunDir {
            dir: out.to_path_buf(),
            resume,
        };
        if run.checkpoint().exists() && !resume {
            return Err(TrainError::RunExists {
                path: out.to_path_buf(),
            });
        }
        Ok(run)
    }

    /// The path of the run's file `name`.
    pub(crate) fn file(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// `checkpoint.safetensors`: the latest checkpoint, with the optimizer state.
    pub(crate) fn checkpoint(&self) -> PathBuf {
        self.file("checkpoint.safetensors")
    }

    /// Whether continuing the run was asked for (files a crashed run left before its first
    /// checkpoint are then reused too).
    pub(crate) fn resume(&self) -> bool {
        self.resume
    }

    /// Whether the run continues from its checkpoint: resuming was asked for and there is
    /// one.
    pub(crate) fn resumes_checkpoint(&self) -> bool {
        self.resume && self.checkpoint().exists()
    }

    /// When the run continues from its checkpoint, refuses options `o` other than those of
    /// its `config.json` (a run continued with other options would end as neither).
    pub(crate) fn check_config<T>(&self, o: &T) -> Result<()>
    where
        T: Serialize + DeserializeOwned + PartialEq,
    {
        if !self.resumes_checkpoint() || !self.file("config.json").exists() {
            return Ok(());
        }
        let saved: T = read_config(&self.dir)?;
        if saved == *o {
            return Ok(());
        }
        let (was, now) = (
            serde_json::to_value(&saved).unwrap_or_default(),
            serde_json::to_value(o).unwrap_or_default(),
        );
        let mut fields: Vec<String> = was
            .as_object()
            .into_iter()
            .chain(now.as_object())
            .flat_map(|m| m.keys())
            .filter(|k| was.get(k.as_str()) != now.get(k.as_str()))
            .cloned()
            .collect();
        fields.sort();
        fields.dedup();
        if fields.is_empty() {
            // Unequal only as values that compare unequal to themselves (a NaN), written alike.
            return Ok(());
        }
        Err(TrainError::RunChanged {
            path: self.dir.clone(),
            fields: fields.join(", "),
        })
    }

    /// Writes the run's options as its `config.json`.
    pub(crate) fn write_config<T: Serialize>(&self, o: &T) -> Result<()> {
        write_json(&self.file("config.json"), o)
    }

    /// Opens the run's JSON-lines log `name` for writing with only its lines of steps before
    /// `start` (a resumed run writes again what came after its checkpoint); returns the file
    /// and the kept lines.
    pub(crate) fn reopen_log(
        &self,
        name: &str,
        start: u64,
    ) -> Result<(std::fs::File, Vec<String>)> {
        let path = self.file(name);
        let kept: Vec<String> = std::fs::read_to_string(&path)
            .unwrap_or_default()
            .lines()
            .filter(|l| {
                serde_json::from_str::<serde_json::Value>(l)
                    .ok()
                    .and_then(|v| v["step"].as_u64())
                    .is_some_and(|s| s < start)
            })
            .map(str::to_owned)
            .collect();
        let mut f = std::fs::File::create(&path).map_err(io("create", &path))?;
        for l in &kept {
            writeln!(f, "{l}").map_err(io("write", &path))?;
        }
        Ok((f, kept))
    }

    /// The model, optimizer and first step of a run of the two-tower model: the
    /// checkpoint's when continuing from it (with its optimizer state, or a fresh optimizer
    /// when it has none), else `fresh()` with a fresh optimizer at step 0.
    pub(crate) fn start_or_resume(
        &self,
        optim_config: OptimConfig,
        fresh: impl FnOnce() -> Result<Model>,
    ) -> Result<(Model, AdamW, u64)> {
        let sizes = |m: &Model| m.params.iter().map(|t| t.data.len()).collect::<Vec<_>>();
        if self.resumes_checkpoint() {
            let l = checkpoint::load(&self.checkpoint())?;
            let optim = l
                .optim
                .unwrap_or_else(|| AdamW::new(optim_config, &sizes(&l.model)));
            return Ok((l.model, optim, l.step));
        }
        let m = fresh()?;
        let optim = AdamW::new(optim_config, &sizes(&m));
        Ok((m, optim, 0))
    }
}

/// Reads the options of the run in `dir` (its `config.json`).
pub(crate) fn read_config<T: DeserializeOwned>(dir: &Path) -> Result<T> {
    let cfg_path = dir.join("config.json");
    let text = std::fs::read_to_string(&cfg_path).map_err(io("read", &cfg_path))?;
    serde_json::from_str(&text)
        .map_err(|e| TrainError::Data(format!("{}: {e}", cfg_path.display())))
}

/// Writes pretty JSON atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value).unwrap_or_default();
    text.push('\n');
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(io("write", &tmp))?;
    std::fs::rename(&tmp, path).map_err(io("rename", &tmp))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    struct Options {
        steps: u64,
        lr: f32,
        #[serde(default)]
        seed: u64,
    }

    #[test]
    fn a_run_with_a_checkpoint_resumes_only_when_asked_and_with_its_own_options() {
        let dir = tempfile::tempdir().expect("a temporary directory");
        let out = dir.path().join("run");
        let o = Options {
            steps: 10,
            lr: 1e-3,
            seed: 0,
        };
        let run = RunDir::open(&out, false).expect("a new run");
        assert!(!run.resumes_checkpoint());
        run.write_config(&o).expect("config.json");
        // Without a checkpoint, nothing is resumed, so any options go.
        let other = Options { lr: 2e-3, ..o };
        RunDir::open(&out, true)
            .and_then(|r| r.check_config(&other))
            .expect("nothing to resume");
        std::fs::write(run.checkpoint(), b"").expect("a checkpoint");
        assert!(matches!(
            RunDir::open(&out, false),
            Err(TrainError::RunExists { .. })
        ));
        let resumed = RunDir::open(&out, true).expect("resumed");
        assert!(resumed.resumes_checkpoint());
        resumed.check_config(&o).expect("the same options");
        // A field the saved config lacks reads as its default.
        std::fs::write(out.join("config.json"), r#"{"steps": 10, "lr": 0.001}"#)
            .expect("an older config.json");
        resumed
            .check_config(&o)
            .expect("the same options, defaults filled");
        let err = resumed
            .check_config(&Options {
                steps: 20,
                seed: 1,
                ..o
            })
            .expect_err("other options");
        assert!(
            matches!(&err, TrainError::RunChanged { fields, .. } if fields == "seed, steps"),
            "{err}"
        );
    }
}

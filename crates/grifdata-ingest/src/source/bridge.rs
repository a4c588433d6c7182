//! BridgeData V2 raw trajectories:
//! `{root}/{collection}/{env}/{task}/{NN}/{date}/raw/traj_group*/traj{i}/` with
//! `images{k}/im_{t}.jpg`, `obs_dict.pkl` (`full_state`), `policy_out.pkl` (`actions`,
//! `policy_type`), `lang.txt` and `agent_data.pkl`.
//!
//! Rules: the trajectory's T observations are kept as T frames (the final observation is
//! GRIF's goal image); its T-1 actions fill the first T-1 frames and the last frame gets a hold
//! action (zero motion, the last gripper command). Folders dated before 2021-07-23 get
//! BridgeData's latency fix (first observation and last action dropped). Scene = env folder;
//! source kind = scripted when `policy_type` (or the collection) says so, teleop otherwise.

use std::path::{Path, PathBuf};

use grifdata_format::{SourceFormat, SourceKind, SourceRange, end_effector_axis_names};

use super::lang::task_and_variants;
use super::{EpisodePlan, Format, Layout, Scanned, Sink, Unit, natural_cmp};
use crate::align::Shown;
use crate::frame::FrameInput;
use crate::pickle::{self, Value};
use crate::recipe::Recipe;
use crate::skip::Skip;

/// The BridgeData raw format.
pub struct Bridge;

/// True for a trajectory folder.
#[must_use]
pub fn is_trajectory(dir: &Path) -> bool {
    dir.join("obs_dict.pkl").is_file()
        || (dir.join("images0").is_dir() && dir.join("policy_out.pkl").is_file())
}

/// Path elements around `raw/`: (collection, env, task, date).
fn layout_names(
    trajectory: &Path,
) -> (
    Option<String>,
    Option<String>,
    Option<String>,
    Option<String>,
) {
    let parts: Vec<String> = trajectory
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    let Some(raw) = parts.iter().rposition(|p| p == "raw") else {
        return (None, None, None, None);
    };
    let at = |back: usize| raw.checked_sub(back).and_then(|i| parts.get(i)).cloned();
    // raw-1 = date, raw-2 = NN, raw-3 = task, raw-4 = env, raw-5 = collection.
    (at(5), at(4), at(3), at(1))
}

fn needs_latency_fix(date: Option<&str>) -> bool {
    date.and_then(|d| d.get(..10))
        .is_some_and(|d| d.len() == 10 && d.as_bytes()[4] == b'-' && d < "2021-07-23")
}

fn load_pickle(path: &Path) -> Result<Value, Skip> {
    let bytes = std::fs::read(path).map_err(|e| Skip::CannotRead {
        path: path.display().to_string(),
        cause: e.to_string(),
    })?;
    pickle::load(&bytes).map_err(Skip::Pickle)
}

fn image_files(dir: &Path) -> Result<Vec<PathBuf>, Skip> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Skip::CannotRead {
            path: dir.display().to_string(),
            cause: e.to_string(),
        })?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            let image = p.extension().is_some_and(|e| {
                e.eq_ignore_ascii_case("jpg")
                    || e.eq_ignore_ascii_case("jpeg")
                    || e.eq_ignore_ascii_case("png")
            });
            image
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("im_"))
        })
        .collect();
    files.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    Ok(files)
}

struct Trajectory {
    states: Vec<[f64; 7]>,
    actions: Vec<[f64; 7]>,
    policy_type: Option<String>,
    cameras: Vec<Vec<PathBuf>>,
}

/// Reads the pickles and lists the images; a failure names the file it concerns.
fn read_trajectory(dir: &Path, camera_dirs: &[String]) -> Result<Trajectory, (String, Skip)> {
    let obs_file = "obs_dict.pkl".to_owned();
    let obs = load_pickle(&dir.join("obs_dict.pkl")).map_err(|e| (obs_file.clone(), e))?;
    let full_state = obs
        .get("full_state")
        .or_else(|| obs.get("state"))
        .and_then(Value::as_array)
        .ok_or_else(|| {
            (
                obs_file.clone(),
                Skip::MissingArray {
                    field: "full_state",
                    expected: "a BridgeData obs_dict.pkl holds full_state (T x 7)",
                },
            )
        })?;
    if full_state.shape.len() != 2 || full_state.shape[1] != 7 {
        return Err((
            obs_file,
            Skip::BadArray {
                detail: format!(
                    "full_state has shape {:?}, expected [T, 7]",
                    full_state.shape
                ),
            },
        ));
    }
    let values = full_state.to_f64();
    let states: Vec<[f64; 7]> = values
        .chunks_exact(7)
        .map(|c| [c[0], c[1], c[2], c[3], c[4], c[5], c[6]])
        .collect();
    let policy_file = "policy_out.pkl".to_owned();
    let policy = load_pickle(&dir.join("policy_out.pkl")).map_err(|e| (policy_file.clone(), e))?;
    let Value::List(steps) = &policy else {
        return Err((
            policy_file,
            Skip::BadArray {
                detail: "is not a list of per-step dicts".into(),
            },
        ));
    };
    let mut actions = Vec::with_capacity(steps.len());
    let mut policy_type = None;
    for (t, step) in steps.iter().enumerate() {
        let action = step
            .get("actions")
            .and_then(Value::to_f64_vec)
            .ok_or_else(|| {
                (
                    policy_file.clone(),
                    Skip::BadArray {
                        detail: format!("step {t} has no actions array"),
                    },
                )
            })?;
        if action.len() != 7 {
            return Err((
                policy_file,
                Skip::BadArray {
                    detail: format!("step {t} has a {}-D action, expected 7", action.len()),
                },
            ));
        }
        actions.push([
            action[0], action[1], action[2], action[3], action[4], action[5], action[6],
        ]);
        if policy_type.is_none() {
            policy_type = step
                .get("policy_type")
                .and_then(Value::as_str)
                .map(str::to_owned);
        }
    }
    let mut cameras = Vec::new();
    for name in camera_dirs {
        let files = image_files(&dir.join(name)).map_err(|e| (name.clone(), e))?;
        cameras.push(files);
    }
    Ok(Trajectory {
        states,
        actions,
        policy_type,
        cameras,
    })
}

/// The camera folders of a trajectory: the recipe's, else every `images{k}` in it.
fn camera_dirs(dir: &Path, configured: &[String]) -> Vec<String> {
    if !configured.is_empty() {
        return configured.to_vec();
    }
    let mut found: Vec<String> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .filter_map(Result::ok)
        .filter(|e| e.path().is_dir())
        .filter_map(|e| e.file_name().to_str().map(str::to_owned))
        .filter(|n| {
            n.strip_prefix("images")
                .is_some_and(|k| !k.is_empty() && k.chars().all(|c| c.is_ascii_digit()))
        })
        .collect();
    found.sort_by(|a, b| natural_cmp(a, b));
    found
}

/// The episode's range: the trajectory's folder relative to the SOURCE argument.
fn range_of(unit: &Unit) -> SourceRange {
    let relative = unit
        .path
        .strip_prefix(&unit.root)
        .unwrap_or(&unit.path)
        .to_string_lossy()
        .replace('\\', "/");
    SourceRange::Folder {
        path: if relative.is_empty() {
            ".".into()
        } else {
            relative
        },
    }
}

impl Format for Bridge {
    fn name(&self) -> &'static str {
        "BridgeData trajectory"
    }

    fn record_format(&self) -> SourceFormat {
        SourceFormat::BridgeRaw
    }

    fn probe(&self, path: &Path) -> bool {
        path.is_dir() && is_trajectory(path)
    }

    fn scan(
        &self,
        unit: &Unit,
        recipe: Option<&Recipe>,
        _fps: u32,
        hash: grifdata_format::SourceHash,
    ) -> Result<Scanned, Skip> {
        let (content_hash, size) = folder_hash(&unit.path, hash)?;
        let configured = recipe.map(|r| r.bridge.cameras.clone()).unwrap_or_default();
        let cameras = camera_dirs(&unit.path, &configured);
        let instruction = if unit.path.join("lang.txt").is_file() {
            "lang.txt"
        } else {
            "none (no lang.txt: unlabeled)"
        };
        let mapping = format!(
            "BridgeData mapping: cameras {}; state obs_dict.pkl full_state (7-D end effector); action policy_out.pkl actions (recorded commands); instruction {instruction}",
            if cameras.is_empty() {
                "none".to_owned()
            } else {
                cameras.join(", ")
            }
        );
        Ok(Scanned {
            content_hash,
            size,
            layout: Layout {
                cameras,
                state_names: Some(end_effector_axis_names()),
                action_names: Some(end_effector_axis_names()),
            },
            mapping,
            recipe: None,
            detail: Box::new(()),
        })
    }

    fn read(&self, unit: &Unit, scanned: Scanned, cameras: &[usize], sink: &mut dyn Sink) {
        let dirs: Vec<String> = cameras
            .iter()
            .filter_map(|&i| scanned.layout.cameras.get(i).cloned())
            .collect();
        read(unit, &dirs, sink);
    }
}

/// The content hash of a trajectory folder: the hashes of its files (relative name and
/// bytes) in name order; and its size.
fn folder_hash(
    trajectory: &Path,
    hash: grifdata_format::SourceHash,
) -> Result<(String, u64), Skip> {
    let mut files = Vec::new();
    collect_files(trajectory, trajectory, &mut files);
    files.sort();
    let mut hasher = hash.hasher();
    let mut total = 0;
    for relative in files {
        let path = trajectory.join(&relative);
        let mut inner = hash.hasher();
        total += std::fs::File::open(&path)
            .and_then(|mut f| super::hash_into(&mut f, &mut inner))
            .map_err(|e| Skip::CannotRead {
                path: path.display().to_string(),
                cause: e.to_string(),
            })?;
        hasher.update(relative.as_bytes());
        hasher.update(&[0]);
        hasher.update(&inner.digest());
    }
    Ok((hasher.finish(), total))
}

fn collect_files(base: &Path, dir: &Path, out: &mut Vec<String>) {
    for entry in std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .filter_map(Result::ok)
    {
        let path = entry.path();
        if path.is_dir() {
            collect_files(base, &path, out);
        } else if let Ok(relative) = path.strip_prefix(base) {
            out.push(relative.to_string_lossy().replace('\\', "/"));
        }
    }
}

/// Reads one trajectory folder as one episode, with the camera folders `dirs`.
#[allow(
    clippy::too_many_lines,
    reason = "the checks of one trajectory, in order"
)]
fn read(unit: &Unit, dirs: &[String], sink: &mut dyn Sink) {
    let trajectory = unit.path.as_path();
    let range = range_of(unit);
    let label = super::episode_label(&range);
    let handle = sink.begin();
    let fail = |sink: &dyn Sink, handle, record: &str, reason| {
        let p = sink.problem_at(record, reason, true);
        sink.end(handle, Err(p));
    };
    if sink.fps() != 5 {
        let fps = sink.fps();
        fail(sink, handle, &label, Skip::WrongRate { fps });
        return;
    }
    if dirs.is_empty() {
        let folder = "images0".to_owned();
        fail(sink, handle, &label, Skip::NoCameraFolder { folder });
        return;
    }
    let traj = match read_trajectory(trajectory, dirs) {
        Ok(t) => t,
        Err((file, reason)) => {
            fail(sink, handle, &format!("{label}, {file}"), reason);
            return;
        }
    };
    if let Ok(agent) = load_pickle(&trajectory.join("agent_data.pkl"))
        && matches!(agent.get("traj_ok"), Some(Value::Bool(false)))
    {
        fail(sink, handle, &label, Skip::FlaggedFailed);
        return;
    }
    let (collection, env, _task, date) = layout_names(trajectory);
    let mut states = traj.states;
    let mut actions = traj.actions;
    let mut cameras = traj.cameras;
    let t = states.len();
    for (dir, files) in dirs.iter().zip(&cameras) {
        if files.len() != t {
            let detail = format!(
                "{dir}/ holds {} images but obs_dict.pkl has {t} states",
                files.len()
            );
            fail(sink, handle, &label, Skip::Incomplete { detail });
            return;
        }
    }
    if actions.len() + 1 != t {
        let detail = format!(
            "policy_out.pkl has {} actions for {t} states (expected T-1)",
            actions.len()
        );
        fail(sink, handle, &label, Skip::Incomplete { detail });
        return;
    }
    if needs_latency_fix(date.as_deref()) && t > 2 {
        states.remove(0);
        actions.pop();
        for files in &mut cameras {
            files.remove(0);
        }
    }
    let t = states.len();
    if t < 2 {
        fail(sink, handle, &label, Skip::TooShort { frames: t });
        return;
    }
    let mut handle = handle;
    for (camera, files) in cameras.iter().enumerate() {
        for (tick, file) in files.iter().enumerate() {
            match std::fs::read(file) {
                Ok(bytes) => {
                    let name = file
                        .strip_prefix(trajectory)
                        .unwrap_or(file)
                        .display()
                        .to_string();
                    sink.frame(&mut handle, camera, tick, FrameInput::Encoded(bytes), name);
                }
                Err(e) => {
                    let reason = Skip::CannotRead {
                        path: file.display().to_string(),
                        cause: e.to_string(),
                    };
                    fail(sink, handle, &label, reason);
                    return;
                }
            }
        }
    }
    let last_gripper = actions.last().map_or(states[t - 1][6], |a| a[6]);
    actions.push([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, last_gripper]);
    let lang = std::fs::read_to_string(trajectory.join("lang.txt")).unwrap_or_default();
    let (instruction, variants) = match task_and_variants(&lang) {
        Some((task, variants)) => (Some(task), variants),
        None => (None, Vec::new()),
    };
    let scripted = traj
        .policy_type
        .as_deref()
        .is_some_and(|p| p.to_lowercase().contains("scripted"))
        || collection
            .as_deref()
            .is_some_and(|c| c.to_lowercase().contains("scripted"));
    let plan = EpisodePlan {
        range,
        source_kind: if scripted {
            SourceKind::Scripted
        } else {
            SourceKind::Teleop
        },
        scene_id: env,
        instruction,
        instruction_variants: variants,
        cameras: (0..cameras.len()).map(super::camera_name).collect(),
        state_names: end_effector_axis_names(),
        action_names: end_effector_axis_names(),
        first_tick: 0,
        frames: t,
        shown: cameras
            .iter()
            .map(|files| {
                (0..files.len())
                    .map(|i| Shown::New {
                        stamp: i as i64,
                        frame: i,
                    })
                    .collect()
            })
            .collect(),
        states: states.iter().flatten().map(|v| *v as f32).collect(),
        actions: actions.iter().flatten().map(|v| *v as f32).collect(),
    };
    sink.end(handle, Ok(plan));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_names_come_from_around_raw() {
        let p = Path::new(
            "/d/bridge_data_v2/toykitchen1/put_cup/01/2021-06-01_10-00-00/raw/traj_group0/traj3",
        );
        let (collection, env, task, date) = layout_names(p);
        assert_eq!(collection.as_deref(), Some("bridge_data_v2"));
        assert_eq!(env.as_deref(), Some("toykitchen1"));
        assert_eq!(task.as_deref(), Some("put_cup"));
        assert!(needs_latency_fix(date.as_deref()));
        assert!(!needs_latency_fix(Some("2024-03-05_10-15-30")));
    }
}

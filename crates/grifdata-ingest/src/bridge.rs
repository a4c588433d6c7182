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

use grifdata_format::{SourceKind, SourceRange, end_effector_axis_names};

use crate::align::Shown;
use crate::frame::FrameInput;
use crate::pickle::{self, Value};
use crate::run::{EpisodePlan, SourceContext, natural_cmp};

/// True for a trajectory folder.
#[must_use]
pub fn is_trajectory(dir: &Path) -> bool {
    dir.join("obs_dict.pkl").is_file()
        || (dir.join("images0").is_dir() && dir.join("policy_out.pkl").is_file())
}

/// The instruction lines of a `lang.txt`: non-empty, `confidence:` lines dropped. The first is
/// the task, the rest are variants.
#[must_use]
pub fn instruction_lines(text: &str) -> Vec<String> {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.to_lowercase().starts_with("confidence"))
        .map(str::to_owned)
        .collect()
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

fn load_pickle(path: &Path) -> Result<Value, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    pickle::load(&bytes).map_err(|e| e.to_string())
}

fn image_files(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| format!("cannot list {}: {e}", dir.display()))?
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

fn read_trajectory(
    dir: &Path,
    camera_dirs: &[String],
) -> Result<Trajectory, (String, String, &'static str)> {
    let obs_path = dir.join("obs_dict.pkl");
    let obs = load_pickle(&obs_path).map_err(|e| {
        (
            "obs_dict.pkl".to_owned(),
            e,
            "re-copy the trajectory from the original collection; it is skipped",
        )
    })?;
    let full_state = obs
        .get("full_state")
        .or_else(|| obs.get("state"))
        .and_then(Value::as_array)
        .ok_or_else(|| {
            (
                "obs_dict.pkl".to_owned(),
                "has no full_state array".to_owned(),
                "a BridgeData obs_dict.pkl holds full_state (T x 7)",
            )
        })?;
    if full_state.shape.len() != 2 || full_state.shape[1] != 7 {
        return Err((
            "obs_dict.pkl".to_owned(),
            format!(
                "full_state has shape {:?}, expected [T, 7]",
                full_state.shape
            ),
            "",
        ));
    }
    let values = full_state.to_f64();
    let states: Vec<[f64; 7]> = values
        .chunks_exact(7)
        .map(|c| [c[0], c[1], c[2], c[3], c[4], c[5], c[6]])
        .collect();
    let policy = load_pickle(&dir.join("policy_out.pkl")).map_err(|e| {
        (
            "policy_out.pkl".to_owned(),
            e,
            "re-copy the trajectory; it is skipped",
        )
    })?;
    let Value::List(steps) = &policy else {
        return Err((
            "policy_out.pkl".to_owned(),
            "is not a list of per-step dicts".to_owned(),
            "",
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
                    "policy_out.pkl".to_owned(),
                    format!("step {t} has no actions array"),
                    "",
                )
            })?;
        if action.len() != 7 {
            return Err((
                "policy_out.pkl".to_owned(),
                format!("step {t} has a {}-D action, expected 7", action.len()),
                "",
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
        let files = image_files(&dir.join(name)).map_err(|e| (name.clone(), e, ""))?;
        cameras.push(files);
    }
    Ok(Trajectory {
        states,
        actions,
        policy_type,
        cameras,
    })
}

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
    // Only images0 is present in every Bridge trajectory; more cameras need a recipe.
    found.truncate(1);
    found
}

/// Reads one trajectory folder as one episode.
#[allow(
    clippy::too_many_lines,
    reason = "the checks of one trajectory, in order"
)]
pub fn read(trajectory: &Path, root: &Path, ctx: &mut SourceContext<'_>) {
    let relative = trajectory
        .strip_prefix(root)
        .unwrap_or(trajectory)
        .to_string_lossy()
        .replace('\\', "/");
    let range = SourceRange::Folder {
        path: if relative.is_empty() {
            ".".into()
        } else {
            relative
        },
    };
    let label = crate::run::episode_label(&range);
    let handle = ctx.begin();
    if ctx.fps != 5 {
        let p = ctx.problem_at(
            &label,
            format!(
                "BridgeData is recorded at 5 Hz, the run is at {} fps",
                ctx.fps
            ),
            "ingest BridgeData at 5 fps",
            true,
        );
        ctx.end(handle, Err(p));
        return;
    }
    let configured = ctx
        .recipe
        .map(|r| r.bridge.cameras.clone())
        .unwrap_or_default();
    let dirs = camera_dirs(trajectory, &configured);
    if dirs.is_empty() {
        let p = ctx.problem_at(
            &label,
            "has no images0/ folder".into(),
            "a BridgeData trajectory keeps its camera frames in images0/im_{t}.jpg",
            true,
        );
        ctx.end(handle, Err(p));
        return;
    }
    let traj = match read_trajectory(trajectory, &dirs) {
        Ok(t) => t,
        Err((file, message, fix)) => {
            let p = ctx.problem_at(
                &format!("{label}, {file}"),
                message,
                if fix.is_empty() {
                    "the trajectory is skipped"
                } else {
                    fix
                },
                true,
            );
            ctx.end(handle, Err(p));
            return;
        }
    };
    if let Ok(agent) = load_pickle(&trajectory.join("agent_data.pkl"))
        && matches!(agent.get("traj_ok"), Some(Value::Bool(false)))
    {
        let p = ctx.problem_at(
            &label,
            "agent_data.pkl marks it traj_ok = False (the collector flagged it as failed)".into(),
            "the trajectory is skipped",
            true,
        );
        ctx.end(handle, Err(p));
        return;
    }
    let (collection, env, _task, date) = layout_names(trajectory);
    let mut states = traj.states;
    let mut actions = traj.actions;
    let mut cameras = traj.cameras;
    let t = states.len();
    for (dir, files) in dirs.iter().zip(&cameras) {
        if files.len() != t {
            let p = ctx.problem_at(
                &label,
                format!(
                    "{dir}/ holds {} images but obs_dict.pkl has {t} states",
                    files.len()
                ),
                "the trajectory is incomplete; it is skipped",
                true,
            );
            ctx.end(handle, Err(p));
            return;
        }
    }
    if actions.len() + 1 != t {
        let p = ctx.problem_at(
            &label,
            format!(
                "policy_out.pkl has {} actions for {t} states (expected T-1)",
                actions.len()
            ),
            "the trajectory is incomplete; it is skipped",
            true,
        );
        ctx.end(handle, Err(p));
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
        let p = ctx.problem_at(
            &label,
            format!("has {t} frame(s)"),
            "an episode needs at least 2 frames; it is skipped",
            true,
        );
        ctx.end(handle, Err(p));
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
                    ctx.frame(&mut handle, camera, tick, FrameInput::Encoded(bytes), name);
                }
                Err(e) => {
                    let p = ctx.problem_at(
                        &label,
                        format!("cannot read {}: {e}", file.display()),
                        "the trajectory is skipped",
                        true,
                    );
                    ctx.end(handle, Err(p));
                    return;
                }
            }
        }
    }
    let last_gripper = actions.last().map_or(states[t - 1][6], |a| a[6]);
    actions.push([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, last_gripper]);
    let lang = std::fs::read_to_string(trajectory.join("lang.txt")).unwrap_or_default();
    let mut lines = instruction_lines(&lang);
    let instruction = (!lines.is_empty()).then(|| lines.remove(0));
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
        instruction_variants: lines,
        cameras: (0..cameras.len()).map(|k| format!("image_{k}")).collect(),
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
    ctx.end(handle, Ok(plan));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lang_txt_rules() {
        let lines = instruction_lines(
            "put the cup in the sink\nconfidence: 1\n\nplace the cup into the sink\n",
        );
        assert_eq!(
            lines,
            ["put the cup in the sink", "place the cup into the sink"]
        );
    }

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

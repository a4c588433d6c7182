//! HDF5 episode files, read with the pure-Rust `hdf5-pure` (no libhdf5), in the layouts the
//! robot-learning writers produce, with no recipe:
//!
//! - **ALOHA/ACT**, one episode a file: `/observations/qpos` (state), `/action`,
//!   `/observations/images/<cam>` as raw `(T, H, W, 3)` uint8 or, with the root attribute
//!   `compress`, as zero-padded JPEG bytes `(T, padded)`. Rate 50 Hz (ACT's `DT = 0.02`).
//!   The root attribute `sim` marks scripted simulation episodes.
//! - **robomimic and `MimicGen`**: `data/demo_N/{obs/<key>, actions}`, with the rate from the
//!   `data` attribute `env_args` (`env_kwargs.control_freq`), else robosuite's 20 Hz. The
//!   state is `robot0_eef_pos`, `robot0_eef_quat`, `robot0_gripper_qpos` (those present).
//! - **LIBERO**: robomimic-like, recognised by the `data` attribute `problem_info`, whose JSON
//!   `language_instruction` is every demo's instruction (never the file name). The state is
//!   `ee_pos`, `ee_ori`, `gripper_states`. Its images are stored upside down (robosuite's
//!   OpenGL origin; `OpenVLA`'s regenerate script turns them by 180 degrees): they are turned
//!   upright unless `macros_image_convention` says `opencv`.
//!
//! One file is one source (so a sharded ingest splits by file); a robomimic or LIBERO file
//! gives one episode per `data/demo_N`, in natural order (`demo_2` before `demo_10`), each
//! with the range `Group { path: "data/demo_N" }`. Memory stays bounded: a demo's state and
//! action arrays are read whole (a few KB a demo), images a window of rows at a time.
//!
//! A run whose rate divides the source rate keeps every k-th step (its state, action and
//! frames); another rate is a named skip. Nothing is padded: a demo missing a key, or with
//! arrays of different lengths, is skipped by name and the file's other demos are read.

use std::path::Path;

use grifdata_format::{SourceFormat, SourceKind, SourceRange};
use hdf5_pure::{AttrValue, DType, File};

use super::{EpisodePlan, Format, Layout, Scanned, Sink, Unit, natural_cmp};
use crate::align::Shown;
use crate::frame::FrameInput;
use crate::recipe::{Hdf5Recipe, Recipe};
use crate::skip::{Hdf5Skip, Skip};

/// HDF5 episode files.
pub struct Hdf5;

/// The attributes of a group.
type Attrs = std::collections::HashMap<String, AttrValue>;

/// The layouts read with no recipe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Aloha,
    Robomimic,
    Libero,
}

impl Kind {
    fn describe(self) -> &'static str {
        match self {
            Self::Aloha => "ALOHA/ACT (one episode: /observations, /action)",
            Self::Robomimic => "robomimic/MimicGen (data/demo_N)",
            Self::Libero => "LIBERO (data/demo_N with problem_info)",
        }
    }
}

/// How a camera's rows hold its frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pixels {
    /// `(T, H, W, 3)` uint8 RGB.
    Raw { height: u32, width: u32 },
    /// `(T, padded)` uint8: one JPEG a row, zero-padded to the longest.
    Jpeg,
}

#[derive(Debug, Clone)]
struct Camera {
    key: String,
    pixels: Pixels,
}

/// One array of the state (or the action) and its component names.
#[derive(Debug, Clone)]
struct Part {
    key: String,
    names: Vec<String>,
}

/// What the scan decided, kept for the read.
#[derive(Debug, Clone)]
struct Plan {
    kind: Kind,
    /// Episode groups: `""` (the root) for ALOHA, `data/demo_N` otherwise.
    episodes: Vec<String>,
    cameras: Vec<Camera>,
    state: Vec<Part>,
    action: Part,
    /// Source steps per kept frame.
    stride: usize,
    instruction: Option<String>,
    rotate: bool,
    scene: Option<String>,
    source_kind: SourceKind,
}

fn hdf5_skip(skip: Hdf5Skip) -> Skip {
    Skip::Hdf5(skip)
}

fn unreadable(cause: impl std::fmt::Display) -> Skip {
    hdf5_skip(Hdf5Skip::Unreadable {
        cause: cause.to_string(),
    })
}

/// Opens a file for streaming reads; a file shorter than its superblock says is cut short.
fn open(path: &Path) -> Result<File, Skip> {
    let file = File::open_streaming(path).map_err(unreadable)?;
    let size = std::fs::metadata(path).map_err(unreadable)?.len();
    let expected = file.superblock().eof_address;
    if expected > size {
        return Err(hdf5_skip(Hdf5Skip::CutShort { expected, size }));
    }
    Ok(file)
}

fn join(group: &str, key: &str) -> String {
    if group.is_empty() {
        key.to_owned()
    } else {
        format!("{group}/{key}")
    }
}

/// A dataset by path; a path that reaches nothing is a missing key.
fn dataset(file: &File, group: &str, key: &str) -> Result<hdf5_pure::Dataset, Skip> {
    let path = join(group, key);
    file.dataset(&path).map_err(|e| match e {
        hdf5_pure::Error::Format(hdf5_pure::FormatError::PathNotFound(_))
        | hdf5_pure::Error::NotADataset(_)
        | hdf5_pure::Error::NotAGroup(_) => hdf5_skip(Hdf5Skip::MissingKey { key: path }),
        other => unreadable(format!("{path}: {other}")),
    })
}

fn shape(ds: &hdf5_pure::Dataset, key: &str) -> Result<Vec<u64>, Skip> {
    ds.shape().map_err(|e| unreadable(format!("{key}: {e}")))
}

fn attr_string(attrs: &Attrs, name: &str) -> Option<String> {
    attrs
        .get(name)
        .and_then(AttrValue::as_str)
        .map(str::to_owned)
}

/// A numpy bool (an HDF5 enum of `i8`) or an integer attribute, as a bool.
fn truthy(value: &AttrValue) -> bool {
    match value {
        AttrValue::I8(v) => *v != 0,
        AttrValue::U8(v) => *v != 0,
        AttrValue::I16(v) => *v != 0,
        AttrValue::U16(v) => *v != 0,
        AttrValue::I32(v) => *v != 0,
        AttrValue::U32(v) => *v != 0,
        AttrValue::I64(v) => *v != 0,
        AttrValue::U64(v) => *v != 0,
        _ => false,
    }
}

/// ALOHA's bimanual joint order (ACT `visualize_episodes.py`: waist, shoulder, elbow,
/// forearm roll, wrist angle, wrist rotate, gripper; left arm, then right).
fn aloha_names() -> Vec<String> {
    let joints = [
        "waist",
        "shoulder",
        "elbow",
        "forearm_roll",
        "wrist_angle",
        "wrist_rotate",
        "gripper",
    ];
    ["left", "right"]
        .iter()
        .flat_map(|arm| joints.iter().map(move |j| format!("{arm}_{j}")))
        .collect()
}

/// Component names of an array: `robot0_eef_pos.x`, `robot0_eef_quat.qw`, `ee_ori.0`.
fn component_names(kind: Kind, key: &str, width: usize, action: bool) -> Vec<String> {
    let leaf = key.rsplit('/').next().unwrap_or(key);
    if kind == Kind::Aloha && width == 14 && (leaf == "qpos" || leaf == "action") {
        return aloha_names();
    }
    let axes: Option<&[&str]> = if action && width == 7 && kind != Kind::Aloha {
        // robosuite's OSC_POSE controller: position delta, axis-angle delta, gripper.
        Some(&["dx", "dy", "dz", "drx", "dry", "drz", "gripper"])
    } else if leaf.ends_with("pos") && !leaf.ends_with("qpos") && width == 3 {
        Some(&["x", "y", "z"])
    } else if leaf.ends_with("quat") && width == 4 {
        // robosuite quaternions are (x, y, z, w).
        Some(&["qx", "qy", "qz", "qw"])
    } else {
        None
    };
    match axes {
        Some(axes) => axes.iter().map(|a| format!("{leaf}.{a}")).collect(),
        None => (0..width).map(|i| format!("{leaf}.{i}")).collect(),
    }
}

/// The layout, the episode groups and the `data` attributes (empty for ALOHA).
fn detect(file: &File) -> Result<(Kind, Vec<String>, Attrs), Skip> {
    let root = file.root();
    let groups = root.groups().map_err(unreadable)?;
    let datasets = root.datasets().map_err(unreadable)?;
    if groups.iter().any(|g| g == "data") {
        let data = file.group("data").map_err(unreadable)?;
        let mut demos: Vec<String> = data
            .groups()
            .map_err(unreadable)?
            .into_iter()
            .filter(|g| g.starts_with("demo"))
            .collect();
        demos.sort_by(|a, b| natural_cmp(a, b));
        let attrs = data.attrs().map_err(unreadable)?;
        if demos.is_empty() {
            return Err(hdf5_skip(Hdf5Skip::MissingKey {
                key: "data/demo_0 (no demo group in data)".into(),
            }));
        }
        let kind = if attrs.contains_key("problem_info") || attrs.contains_key("bddl_file_name") {
            Kind::Libero
        } else {
            Kind::Robomimic
        };
        let episodes = demos.into_iter().map(|d| format!("data/{d}")).collect();
        return Ok((kind, episodes, attrs));
    }
    if groups.iter().any(|g| g == "observations") && datasets.iter().any(|d| d == "action") {
        return Ok((
            Kind::Aloha,
            vec![String::new()],
            root.attrs().map_err(unreadable)?,
        ));
    }
    let mut found: Vec<String> = groups.iter().map(|g| format!("{g}/")).collect();
    found.extend(datasets);
    found.sort_by(|a, b| natural_cmp(a, b));
    Err(hdf5_skip(Hdf5Skip::UnknownLayout {
        found: found.join(", "),
    }))
}

/// A camera array's pixel layout, or `None` for an array that is no RGB camera.
fn pixels_of(ds: &hdf5_pure::Dataset, key: &str) -> Result<Option<Pixels>, Skip> {
    if !matches!(ds.dtype(), Ok(DType::U8)) {
        return Ok(None);
    }
    let s = shape(ds, key)?;
    Ok(match s.as_slice() {
        [_, h, w, 3] => Some(Pixels::Raw {
            height: u32::try_from(*h).map_err(unreadable)?,
            width: u32::try_from(*w).map_err(unreadable)?,
        }),
        [_, _] => Some(Pixels::Jpeg),
        _ => None,
    })
}

/// The image arrays of an episode group, in column order: a LIBERO/robomimic `agentview`
/// first, then natural order.
fn find_cameras(file: &File, kind: Kind, group: &str) -> Result<Vec<Camera>, Skip> {
    let folder = match kind {
        Kind::Aloha => "observations/images",
        Kind::Robomimic | Kind::Libero => "obs",
    };
    let path = join(group, folder);
    let g = file
        .group(&path)
        .map_err(|_| hdf5_skip(Hdf5Skip::MissingKey { key: path.clone() }))?;
    let mut names = g.datasets().map_err(unreadable)?;
    names.sort_by(|a, b| {
        let rank = |n: &str| usize::from(!n.contains("agentview"));
        rank(a).cmp(&rank(b)).then_with(|| natural_cmp(a, b))
    });
    let mut cameras = Vec::new();
    for name in names {
        let key = format!("{folder}/{name}");
        let ds = dataset(file, group, &key)?;
        let pixels = pixels_of(&ds, &key)?;
        // robomimic/LIBERO obs also hold uint8 non-images: only HxWx3 arrays are cameras.
        match (kind, pixels) {
            (_, Some(p @ Pixels::Raw { .. })) | (Kind::Aloha, Some(p @ Pixels::Jpeg)) => {
                cameras.push(Camera { key, pixels: p });
            }
            _ => {}
        }
    }
    Ok(cameras)
}

/// The default state keys of a layout, those the episode has.
fn default_state(file: &File, kind: Kind, group: &str) -> Result<Vec<String>, Skip> {
    let candidates: &[&str] = match kind {
        Kind::Aloha => &["observations/qpos"],
        Kind::Robomimic => &[
            "obs/robot0_eef_pos",
            "obs/robot0_eef_quat",
            "obs/robot0_gripper_qpos",
        ],
        Kind::Libero => &["obs/ee_pos", "obs/ee_ori", "obs/gripper_states"],
    };
    let present: Vec<String> = candidates
        .iter()
        .filter(|k| file.dataset(&join(group, k)).is_ok())
        .map(|k| (*k).to_owned())
        .collect();
    if present.is_empty() {
        return Err(hdf5_skip(Hdf5Skip::MissingKey {
            key: join(group, candidates[0]),
        }));
    }
    Ok(present)
}

/// The width of a `(T, D)` or `(T,)` array.
fn width_of(file: &File, group: &str, key: &str) -> Result<usize, Skip> {
    let ds = dataset(file, group, key)?;
    let s = shape(&ds, key)?;
    match s.as_slice() {
        [_] => Ok(1),
        [_, d] => usize::try_from(*d).map_err(unreadable),
        other => Err(hdf5_skip(Hdf5Skip::BadArray {
            key: join(group, key),
            detail: format!("shape {other:?}, expected (T, D)"),
        })),
    }
}

/// The source rate and where it came from.
fn rate_of(kind: Kind, attrs: &Attrs, recipe: &Hdf5Recipe) -> (u32, String) {
    if let Some(fps) = recipe.source_fps {
        return (fps, "the recipe's hdf5.source_fps".into());
    }
    if kind == Kind::Aloha {
        return (
            50,
            "ALOHA's 50 Hz (ACT DT = 0.02 s; the file records no rate)".into(),
        );
    }
    let from_env = attr_string(attrs, "env_args")
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| {
            v.pointer("/env_kwargs/control_freq")
                .and_then(serde_json::Value::as_f64)
        })
        .filter(|f| *f >= 1.0 && f.fract() == 0.0 && *f <= f64::from(u32::MAX));
    match from_env {
        #[allow(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "checked above: a whole number within u32"
        )]
        Some(f) => (
            f as u32,
            "data attr env_args env_kwargs.control_freq".into(),
        ),
        None => (
            20,
            "robosuite's default control_freq (env_args names none)".into(),
        ),
    }
}

/// The instruction of every episode of the file and where it came from.
fn instruction_of(kind: Kind, attrs: &Attrs, r: &Hdf5Recipe) -> (Option<String>, String) {
    if let Some(text) = &r.instruction {
        (
            Some(text.clone()),
            "the recipe's hdf5.instruction".to_owned(),
        )
    } else if kind == Kind::Libero {
        let text = attr_string(attrs, "problem_info")
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| {
                v.get("language_instruction")
                    .and_then(serde_json::Value::as_str)
                    .map(|s| s.trim().to_owned())
            })
            .filter(|s| !s.is_empty());
        match text {
            Some(t) => (
                Some(t),
                "data attr problem_info language_instruction".to_owned(),
            ),
            None => (
                None,
                "none (problem_info has no language_instruction: unlabeled)".to_owned(),
            ),
        }
    } else {
        (
            None,
            "none (the layout carries no instruction: unlabeled)".to_owned(),
        )
    }
}

/// The scene: the `data` attribute `env_name`, else `env_args`' `env_name`.
fn scene_of(attrs: &Attrs) -> Option<String> {
    attr_string(attrs, "env_name").or_else(|| {
        attr_string(attrs, "env_args")
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| {
                v.get("env_name")
                    .and_then(serde_json::Value::as_str)
                    .map(str::to_owned)
            })
    })
}

fn plan_of(unit: &Unit, recipe: Option<&Recipe>, fps: u32) -> Result<(Plan, String), Skip> {
    let defaults = Hdf5Recipe::default();
    let r = recipe.map_or(&defaults, |r| &r.hdf5);
    let file = open(&unit.path)?;
    let (kind, episodes, attrs) = detect(&file)?;
    let action_key = r.action.clone().unwrap_or_else(|| {
        match kind {
            Kind::Aloha => "action",
            Kind::Robomimic | Kind::Libero => "actions",
        }
        .to_owned()
    });
    // The first demo that has the action is the reference for keys and widths; one without
    // it is skipped by name when it is read.
    let reference = episodes
        .iter()
        .find(|g| file.dataset(&join(g, &action_key)).is_ok())
        .cloned()
        .ok_or_else(|| {
            hdf5_skip(Hdf5Skip::MissingKey {
                key: join(&episodes[0], &action_key),
            })
        })?;
    let cameras = if r.cameras.is_empty() {
        find_cameras(&file, kind, &reference)?
    } else {
        let mut cameras = Vec::new();
        for key in &r.cameras {
            let ds = dataset(&file, &reference, key)?;
            let pixels = pixels_of(&ds, key)?.ok_or_else(|| {
                hdf5_skip(Hdf5Skip::BadArray {
                    key: join(&reference, key),
                    detail: "no (T, H, W, 3) or (T, bytes) uint8 shape".into(),
                })
            })?;
            cameras.push(Camera {
                key: key.clone(),
                pixels,
            });
        }
        cameras
    };
    let state_keys = if r.state.is_empty() {
        default_state(&file, kind, &reference)?
    } else {
        r.state.clone()
    };
    let mut state = Vec::new();
    for key in state_keys {
        let width = width_of(&file, &reference, &key)?;
        state.push(Part {
            names: component_names(kind, &key, width, false),
            key,
        });
    }
    let action_width = width_of(&file, &reference, &action_key)?;
    let action = Part {
        names: component_names(kind, &action_key, action_width, true),
        key: action_key,
    };
    let (rate, rate_origin) = rate_of(kind, &attrs, r);
    if fps == 0 || rate % fps != 0 {
        return Err(hdf5_skip(Hdf5Skip::Rate {
            rate,
            origin: rate_origin,
            fps,
        }));
    }
    let stride = (rate / fps) as usize;
    let (instruction, instruction_origin) = instruction_of(kind, &attrs, r);
    let rotate = r.rotate_180.unwrap_or_else(|| {
        kind == Kind::Libero
            && attr_string(&attrs, "macros_image_convention").as_deref() != Some("opencv")
    });
    let scene = scene_of(&attrs);
    let sim = kind == Kind::Aloha && attrs.get("sim").is_some_and(truthy);
    let compressed = kind == Kind::Aloha && attrs.get("compress").is_some_and(truthy);
    let plan = Plan {
        kind,
        episodes,
        cameras,
        state,
        action,
        stride,
        instruction,
        rotate,
        scene,
        source_kind: if sim {
            SourceKind::Scripted
        } else {
            SourceKind::Teleop
        },
    };
    let mapping = describe(
        &plan,
        &rate_origin,
        rate,
        fps,
        &instruction_origin,
        compressed,
        sim,
    );
    Ok((plan, mapping))
}

/// The mapping in words, for `--print-config` and the run's summary.
#[allow(clippy::too_many_arguments, reason = "the parts of one sentence")]
fn describe(
    plan: &Plan,
    rate_origin: &str,
    rate: u32,
    fps: u32,
    instruction_origin: &str,
    compressed: bool,
    sim: bool,
) -> String {
    let cameras: Vec<String> = plan
        .cameras
        .iter()
        .map(|c| match c.pixels {
            Pixels::Raw { height, width } => format!("{} ({width}x{height} RGB)", c.key),
            Pixels::Jpeg => format!("{} (JPEG, zero padding trimmed)", c.key),
        })
        .collect();
    let parts = |p: &[Part]| -> String {
        p.iter()
            .map(|p| format!("{} [{}]", p.key, p.names.join(", ")))
            .collect::<Vec<_>>()
            .join(" + ")
    };
    let width: usize = plan.state.iter().map(|p| p.names.len()).sum();
    let episodes = match plan.kind {
        Kind::Aloha => format!(
            "one episode{}{}",
            if compressed { ", compress = True" } else { "" },
            if sim { ", sim = True (scripted)" } else { "" }
        ),
        // No count: a suite's files share one mapping line in the run's summary.
        Kind::Robomimic | Kind::Libero => "an episode per data/demo_N, in natural order".to_owned(),
    };
    let steps = if plan.stride == 1 {
        format!("every step kept at {fps} fps")
    } else {
        format!(
            "one step in {} kept at {fps} fps (its state, action and frames)",
            plan.stride
        )
    };
    format!(
        "HDF5 {} layout, {episodes}; cameras {}{}; state {width}-D {}; action {}-D {}; instruction {instruction_origin}; rate {rate} Hz from {rate_origin}, {steps}",
        plan.kind.describe(),
        if cameras.is_empty() {
            "none".to_owned()
        } else {
            cameras.join(", ")
        },
        if plan.rotate {
            " (turned 180 degrees: stored upside down)"
        } else {
            ""
        },
        parts(&plan.state),
        plan.action.names.len(),
        parts(std::slice::from_ref(&plan.action)),
    )
}

impl Format for Hdf5 {
    fn name(&self) -> &'static str {
        "HDF5 file"
    }

    fn record_format(&self) -> SourceFormat {
        SourceFormat::Hdf5
    }

    fn probe(&self, path: &Path) -> bool {
        path.is_file()
            && ["hdf5", "h5", "hdf"]
                .iter()
                .any(|e| super::has_extension(path, e))
    }

    fn scan(
        &self,
        unit: &Unit,
        recipe: Option<&Recipe>,
        fps: u32,
        hash: grifdata_format::SourceHash,
    ) -> Result<Scanned, Skip> {
        let (plan, mapping) = plan_of(unit, recipe, fps)?;
        let mut hasher = hash.hasher();
        let size = std::fs::File::open(&unit.path)
            .and_then(|mut f| super::hash_into(&mut f, &mut hasher))
            .map_err(unreadable)?;
        Ok(Scanned {
            content_hash: hasher.finish(),
            size,
            layout: Layout {
                cameras: plan.cameras.iter().map(|c| c.key.clone()).collect(),
                state_names: Some(plan.state.iter().flat_map(|p| p.names.clone()).collect()),
                action_names: Some(plan.action.names.clone()),
            },
            mapping,
            recipe: None,
            detail: Box::new(plan),
        })
    }

    fn read(&self, unit: &Unit, scanned: Scanned, cameras: &[usize], sink: &mut dyn Sink) {
        let Ok(plan) = scanned.detail.downcast::<Plan>() else {
            let p = sink.problem_at(
                "file",
                unreadable("the scan kept no plan for the read"),
                false,
            );
            sink.problem(p);
            return;
        };
        let file = match open(&unit.path) {
            Ok(f) => f,
            Err(reason) => {
                let p = sink.problem_at("file", reason, false);
                sink.problem(p);
                return;
            }
        };
        let chosen: Vec<Camera> = cameras
            .iter()
            .filter_map(|&i| plan.cameras.get(i).cloned())
            .collect();
        for group in &plan.episodes {
            if sink.cancelled() {
                return;
            }
            let range = if plan.kind == Kind::Aloha {
                SourceRange::Whole
            } else {
                SourceRange::Group {
                    path: group.clone(),
                }
            };
            let label = super::episode_label(&range);
            let mut handle = sink.begin();
            match read_episode(
                &file,
                &unit.path,
                &plan,
                group,
                &chosen,
                range,
                sink,
                &mut handle,
            ) {
                Ok(episode) => sink.end(handle, Ok(episode)),
                Err(reason) => {
                    let p = sink.problem_at(&label, reason, true);
                    sink.end(handle, Err(p));
                }
            }
        }
    }
}

/// Rows of a `(T, D)` array as f32, checking its width.
fn read_rows(file: &File, group: &str, part: &Part, t: usize) -> Result<Vec<f32>, Skip> {
    let ds = dataset(file, group, &part.key)?;
    let values = ds
        .read_f32()
        .map_err(|e| unreadable(format!("{}: {e}", join(group, &part.key))))?;
    let width = part.names.len();
    if values.len() != t * width {
        return Err(hdf5_skip(Hdf5Skip::BadArray {
            key: join(group, &part.key),
            detail: format!(
                "{} values, expected {t} rows of {width} (the width of the file's first demo)",
                values.len()
            ),
        }));
    }
    Ok(values)
}

fn rows_of(file: &File, group: &str, key: &str) -> Result<usize, Skip> {
    let ds = dataset(file, group, key)?;
    let s = shape(&ds, key)?;
    s.first()
        .map(|&n| usize::try_from(n).map_err(unreadable))
        .transpose()?
        .ok_or_else(|| {
            hdf5_skip(Hdf5Skip::BadArray {
                key: join(group, key),
                detail: "a scalar shape, expected one row a step".into(),
            })
        })
}

/// Reads one episode group: its state and action rows, and its frames into the sink.
#[allow(clippy::too_many_arguments, reason = "one episode's context")]
fn read_episode(
    file: &File,
    path: &Path,
    plan: &Plan,
    group: &str,
    cameras: &[Camera],
    range: SourceRange,
    sink: &dyn Sink,
    handle: &mut super::EpisodeHandle,
) -> Result<EpisodePlan, Skip> {
    // Every key first, so a demo missing one is skipped before anything is queued.
    let t = rows_of(file, group, &plan.action.key)?;
    let mut lengths = vec![(plan.action.key.clone(), t)];
    for part in &plan.state {
        lengths.push((part.key.clone(), rows_of(file, group, &part.key)?));
    }
    for camera in cameras {
        lengths.push((camera.key.clone(), rows_of(file, group, &camera.key)?));
    }
    if lengths.iter().any(|(_, n)| *n != t) {
        let detail = lengths
            .iter()
            .map(|(k, n)| format!("{k} {n}"))
            .collect::<Vec<_>>()
            .join(", ");
        return Err(hdf5_skip(Hdf5Skip::LengthsDisagree { detail }));
    }
    let kept: Vec<usize> = (0..t).step_by(plan.stride).collect();
    if kept.len() < 2 {
        return Err(Skip::TooShort { frames: kept.len() });
    }
    let mut state_parts = Vec::with_capacity(plan.state.len());
    for part in &plan.state {
        state_parts.push(read_rows(file, group, part, t)?);
    }
    let actions_all = read_rows(file, group, &plan.action, t)?;
    let action_width = plan.action.names.len();
    let mut states = Vec::new();
    let mut actions = Vec::with_capacity(kept.len() * action_width);
    for &step in &kept {
        for (part, values) in plan.state.iter().zip(&state_parts) {
            let w = part.names.len();
            states.extend_from_slice(&values[step * w..(step + 1) * w]);
        }
        actions.extend_from_slice(&actions_all[step * action_width..(step + 1) * action_width]);
    }
    for (index, camera) in cameras.iter().enumerate() {
        read_frames(file, path, plan, group, camera, index, t, sink, handle)?;
    }
    Ok(EpisodePlan {
        range,
        source_kind: plan.source_kind,
        scene_id: plan.scene.clone(),
        instruction: plan.instruction.clone(),
        instruction_variants: Vec::new(),
        cameras: (0..cameras.len()).map(super::camera_name).collect(),
        state_names: plan.state.iter().flat_map(|p| p.names.clone()).collect(),
        action_names: plan.action.names.clone(),
        first_tick: 0,
        frames: kept.len(),
        shown: cameras
            .iter()
            .map(|_| {
                (0..kept.len())
                    .map(|i| Shown::New {
                        stamp: i as i64,
                        frame: i,
                    })
                    .collect()
            })
            .collect(),
        states,
        actions,
    })
}

/// Bytes of image rows read at once: a window of whole chunks, about this size at most.
const WINDOW_BYTES: u64 = 16 << 20;

/// Queues one camera's kept frames, reading its rows a window at a time.
#[allow(clippy::too_many_arguments, reason = "one camera's context")]
fn read_frames(
    file: &File,
    path: &Path,
    plan: &Plan,
    group: &str,
    camera: &Camera,
    index: usize,
    t: usize,
    sink: &dyn Sink,
    handle: &mut super::EpisodeHandle,
) -> Result<(), Skip> {
    let key = join(group, &camera.key);
    let ds = dataset(file, group, &camera.key)?;
    let s = shape(&ds, &camera.key)?;
    let row_bytes: u64 = s.iter().skip(1).product::<u64>().max(1);
    let chunk_rows = ds
        .chunk_shape()
        .ok()
        .flatten()
        .and_then(|c| c.first().copied())
        .unwrap_or(1)
        .max(1);
    // Whole chunks, as many as fit the window (at least one).
    let window = (WINDOW_BYTES / row_bytes / chunk_rows).max(1) * chunk_rows;
    let stride = plan.stride;
    // gzip chunks are inflated on the frame workers; other arrays by the library, here.
    let mut parallel = super::hdf5_chunks::ChunkedRows::new(path, &ds).map_err(unreadable)?;
    let mut start = 0u64;
    let total = t as u64;
    while start < total {
        if sink.cancelled() {
            return Ok(());
        }
        let count = window.min(total - start);
        let bytes = match &mut parallel {
            Some(rows) => rows.read(start, count, sink.workers()),
            None => ds.read_u8_rows(start, count).map_err(|e| e.to_string()),
        }
        .map_err(|e| unreadable(format!("{key}: {e}")))?;
        sink.add_bytes(bytes.len() as u64);
        let row = usize::try_from(row_bytes).map_err(unreadable)?;
        if bytes.len() != row * usize::try_from(count).map_err(unreadable)? {
            return Err(hdf5_skip(Hdf5Skip::BadArray {
                key,
                detail: format!("{} bytes for {count} rows of {row}", bytes.len()),
            }));
        }
        for (offset, pixels) in bytes.chunks_exact(row).enumerate() {
            let step = usize::try_from(start).map_err(unreadable)? + offset;
            if step % stride != 0 {
                continue;
            }
            let input = match camera.pixels {
                Pixels::Raw { height, width } => {
                    let mut data = pixels.to_vec();
                    if plan.rotate {
                        // 180 degrees: the pixels in reverse order. Reversing the bytes
                        // also reverses each pixel's channels; the swap puts them back.
                        data.reverse();
                        for px in data.chunks_exact_mut(3) {
                            px.swap(0, 2);
                        }
                    }
                    FrameInput::Raw {
                        width,
                        height,
                        encoding: "rgb8".into(),
                        step: width * 3,
                        is_bigendian: false,
                        data,
                    }
                }
                // A JPEG ends with its EOI marker (FF D9): the zeros after it are padding.
                Pixels::Jpeg => {
                    let end = pixels.iter().rposition(|b| *b != 0).map_or(0, |i| i + 1);
                    FrameInput::Encoded(pixels[..end].to_vec())
                }
            };
            sink.frame(
                handle,
                index,
                step / stride,
                input,
                format!("{key}[{step}]"),
            );
        }
        start += count;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_keys() {
        assert_eq!(
            component_names(Kind::Robomimic, "obs/robot0_eef_quat", 4, false),
            [
                "robot0_eef_quat.qx",
                "robot0_eef_quat.qy",
                "robot0_eef_quat.qz",
                "robot0_eef_quat.qw"
            ]
        );
        assert_eq!(
            component_names(Kind::Libero, "obs/gripper_states", 2, false),
            ["gripper_states.0", "gripper_states.1"]
        );
        assert_eq!(
            component_names(Kind::Aloha, "action", 14, true)[7],
            "right_waist"
        );
        assert_eq!(
            component_names(Kind::Robomimic, "obs/robot0_gripper_qpos", 2, false),
            ["robot0_gripper_qpos.0", "robot0_gripper_qpos.1"]
        );
    }
}

//! Shared helpers of the end-to-end tests: the real binary, sample datasets, the Python venv.
#![allow(dead_code, reason = "each test binary uses a different subset")]

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use grifdata_format::{ImageCodec, sample};

/// Runs the grifdata binary with `args`.
pub fn grifdata(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_grifdata"))
        .args(args)
        .env("GRIFDATA_QUIET", "1")
        .output()
        .expect("the grifdata binary runs")
}

/// stdout and stderr of an output, as text.
pub fn texts(output: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&output.stdout).into_owned(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// Writes a dataset of `episodes` sample episodes of `frames` frames (plus `e % 3`) with one
/// 64x48 JPEG camera; every third episode is unlabeled.
pub fn write_sample_dataset(path: &Path, episodes: u64, frames: u64) {
    let instructions = ["pick up the red block", "open the drawer"];
    let plan: Vec<(u64, Option<&str>)> = (0..episodes)
        .map(|e| {
            (
                frames + e % 3,
                (e % 3 != 2).then(|| instructions[e as usize % 2]),
            )
        })
        .collect();
    sample::write_dataset(path, (64, 48), &plan, ImageCodec::Jpeg { quality: 85 }).unwrap();
}

/// Copies a directory tree.
pub fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// A Python interpreter with the pinned interop packages (tests/interop/requirements.txt).
///
/// `GRIFDATA_PYTHON` names an interpreter to use as is. Otherwise a venv is created once in
/// the target directory (under a file lock, so parallel test binaries share it) and reused
/// while the requirements file is unchanged. Any failure panics: an interop test that cannot
/// run fails, it never skips.
pub fn interop_python() -> PathBuf {
    if let Some(python) = std::env::var_os("GRIFDATA_PYTHON") {
        return PathBuf::from(python);
    }
    let requirements_path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/requirements.txt");
    let requirements = std::fs::read_to_string(&requirements_path).unwrap();
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join("interop-venv");
    let python = venv.join("bin/python");
    let stamp = venv.join("requirements.installed");
    std::fs::create_dir_all(env!("CARGO_TARGET_TMPDIR")).unwrap();
    let lock =
        File::create(Path::new(env!("CARGO_TARGET_TMPDIR")).join("interop-venv.lock")).unwrap();
    lock.lock().unwrap();
    if std::fs::read_to_string(&stamp).ok().as_deref() == Some(requirements.as_str()) {
        return python;
    }
    let _ = std::fs::remove_dir_all(&venv);
    let system_python =
        std::env::var("GRIFDATA_SYSTEM_PYTHON").unwrap_or_else(|_| "python3".into());
    let status = Command::new(&system_python)
        .args(["-m", "venv"])
        .arg(&venv)
        .status()
        .unwrap_or_else(|e| panic!("interop tests need Python 3 ({system_python}): {e}"));
    assert!(status.success(), "python3 -m venv failed");
    let status = Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "-r",
        ])
        .arg(&requirements_path)
        .status()
        .unwrap();
    assert!(
        status.success(),
        "pip install of the interop requirements failed"
    );
    std::fs::write(&stamp, requirements).unwrap();
    python
}

/// Runs a Python script of tests/interop with arguments; panics with its output on failure.
pub fn run_python(script: &str, args: &[&Path]) -> String {
    let python = interop_python();
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/interop")
        .join(script);
    let output = Command::new(python)
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    let (stdout, stderr) = texts(&output);
    assert!(
        output.status.success(),
        "python failed:\n{stdout}\n{stderr}"
    );
    stdout
}

/// Every file under `root` with its bytes, sorted by relative path (to compare trees).
pub fn files(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let bytes = std::fs::read(&path).unwrap();
                out.push((path.strip_prefix(root).unwrap().to_path_buf(), bytes));
            }
        }
    }
    out.sort();
    out
}

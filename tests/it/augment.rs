//! `grifdata augment` at the process boundary: the offline default, a loopback server, and
//! the API key never leaking into output, logs, cache or dataset.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use crate::support;

use std::path::Path;
use std::process::Command;

use grifdata_augment::fake_server::{FakeReply, FakeServer};

const SECRET: &str = "sk-test-DO-NOT-LEAK-0123456789";

/// The binary with `args`, quiet, with no API key but those in `env`.
fn grifdata_command(args: &[&str], env: &[(&str, &str)]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_grifdata"));
    command
        .args(args)
        .env("GRIFDATA_QUIET", "1")
        .env_remove("OPENAI_API_KEY")
        .env_remove("GRIFDATA_LLM_API_KEY");
    for (k, v) in env {
        command.env(k, v);
    }
    command
}

fn grifdata_env(args: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    grifdata_command(args, env).output().unwrap()
}

fn files_containing(dir: &Path, needle: &[u8]) -> Vec<String> {
    let mut hits = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            hits.extend(files_containing(&path, needle));
        } else if std::fs::read(&path)
            .unwrap()
            .windows(needle.len())
            .any(|w| w == needle)
        {
            hits.push(path.display().to_string());
        }
    }
    hits
}

#[test]
fn the_offline_default_needs_no_flags() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    support::write_sample_dataset(&ds, 6, 3);
    let ds_arg = ds.to_str().unwrap();
    let output = grifdata_env(&["augment", ds_arg], &[]);
    let (stdout, stderr) = support::texts(&output);
    assert!(output.status.success(), "{stdout}{stderr}");
    assert!(
        stdout.contains("2 unique instructions, 0 from cache, 2 fetched")
            && stdout.contains("instructions  done 2 (2 with all 5, 0 short), failed 0"),
        "{stdout}"
    );
    assert!(stdout.contains("wrote 10 paraphrases"), "{stdout}");
    let info = support::texts(&support::grifdata(&["info", ds_arg])).0;
    assert!(
        info.contains("paraphrases   10 for 2 of 2 instructions (offline/lexicon-v1)")
            && info.contains("  coverage    2 with 5"),
        "{info}"
    );
    assert!(support::grifdata(&["validate", ds_arg]).status.success());
    let dry = support::texts(&grifdata_env(&["augment", ds_arg, "--dry-run"], &[])).0;
    assert!(dry.contains("2 unique instructions"), "{dry}");
}

#[test]
fn the_api_key_is_sent_but_never_written_or_printed() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    support::write_sample_dataset(&ds, 6, 3);
    let server = FakeServer::start(std::time::Duration::ZERO);
    server.script(
        "drawer",
        vec![
            FakeReply::Status(500, None),
            FakeReply::Items(vec!["x".into(), format!("echo {SECRET}")]),
        ],
    );
    let base_url = server.base_url();
    let args = [
        "augment",
        ds.to_str().unwrap(),
        "--provider",
        "openai",
        "--base-url",
        &base_url,
        "--model",
        "fake",
        "--verbose",
    ];
    let output = grifdata_env(&args, &[("OPENAI_API_KEY", SECRET)]);
    let (stdout, stderr) = support::texts(&output);
    assert!(
        server
            .authorization_headers()
            .iter()
            .all(|h| h == &format!("Bearer {SECRET}"))
    );
    assert!(server.requests() >= 3);
    assert!(stderr.contains("API key set"), "{stderr}");
    assert!(
        stderr.contains("try 1 failed (HTTP 500)"),
        "--verbose logs retries: {stderr}"
    );
    assert!(
        !stdout.contains(SECRET) && !stderr.contains(SECRET),
        "{stdout}{stderr}"
    );
    assert_eq!(
        files_containing(&ds, SECRET.as_bytes()),
        Vec::<String>::new()
    );
    assert!(output.status.success(), "{stdout}{stderr}");

    // A refused key: exit 1, a clear message, still no key.
    let dir2 = tempfile::tempdir().unwrap();
    let ds2 = dir2.path().join("ds");
    support::write_sample_dataset(&ds2, 3, 2);
    server.script("block", vec![FakeReply::Status(401, None)]);
    let args = [
        "augment",
        ds2.to_str().unwrap(),
        "--provider",
        "openai",
        "--base-url",
        &base_url,
        "--concurrency",
        "1",
    ];
    let output = grifdata_env(&args, &[("GRIFDATA_LLM_API_KEY", SECRET)]);
    let (stdout, stderr) = support::texts(&output);
    assert_eq!(output.status.code(), Some(1), "{stdout}{stderr}");
    assert!(
        stderr.contains("refused the credentials (HTTP 401)"),
        "{stderr}"
    );
    assert!(!stdout.contains(SECRET) && !stderr.contains(SECRET));
}

#[test]
fn a_capped_run_exits_3_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    support::write_sample_dataset(&ds, 6, 3);
    let server = FakeServer::start(std::time::Duration::ZERO);
    let base_url = server.base_url();
    let ds_arg = ds.to_str().unwrap();
    let base = [
        "augment",
        ds_arg,
        "--provider",
        "openai",
        "--base-url",
        base_url.as_str(),
        "--concurrency",
        "1",
    ];
    let capped: Vec<&str> = base
        .iter()
        .copied()
        .chain(["--max-requests", "1"])
        .collect();
    let output = grifdata_env(&capped, &[]);
    let (stdout, stderr) = support::texts(&output);
    assert_eq!(output.status.code(), Some(3), "{stdout}{stderr}");
    assert!(
        stderr.contains("stopped early: --max-requests 1 reached"),
        "{stderr}"
    );
    assert!(stdout.contains("not done: "), "{stdout}");
    let output = grifdata_env(&base, &[]);
    assert!(output.status.success());
    assert_eq!(server.requests(), 2);
    let (stdout, _) = support::texts(&output);
    assert!(stdout.contains("1 from cache, 1 fetched"), "{stdout}");
}

#[test]
fn a_killed_run_resumes_without_repeating_finished_work() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    support::write_sample_dataset(&ds, 6, 3);
    // Two unique instructions; 400 ms per reply, one at a time: kill while the second runs.
    let server = FakeServer::start(std::time::Duration::from_millis(400));
    let base_url = server.base_url();
    let args = [
        "augment",
        ds.to_str().unwrap(),
        "--provider",
        "openai",
        "--base-url",
        base_url.as_str(),
        "--concurrency",
        "1",
    ];
    let mut child = grifdata_command(&args, &[])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while server.requests() < 2 && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    assert_eq!(
        server.requests(),
        2,
        "the first instruction finished, the second is in flight"
    );
    // Well inside the second reply's 400 ms: the first result has been cached by now.
    std::thread::sleep(std::time::Duration::from_millis(150));
    child.kill().unwrap();
    child.wait().unwrap();
    let output = grifdata_env(&args, &[]);
    let (stdout, stderr) = support::texts(&output);
    assert!(output.status.success(), "{stdout}{stderr}");
    assert!(stdout.contains("1 from cache, 1 fetched"), "{stdout}");
    assert_eq!(
        server.requests(),
        3,
        "only the interrupted instruction is asked again"
    );
    assert!(stdout.contains("wrote 10 paraphrases"), "{stdout}");
}

#[test]
fn the_offline_provider_keeps_the_synthetic_worlds_nouns_apart() {
    // The world has a cup and a mug, a towel and a cloth, as different object kinds: no
    // paraphrase may turn one into the other. Checked on the content of every row.
    let dir = tempfile::tempdir().unwrap();
    let (src, ds) = (dir.path().join("src"), dir.path().join("ds"));
    let (src_arg, ds_arg) = (src.to_str().unwrap(), ds.to_str().unwrap());
    let synth = support::grifdata(&[
        "synth",
        "--out",
        src_arg,
        "--episodes",
        "160",
        "--image-size",
        "48x36",
        "--labeled-fraction",
        "1",
    ]);
    assert!(synth.status.success(), "{:?}", support::texts(&synth));
    let ingest = support::grifdata(&["ingest", src_arg, "--out", ds_arg, "--image-size", "16"]);
    assert!(ingest.status.success(), "{:?}", support::texts(&ingest));
    let output = grifdata_env(&["augment", ds_arg], &[]);
    let (stdout, stderr) = support::texts(&output);
    assert!(
        matches!(output.status.code(), Some(0 | 3)),
        "{stdout}{stderr}"
    );
    let rows = grifdata_format::paraphrases::read_paraphrases(&ds)
        .unwrap()
        .unwrap();
    assert!(rows.len() > 300, "{} rows", rows.len());
    let nouns = |text: &str| -> Vec<&'static str> {
        let words: Vec<String> = text
            .split(|c: char| !c.is_alphanumeric())
            .map(str::to_lowercase)
            .collect();
        // The world's kinds (a pot may be called a saucepan; a pan is another thing).
        [
            ("cup", &["cup"][..]),
            ("mug", &["mug"]),
            ("towel", &["towel"]),
            ("cloth", &["cloth"]),
            ("pot", &["pot", "saucepan"]),
            ("pan", &["pan", "skillet"]),
        ]
        .into_iter()
        .filter(|(_, forms)| words.iter().any(|w| forms.contains(&w.as_str())))
        .map(|(kind, _)| kind)
        .collect()
    };
    let mut checked = 0;
    for row in &rows {
        let before = nouns(&row.instruction);
        if !before.is_empty() {
            assert_eq!(
                nouns(&row.text),
                before,
                "{:?} -> {:?}",
                row.instruction,
                row.text
            );
            checked += 1;
        }
    }
    assert!(
        checked > 20,
        "only {checked} rows name a cup, mug, towel, cloth or pot"
    );
    // The report names what was refused: the lexicon's pot -> pan swap among it.
    assert!(
        stdout.contains("rejected by reason:") && stdout.contains("object lost"),
        "{stdout}"
    );
    // An audit with the same rules finds nothing to remove.
    let audit = grifdata_env(&["augment", ds_arg, "--audit"], &[]);
    let (stdout, stderr) = support::texts(&audit);
    assert_eq!(audit.status.code(), Some(0), "{stdout}{stderr}");
    assert!(
        stdout.contains(&format!("audit: 0 of {} paraphrases", rows.len())),
        "{stdout}"
    );
}

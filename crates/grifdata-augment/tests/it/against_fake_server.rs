//! augment against a real HTTP server on 127.0.0.1 with scripted faults.
#![allow(
    clippy::unwrap_used,
    clippy::too_many_lines,
    reason = "tests fail loudly on unexpected errors and read best as one scenario"
)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use grifdata_augment::fake_server::{FakeReply, FakeServer};
use grifdata_augment::{
    AugmentOptions, OpenAiSettings, Provider, augment, dry_run, unique_instructions,
};
use grifdata_format::paraphrases::read_paraphrases;
use grifdata_format::{Dataset, ImageCodec, Silent, sample};

fn dataset(dir: &Path, instructions: &[&str]) -> PathBuf {
    let path = dir.join("ds");
    // Each instruction twice (requests are per unique instruction), plus an unlabeled episode.
    let episodes: Vec<(u64, Option<&str>)> = instructions
        .iter()
        .chain(instructions)
        .map(|s| (2, Some(*s)))
        .chain([(2, None)])
        .collect();
    sample::write_dataset(&path, (8, 8), &episodes, ImageCodec::Png).unwrap();
    path
}

fn options(server: &FakeServer, dataset: &Path) -> AugmentOptions {
    let mut settings = OpenAiSettings::new(&server.base_url(), "fake-model", None);
    settings.backoff_base = Duration::from_millis(10);
    settings.timeout = Duration::from_millis(400);
    let mut options = AugmentOptions::new(Provider::OpenAi(settings), dataset);
    options.concurrency = 4;
    options
}

#[test]
fn one_request_per_unique_instruction_and_none_on_rerun() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(
        dir.path(),
        &["open the drawer", "close the drawer", "fold the towel"],
    );
    let server = FakeServer::start(Duration::ZERO);
    let options = options(&server, &ds);
    let report = augment(&ds, &options, &Silent).unwrap();
    assert_eq!(server.requests(), 3);
    assert_eq!(report.requests, 3);
    assert!(report.usage.total() > 0);
    assert!(report.short().is_empty() && report.not_done.is_empty());
    let rows = read_paraphrases(&ds).unwrap().unwrap();
    assert_eq!(rows.len(), 15);
    let drawer: Vec<&str> = rows
        .iter()
        .filter(|r| r.instruction == "open the drawer")
        .map(|r| r.text.as_str())
        .collect();
    assert_eq!(
        drawer,
        [
            "please open the drawer",
            "open the drawer now",
            "go and open the drawer",
            "open the drawer carefully",
            "quickly open the drawer"
        ]
    );
    assert!(rows.iter().all(|r| r.provider == "openai"
        && r.model == "fake-model"
        && r.prompt_hash.starts_with("sha256:")));
    let instructions = unique_instructions(&Dataset::open(&ds).unwrap());
    assert_eq!(dry_run(&instructions, &options).cached, 3);

    let rerun = augment(&ds, &options, &Silent).unwrap();
    assert_eq!(server.requests(), 3, "a rerun sends nothing");
    assert_eq!(rerun.from_cache(), 3);
    assert_eq!(read_paraphrases(&ds).unwrap().unwrap(), rows);
}

#[test]
fn faults_are_retried_and_lists_repaired() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(
        dir.path(),
        &[
            "put the cup in the sink",
            "open the drawer",
            "stack the blocks",
            "sweep the table",
            "flip the pan",
            "turn the knob",
            "wipe the plate",
        ],
    );
    let server = FakeServer::start(Duration::ZERO);
    server.script(
        "cup",
        vec![FakeReply::Status(429, Some(1)), FakeReply::Good],
    );
    server.script(
        "drawer",
        vec![
            FakeReply::Status(500, None),
            FakeReply::Status(503, None),
            FakeReply::Good,
        ],
    );
    server.script(
        "blocks",
        vec![FakeReply::Slow(Duration::from_millis(900)), FakeReply::Good],
    );
    server.script("sweep", vec![FakeReply::Malformed, FakeReply::Good]);
    // Three valid items, then the second round asks for the missing two.
    server.script(
        "flip",
        vec![
            FakeReply::Items(vec![
                "turn over the pan".into(),
                "overturn the pan".into(),
                "flip the skillet".into(),
            ]),
            FakeReply::Good,
        ],
    );
    // Duplicates and the original itself are dropped, then topped up.
    server.script(
        "knob",
        vec![
            FakeReply::Items(vec![
                "rotate the knob".into(),
                "Rotate the knob!".into(),
                "turn the knob".into(),
                "twist the dial".into(),
            ]),
            FakeReply::Good,
        ],
    );
    server.script("plate", vec![FakeReply::Content("Sure thing! Here you go:\n\n* Clean the plate\n* \"Wipe the dish\"\n* Wipe off the plate.\n* Rub the plate clean\n* Polish the plate\n\nAnything else?".into())]);
    let started = Instant::now();
    let report = augment(&ds, &options(&server, &ds), &Silent).unwrap();
    assert!(
        started.elapsed() >= Duration::from_secs(1),
        "Retry-After: 1 is honoured"
    );
    assert!(report.not_done.is_empty(), "{:?}", report.not_done);
    assert!(report.short().is_empty(), "{:?}", report.short());
    let by = |needle: &str| {
        report
            .results
            .iter()
            .find(|r| r.instruction.text.contains(needle))
            .unwrap()
    };
    assert_eq!(by("cup").attempts, 2);
    assert_eq!(by("drawer").attempts, 3);
    assert_eq!(
        by("blocks").attempts,
        2,
        "a reply slower than the timeout is retried"
    );
    assert_eq!(by("sweep").attempts, 2);
    assert_eq!(
        by("flip").paraphrases[..3],
        ["turn over the pan", "overturn the pan", "flip the skillet"]
    );
    assert_eq!(by("flip").paraphrases.len(), 5);
    let prompts = server.prompts_by_instruction();
    assert!(
        prompts["flip the pan"][1].starts_with("Generate 2 variations"),
        "{:?}",
        prompts["flip the pan"]
    );
    assert_eq!(
        by("knob").paraphrases[..2],
        ["rotate the knob", "twist the dial"]
    );
    assert!(prompts["turn the knob"][1].starts_with("Generate 3 variations"));
    assert_eq!(
        by("plate").paraphrases,
        [
            "Clean the plate",
            "Wipe the dish",
            "Wipe off the plate",
            "Rub the plate clean",
            "Polish the plate"
        ]
    );
    assert_eq!(server.requests(), 2 + 3 + 2 + 2 + 2 + 2 + 1);
}

#[test]
fn short_results_are_kept_reported_and_cached() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), &["open the drawer", "fold the towel"]);
    let server = FakeServer::start(Duration::ZERO);
    let echo = FakeReply::Items(vec![
        "Open the drawer.".into(),
        "pull the drawer open".into(),
    ]);
    server.script("drawer", vec![echo.clone(), echo.clone(), echo]);
    let options = options(&server, &ds);
    let report = augment(&ds, &options, &Silent).unwrap();
    let short = report.short();
    assert_eq!(short.len(), 1);
    assert_eq!(short[0].paraphrases, ["pull the drawer open"]);
    assert_eq!(short[0].attempts, 3, "bounded rounds");
    assert_eq!(server.requests(), 4);
    // Rerun: nothing sent; with --retry-incomplete the short one is asked again.
    let rerun = augment(&ds, &options, &Silent).unwrap();
    assert_eq!(server.requests(), 4);
    assert_eq!(rerun.short().len(), 1);
    let mut retry = options.clone();
    retry.retry_incomplete = true;
    let retried = augment(&ds, &retry, &Silent).unwrap();
    assert_eq!(server.requests(), 5);
    assert!(retried.short().is_empty());
}

#[test]
fn an_interrupted_run_resumes_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let names = [
        "open the drawer",
        "close the drawer",
        "fold the towel",
        "flip the pan",
        "turn the knob",
    ];
    let ds = dataset(dir.path(), &names);
    let server = FakeServer::start(Duration::ZERO);
    let mut capped = options(&server, &ds);
    capped.concurrency = 1;
    capped.max_requests = Some(2);
    let first = augment(&ds, &capped, &Silent).unwrap();
    assert_eq!(server.requests(), 2);
    assert_eq!(first.results.len(), 2);
    assert_eq!(first.not_done.len(), 3);
    assert_eq!(
        first.stopped,
        Some(grifdata_augment::Stop::Cap {
            option: "max_requests",
            limit: 2
        })
    );
    assert_eq!(
        read_paraphrases(&ds).unwrap().unwrap().len(),
        10,
        "what was done is saved"
    );
    let resumed = augment(&ds, &options(&server, &ds), &Silent).unwrap();
    assert_eq!(
        server.requests(),
        5,
        "only the three missing instructions are requested"
    );
    assert_eq!(resumed.from_cache(), 2);
    assert_eq!(read_paraphrases(&ds).unwrap().unwrap().len(), 25);
}

#[test]
fn a_refused_key_stops_the_run_and_keeps_what_was_done() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), &["open the drawer", "fold the towel"]);
    let server = FakeServer::start(Duration::ZERO);
    server.script("towel", vec![FakeReply::Status(401, None)]);
    let mut options = options(&server, &ds);
    options.concurrency = 1;
    let report = augment(&ds, &options, &Silent).unwrap();
    assert!(
        matches!(report.stopped, Some(grifdata_augment::Stop::Fatal(_))),
        "{:?}",
        report.stopped
    );
    assert!(
        report
            .stopped
            .as_ref()
            .unwrap()
            .to_string()
            .contains("refused the credentials")
    );
    assert_eq!(report.results.len(), 1);
    assert_eq!(report.not_done.len(), 1);
}

#[test]
fn a_server_that_keeps_failing_is_given_up_on() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), &["open the drawer"]);
    let server = FakeServer::start(Duration::ZERO);
    server.script("drawer", vec![FakeReply::Status(500, None); 10]);
    let report = augment(&ds, &options(&server, &ds), &Silent).unwrap();
    assert_eq!(server.requests(), 5, "max_attempts tries");
    assert_eq!(
        report.not_done,
        vec![(
            "open the drawer".to_owned(),
            "gave up after 5 failed tries".to_owned()
        )]
    );
    // Not cached: a rerun tries again.
    let _ = augment(&ds, &options(&server, &ds), &Silent).unwrap();
    assert_eq!(server.requests(), 10);
}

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

#[test]
fn a_weak_models_wrong_paraphrases_are_all_rejected_with_their_reasons() {
    let dir = tempfile::tempdir().unwrap();
    let instructions = [
        "push the green apple to the right",
        "move the ladle next to the white bowl",
    ];
    let ds = dataset(dir.path(), &instructions);
    let server = FakeServer::start(Duration::ZERO);
    for instruction in instructions {
        server.script(instruction, vec![FakeReply::Weak; 3]);
    }
    let mut options = options(&server, &ds);
    options.structured = grifdata_augment::Structured::Off;
    let report = augment(&ds, &options, &Silent).unwrap();
    // Nothing the weak model wrote is kept: both instructions end short, with nothing.
    assert_eq!(report.short().len(), 2);
    assert!(report.results.iter().all(|r| r.paraphrases.is_empty()));
    assert!(
        read_paraphrases(&ds)
            .unwrap()
            .unwrap_or_default()
            .is_empty()
    );
    let c = &report.candidates;
    assert_eq!(c.kept, 0);
    assert_eq!(c.seen, c.rejected_total());
    for reason in [
        "antonym",
        "colour lost",
        "object lost",
        "markup",
        "quotes the original",
        "not language",
        "identifier",
        "same as the original",
        "commentary",
        "action changed",
    ] {
        assert!(
            c.rejected.contains_key(reason),
            "no {reason:?} among {:?}",
            c.rejected.keys()
        );
    }
    // The flip itself, verbatim, is among the examples of its reason.
    assert!(
        c.rejected["antonym"]
            .examples
            .iter()
            .any(|(_, candidate, _)| { candidate == "push the green apple to the left" }),
        "{:?}",
        c.rejected["antonym"]
    );
    // Bounded: three requests each, then reported short.
    assert_eq!(server.requests(), 6);
}

#[test]
fn asking_again_with_the_reasons_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), &["push the green apple to the right"]);
    let server = FakeServer::start(Duration::ZERO);
    server.script("green apple", vec![FakeReply::Weak]);
    let options = options(&server, &ds);
    let report = augment(&ds, &options, &Silent).unwrap();
    assert!(report.short().is_empty(), "{:?}", report.short());
    assert_eq!(report.results[0].paraphrases.len(), 5);
    assert_eq!(server.requests(), 2);
    let prompts = &server.prompts_by_instruction()["push the green apple to the right"];
    assert!(!prompts[0].contains("previous answer"), "{}", prompts[0]);
    for hint in [
        "keep 'right'; never say 'left'",
        "no markup",
        "do not number the items",
    ] {
        assert!(prompts[1].contains(hint), "{hint:?} not in {}", prompts[1]);
    }
    // Every kept paraphrase keeps the task.
    for p in &report.results[0].paraphrases {
        assert!(p.contains("green apple") && p.contains("right"), "{p}");
    }
}

#[test]
fn structured_output_is_used_where_the_server_has_it_and_falls_back_where_not() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), &["open the drawer", "fold the towel"]);
    let server = FakeServer::start(Duration::ZERO);
    let mut opts = options(&server, &ds);
    opts.concurrency = 1;
    let report = augment(&ds, &opts, &Silent).unwrap();
    assert_eq!(server.structured_requests(), 2, "auto asks for the schema");
    assert_eq!(report.requests, 2);
    assert!(report.short().is_empty());

    // A server without constrained decoding: auto falls back once and finishes.
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), &["open the drawer", "fold the towel"]);
    let plain = FakeServer::start(Duration::ZERO);
    plain.support_structured_output(false);
    let mut opts = options(&plain, &ds);
    opts.concurrency = 1;
    let report = augment(&ds, &opts, &Silent).unwrap();
    assert!(report.short().is_empty() && report.not_done.is_empty());
    assert_eq!(
        plain.structured_requests(),
        1,
        "one refusal, then the prompt alone"
    );
    assert_eq!(
        report.requests, 2,
        "the refused request is not counted as spent"
    );
    // `on` fails the run on such a server; `off` never sends a schema.
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), &["open the drawer"]);
    let mut on = options(&plain, &ds);
    on.structured = grifdata_augment::Structured::On;
    let report = augment(&ds, &on, &Silent).unwrap();
    assert!(
        matches!(report.stopped, Some(grifdata_augment::Stop::Fatal(_))),
        "{:?}",
        report.stopped
    );
    let before = plain.structured_requests();
    let mut off = options(&plain, &ds);
    off.structured = grifdata_augment::Structured::Off;
    off.cache_dir = dir.path().join("other-cache");
    augment(&ds, &off, &Silent).unwrap();
    assert_eq!(plain.structured_requests(), before);
}

#[test]
fn audit_lists_the_rows_the_rules_now_reject_and_prune_removes_them() {
    use grifdata_format::paraphrases::{ParaphraseRow, write_paraphrases};
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), &["push the green apple to the right"]);
    let row = |i: u64, text: &str| ParaphraseRow {
        instruction: "push the green apple to the right".into(),
        task_index: 0,
        paraphrase_index: i,
        text: text.into(),
        provider: "openai".into(),
        model: "m".into(),
        prompt_hash: "sha256:00".into(),
        attempts: 1,
    };
    write_paraphrases(
        &ds,
        &[
            row(0, "shove the green apple to the right"),
            row(1, "push the green apple to the left"),
            row(2, "push_green_apple_right"),
            row(3, "nudge the green apple to the right"),
        ],
    )
    .unwrap();
    let server = FakeServer::start(Duration::ZERO);
    let options = options(&server, &ds);
    let found = grifdata_augment::audit(&ds, &options, false).unwrap();
    assert_eq!(found.rows, 4);
    let bad: Vec<(&str, String)> = found
        .rejected
        .iter()
        .map(|(_, p, why)| (p.as_str(), why.name()))
        .collect();
    assert_eq!(
        bad,
        [
            ("push the green apple to the left", "antonym".to_owned()),
            ("push_green_apple_right", "identifier".to_owned())
        ]
    );
    assert_eq!(
        read_paraphrases(&ds).unwrap().unwrap().len(),
        4,
        "audit alone changes nothing"
    );
    let pruned = grifdata_augment::audit(&ds, &options, true).unwrap();
    assert!(pruned.pruned.is_some());
    let rows = read_paraphrases(&ds).unwrap().unwrap();
    let texts: Vec<(&str, u64)> = rows
        .iter()
        .map(|r| (r.text.as_str(), r.paraphrase_index))
        .collect();
    assert_eq!(
        texts,
        [
            ("shove the green apple to the right", 0),
            ("nudge the green apple to the right", 1)
        ]
    );
    assert!(
        grifdata_augment::audit(&ds, &options, false)
            .unwrap()
            .rejected
            .is_empty()
    );
    assert_eq!(server.requests(), 0, "audit sends nothing");
}

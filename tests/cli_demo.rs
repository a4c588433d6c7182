//! `grifdata demo --quick`: the README's first command, end to end.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

mod support;

#[test]
fn the_quick_demo_runs_every_landed_stage() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let output = support::grifdata(&["demo", "--quick", "--out", out.to_str().unwrap()]);
    let (stdout, stderr) = support::texts(&output);
    assert!(output.status.success(), "{stdout}{stderr}");
    assert!(
        stderr.contains("validate: valid (812 frames, 812 images decoded)"),
        "{stderr}"
    );
    assert!(
        stdout.contains("episodes      24 (3 labeled, 21 unlabeled)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("paraphrases   15 for 3 of 3 instructions (offline/lexicon-v1)")
            && stdout.contains("scripted (12), teleop (12)"),
        "{stdout}"
    );
    // A second run refuses to overwrite without --force.
    let again = support::grifdata(&["demo", "--quick", "--out", out.to_str().unwrap()]);
    assert_eq!(again.status.code(), Some(1));
    assert!(support::texts(&again).1.contains("pass --force"));
}

//! Writing a source set: what `synth` reports when a file cannot be written.

use grifdata_sim::{SynthError, SynthOptions, WriteError, synth};

#[test]
fn a_folder_that_cannot_be_created_is_named_in_a_typed_error() {
    let dir = tempfile::tempdir().unwrap();
    // Episode 0 is an MCAP log under mcap/{scene}/: a file named mcap blocks its folder.
    std::fs::write(dir.path().join("mcap"), b"").unwrap();
    let mut options = SynthOptions::new(dir.path(), 1);
    (options.width, options.height) = (64, 48);
    let error = synth(&options, &()).unwrap_err();
    let SynthError::Write(WriteError::Io { action, path, .. }) = &error else {
        panic!("{error:?}");
    };
    assert_eq!(*action, "create");
    assert!(path.starts_with(dir.path().join("mcap")), "{error}");
    assert!(
        error
            .to_string()
            .starts_with(&format!("cannot create {}: ", path.display())),
        "{error}"
    );
}

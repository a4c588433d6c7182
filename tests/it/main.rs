//! Integration tests of `grifdata`, one binary (a module per area).
#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

mod augment;
mod demo;
mod info_validate;
mod ingest;
mod interop_python;
mod layering;
mod library_messages;
mod merge;
mod plan;
mod schemas_drift;
mod split;
mod support;
mod synth;

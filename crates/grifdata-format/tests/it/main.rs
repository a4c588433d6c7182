//! Integration tests of `grifdata-format`, one binary (a module per area).
#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

mod writer;

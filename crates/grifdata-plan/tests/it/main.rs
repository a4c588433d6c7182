//! Integration tests of `grifdata-plan`, one binary (a module per area).
#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

mod plan;

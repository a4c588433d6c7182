//! Integration tests of `grifdata-augment`, one binary (a module per area).
#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

mod against_fake_server;

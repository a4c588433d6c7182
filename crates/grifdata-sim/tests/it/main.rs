//! Integration tests of `grifdata-sim`, one binary (a module per area).
#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

mod skills;
mod suite;
mod write;

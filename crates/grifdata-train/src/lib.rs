//! `grifdata train` and `grifdata eval`: GRIF's contrastive task alignment on CPU.
//!
//! The model (grif-small, [`model`]) is written out layer by layer with explicit backward
//! passes ([`nn`]) around a packed SIMD matrix product ([`gemm`]): convolutions are im2col +
//! GEMM over groups of samples, parallel over fixed chunks of the batch; the transformer's
//! linears are row-parallel GEMMs. ARCHITECTURE.md records why (off-the-shelf Rust frameworks measured 3-14x slower
//! than PyTorch on this CPU) and what it costs.

#![allow(
    clippy::many_single_char_names,
    clippy::similar_names,
    clippy::too_many_arguments,
    clippy::needless_range_loop,
    clippy::type_complexity,
    clippy::too_many_lines,
    clippy::must_use_candidate,
    clippy::implicit_hasher,
    clippy::doc_markdown,
    reason = "numeric kernels: the names (n, d, l, w, x, dx, dw) and index loops follow the math; layer and method names (AdamW, InfoNCE, ReLU) are prose; forward passes read best in one piece"
)]

pub mod bc;
mod checkpoint;
mod clip;
mod data;
mod error;
pub mod eval;

mod gemm;
pub mod loss;
pub mod model;
pub mod nn;
pub mod optim;
pub mod policy;
pub mod pretrain;
pub mod run;
pub mod step;
pub mod tokenize;

pub use error::{Result, TrainError};

pub use pretrain::{PretrainMetrics, PretrainOptions, pretrain};
pub use run::{Metrics, TaskInput, TrainOptions, evaluate_run, train};

//! `grifdata train` and `grifdata eval`: GRIF's contrastive task alignment on CPU.
//!
//! The model (grif-small, [`model`]) is written out layer by layer with explicit backward
//! passes ([`nn`]) around a packed SIMD matrix product ([`gemm`]): convolutions are im2col +
//! GEMM per sample, parallel over the batch; the transformer's linears are row-parallel
//! GEMMs. ARCHITECTURE.md records why (off-the-shelf Rust frameworks measured 3-14x slower
//! than PyTorch on this CPU) and what it costs.

pub mod gemm;
pub mod loss;
pub mod model;
pub mod nn;
pub mod optim;

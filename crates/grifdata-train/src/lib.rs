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

pub mod checkpoint;
pub mod clip;
pub mod data;
pub mod error;
pub mod eval;

pub mod gemm;
pub mod loss;
pub mod model;
pub mod nn;
pub mod optim;
pub mod run;
pub mod step;
pub mod tokenize;

pub use error::{Result, TrainError};

/// `mi_option_purge_delay` in mimalloc v3's `mi_option_t`.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Tells mimalloc (the allocator of the grifdata binary and of the benchmarks) never to hand
/// freed memory back to the OS: a training step frees and reallocates the same ~100 MB, and
/// each purge made those pages fault and be zeroed again (a quarter of a step in the
/// profile). Call it first thing in `main`; without mimalloc as the global allocator it only
/// sets an unused option.
pub fn keep_freed_memory() {
    // SAFETY: sets one integer option of mimalloc's; no memory is touched.
    #[allow(unsafe_code, reason = "mimalloc's option setter is a C function")]
    unsafe {
        libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1);
    }
}
pub use run::{Metrics, TaskInput, TrainOptions, TrainProgress, evaluate_run, train};

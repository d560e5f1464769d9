//! `nn/src/threads.rs` under loom: its `model` tests (scripts/loom.sh).

#[path = "../src/threads.rs"]
pub mod threads;

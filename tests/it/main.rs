//! The integration tests: each file a module, compiled into the library's unit-test
//! harness (src/lib.rs includes this file under `cfg(test)`), not into a test binary of
//! their own. They reach the engine by its public paths (`ria::…`, which `extern crate
//! self as ria` gives them) as a user's crate would. In a binary of their own they ran
//! after the unit tests, and each harness ended with its longest tests alone on the
//! cores; in one harness the 333 tests share both cores to the end (measured on the
//! 2-core AVX2 EPYC: 211 and 244 s, and 338 s on a busy run, against 306–335 s for the
//! two in earlier CI runs). The compile is the same either way (505 against 508 s of CPU
//! for ria's crates). The tests that run the `ria`
//! binary find it beside their own (common.rs, `binary`).

mod attribution;
mod bad_input;
mod camera;
mod cli;
mod common;
mod data;
mod dataset_checks;
mod decode;
mod distributed;
mod docs;
mod evidence;
mod familiarity;
mod faults;
mod fidelity;
mod golden;
mod gradcheck_blocks;
mod gradcheck_model;
mod gradcheck_ops;
mod mistakes;
mod models;
mod optim;
mod pipeline;
mod pool;
mod precision;
mod refused_first;
mod reliability;
mod report_links;
mod resume_data;
mod shipped;
mod structure;
mod sweep;
mod tape;
mod validity;
mod weights;

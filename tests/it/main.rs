//! The integration tests: each file a module, compiled into the library's unit-test
//! harness (src/lib.rs includes this file under `cfg(test)`), not into a test binary of
//! their own. They reach the engine by its public paths (`ria::…`, which `extern crate
//! self as ria` gives them) as a user's crate would; a binary of their own would compile
//! every generic function they instantiate a second time and link and optimize a second
//! copy of the engine (measured on the 2-core AVX2 EPYC: 148 s of CI's compile), and would
//! run after the unit tests, its long tests alone on the cores at the end. The tests that
//! run the `ria` binary find it beside their own (common.rs, `binary`).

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

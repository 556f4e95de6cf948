//! The integration tests, one binary: each file a module (one link and one copy of the
//! generic code they instantiate, instead of one per file).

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

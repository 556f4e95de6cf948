//! Evaluation: the paper's Table 2 metrics and attention grounding.

pub mod grounding;
pub mod metrics;
pub mod report;

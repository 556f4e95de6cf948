//! Evaluation: the paper's Table 2 metrics, attention grounding, and the statistics
//! (bootstrap intervals, rank correlation, SSIM) figures are read with.

pub mod baselines;
pub mod evidence;
pub mod grounding;
pub mod intervals;
pub mod metrics;
pub mod predictions;
pub mod report;
pub mod stats;

//! How far a long call has come, for a caller that shows it (the Python package draws
//! tqdm bars from it). The engine only reports; it draws nothing and keeps nothing.

/// Receives a long call's progress: `done` of `total` units of `stage` ("frames").
pub trait Progress: Sync {
    fn advance(&self, stage: &'static str, done: usize, total: usize);
}

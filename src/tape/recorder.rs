//! What a tape keeps for those who look inside it, none of it needed for autodiff:
//! named copies of values (`ria trace`, the precision check), module paths with the
//! values they output (`ria summary`), and how often each op ran (the golden op lists of
//! tests/it/models.rs). Off by default, and then free.

use super::op::Var;
use crate::tensor::Tensor;
use std::collections::{BTreeMap, HashMap};

pub(super) struct Recorder<T> {
    /// Named copies of intermediate values, kept when tracing is on.
    trace: Option<Vec<(String, Tensor<T>)>>,
    /// Module paths and the values they output, kept when tagging is on.
    tags: Option<Vec<(String, Var)>>,
    /// How often each name was tagged, so repeats get distinct names.
    tag_counts: HashMap<String, usize>,
    /// How often each op ran, when counting is on.
    ops_run: Option<BTreeMap<&'static str, usize>>,
}

impl<T> Default for Recorder<T> {
    fn default() -> Self {
        Recorder { trace: None, tags: None, tag_counts: HashMap::new(), ops_run: None }
    }
}

impl<T> Recorder<T> {
    pub fn start_trace(&mut self) {
        self.trace.get_or_insert_with(Vec::new);
    }
    pub fn start_tagging(&mut self) {
        self.tags.get_or_insert_with(Vec::new);
    }
    pub fn count_ops(&mut self) {
        self.ops_run.get_or_insert_with(Default::default);
    }
    /// Whether names are kept (a trace or tags).
    pub fn names_values(&self) -> bool {
        self.trace.is_some() || self.tags.is_some()
    }
    /// Whether values are copied under their names.
    pub fn traces(&self) -> bool {
        self.trace.is_some()
    }
    /// Keeps `v` under `name` (`name#k` for its k-th repeat), and its copy when tracing.
    pub fn keep(&mut self, mut name: String, v: Var, copy: Option<Tensor<T>>) {
        let count = self.tag_counts.entry(name.clone()).or_insert(0);
        if *count > 0 {
            name = format!("{name}#{count}");
        }
        *count += 1;
        if let (Some(trace), Some(copy)) = (self.trace.as_mut(), copy) {
            trace.push((name.clone(), copy));
        }
        if let Some(tags) = self.tags.as_mut() {
            tags.push((name, v));
        }
    }
    pub fn tags(&self) -> &[(String, Var)] {
        self.tags.as_deref().unwrap_or_default()
    }
    pub fn take_trace(&mut self) -> Vec<(String, Tensor<T>)> {
        self.trace.take().unwrap_or_default()
    }
    pub fn count(&mut self, op: &'static str) {
        if let Some(c) = self.ops_run.as_mut() {
            *c.entry(op).or_default() += 1;
        }
    }
    pub fn ops_run(&self) -> Vec<(&'static str, usize)> {
        self.ops_run.iter().flatten().map(|(&k, &v)| (k, v)).collect()
    }
}

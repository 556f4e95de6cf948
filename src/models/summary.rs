//! A table of every module of an encoder, like torchinfo: torchvision path, output
//! shape, parameters and multiply-adds, computed by running the model once on a
//! recording tape that tags each module's output.

use super::encoder::{Encoder, EncoderConfig};
use crate::params::{EntryKind, ParamStore};
use crate::rng::Rng;
use crate::tape::Tape;
use crate::tensor::{Shape, Tensor};

#[derive(Clone, Debug, PartialEq)]
pub struct SummaryRow {
    /// torchvision's module path (`encoder.layer1.0.conv1`).
    pub path: String,
    /// Nesting depth below the encoder (0 for `encoder.conv1`).
    pub depth: usize,
    pub output: Shape,
    /// Learned numbers in this module and its children.
    pub parameters: usize,
    /// Multiply-adds of this module and its children (convolutions and products).
    pub macs: u64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    pub rows: Vec<SummaryRow>,
    pub parameters: usize,
    pub buffers: usize,
    pub macs: u64,
    pub input: Shape,
    /// The feature map the encoder outputs.
    pub output: Shape,
}

/// Builds the encoder and runs it once on a zero image of `h × w`.
pub fn summarize(cfg: EncoderConfig, h: usize, w: usize) -> Summary {
    let mut store = ParamStore::<f32>::new();
    let encoder = Encoder::new(&mut store, "encoder", cfg, &mut Rng::new(0));
    let input = Shape::new(&[1, 3, h, w]);
    let mut tape = Tape::new(&mut store);
    tape.start_tagging();
    let x = tape.input(Tensor::zeros(input.clone()));
    let map = encoder.feature_map(&mut tape, x, false);
    let output = tape.shape(map).clone();

    // The tags come children first (each module tags its output when it finishes).
    let tags: Vec<(String, crate::tape::Var)> = tape.tags().to_vec();
    let is_leaf = |name: &str| {
        !tags.iter().any(|(n, _)| n.len() > name.len() && n.starts_with(name) && n.as_bytes()[name.len()] == b'.')
    };
    let leaf_macs: Vec<(String, u64)> = tags
        .iter()
        .filter(|(n, _)| is_leaf(n))
        .map(|(n, v)| (n.clone(), tape.node_of(*v).map_or(0, |node| node.op.macs())))
        .collect();
    let under = |name: &str, other: &str| {
        other == name || (other.starts_with(name) && other.as_bytes().get(name.len()) == Some(&b'.'))
    };
    let mut rows: Vec<SummaryRow> = Vec::new();
    for (name, v) in &tags {
        let parameters = tape
            .store()
            .entries()
            .iter()
            .filter(|e| {
                e.kind == EntryKind::Parameter
                    && e.name.len() > name.len()
                    && under(name, e.name.rsplit_once('.').map_or("", |p| p.0))
            })
            .map(|e| e.value.numel())
            .sum();
        let macs = leaf_macs.iter().filter(|(n, _)| under(name, n)).map(|(_, m)| m).sum();
        // Depth: how many tagged modules contain this one.
        let depth = tags.iter().filter(|(n, _)| n.len() < name.len() && under(n, name)).count();
        let row = SummaryRow { path: name.clone(), depth, output: tape.shape(*v).clone(), parameters, macs };
        // Pre-order for reading: a module goes before its first child already listed.
        match rows.iter().position(|r| under(name, &r.path)) {
            Some(i) => rows.insert(i, row),
            None => rows.push(row),
        }
    }
    let store = tape.store();
    Summary {
        parameters: store.parameter_count(),
        buffers: store.entries().iter().filter(|e| e.kind == EntryKind::Buffer).map(|e| e.value.numel()).sum(),
        macs: leaf_macs.iter().map(|(_, m)| m).sum(),
        rows,
        input,
        output,
    }
}

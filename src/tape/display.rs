//! A tape printed: one line per leaf and per op with every shape, so an auditor can
//! read exactly what ran.

use super::{Origin, Tape, Var};
use ria_kernels::Float;
use std::collections::HashMap;
use std::fmt;

impl<T: Float> fmt::Display for Tape<'_, T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mode = if self.recording { "recording" } else { "inference" };
        writeln!(f, "tape ({mode}): {} values, {} ops", self.values.len(), self.nodes.len())?;
        // Leaves in slot order, each op where its first output appears.
        let mut node_at: HashMap<usize, usize> = HashMap::new();
        for (i, n) in self.nodes.iter().enumerate() {
            node_at.insert(n.outputs[0].0, i);
        }
        for slot in 0..self.values.len() {
            let v = Var(slot);
            match self.values[slot].origin {
                Origin::Op(i) => {
                    let Some(&first) = node_at.get(&slot).filter(|&&n| n == i) else {
                        continue;
                    };
                    let node = &self.nodes[first];
                    let outs: Vec<String> =
                        node.outputs.iter().map(|o| format!("{o} {}", self.values[o.0].shape)).collect();
                    let ins: Vec<String> =
                        node.inputs.iter().map(|i| format!("{i} {}", self.values[i.0].shape)).collect();
                    write!(f, "  {} = {}({})", outs.join(", "), node.op.name(), ins.join(", "))?;
                    let attrs = node.op.attributes();
                    if !attrs.is_empty() {
                        write!(f, "  {attrs}")?;
                    }
                    writeln!(f)?;
                }
                _ => writeln!(f, "  {v} {} = {}", self.values[slot].shape, self.leaf_label(v))?,
            }
        }
        Ok(())
    }
}

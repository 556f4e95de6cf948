//! `ria summary`: every layer of an encoder with its output shape, parameters and
//! multiply-adds, and the totals.

use crate::error::{Error, Result};
use crate::models::summary::summarize;
use crate::models::EncoderConfig;

/// "180x320" → (180, 320)
pub fn parse_size(text: &str) -> Result<(usize, usize)> {
    let bad = || Error::new(format!("--input {text:?}: expected HEIGHTxWIDTH, e.g. 180x320, each at least 32"));
    let (h, w) = text.split_once(['x', 'X', '×']).ok_or_else(bad)?;
    let (h, w): (usize, usize) = (h.trim().parse().map_err(|_| bad())?, w.trim().parse().map_err(|_| bad())?);
    if h < 32 || w < 32 || h > 8192 || w > 8192 {
        return Err(bad());
    }
    Ok((h, w))
}

fn thousands(n: u64) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

pub fn run(arch: &str, input: &str, width: Option<f64>, depth: Option<usize>) -> Result<()> {
    let (h, w) = parse_size(input)?;
    let cfg = EncoderConfig::from_arch(arch, width, depth)?;
    let s = summarize(cfg, h, w);
    println!("{arch} encoder, input {}", s.input);
    println!("{:<48} {:>20} {:>14} {:>18}", "layer (torchvision path)", "output shape", "parameters", "mult-adds");
    for r in &s.rows {
        let path = format!("{}{}", "  ".repeat(r.depth), r.path.strip_prefix("encoder.").unwrap_or(&r.path));
        println!(
            "{:<48} {:>20} {:>14} {:>18}",
            path,
            r.output.to_string(),
            thousands(r.parameters as u64),
            thousands(r.macs)
        );
    }
    println!("{}", "-".repeat(103));
    println!("total parameters: {}", thousands(s.parameters as u64));
    println!("buffers (batchnorm statistics and counters): {}", thousands(s.buffers as u64));
    println!("total mult-adds: {} ({:.2} G)", thousands(s.macs), s.macs as f64 / 1e9);
    let o = &s.output;
    println!("output: {o} → {} regions of {} features", o.dim(2) * o.dim(3), o.dim(1));
    Ok(())
}

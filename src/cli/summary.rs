//! `ria summary`: every layer of an encoder with its output shape, parameters and
//! multiply-adds, and the totals.

use crate::error::Result;
use crate::models::summary::summarize;
use crate::models::EncoderConfig;

/// Every layer of an encoder: torchvision path, output shape, parameters, mult-adds.
#[derive(clap::Args, Debug)]
pub struct SummaryArgs {
    /// resnet50 or mobilenet_v2
    #[arg(long, default_value = "resnet50")]
    pub arch: String,
    /// Input size HEIGHTxWIDTH.
    #[arg(long, default_value = "180x320", value_parser = super::parse_size)]
    pub input: (usize, usize),
    /// ResNet: the stem's channels (64); MobileNetV2: the width multiplier (1.0).
    #[arg(long, value_parser = crate::parse::finite)]
    pub width: Option<f64>,
    /// At most this many blocks per stage (a smaller model).
    #[arg(long)]
    pub depth: Option<usize>,
    /// The encoder's output stride: 32, or 16 (the last stage dilated).
    #[arg(long, default_value_t = 32)]
    pub feature_stride: usize,
}

pub fn run(args: &SummaryArgs) -> Result<()> {
    let ((h, w), arch) = (args.input, &args.arch);
    let cfg = EncoderConfig::from_arch_with_stride(arch, args.width, args.depth, args.feature_stride)?;
    let s = summarize(cfg, h, w);
    println!("{arch} encoder, input {}", s.input);
    println!("{:<48} {:>20} {:>14} {:>18}", "layer (torchvision path)", "output shape", "parameters", "mult-adds");
    for r in &s.rows {
        let path = format!("{}{}", "  ".repeat(r.depth), r.path.strip_prefix("encoder.").unwrap_or(&r.path));
        println!(
            "{:<48} {:>20} {:>14} {:>18}",
            path,
            r.output.to_string(),
            super::thousands(r.parameters as u64),
            super::thousands(r.macs)
        );
    }
    println!("{}", "-".repeat(103));
    println!("total parameters: {}", super::thousands(s.parameters as u64));
    println!("buffers (batchnorm statistics and counters): {}", super::thousands(s.buffers as u64));
    println!("total mult-adds: {} ({:.2} G)", super::thousands(s.macs), s.macs as f64 / 1e9);
    let o = &s.output;
    println!("output: {o} → {} regions of {} features", o.dim(2) * o.dim(3), o.dim(1));
    Ok(())
}

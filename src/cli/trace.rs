//! `ria trace`: runs the model on one image and keeps every named intermediate value,
//! to compare with PyTorch forward hooks.

use crate::data::image::load_tensor;
use crate::describe::DescribeOptions;
use crate::error::{Error, Result};
use crate::models::RiaModel;
use crate::tape::Tape;
use crate::weights::save_tensors;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Run a checkpoint on one image and keep every named intermediate value.
#[derive(clap::Args, Debug)]
pub struct TraceArgs {
    /// A ria checkpoint (.safetensors).
    #[arg(long)]
    pub weights: PathBuf,
    /// A JPEG or PNG image.
    #[arg(long)]
    pub image: PathBuf,
    /// Write the values to this safetensors file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Longest sentence, in words.
    #[arg(long, default_value_t = 40)]
    pub max_len: usize,
    /// Overwrite --out if it exists.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: &TraceArgs) -> Result<()> {
    let (weights, image, out, max_len) = (&args.weights, &args.image, args.out.as_deref(), args.max_len);
    if let Some(out) = out {
        if out.exists() && !args.force {
            return Err(Error::new(format!("{} exists: pass --force to overwrite it", out.display())));
        }
    }
    if max_len == 0 {
        return Err(Error::new("--max-len must be at least 1"));
    }
    let (model, mut store) = RiaModel::load(weights)?;
    let cfg = model.cfg.clone();
    let pixels = load_tensor(image, cfg.image_h, cfg.image_w)?.reshape([1, 3, cfg.image_h, cfg.image_w]);
    let vocab = model.vocabulary()?;
    let opts = DescribeOptions { max_words: Some(max_len), ..DescribeOptions::default() };
    let mut tape = Tape::inference(&mut store);
    tape.start_trace();
    let x = tape.input(pixels);
    tape.tag(x, || "input".into());
    let sentence = model.describe(&mut tape, x, &vocab, &opts).remove(0).sentence;
    let trace = tape.take_trace();
    drop(tape);

    let words: Vec<&str> = sentence.tokens.iter().map(|&t| cfg.tokens[t].as_str()).collect();
    println!("{}: {}", image.display(), words.join(" "));
    println!("\n{:<40} {:>20} {:>12} {:>12} {:>12} {:>12}", "name", "shape", "mean", "std", "min", "max");
    for (name, t) in &trace {
        let s = t.stats();
        println!(
            "{:<40} {:>20} {:>12.5} {:>12.5} {:>12.5} {:>12.5}",
            name,
            t.shape.to_string(),
            s.mean,
            s.std,
            s.min,
            s.max
        );
    }
    if let Some(out) = out {
        let mut meta = BTreeMap::from([("ria.sentence".to_string(), words.join(" "))]);
        meta.insert("ria.image".into(), image.display().to_string());
        save_tensors(out, &trace, &meta)?;
        println!("\n{} values written to {}", trace.len(), out.display());
    }
    Ok(())
}

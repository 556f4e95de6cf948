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
    /// Overwrite --out (and --json) if they exist.
    #[arg(long)]
    pub force: bool,
    /// Also run the checkpoint in f64 and print, per named value, how far the f32 value
    /// is from it (`crate::precision`).
    #[arg(long)]
    pub f64: bool,
    /// With --f64: write the comparison as JSON to this file.
    #[arg(long, requires = "f64")]
    pub json: Option<PathBuf>,
}

pub fn run(args: &TraceArgs) -> Result<()> {
    let (weights, image, out, max_len) = (&args.weights, &args.image, args.out.as_deref(), args.max_len);
    super::refuse_existing(out, args.force)?;
    super::refuse_existing(args.json.as_deref(), args.force)?;
    if max_len == 0 {
        return Err(Error::new("--max-len must be at least 1"));
    }
    let (model, mut store) = RiaModel::load(weights)?;
    let cfg = model.cfg.clone();
    let pixels = load_tensor(image, cfg.image_h, cfg.image_w)?.reshape([1, 3, cfg.image_h, cfg.image_w]);
    let vocab = model.vocabulary()?;
    // The warning an image unlike the training frames or with an unstable explanation
    // gets: it goes with every explanation, this one too (printed first, after the file).
    let familiarity = crate::familiarity::Familiarity::of_checkpoint(&RiaModel::checkpoint_file(weights)?)?;
    if familiarity.is_none() {
        println!(
            "note: {} holds no training-frame statistics, so whether this image is like its training frames is not checked\n",
            weights.display()
        );
    }
    let own = {
        let mut tape = Tape::inference(&mut store);
        let x = tape.input(pixels.clone());
        model.describe(&mut tape, x, &vocab, &DescribeOptions::default())
    };
    let seed = crate::stability::seed_of(image);
    let warned = crate::stability::warnings(&model, &mut store, &vocab, familiarity.as_ref(), &pixels, &own, &[seed]);
    let opts = DescribeOptions { max_words: Some(max_len), ..DescribeOptions::default() };
    if args.f64 {
        let (_, mut store64) = RiaModel::load_as::<f64>(weights)?;
        let report = crate::precision::compare(&model, &mut store, &mut store64, &pixels, &opts)?;
        print_precision(&report, &cfg.tokens, image);
        if let Some(path) = &args.json {
            let text = serde_json::to_string_pretty(&report).map_err(|e| Error::new(format!("serializing: {e}")))?;
            crate::io::write_atomic(path, text.as_bytes())?;
            println!("\nwrote {}", path.display());
        }
        if out.is_none() {
            return Ok(());
        }
        println!();
    }
    let mut tape = Tape::inference(&mut store);
    tape.start_trace();
    let x = tape.input(pixels);
    tape.tag(x, || "input".into());
    let sentence = model.describe(&mut tape, x, &vocab, &opts).remove(0).sentence;
    let trace = tape.take_trace();
    drop(tape);

    let words: Vec<&str> = sentence.tokens.iter().map(|&t| cfg.tokens[t].as_str()).collect();
    // The file first: a reader that stops early (`| head`) ends the printing, not the file.
    if let Some(out) = out {
        let mut meta = BTreeMap::from([("ria.sentence".to_string(), words.join(" "))]);
        meta.insert("ria.image".into(), image.display().to_string());
        save_tensors(out, &trace, &meta)?;
    }
    if let Some(w) = &warned[0] {
        println!("{}: {w}\n", image.display());
    }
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
    match out {
        Some(out) => println!("\n{} values written to {}", trace.len(), out.display()),
        None => println!("\n{} values shown; nothing written (--out FILE keeps them as safetensors)", trace.len()),
    }
    Ok(())
}

fn print_precision(report: &crate::precision::PrecisionReport, tokens: &[String], image: &std::path::Path) {
    let words = |s: &[usize]| s.iter().map(|&t| tokens[t].as_str()).collect::<Vec<_>>().join(" ");
    println!("{}: f32 writes \"{}\"", image.display(), words(&report.sentence_f32));
    match report.diverged_at {
        None => println!("f64 writes the same sentence"),
        Some(t) => println!(
            "f64 writes \"{}\": they part at word {t}; steps after it are not compared",
            words(&report.sentence_f64)
        ),
    }
    println!("\nrelative difference e = ‖f32 − f64‖∞ / ‖f64‖∞ per named value; growth = e / e of the value before\n");
    println!("{:<40} {:>18} {:>11} {:>11} {:>11} {:>9}", "name", "shape", "‖f64‖∞", "‖f32−f64‖∞", "relative", "growth");
    for r in &report.rows {
        let growth = r.growth.map_or(String::new(), |g| format!("{g:.2}×"));
        println!(
            "{:<40} {:>18} {:>11.3e} {:>11.3e} {:>11.3e} {:>9}",
            r.name,
            format!("{:?}", r.shape),
            r.scale,
            r.absolute,
            r.relative,
            growth
        );
    }
    if let Some(r) = report.largest_growth() {
        println!("\nlargest growth: {:.1}× at {} (relative difference {:.2e})", r.growth.unwrap(), r.name, r.relative);
    }
    if let Some(r) = report.rows.iter().max_by(|a, b| a.relative.total_cmp(&b.relative)) {
        println!("largest relative difference: {:.2e} at {}", r.relative, r.name);
    }
}

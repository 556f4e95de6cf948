//! `ria inspect`: a checkpoint's configuration, every tensor with its statistics, and for
//! a run folder where the run stands and its history (`crate::inspect`).

use crate::error::{Error, Result};
use crate::inspect::{inspect_file, inspect_run, FileInspection, RunInspection};
use std::path::PathBuf;

/// A checkpoint's configuration, tensors and value statistics; a run folder's history.
#[derive(clap::Args, Debug)]
pub struct InspectArgs {
    /// A safetensors file (a ria checkpoint, a state file, a torchvision export) or a run folder.
    pub path: PathBuf,
    /// Only the tensors whose name contains this text.
    #[arg(long)]
    pub only: Option<String>,
    /// Also write everything shown as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Overwrite the --json file if it exists.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: &InspectArgs) -> Result<()> {
    super::refuse_existing(args.json.as_deref(), args.force)?;
    if args.path.is_dir() {
        let run = inspect_run(&args.path)?;
        print_run(&run);
        if let Some(model) = &run.model {
            println!();
            print_file(model, args.only.as_deref());
        }
        write_json(args, &run)
    } else if args.path.exists() {
        let file = inspect_file(&args.path)?;
        print_file(&file, args.only.as_deref());
        write_json(args, &file)
    } else {
        Err(Error::new(format!("{}: no such file or folder", args.path.display())))
    }
}

fn write_json(args: &InspectArgs, value: &impl serde::Serialize) -> Result<()> {
    let Some(path) = &args.json else { return Ok(()) };
    let text = serde_json::to_string_pretty(value).map_err(|e| Error::new(format!("serializing: {e}")))?;
    crate::io::write_atomic(path, text.as_bytes())?;
    println!("\nwrote {}", path.display());
    Ok(())
}

/// A JSON value's leaves as `a.b.c = value` lines.
fn flatten(prefix: &str, value: &serde_json::Value, out: &mut Vec<String>) {
    match value {
        serde_json::Value::Object(map) => {
            for (k, v) in map {
                let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(&key, v, out);
            }
        }
        leaf => out.push(format!("{prefix} = {leaf}")),
    }
}

fn print_file(f: &FileInspection, only: Option<&str>) {
    println!(
        "{}: {} bytes, {} tensors, {} values",
        f.path.display(),
        super::thousands(f.bytes as u64),
        f.tensors.len(),
        super::thousands(f.values as u64)
    );
    println!("\nmetadata:");
    for (k, v) in &f.metadata {
        if k == crate::models::ria::CONFIG_KEY {
            println!("  {k}: the model configuration below");
        } else if v.len() > 100 {
            println!("  {k}: {} characters of JSON", v.len());
        } else {
            println!("  {k}: {v}");
        }
    }
    if let Some(m) = &f.model {
        println!("\nmodel (from ria.model):");
        let mut lines = Vec::new();
        flatten("", &serde_json::to_value(&m.config).expect("a ModelConfig serializes"), &mut lines);
        for line in lines {
            println!("  {line}");
        }
        println!(
            "\ntrained parameters {} values, buffers {} values",
            super::thousands(m.parameters as u64),
            super::thousands(m.buffer_values as u64)
        );
        for (module, n) in &m.by_module {
            println!("  {module:<40} {:>12}", super::thousands(*n as u64));
        }
        if m.matches.exact() {
            println!("the file holds exactly the entries of this model, each with its shape");
        } else {
            for name in &m.matches.missing {
                println!("WARNING: the model has {name}, the file does not");
            }
            for name in &m.matches.unexpected {
                println!("WARNING: the file has {name}, the model does not");
            }
            for line in &m.matches.wrong_shape {
                println!("WARNING: shape differs, {line}");
            }
        }
    }
    print_tensors(f, only);
}

/// Four significant digits (four decimals below 1) between 10⁻³ and 10⁵, scientific outside.
fn number(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || !v.is_finite() || (1e-3..1e5).contains(&a) {
        let decimals = if a >= 1.0 { 3usize.saturating_sub(a.log10().floor() as usize) } else { 4 };
        format!("{v:.decimals$}")
    } else {
        format!("{v:.3e}")
    }
}

fn print_tensors(f: &FileInspection, only: Option<&str>) {
    let shown: Vec<_> = f.tensors.iter().filter(|t| only.is_none_or(|o| t.name.contains(o))).collect();
    println!(
        "\n{:<52} {:<5} {:<18} {:>10} {:<9} {:>11} {:>11} {:>11} {:>10} {:>6} {:>5}",
        "tensor", "dtype", "shape", "values", "kind", "min", "max", "mean", "std", "zeros", "!fin"
    );
    for t in &shown {
        let s = &t.stats;
        println!(
            "{:<52} {:<5} {:<18} {:>10} {:<9} {:>11} {:>11} {:>11} {:>10} {:>5.1}% {:>5}",
            t.name,
            t.dtype,
            format!("{:?}", t.shape),
            super::thousands(t.values as u64),
            t.kind.unwrap_or("-"),
            number(s.min),
            number(s.max),
            number(s.mean),
            number(s.std),
            100.0 * s.zeros,
            s.non_finite
        );
    }
    let bad: Vec<_> = f.tensors.iter().filter(|t| t.stats.non_finite > 0).collect();
    for t in &bad {
        println!("WARNING: {} holds {} NaN or infinite values", t.name, t.stats.non_finite);
    }
    if only.is_some() {
        println!("({} of {} tensors shown)", shown.len(), f.tensors.len());
    }
}

fn print_run(r: &RunInspection) {
    println!("run folder {}", r.dir.display());
    if let Some(config) = &r.config {
        println!("\nconfig.json:");
        let mut lines = Vec::new();
        flatten("", config, &mut lines);
        for line in lines {
            println!("  {line}");
        }
    }
    let Some(p) = &r.progress else {
        println!("\nno state.safetensors: the run's position and history are not known");
        return;
    };
    // config.json holds the epochs the run was started with; a resume may ask for more.
    let epochs = r.config.as_ref().and_then(|c| c.get("epochs")).and_then(|e| e.as_u64());
    let asked = epochs.map_or(String::new(), |n| format!(" (config.json: {n})"));
    let within =
        if p.batch > 0 { format!(", stopped in epoch {} after batch {}", p.epoch + 1, p.batch) } else { String::new() };
    println!(
        "\nstate: {} epochs done{asked}{within}, {} optimizer steps, lr {:.3e}, best validation F1 {:.4}",
        p.history.len(),
        p.step,
        p.lr,
        p.best_val_f1
    );
    if p.history.is_empty() {
        return;
    }
    println!(
        "\n{:>5} {:>11} {:>11} {:>8} {:>8} {:>10} {:>8} {:>7}",
        "epoch", "train loss", "val loss", "val F1", "BLEU-4", "lr", "seconds", "img/s"
    );
    for m in &p.history {
        println!(
            "{:>5} {:>11.4} {:>11.4} {:>8.4} {:>8.4} {:>10.3e} {:>8.1} {:>7.1}",
            m.epoch, m.train_loss, m.val_loss, m.val_f1, m.val_bleu4, m.lr, m.seconds, m.images_per_second
        );
    }
    // The first epoch that reached the best F1 (the one best.safetensors holds).
    let best = p.history.iter().fold(&p.history[0], |best, m| if m.val_f1 > best.val_f1 { m } else { best });
    let total: f64 = p.history.iter().map(|m| m.seconds).sum();
    println!("best validation F1 {:.4} at epoch {}; {:.0} s of training in all", best.val_f1, best.epoch, total);
}

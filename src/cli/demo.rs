//! `ria demo`: the whole pipeline on the embedded default, in minutes on two cores:
//! generate synthetic scenes, train a small MobileNetV2-based model end to end with its
//! attention supervised by the scenes' reason masks, evaluate it on held-out scenes,
//! audit its explanations, and write the explanation report. Each step is a library
//! call with a typed configuration.

use crate::audit::{audit, AuditConfig, AuditInputs, AuditReport};
use crate::data::bddoia::{load_named_split, MissingImages, Sample, SplitMode};
use crate::data::reasons::Vocabulary;
use crate::data::synthetic::Preset;
use crate::error::{Error, Result};
use crate::eval::report::{evaluate, EvalReport};
use crate::explain::{write_report, Item, ReportConfig};
use crate::familiarity::Familiarity;
use crate::models::RiaModel;
use crate::params::ParamStore;
pub use crate::train::demo::{demo_config, demo_data, FRAME, PERMUTED, REFERENCE};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Generate a synthetic data set, train a small model on it, evaluate and audit it, and write a report.
#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// The demo's folder: the scenes, the run, the evaluation, the audit, the report.
    #[arg(long, default_value = "demo")]
    pub out: PathBuf,
    /// Frames to generate (70 % train, 15 % val, 15 % test).
    #[arg(long, default_value_t = 3000)]
    pub count: usize,
    /// Training epochs.
    #[arg(long, default_value_t = 10, value_parser = super::positive)]
    pub epochs: usize,
    /// Seeds the scenes and the training (2022 makes weights/demo.safetensors).
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Overwrite the demo folder.
    #[arg(long)]
    pub force: bool,
    /// The scenes: the demo's own, or bdd-oia (BDD-OIA's reason statistics and dash-cam
    /// conditions at 720×1280, downscaled to the model's 128×224 as the paper downscales
    /// BDD-OIA's frames): the same model and budget on a benchmark that is not saturated.
    #[arg(long, value_enum, default_value_t = Preset::Default)]
    pub preset: Preset,
}

/// Step 1: the scenes.
fn generate_scenes(args: &DemoArgs, data: &Path) -> Result<()> {
    let generate = demo_data(args.count, args.seed, args.preset);
    println!(
        "1/4 generating {} synthetic scenes of {}×{}, each filmed by a camera of its own, in {}",
        args.count,
        generate.height,
        generate.width,
        data.display()
    );
    crate::data::synthetic::generate_into(data, &generate)?;
    Ok(())
}

// The demo's four steps in order, each a library call with its printed line; the
// length is the steps' messages.
pub fn run(args: &DemoArgs) -> Result<()> {
    let out = &args.out;
    if out.exists() && std::fs::read_dir(out).map(|mut d| d.next().is_some()).unwrap_or(false) && !args.force {
        return Err(Error::new(format!("{} exists and is not empty: pass --force to overwrite it", out.display())));
    }
    let start = Instant::now();
    let (data, run_dir) = (out.join("data"), out.join("run"));
    generate_scenes(args, &data)?;
    println!(
        "\n2/4 training (MobileNetV2 ×0.35 encoder fine-tuned end to end, gated decoder, attention supervised, counterfactual pairs batched together) in {}",
        run_dir.display()
    );
    let cfg = demo_config(&data, &run_dir, args.epochs, args.seed);
    let stop = super::train::stop_flag();
    if let crate::train::Outcome::Interrupted { .. } = crate::train::train(cfg, false, &stop, &mut std::io::stderr())? {
        return Err(Error::new(format!("interrupted; continue with: ria train --resume {}", run_dir.display())));
    }
    let weights = run_dir.join("model.safetensors");
    let (model, mut store) = RiaModel::load(&weights)?;
    let vocab = model.vocabulary()?;
    let familiarity = crate::familiarity::Familiarity::of_checkpoint(&weights)?;
    let report = evaluate_demo(args, &data, &model, &mut store, &vocab, familiarity.as_ref())?;
    crate::io::write_json(&out.join("eval.json"), &report)?;
    println!("\n4/4 auditing the explanations of the test scenes, and writing the report");
    let test =
        load_named_split(&data, "test", SplitMode::Official, args.seed, vocab.set, false, MissingImages::Skip)?.samples;
    let audited = audit_demo(args, &data, &model, &mut store, &vocab, &test, familiarity.as_ref())?;
    crate::io::write_json(&out.join("audit.json"), &audited)?;
    let items: Vec<Item> = test
        .iter()
        .take(12)
        .map(|s| Item { image: s.image.clone(), truth: Some(s.reasons.clone()), mask: s.mask.clone() })
        .collect();
    let cfg = ReportConfig {
        out: out.join("report"),
        title: format!("ria demo: explanations by {}", weights.display()),
        summary_html: summary(&report, &audited),
        curves: Some(run_dir.join("curves.png")),
        beam: 1,
        method: crate::attribution::Method::Attention,
        familiarity,
    };
    let (path, _) = write_report(&model, &mut store, &vocab, &items, Some(&audited), &cfg)?;
    println!("\ndemo finished in {:.0} s; open {}", start.elapsed().as_secs_f64(), path.display());
    Ok(())
}

/// Step 3: Table 2's figures on the paper's subset (test scenes with at least one
/// reason), with warnings, baselines and intervals, printed.
fn evaluate_demo(
    args: &DemoArgs,
    data: &Path,
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    vocab: &Vocabulary,
    familiarity: Option<&Familiarity>,
) -> Result<EvalReport> {
    let split =
        |subset| load_named_split(data, "test", SplitMode::Official, args.seed, vocab.set, subset, MissingImages::Skip);
    let (subset, test) = (split(true)?.samples, split(false)?.samples);
    println!(
        "\n3/4 evaluating on the {} held-out test scenes with a reason ({} without one left out, as the paper's subset)",
        subset.len(),
        test.len() - subset.len()
    );
    let mut report = evaluate(model, store, &subset, vocab, 16, 1)?;
    report.attach_warnings(model, store, vocab, &subset, familiarity, 16)?;
    let (train_labels, _) = crate::data::bddoia::load_labels(data, "train", vocab.set, true)?;
    report.attach_baselines(vocab, &train_labels, 200, args.seed);
    crate::eval::intervals::attach_intervals(&mut report, &Default::default());
    print!("{}", report.table());
    Ok(report)
}

/// Step 4: the audit of every test scene, printed. The method comparison's integrated
/// gradients cost 32 backward passes per reason and ROAD ten imputed frames per reason
/// and method: the demo compares the methods on its first 16 test frames and runs ROAD
/// on the attention of its first 40 (the intervals say how far that goes), with deletion
/// curves of 8 steps; the rest of the audit covers all its frames.
fn audit_demo(
    args: &DemoArgs,
    data: &Path,
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    vocab: &Vocabulary,
    test: &[Sample],
    familiarity: Option<&Familiarity>,
) -> Result<AuditReport> {
    let scenes = crate::data::synthetic::load_scenes(data)?;
    let audit_cfg = AuditConfig {
        seed: args.seed,
        methods_frames: 16,
        road_frames: 40,
        deletion_steps: 8,
        ..AuditConfig::default()
    };
    let inputs = AuditInputs {
        scenes: scenes.as_ref(),
        data: Some(data),
        familiarity,
        references: sanity_model(args, REFERENCE)?.into_iter().collect(),
        label_randomized: sanity_model(args, PERMUTED)?,
        progress: None,
    };
    let audited = audit(model, store, test, vocab, &audit_cfg, inputs)?;
    print!("{}", audited.table());
    Ok(audited)
}

/// A model of the demo's setup the project ships for the sanity checks' band and data
/// randomization (weights/README.md: trained with another seed, and on permuted labels),
/// or None, said, where it is missing or was trained on other scenes than the preset's.
fn sanity_model(args: &DemoArgs, name: &str) -> Result<Option<(String, RiaModel, ParamStore<f32>)>> {
    let path = super::explain::shipped(name);
    if args.preset != Preset::Default {
        println!(
            "note: {} was trained on the default scenes, not this preset's: the sanity checks run without it",
            path.display()
        );
        return Ok(None);
    }
    if !path.exists() {
        println!("note: {} is missing: the sanity checks run without it", path.display());
        return Ok(None);
    }
    let (m, s) = RiaModel::load(&path)?;
    Ok(Some((path.display().to_string(), m, s)))
}

/// The report's opening paragraph: the evaluation's figures.
fn summary(report: &EvalReport, audited: &AuditReport) -> String {
    let mut s = format!(
        "<p>Test set: {} synthetic scenes with at least one reason (the paper's subset). Table 2's figures, beside what \
         predictors that never look at the image score on the same scenes (their constants chosen on the training labels):</p>\n{}<p>",
        report.images,
        crate::explain::html::eval_table(report)
    );
    if report.grounding.as_ref().is_some_and(|g| g.overall.count == 0) {
        s += " Attention grounding: not measured (no reason was generated correctly).";
    } else if let Some(g) = &report.grounding {
        s += &format!(
            " Attention grounding: {:.1} % of a reason's attention inside its mask, pointing accuracy {:.3}.",
            100.0 * g.overall.mass,
            g.overall.pointing
        );
    }
    s + &format!(" The audit below covers all {} test scenes; the figures show the first twelve.</p>", audited.images)
}

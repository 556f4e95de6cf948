//! `ria demo`: the whole pipeline on the embedded default, in minutes on two cores:
//! generate synthetic scenes, train a small MobileNetV2-based model end to end, evaluate
//! it on held-out scenes, and write the explanation report.

use crate::data::bddoia::SplitMode;
use crate::data::reasons::ReasonSet;
use crate::error::{Error, Result};
use crate::train::config::{OptimizerKind, ScheduleKind, TrainConfig};
use std::path::Path;
use std::time::Instant;

/// The demo's model and schedule (also how weights/demo.safetensors was made).
pub fn demo_config(data: &Path, out: &Path, epochs: usize, seed: u64) -> TrainConfig {
    TrainConfig {
        data: data.to_path_buf(),
        out: out.to_path_buf(),
        arch: "mobilenet_v2".into(),
        width: Some(0.35),
        depth: Some(2),
        gate: true,
        image_h: 128,
        image_w: 224,
        hidden: 64,
        embed: 32,
        reasons: ReasonSet::Six,
        split: SplitMode::Official,
        epochs,
        batch_size: 16,
        optimizer: OptimizerKind::Adam,
        lr: 2e-3,
        // L2 weight decay 5e-4 (the authors' setting) and 10 epochs, the lr cut after
        // epoch 7: measured against no decay, 6 epochs, cut after 5 (weights/README.md).
        weight_decay: 5e-4,
        clip: 5.0,
        schedule: ScheduleKind::Step,
        step_size: 7,
        gamma: 0.3,
        max_val: Some(240),
        attention_reg: 0.1,
        seed,
        force: true,
        ..TrainConfig::default()
    }
}

pub fn run(out: &Path, count: usize, epochs: usize, seed: u64, force: bool) -> Result<()> {
    if out.exists() && std::fs::read_dir(out).map(|mut d| d.next().is_some()).unwrap_or(false) && !force {
        return Err(Error::new(format!("{} exists and is not empty: pass --force to overwrite it", out.display())));
    }
    if epochs == 0 {
        return Err(Error::new("--epochs must be at least 1"));
    }
    let start = Instant::now();
    let data = out.join("data");
    let run_dir = out.join("run");
    println!("1/4 generating {count} synthetic scenes in {}", data.display());
    crate::cli::generate::run(&data, count, seed, "128x224", true)?;
    println!(
        "\n2/4 training (MobileNetV2 ×0.35 encoder fine-tuned end to end, gated decoder) in {}",
        run_dir.display()
    );
    let cfg = demo_config(&data, &run_dir, epochs, seed);
    let stop = crate::cli::train::stop_flag();
    match crate::train::train(cfg, false, &stop, &mut std::io::stderr())? {
        crate::train::Outcome::Finished => {}
        crate::train::Outcome::Interrupted { .. } => {
            return Err(Error::new(format!("interrupted; continue with: ria train --resume {}", run_dir.display())))
        }
    }
    let weights = run_dir.join("model.safetensors");
    println!("\n3/4 evaluating on the held-out test scenes");
    let report = crate::cli::eval::evaluate_checkpoint(&weights, &data, "test", SplitMode::Official, seed, 16, 1)?;
    print!("{}", report.table());
    crate::io::write_atomic(
        &out.join("eval.json"),
        serde_json::to_string_pretty(&report).expect("the report serializes").as_bytes(),
    )?;
    println!("\n4/4 auditing and explaining test scenes");
    let audit_args = crate::cli::audit::AuditArgs {
        weights: weights.clone(),
        data: data.clone(),
        split: "test".into(),
        split_mode: "official".into(),
        count: None,
        seed,
        deletion_steps: 16,
        mask_share: 0.5,
        batch_size: 16,
        json: None,
    };
    let audit = crate::cli::audit::audit_checkpoint(&audit_args)?;
    print!("{}", audit.table());
    crate::cli::audit::write_json(&audit, &out.join("audit.json"))?;
    let mut summary = format!(
        "<p>Test set: {} synthetic scenes. BLEU-4 {:.3} (corpus {:.3}); reasons F1 {:.3}, mF1 {:.3}, micro F1 {:.3}; actions F1 {:.3}, mF1 {:.3}.",
        report.images, report.bleu4, report.corpus_bleu4, report.reasons.f1, report.reasons.mf1, report.reasons.micro_f1, report.actions.f1, report.actions.mf1
    );
    if let Some(g) = &report.grounding {
        summary += &format!(
            " Attention grounding: {:.1} % of a reason's attention inside its mask, pointing accuracy {:.3}.",
            100.0 * g.overall.mass,
            g.overall.pointing
        );
    }
    summary += " The audit below covers every test scene; the figures show the first twelve.</p>";
    let opts = crate::cli::explain::ExplainOptions {
        weights: Some(weights.clone()),
        data: Some(data.clone()),
        split: "test".into(),
        count: 12,
        out: out.join("report"),
        force: true,
        beam: 1,
        summary_html: summary,
        curves: Some(run_dir.join("curves.png")),
        audit: Some(audit),
        ..Default::default()
    };
    let report_path = crate::cli::explain::run(&opts)?;
    println!("\ndemo finished in {:.0} s; open {}", start.elapsed().as_secs_f64(), report_path.display());
    Ok(())
}

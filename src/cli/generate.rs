//! `ria generate`: a synthetic data set in BDD-OIA's layout.

use crate::data::reasons::ReasonSet;
use crate::data::synthetic::{generate_into, GenerateConfig, Preset};
use crate::error::Result;
use std::path::PathBuf;
use std::time::Instant;

/// Write a synthetic data set of driving scenes in BDD-OIA's layout.
#[derive(clap::Args, Debug)]
pub struct GenerateArgs {
    /// The folder to write (refused if it holds anything, unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Frames to write (70 % train, 15 % val, 15 % test).
    #[arg(long, default_value_t = 1000)]
    pub count: usize,
    /// Seeds every scene (frame i's scene depends only on the seed and i).
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Frame size HEIGHTxWIDTH (default 180x320; with --preset bdd-oia, BDD-OIA's 720x1280).
    #[arg(long, value_parser = super::parse_size)]
    pub size: Option<(usize, usize)>,
    /// The scenes: the demo's (default), or bdd-oia: BDD-OIA's joint distribution of the
    /// six reasons and dash-cam conditions (night, fog, rain, glare, blur, JPEG, worn
    /// markings, ambiguous "confuse" frames; docs/usage.md).
    #[arg(long, value_enum, default_value_t = Preset::Default)]
    pub preset: Preset,
    /// Write into a folder that holds anything: what an earlier generate wrote there
    /// (frames, masks, counterfactuals, scenes, labels) is removed first, other files kept.
    #[arg(long)]
    pub force: bool,
    /// Also write each frame's counterfactuals (each true reason's cause removed) and
    /// invariance edits as images under counterfactuals/, with their masks and an index.
    #[arg(long)]
    pub counterfactuals: bool,
    /// Counterfactual pairs for training: every second training frame is its
    /// predecessor with one cause removed (ria train --pair-twins batches them together).
    #[arg(long)]
    pub twins: bool,
    /// Film every frame with its own camera, drawn at random: at 1–5.6 times the frame's
    /// size and resized to it (as the loader resizes larger frames), brightness, contrast,
    /// blur and JPEG quality (docs/usage.md). The scenes are the seed's without it.
    #[arg(long)]
    pub vary_camera: bool,
    /// Film every frame under this shift too (size=HxW, brightness=B, contrast=C, blur=S,
    /// jpeg=Q, noise=N, pitch=P; the shifts of the audit's robustness section).
    #[arg(long, value_parser = parse_shift)]
    pub shift: Option<crate::data::synthetic::Shift>,
}

fn parse_shift(text: &str) -> std::result::Result<crate::data::synthetic::Shift, String> {
    crate::data::synthetic::Shift::parse(text).map_err(|e| e.to_string())
}

impl GenerateArgs {
    /// The generator's settings the flags give, with the frame size.
    pub fn config(&self) -> GenerateConfig {
        let (height, width) = self.size.unwrap_or(match self.preset {
            Preset::Default => (180, 320),
            Preset::BddOia => crate::data::synthetic::preset::FRAME,
        });
        GenerateConfig {
            count: self.count,
            seed: self.seed,
            width,
            height,
            overwrite: self.force,
            counterfactuals: self.counterfactuals,
            twins: self.twins,
            preset: self.preset,
            vary_camera: self.vary_camera,
            shift: self.shift,
        }
    }
}

pub fn run(args: &GenerateArgs) -> Result<()> {
    let start = Instant::now();
    let cfg = args.config();
    let (h, w) = (cfg.height, cfg.width);
    let report = generate_into(&args.out, &cfg)?;
    println!("{} frames of {h}×{w} in {} ({:.1} s)", report.count, args.out.display(), start.elapsed().as_secs_f64());
    if args.counterfactuals {
        println!("  {} counterfactual and invariance images in counterfactuals/", report.counterfactuals);
    }
    for (split, n) in &report.per_split {
        println!("  {split}: {n}");
    }
    if report.confuse > 0 {
        println!("  {} frames marked \"confuse\" (ambiguous; the loader skips them)", report.confuse);
    }
    let phrases = ReasonSet::Six.phrases();
    for (p, n) in phrases.iter().zip(report.reason_counts) {
        println!("  {p:<28} {n:>6} ({:.0} %)", 100.0 * n as f64 / (report.count - report.confuse).max(1) as f64);
    }
    Ok(())
}

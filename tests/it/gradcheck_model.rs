//! `ria gradcheck --weights` at ten seeds of frames (docs/usage.md, "Checking a trained
//! model's gradients"): on the shipped model and on a fresh model of the demo's
//! configuration, with the demo's loss (attention penalty and supervision), the check
//! passes at every seed, loses no coordinate to a kink, and a 1 % fault planted in any
//! tensor it judges fails it. About eight minutes on two cores, so ignored by default:
//!
//!     cargo test --release -- --ignored gradcheck_model --nocapture

use super::common::generate;
use ria::data::bddoia::{load_split, LoadOptions, MissingImages};
use ria::models::RiaModel;
use ria::params::ParamStore;
use ria::rng::Rng;
use ria::train::check::{check_model_gradients, CheckOptions, LossSettings, ModelCheck};

const SHIPPED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/demo.safetensors");
const SEEDS: [u64; 10] = [2022, 1, 2, 3, 4, 5, 6, 7, 8, 77];

fn row(model: &str, seed: u64, check: &ModelCheck) -> String {
    let sweep = check.fault_sweep(0.01);
    let judged = check.tensors.len() - sweep.unjudged.len();
    format!(
        "| {model} | {seed} | {:.2e} in `{}` | {:.1e} | {judged} | {} | {} of {judged} |",
        check.max_rel_error,
        check.worst,
        check.resolution,
        sweep.unjudged.len(),
        sweep.caught
    )
}

#[test]
#[ignore = "about eight minutes: cargo test --release -- --ignored gradcheck_model"]
fn gradcheck_passes_and_catches_every_judged_fault_at_ten_seeds() {
    let (shipped, shipped_store) = RiaModel::load_as::<f64>(std::path::Path::new(SHIPPED)).unwrap();
    let vocab = shipped.vocabulary().unwrap();
    let here = std::path::Path::new(".");
    let settings = LossSettings::of(ria::train::demo::demo_config(here, here, 1, 2022));
    println!("| model | seed | largest error | ρ | judged | cannot judge | 1 % faults caught |\n| --- | --- | --- | --- | --- | --- | --- |");
    let only: Option<u64> = std::env::var("SEED").ok().map(|v| v.parse().unwrap());
    for seed in SEEDS.into_iter().filter(|s| only.is_none_or(|o| o == *s)) {
        let data = generate(&format!("gradcheck-seed-{seed}"), 8, "128x224", seed);
        let opts = LoadOptions { set: vocab.set, missing_images: MissingImages::Fail, require_reason: false };
        let samples = load_split(&data, "train", &opts).unwrap().samples;
        let batch: Vec<_> = samples.iter().take(2).collect();
        let mut fresh_store = ParamStore::<f64>::new();
        let fresh = RiaModel::new(&mut fresh_store, shipped.cfg.clone(), &mut Rng::new(seed));
        for (name, model, store) in [("shipped", &shipped, &shipped_store), ("fresh", &fresh, &fresh_store)] {
            let opts = CheckOptions { coords: 3, fault: None };
            let check = check_model_gradients(
                model,
                store.clone(),
                &batch,
                &vocab,
                &settings,
                &opts,
                &mut Rng::new(seed),
                &mut |_| {},
            )
            .unwrap();
            println!("{}", row(name, seed, &check));
            if !check.passed() {
                let t = check.tensors.iter().find(|t| t.name == check.worst).unwrap();
                println!("{}", serde_json::to_string(t).unwrap());
            }
            assert!(check.passed(), "{name} at seed {seed}: {:.2e} in {}", check.max_rel_error, check.worst);
            assert!(check.tensors.iter().all(|t| t.count("kink") == 0), "{name} at seed {seed}: a kink not held");
            let sweep = check.fault_sweep(0.01);
            assert!(sweep.missed.is_empty(), "{name} at seed {seed}: 1 % faults passed in {:?}", sweep.missed);
            // What it cannot judge is what the loss does not depend on: gradients
            // within rounding of zero, on both sides.
            for t in check.tensors.iter().filter(|t| t.max_rel_error.is_none()) {
                assert!(t.coordinates.iter().all(|c| c.analytic.abs() <= check.resolution), "{}", t.name);
            }
        }
        std::fs::remove_dir_all(&data).unwrap();
    }
}

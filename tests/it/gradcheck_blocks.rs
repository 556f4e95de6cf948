//! Composite gradient checks through the tape, in f64: the ResNet bottleneck and the
//! MobileNetV2 inverted residual in every variant (BN in training mode), an LSTM step,
//! the gated attention step, the decoder unrolled step by step over several steps, the
//! decoder as one teacher-forced op with a gradient on every output, a tiny encoder and
//! decoder (through the one-op decoder) with a cross-entropy loss, and the attribution
//! methods' objective (Σ log p of chosen words) from features and, through an eval-mode
//! encoder block, from the frame.
//!
//! Pre-activations inside a block cannot be placed off the ReLU kinks, so the harness
//! skips (and counts) any coordinate whose step straddles one; the seeds are fixed so
//! the run is the same every time, and at most a small share may be skipped.

use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use ria::gradcheck::{all_checks, run, TOLERANCE};
use ria::rng::Rng;

fn check(name: &str, seed: u64) -> Result<(), TestCaseError> {
    let kind = all_checks().into_iter().find(|c| c.name == name).unwrap_or_else(|| panic!("no check named {name}"));
    let mut rng = Rng::new(seed);
    let outcome = run((kind.generate)(&mut rng), &mut rng);
    prop_assert!(
        outcome.max_rel_error <= TOLERANCE,
        "{name}: {} has relative error {:e} in {}",
        outcome.config,
        outcome.max_rel_error,
        outcome.worst
    );
    prop_assert!(
        outcome.skipped * 20 <= outcome.coords,
        "{name}: {} of {} coordinates skipped",
        outcome.skipped,
        outcome.coords
    );
    Ok(())
}

macro_rules! block_tests {
    ($($test:ident => $name:literal),* $(,)?) => {
        proptest! {
            #![proptest_config(ProptestConfig { cases: 8, rng_seed: RngSeed::Fixed(2022), ..ProptestConfig::default() })]
            $(
                #[test]
                fn $test(seed: u64) {
                    check($name, seed)?;
                }
            )*
        }
    };
}

block_tests! {
    bottleneck_identity_backward_matches_finite_differences => "bottleneck (identity, stride 1)",
    bottleneck_downsample_backward_matches_finite_differences => "bottleneck (downsample, stride 1)",
    bottleneck_stride2_backward_matches_finite_differences => "bottleneck (downsample, stride 2)",
    inverted_residual_expand1_backward_matches_finite_differences => "inverted residual (expand 1)",
    inverted_residual_expand6_backward_matches_finite_differences => "inverted residual (expand 6, residual)",
    inverted_residual_stride2_backward_matches_finite_differences => "inverted residual (expand 6, stride 2)",
    lstm_step_backward_matches_finite_differences => "LSTM step",
    attention_step_backward_matches_finite_differences => "attention step (gated)",
    decoder_unrolled_backward_matches_finite_differences => "decoder unrolled step by step",
    decoder_teacher_forced_backward_matches_finite_differences => "decoder teacher-forced op, all outputs",
    full_model_backward_matches_finite_differences => "encoder + decoder + cross-entropy",
    attribution_feature_gradient_matches_finite_differences => "attribution objective w.r.t. features (Grad-CAM)",
    attribution_frame_gradient_matches_finite_differences => "attribution objective w.r.t. the frame, eval encoder (input × gradient, IG)",
}

/// Every block check registered in `ria gradcheck` runs here.
#[test]
fn every_block_check_is_run_by_the_suite() {
    let source = include_str!("gradcheck_blocks.rs");
    for kind in ria::gradcheck::blocks::checks() {
        assert!(source.contains(&format!("=> \"{}\"", kind.name)), "{} is not in block_tests!", kind.name);
    }
}

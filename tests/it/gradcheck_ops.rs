//! Every op's analytic backward against central finite differences in f64, over random
//! configurations (shapes, strides, paddings, dilations, groups, batch sizes) drawn from
//! seeds proptest draws from a fixed seed, so every run checks the same cases. Inputs are
//! drawn off every kink by the case generators (relu: |x| > 0.05; relu6: 0.05 from 0 and 6; maxpool: distinct values 0.02 apart),
//! and the step h = 1e-5 cannot cross one.

use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use ria::gradcheck::{all_checks, run, TOLERANCE};
use ria::rng::Rng;

fn check(name: &str, seed: u64) -> Result<(), TestCaseError> {
    let kind = all_checks().into_iter().find(|c| c.name == name).unwrap_or_else(|| panic!("no check named {name}"));
    let mut rng = Rng::new(seed);
    let outcome = run((kind.generate)(&mut rng), &mut rng);
    prop_assert!(outcome.coords > 0, "{name}: nothing was checked ({})", outcome.config);
    prop_assert!(
        outcome.max_rel_error <= TOLERANCE,
        "{name}: {} has relative error {:e} in {} (bar {TOLERANCE:e})",
        outcome.config,
        outcome.max_rel_error,
        outcome.worst
    );
    // Inputs are drawn off the kinks, so the h-versus-h/2 test skips almost nothing; it can
    // still flag a smooth but sharply curved point (batchnorm over a few close values).
    prop_assert!(
        outcome.skipped * 20 <= outcome.coords,
        "{}: {} of {} coordinates skipped",
        name,
        outcome.skipped,
        outcome.coords
    );
    Ok(())
}

macro_rules! gradcheck_tests {
    ($($test:ident => $name:literal),* $(,)?) => {
        proptest! {
            // A fixed seed: the suite checks the same 128 configurations of each op on every run.
            #![proptest_config(ProptestConfig { cases: 128, rng_seed: RngSeed::Fixed(2022), ..ProptestConfig::default() })]
            $(
                #[test]
                fn $test(seed: u64) {
                    check($name, seed)?;
                }
            )*
        }
        /// The checks the suite runs, by name.
        const SUITE: &[&str] = &[$($name),*];
    };
}

gradcheck_tests! {
    matmul_backward_matches_finite_differences => "matmul",
    batched_matmul_backward_matches_finite_differences => "matmul (batched)",
    linear_backward_matches_finite_differences => "linear",
    linear_transposed_backward_matches_finite_differences => "linear (weight stored [in, out])",
    conv2d_backward_matches_finite_differences => "conv2d (im2col)",
    depthwise_conv2d_backward_matches_finite_differences => "conv2d (depthwise)",
    depthwise_3x3_conv2d_backward_matches_finite_differences => "conv2d (depthwise 3×3, MobileNetV2's)",
    batchnorm_train_backward_matches_finite_differences => "batchnorm2d (train)",
    batchnorm_eval_backward_matches_finite_differences => "batchnorm2d (eval)",
    batchnorm_relu_backward_matches_finite_differences => "batchnorm2d (train) + relu, one op",
    batchnorm_relu6_backward_matches_finite_differences => "batchnorm2d (train) + relu6, one op",
    relu_backward_matches_finite_differences => "relu",
    relu6_backward_matches_finite_differences => "relu6",
    sigmoid_backward_matches_finite_differences => "sigmoid",
    tanh_backward_matches_finite_differences => "tanh",
    add_backward_matches_finite_differences => "add",
    mul_backward_matches_finite_differences => "mul",
    add_relu_backward_matches_finite_differences => "add_relu",
    attention_supervision_backward_matches_finite_differences => "attention supervision",
    scale_backward_matches_finite_differences => "scale",
    attention_penalty_backward_matches_finite_differences => "attention penalty",
    maxpool_backward_matches_finite_differences => "maxpool2d",
    global_avg_pool_backward_matches_finite_differences => "global_avg_pool",
    mean_backward_matches_finite_differences => "mean (axis)",
    embedding_backward_matches_finite_differences => "embedding",
    concat_backward_matches_finite_differences => "concat",
    split_backward_matches_finite_differences => "split",
    reshape_transpose_backward_matches_finite_differences => "reshape + transpose",
    lstm_cell_backward_matches_finite_differences => "lstm_cell",
    lstm_cell_transposed_backward_matches_finite_differences => "lstm_cell (weights stored transposed)",
    softmax_backward_matches_finite_differences => "softmax",
    attention_backward_matches_finite_differences => "attention",
    cross_entropy_backward_matches_finite_differences => "cross_entropy",
    dropout_backward_matches_finite_differences => "dropout",
}

/// The checks cover every op of the engine: a renamed or dropped check fails here.
#[test]
fn every_op_has_a_check() {
    let names: Vec<&str> = all_checks().iter().map(|c| c.name).collect();
    for op in [
        "matmul",
        "matmul (batched)",
        "linear",
        "linear (weight stored [in, out])",
        "conv2d (im2col)",
        "conv2d (depthwise)",
        "conv2d (depthwise 3×3, MobileNetV2's)",
        "batchnorm2d (train)",
        "batchnorm2d (eval)",
        "batchnorm2d (train) + relu, one op",
        "batchnorm2d (train) + relu6, one op",
        "relu",
        "relu6",
        "sigmoid",
        "tanh",
        "add",
        "mul",
        "add_relu",
        "maxpool2d",
        "global_avg_pool",
        "mean (axis)",
        "embedding",
        "concat",
        "split",
        "reshape + transpose",
        "lstm_cell",
        "lstm_cell (weights stored transposed)",
        "softmax",
        "attention",
        "cross_entropy",
        "dropout",
    ] {
        assert!(names.contains(&op), "no gradient check for {op}");
    }
    // And the suite runs every op's check (the blocks' are tests/it/gradcheck_blocks.rs's).
    for kind in ria::gradcheck::ops::checks() {
        assert!(SUITE.contains(&kind.name), "the suite does not run the check {}", kind.name);
    }
}

/// The finite difference tells a kink from a slope: on one within the step, or on θ
/// itself (where a central difference averages the two slopes and agrees with itself
/// at h/2), it gives no estimate; on smooth functions, the slope.
#[test]
fn the_finite_difference_refuses_a_kink_and_measures_a_slope() {
    use ria::gradcheck::{central_difference, STEP};
    let relu_at = |x: f64| move |d: f64| (x + d).max(0.0);
    assert_eq!(central_difference(&mut relu_at(0.0)), None, "a kink on θ");
    assert_eq!(central_difference(&mut relu_at(-0.7 * STEP)), None, "a kink between h/2 and h");
    assert_eq!(central_difference(&mut relu_at(-0.3 * STEP)), None, "a kink within h/2");
    let slope = central_difference(&mut relu_at(0.5)).unwrap();
    assert!((slope - 1.0).abs() < 1e-9, "{slope}");
    let cube = central_difference(&mut |d: f64| (0.3f64 + d).powi(3) * 40.0).unwrap();
    assert!((cube - 40.0 * 3.0 * 0.09).abs() < 1e-7, "{cube}");
    let wave = central_difference(&mut |d: f64| (2.0f64 + d).sin() * 1e3).unwrap();
    assert!((wave - 2.0f64.cos() * 1e3).abs() < 1e-5, "{wave}");
}

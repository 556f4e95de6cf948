//! The sanity checks' stages, map comparison, tally and verdict, worked by hand.

use super::super::small_model as small;
use super::*;

/// Every entry is randomized at exactly one stage; stage k's model differs from the
/// trained one in the entries of stages 1…k and nowhere else.
#[test]
fn the_cascade_randomizes_each_stage_and_everything_above_it() {
    for arch in ["resnet", "mobilenet_v2"] {
        let (model, store) = small(arch);
        let stages = cascade_stages(&store);
        let mut all: Vec<&String> = stages.iter().flat_map(|(_, n)| n).collect();
        all.sort();
        let mut names: Vec<&String> = store.entries().iter().map(|e| &e.name).collect();
        names.sort();
        assert_eq!(all, names, "{arch}: every entry once");
        assert_eq!(stages[0].0, "decoder_output_and_attention");
        assert_eq!(stages.last().unwrap().0, if arch == "resnet" { "encoder_stem" } else { "encoder_features_0" });
        let models = cascade(&model, &store);
        for (k, compared) in models.iter().enumerate() {
            for (j, (_, names)) in stages.iter().enumerate() {
                for name in names.iter().filter(|n| !n.ends_with("num_batches_tracked")) {
                    let id = store.id(name).unwrap();
                    let changed = compared.store.value(id).data != store.value(id).data;
                    assert_eq!(changed, j <= k, "{arch}: {name} at stage {k} ({})", compared.key);
                }
            }
        }
    }
}

/// The six-reason vocabulary's sentence for `reasons`, as a decoder writes it (no
/// `<SOS>`, ending in `<EOS>`).
fn written(vocab: &crate::data::reasons::Vocabulary, reasons: &[bool]) -> Vec<usize> {
    let tokens = vocab.encode(reasons);
    let end = tokens.iter().position(|&t| t == vocab.eos()).unwrap();
    tokens[1..=end].to_vec()
}

#[test]
fn the_stages_are_the_decoder_top_down_then_the_encoders_modules_last_first() {
    let (_, store) = small("resnet");
    let stages = cascade_stages(&store);
    let keys: Vec<&str> = stages.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(
        keys,
        [
            "decoder_output_and_attention",
            "decoder_lstm",
            "encoder_layer4",
            "encoder_layer3",
            "encoder_layer2",
            "encoder_layer1",
            "encoder_stem"
        ]
    );
    let decoder: Vec<&str> =
        store.entries().iter().map(|e| e.name.as_str()).filter(|n| n.starts_with("decoder.")).collect();
    let top: Vec<&str> =
        decoder.iter().copied().filter(|n| n.starts_with("decoder.out.") || n.starts_with("decoder.proj.")).collect();
    assert!(top.iter().any(|n| n.starts_with("decoder.out.")) && top.iter().any(|n| n.starts_with("decoder.proj.")));
    assert_eq!(stages[0].1, top);
    assert_eq!(stages[1].1.len(), decoder.len() - top.len());
    assert!(stages[1].1.iter().all(|n| n.starts_with("decoder.") && !top.contains(&n.as_str())));
    assert!(stages[2].1.iter().all(|n| n.starts_with("encoder.layer4.")));
    assert!(stages[6].1.iter().all(|n| !n.starts_with("encoder.layer")) && !stages[6].1.is_empty());
    let (_, store) = small("mobilenet_v2");
    let keys: Vec<String> = cascade_stages(&store).into_iter().map(|(k, _)| k).collect();
    // Depth 1: one block per stage, features.0 (the stem) to features.8 (the last 1×1).
    let features: Vec<String> = (0..9).rev().map(|i| format!("encoder_features_{i}")).collect();
    assert_eq!(keys[2..], features[..]);
}

#[test]
fn each_cascade_model_says_what_it_randomized() {
    let (model, store) = small("resnet");
    let models = cascade(&model, &store);
    assert_eq!(models.len(), 7);
    let what: Vec<&str> = models.iter().map(|c| c.what.as_str()).collect();
    assert_eq!(what[0], "the decoder's output layer and attention projection randomized, and all above");
    assert_eq!(what[1], "the LSTM, word embedding, gate and initial state randomized, and all above");
    assert_eq!(what[2], "the encoder's layer4 randomized, and all above");
    assert_eq!(what[6], "the encoder's stem randomized, and all above");
    let (model, store) = small("mobilenet_v2");
    assert_eq!(cascade(&model, &store)[2].what, "the encoder's features.8 randomized, and all above");
}

#[test]
fn two_maps_compare_by_rank_structure_and_largest_cell() {
    let g = (2, 2);
    let rising = [0.1f32, 0.2, 0.3, 0.4];
    let falling = [0.4f32, 0.3, 0.2, 0.1];
    let uniform = [0.25f32; 4];
    let (rho, ssim, top) = compare_maps(&rising, &rising, g);
    assert_eq!((rho, top), (1.0, true));
    assert!((ssim - 1.0).abs() < 1e-12, "{ssim}");
    // Reversed ranks: ρ = −1; the largest cells are 3 and 0.
    let (rho, _, top) = compare_maps(&rising, &falling, g);
    assert!((rho + 1.0).abs() < 1e-12, "{rho}");
    assert!(!top);
    // Uniform against uniform ranks alike; against a varying map, not at all. A
    // uniform map's largest cell is its first, as the falling map's is.
    assert_eq!(compare_maps(&uniform, &uniform, g).0, 1.0);
    let (rho, _, top) = compare_maps(&uniform, &falling, g);
    assert_eq!((rho, top), (0.0, true));
    assert!(!compare_maps(&uniform, &rising, g).2);
}

/// The trained model compared with itself: every word's map is its own, so each
/// similarity is 1 on every frame, and the tally stops at its frame limit.
#[test]
fn the_trained_model_against_itself_is_identical_on_every_word_up_to_the_limit() {
    let (model, mut store) = small("mobilenet_v2");
    let vocab = crate::data::reasons::Vocabulary::new(crate::data::reasons::ReasonSet::Six);
    let mut rng = Rng::new(3);
    let frames = Tensor::from_vec([2, 3, 64, 96], (0..2 * 3 * 64 * 96).map(|_| rng.normal() as f32).collect());
    let tokens = vec![
        written(&vocab, &[true, false, false, false, false, true]),
        written(&vocab, &[false, false, true, false, false, false]),
    ];
    let own = {
        let mut tape = Tape::inference(&mut store);
        let x = tape.input(frames.clone());
        let features = model.encoder.features(&mut tape, x, false);
        score(&model.decoder, &mut tape, features, &tokens, &decode_config(&vocab, Attend::Model))
    };
    let words: usize = tokens.iter().map(Vec::len).sum();
    let itself = Compared { key: "itself".into(), what: "the trained model".into(), model, store };
    let mut tally = SanityTally::new(3, vec![itself], 0);
    tally.run(&frames, &own, &vocab);
    assert_eq!(tally.frames(), 2);
    tally.run(&frames, &own, &vocab);
    assert_eq!(tally.frames(), 3, "the third frame and no more");
    tally.run(&frames, &own, &vocab);
    assert_eq!(tally.frames(), 3);
    let f = &tally.frames[0];
    assert_eq!(f[0].spearman, (tokens[0].len() as f64, tokens[0].len() as f64));
    assert_eq!(f[1].top_cell, (tokens[1].len() as f64, tokens[1].len() as f64));
    assert_eq!(f[2].spearman.1, tokens[0].len() as f64);
    assert!((f[1].ssim.0 - f[1].ssim.1).abs() < 1e-9);
    let figures = tally.figures(&Bootstrap::default());
    assert_eq!(figures.randomized[0].spearman.value, 1.0);
    assert_eq!(figures.randomized[0].top_cell.count, words + tokens[0].len());
    assert_eq!((figures.band_low, figures.passes), (None, None));
}

/// A tally of made-up similarities: the rows split into randomized and references,
/// the band is the lowest reference's interval, and a randomized model passes only
/// strictly below it.
#[test]
fn a_randomized_model_passes_only_below_the_reference_band() {
    let (model, store) = small("mobilenet_v2");
    let tally = |spearman: &[f64], references: usize| {
        let compared = (0..spearman.len())
            .map(|i| Compared {
                key: format!("m{i}"),
                what: format!("model {i}"),
                model: model.clone(),
                store: store.clone(),
            })
            .collect();
        let mut t = SanityTally::new(20, compared, references);
        // 20 frames of two words each, every frame at the model's similarity.
        for (frames, &r) in t.frames.iter_mut().zip(spearman) {
            let f = FrameSimilarity { spearman: (2.0 * r, 2.0), ssim: (r, 2.0), top_cell: (1.0, 2.0) };
            frames.extend(std::iter::repeat_n(f, 20));
        }
        t.figures(&Bootstrap { resamples: 200, seed: 7 })
    };
    let f = tally(&[0.1, 0.2, 0.9, 0.8], 2);
    assert_eq!(f.frames, 20);
    let keys = |rows: &[SanityRow]| rows.iter().map(|r| r.key.clone()).collect::<Vec<_>>();
    assert_eq!(keys(&f.randomized), ["m0", "m1"]);
    assert_eq!(keys(&f.references), ["m2", "m3"]);
    assert!((f.randomized[1].spearman.value - 0.2).abs() < 1e-12);
    assert!((f.randomized[1].ssim.value - 0.1).abs() < 1e-12);
    assert_eq!(f.randomized[1].top_cell.value, 0.5);
    assert_eq!(f.randomized[1].spearman.count, 40);
    let low = f.references[1].spearman.ci95.unwrap()[0];
    assert!((low - 0.8).abs() < 1e-12, "{low}");
    assert_eq!((f.band_low, f.passes), (Some(low), Some(true)));
    assert!(f.verdict().starts_with("Sanity checks pass"), "{}", f.verdict());
    assert!(f
        .verdict()
        .contains("the band starts at Spearman 0.80; the most similar randomized model is m1 (Spearman 0.20)"));
    let table = f.table();
    assert!(table.starts_with("sanity checks on 20 frames"));
    assert_eq!(table.lines().count(), 2 + 4);
    assert!(table.lines().nth(3).unwrap().starts_with("m1 "), "{table}");
    // At the band's lower end exactly: not below it. (0.75: every resample's Σ 1.5 w /
    // Σ 2 w is exact, so the interval is [0.75, 0.75] on both sides; with 0.8 the two
    // percentiles differ in the last bit.)
    let f = tally(&[0.1, 0.75, 0.9, 0.75], 2);
    assert_eq!(f.randomized[1].spearman.ci95, Some([0.75, 0.75]));
    assert_eq!((f.band_low, f.passes), (Some(0.75), Some(false)));
    assert!(f.verdict().starts_with("Sanity checks fail"), "{}", f.verdict());
    assert!(f.verdict().contains("(the band starts at Spearman 0.75; m1 (Spearman 0.75))"), "{}", f.verdict());
    // One reference: the band is its interval alone.
    let f = tally(&[0.1, 0.2, 0.9], 1);
    assert_eq!((keys(&f.randomized).len(), f.passes), (2, Some(true)));
    // No reference: nothing to judge against.
    let f = tally(&[0.1, 0.2], 0);
    assert_eq!((f.randomized.len(), f.band_low, f.passes), (2, None, None));
    assert!(f.verdict().contains("without an independently trained reference model"));
}

//! Greedy decoding and beam search: consistent with teacher forcing, beam width 1 is
//! greedy, attention maps are distributions.

use ria::models::decode::{beam_search, greedy, score, DecodeConfig, Sentence};
use ria::models::seeded::{apply_seeded_weights, seeded_tensor};
use ria::models::{Attend, EncoderConfig, MobileNetV2Config, ModelConfig, RiaModel};
use ria::params::ParamStore;
use ria::rng::Rng;
use ria::tape::Tape;

const SOS: usize = 1;
const EOS: usize = 2;

fn model() -> (RiaModel, ParamStore<f64>) {
    let cfg = ModelConfig {
        encoder: EncoderConfig::MobileNetV2(MobileNetV2Config { width: 0.25, max_repeats: Some(1), output_stride: 32 }),
        hidden: 12,
        embed: 6,
        gate: true,
        init_state: Default::default(),
        tokens: ["<NULL>", "<SOS>", "<EOS>", "<;>", "a", "b", "c"].map(String::from).to_vec(),
        image_h: 64,
        image_w: 96,
    };
    let mut store = ParamStore::new();
    let model = RiaModel::new(&mut store, cfg, &mut Rng::new(5));
    apply_seeded_weights(&mut store);
    // Larger output weights, so the decoder is confident enough to end its sentences.
    let out = store.id("decoder.out.weight").unwrap();
    store.value_mut(out).data.iter_mut().for_each(|v| *v *= 6.0);
    (model, store)
}

fn image(i: usize) -> ria::tensor::Tensor<f64> {
    seeded_tensor(&format!("decode.image{i}"), &[1, 3, 64, 96], 2.0)
}

/// Decodes one image with `f` on a fresh inference tape.
fn decode_with(f: impl Fn(&RiaModel, &mut Tape<'_, f64>, ria::tape::Var) -> Sentence, i: usize) -> Sentence {
    let (model, mut store) = model();
    let mut tape = Tape::inference(&mut store);
    let x = tape.input(image(i));
    let regions = model.encoder.features(&mut tape, x, false);
    f(&model, &mut tape, regions)
}

/// log p of each word of `s` when the decoder is fed the sentence itself (teacher forcing).
fn teacher_forced_log_probs(s: &Sentence, i: usize) -> Vec<f64> {
    let (model, mut store) = model();
    let mut tape = Tape::inference(&mut store);
    let x = tape.input(image(i));
    let regions = model.encoder.features(&mut tape, x, false);
    let inputs: Vec<Vec<usize>> =
        std::iter::once(SOS).chain(s.tokens.iter().copied()).take(s.tokens.len()).map(|t| vec![t]).collect();
    let steps = model.decoder.teacher_forcing(&mut tape, regions, &inputs);
    steps
        .iter()
        .zip(&s.tokens)
        .map(|(step, &tok)| {
            let z = tape.data(step.logits);
            let max = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let lse = max + z.iter().map(|v| (v - max).exp()).sum::<f64>().ln();
            z[tok] - lse
        })
        .collect()
}

const CFG: DecodeConfig = DecodeConfig { sos: SOS, eos: EOS, max_len: 12, attend: Attend::Model };

#[test]
fn greedy_log_probs_and_attention_agree_with_teacher_forcing() {
    for i in 0..4 {
        let s = decode_with(|m, t, r| greedy(&m.decoder, t, r, &CFG).remove(0), i);
        assert!(!s.tokens.is_empty() && s.tokens.len() <= CFG.max_len);
        assert!(s.tokens.last() == Some(&EOS) || s.tokens.len() == CFG.max_len);
        for (a, b) in s.log_probs.iter().zip(teacher_forced_log_probs(&s, i)) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        for map in &s.attention {
            assert_eq!(map.len(), 2 * 3, "a 64×96 input gives a 2×3 map");
            assert!((map.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }
}

#[test]
fn beam_search_of_width_one_is_greedy() {
    for i in 0..4 {
        let g = decode_with(|m, t, r| greedy(&m.decoder, t, r, &CFG).remove(0), i);
        let b = decode_with(|m, t, r| beam_search(&m.decoder, t, r, &CFG, 1), i);
        assert_eq!(g.tokens, b.tokens);
        assert_eq!(g.log_probs, b.log_probs);
    }
}

#[test]
fn beam_search_hypotheses_carry_their_own_states() {
    // If reordering the states mixed hypotheses up, the log-probabilities recorded during
    // the search would differ from those of feeding the chosen sentence back in.
    let mut ended = 0;
    for i in 0..6 {
        let s = decode_with(|m, t, r| beam_search(&m.decoder, t, r, &CFG, 4), i);
        for (a, b) in s.log_probs.iter().zip(teacher_forced_log_probs(&s, i)) {
            assert!((a - b).abs() < 1e-10, "image {i}: {a} vs {b}");
        }
        ended += (s.tokens.last() == Some(&EOS)) as usize;
    }
    assert!(ended > 0, "no sentence ended: the test exercised no finished hypothesis");
}

/// Beam search written plainly, each hypothesis a whole `Sentence` copied when it is
/// extended: the reference for `beam_search`, which keeps a tree of words instead.
fn beam_search_reference(
    m: &RiaModel,
    tape: &mut Tape<'_, f64>,
    regions: ria::tape::Var,
    cfg: &DecodeConfig,
    width: usize,
) -> Sentence {
    let d = &m.decoder;
    let mut state = d.start(tape, regions);
    let weights = d.weights(tape, true);
    let mut live = vec![Sentence { tokens: vec![], log_probs: vec![], attention: vec![] }];
    let mut finished: Vec<Sentence> = Vec::new();
    for t in 0..cfg.max_len {
        let previous: Vec<usize> = live.iter().map(|s| s.tokens.last().copied().unwrap_or(cfg.sos)).collect();
        let step = d.step_reference(tape, &mut state, &previous, &weights, cfg.attend);
        let vocab = d.cfg.vocab;
        let rows: Vec<Vec<f64>> = tape
            .data(step.logits)
            .chunks_exact(vocab)
            .map(|row| {
                let max = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let lse = max + row.iter().map(|v| (v - max).exp()).sum::<f64>().ln();
                row.iter().map(|v| v - lse).collect()
            })
            .collect();
        let s_count = tape.shape(step.alpha).dim(1);
        let alpha: Vec<f32> = tape.data(step.alpha).iter().map(|&v| v as f32).collect();
        let mut candidates: Vec<(usize, usize, f64)> = rows
            .iter()
            .enumerate()
            .flat_map(|(b, row)| row.iter().enumerate().map(move |(v, &lp)| (b, v, lp)))
            .collect();
        let base: Vec<f64> = live.iter().map(Sentence::score).collect();
        candidates.sort_by(|x, y| (base[y.0] + y.2).total_cmp(&(base[x.0] + x.2)));
        let keep = width - finished.len();
        let (mut next_live, mut parents) = (Vec::new(), Vec::new());
        for &(b, v, lp) in candidates.iter().take(keep) {
            let mut s = live[b].clone();
            s.tokens.push(v);
            s.log_probs.push(lp);
            s.attention.push(alpha[b * s_count..(b + 1) * s_count].to_vec());
            if v == cfg.eos {
                finished.push(s);
            } else {
                next_live.push(s);
                parents.push(b);
            }
        }
        if finished.len() >= width || next_live.is_empty() {
            break;
        }
        let (h, c) = (tape.embedding(state.h, &parents), tape.embedding(state.c, &parents));
        let shape = tape.shape(state.regions).clone();
        let (rows_now, s, f) = (shape.dim(0), shape.dim(1), shape.dim(2));
        let regions = if parents.len() == rows_now {
            state.regions
        } else {
            let flat = tape.reshape(state.regions, [rows_now, s * f]);
            let picked = tape.embedding(flat, &parents);
            tape.reshape(picked, [parents.len(), s, f])
        };
        state = ria::models::decoder::DecoderState { regions, h, c };
        live = next_live;
        if t + 1 == cfg.max_len {
            finished.append(&mut live);
        }
    }
    if finished.is_empty() {
        finished = live;
    }
    finished
        .into_iter()
        .fold(None::<Sentence>, |best, s| match best {
            Some(b) if b.score() >= s.score() => Some(b),
            _ => Some(s),
        })
        .unwrap()
}

#[test]
fn beam_search_matches_the_plain_reference() {
    for width in 2..=5 {
        for i in 0..4 {
            let fast = decode_with(|m, t, r| beam_search(&m.decoder, t, r, &CFG, width), i);
            let plain = decode_with(|m, t, r| beam_search_reference(m, t, r, &CFG, width), i);
            assert_eq!(fast, plain, "width {width}, image {i}");
        }
    }
}

/// Every output of every step of the one-op step (`Decoder::step`, what all decoding
/// runs) against the op-by-op reference (`Decoder::step_reference`), bit for bit, with
/// each attention the audit uses: one row with the weights as stored (greedy on one
/// image), two images with transposed copies (a greedy batch), and three rows over one
/// shared copy of an image (beam search; the reference reads a copy per row).
#[test]
fn the_one_op_step_gives_the_op_by_op_bits() {
    let (model, mut store) = model();
    let d = &model.decoder;
    let two = ria::tensor::Tensor::from_vec([2, 3, 64, 96], [image(0).data, image(1).data].concat());
    let attends = [Attend::Model, Attend::Uniform, Attend::Permuted(9), Attend::ZeroContext];
    for attend in attends {
        for (case, rows, transposed) in
            [("one row", 1, false), ("two images", 2, true), ("one image, three rows", 3, true)]
        {
            let mut run = |reference: bool| -> Vec<Vec<f64>> {
                let mut tape = Tape::inference(&mut store);
                let x = tape.input(if rows == 2 { two.clone() } else { image(0) });
                let features = model.encoder.features(&mut tape, x, false);
                let mut state = d.start(&mut tape, features);
                if rows == 3 {
                    let same = [0; 3];
                    state.h = tape.embedding(state.h, &same);
                    state.c = tape.embedding(state.c, &same);
                    if reference {
                        let shape = tape.shape(state.regions).clone();
                        let flat = tape.reshape(state.regions, [1, shape.dim(1) * shape.dim(2)]);
                        let copies = tape.embedding(flat, &same);
                        state.regions = tape.reshape(copies, [3, shape.dim(1), shape.dim(2)]);
                    }
                }
                let weights = d.weights(&mut tape, transposed);
                let mut out = Vec::new();
                for word in [SOS, 4, 5, 3, 6] {
                    let words: Vec<usize> = (0..rows).map(|r| (word + r) % d.cfg.vocab).collect();
                    let step = match reference {
                        true => d.step_reference(&mut tape, &mut state, &words, &weights, attend),
                        false => d.step(&mut tape, &mut state, &words, &weights, attend),
                    };
                    let gate = step.gate.expect("the test model has the gate");
                    for v in [step.h, step.c, step.alpha, step.context, gate, step.logits] {
                        out.push(tape.data(v).to_vec());
                    }
                }
                out
            };
            let (one_op, by_ops) = (run(false), run(true));
            assert_eq!(one_op, by_ops, "{case}, {attend:?}");
        }
    }
}

#[test]
fn greedy_decodes_a_batch_as_it_decodes_each_image() {
    let (model, mut store) = model();
    let mut tape = Tape::inference(&mut store);
    let batch = ria::tensor::Tensor::from_vec([2, 3, 64, 96], [image(0).data, image(1).data].concat());
    let x = tape.input(batch);
    let regions = model.encoder.features(&mut tape, x, false);
    let both = greedy(&model.decoder, &mut tape, regions, &CFG);
    drop(tape);
    for (i, s) in both.iter().enumerate() {
        let alone = decode_with(|m, t, r| greedy(&m.decoder, t, r, &CFG).remove(0), i);
        assert_eq!(s.tokens, alone.tokens);
        for (a, b) in s.log_probs.iter().zip(&alone.log_probs) {
            assert!((a - b).abs() < 1e-12);
        }
    }
}

#[test]
fn scoring_a_sentence_gives_what_greedy_decoding_recorded() {
    let (model, mut store) = model();
    let mut tape = Tape::inference(&mut store);
    let batch = ria::tensor::Tensor::from_vec([2, 3, 64, 96], [image(0).data, image(1).data].concat());
    let x = tape.input(batch);
    let regions = model.encoder.features(&mut tape, x, false);
    let decoded = greedy(&model.decoder, &mut tape, regions, &CFG);
    // Score each image's sentence, and image 1's sentence cut short, in one batch.
    let sentences = vec![decoded[0].tokens.clone(), decoded[1].tokens[..1].to_vec()];
    let scored = score(&model.decoder, &mut tape, regions, &sentences, &CFG);
    assert_eq!(scored[0].tokens, decoded[0].tokens);
    assert_eq!(scored[1].tokens.len(), 1);
    for (s, d) in scored.iter().zip(&decoded) {
        for (k, (a, b)) in s.log_probs.iter().zip(&d.log_probs).enumerate() {
            assert!((a - b).abs() < 1e-12, "word {k}: {a} vs {b}");
            assert_eq!(s.attention[k], d.attention[k]);
        }
    }
}

/// The audit's interventions replace the attention as documented: uniform weights, the
/// model's weights moved by a derangement, or no context at all.
#[test]
fn attention_interventions_change_only_the_attention() {
    let (model, mut store) = model();
    let mut tape = Tape::inference(&mut store);
    let x = tape.input(image(2));
    let regions = model.encoder.features(&mut tape, x, false);
    let own = greedy(&model.decoder, &mut tape, regions, &CFG).remove(0);
    let tokens = vec![own.tokens.clone()];
    let with = |tape: &mut Tape<'_, f64>, attend| {
        score(&model.decoder, tape, regions, &tokens, &DecodeConfig { attend, ..CFG }).remove(0)
    };
    let uniform = with(&mut tape, Attend::Uniform);
    assert!(uniform.attention.iter().flatten().all(|&a| (a - 1.0 / 6.0).abs() < 1e-7));
    let permuted = with(&mut tape, Attend::Permuted(3));
    let pi = ria::models::decoder::derangement(3, 6);
    assert!(pi.iter().enumerate().all(|(i, &p)| p != i), "{pi:?} has a fixed point");
    for (p, o) in permuted.attention.iter().zip(&own.attention).take(1) {
        // The first step attends from h_0, which no intervention changes.
        let moved: Vec<f32> = (0..6).map(|s| o[pi[s]]).collect();
        assert_eq!(p, &moved);
    }
    let zero = with(&mut tape, Attend::ZeroContext);
    assert_eq!(zero.attention[0], own.attention[0], "the map is the model's; only the context is dropped");
    for changed in [&uniform, &permuted, &zero] {
        assert!(changed.log_probs.iter().zip(&own.log_probs).any(|(a, b)| (a - b).abs() > 1e-9), "no effect");
    }
}

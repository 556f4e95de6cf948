//! The whole pipeline from the command line, on a tiny synthetic set and a tiny model:
//! generate, train (with resume), evaluate, explain; and the errors a user gets.

use super::common;

use common::{fresh_dir as dir, ria, s};
use std::path::Path;

/// The tiny model, batches of 8, Adam.
const TINY: [&str; 16] = {
    let m = common::TINY_MODEL;
    [
        m[0],
        m[1],
        m[2],
        m[3],
        m[4],
        m[5],
        m[6],
        m[7],
        m[8],
        m[9],
        m[10],
        m[11],
        "--batch-size",
        "8",
        "--optimizer",
        "adam",
    ]
};

#[test]
fn generate_train_resume_evaluate_explain() {
    let data = dir("data");
    let (ok, out, err) = ria(&["generate", "--out", s(&data), "--count", "40", "--size", "64x96", "--seed", "5"]);
    assert!(ok, "{out}{err}");
    assert!(out.contains("40 frames") && out.contains("no lane on the left"), "{out}");

    let run = dir("run");
    let mut args = vec!["train", "--data", s(&data), "--out", s(&run), "--epochs", "2", "--gate"];
    args.extend(TINY);
    let (ok, out, err) = ria(&args);
    assert!(ok, "{out}{err}");
    for f in
        ["config.json", "model.safetensors", "best.safetensors", "state.safetensors", "metrics.jsonl", "curves.png"]
    {
        assert!(run.join(f).is_file(), "the run folder has no {f}");
    }
    let lines = |p: &Path| std::fs::read_to_string(p).unwrap().lines().count();
    assert_eq!(lines(&run.join("metrics.jsonl")), 2);
    assert!(err.contains("epoch 2/2: train loss"), "{err}");

    // A new run refuses the folder; --resume continues it to more epochs.
    let (ok, _, err) = ria(&args);
    assert!(!ok && err.contains("--force") && err.contains("--resume"), "{err}");
    let (ok, out, err) = ria(&["train", "--resume", s(&run), "--epochs", "3"]);
    assert!(ok, "{out}{err}");
    assert!(err.contains("resuming at epoch 3"), "{err}");
    assert_eq!(lines(&run.join("metrics.jsonl")), 3);
    // A finished run has nothing to resume: it says so, and how to extend it.
    let before = std::fs::read(run.join("model.safetensors")).unwrap();
    let (ok, out, err) = ria(&["train", "--resume", s(&run), "--epochs", "3"]);
    assert!(
        ok && out.contains("has finished its 3 epochs: nothing to train") && out.contains("--epochs N (N > 3)"),
        "{out}{err}"
    );
    assert!(!err.contains("resuming at"), "{err}");
    assert_eq!(std::fs::read(run.join("model.safetensors")).unwrap(), before, "the model is left as it was");
    assert_eq!(lines(&run.join("metrics.jsonl")), 3);

    // Inspecting the run: its position, its history and its model.
    let inspected = run.join("inspect.json");
    let (ok, out, err) = ria(&["inspect", s(&run), "--json", s(&inspected)]);
    assert!(ok, "{out}{err}");
    assert!(out.contains("state: 3 epochs done (config.json: 3), 12 optimizer steps"), "{out}");
    assert!(out.contains("exactly the entries of this model"), "{out}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&inspected).unwrap()).unwrap();
    assert_eq!(report["progress"]["history"].as_array().unwrap().len(), 3);
    assert!(report["model"]["tensors"].as_array().unwrap().iter().any(|t| t["name"] == "decoder.out.weight"));
    let (ok, _, err) = ria(&["inspect", s(&run.join("nothing.safetensors"))]);
    assert!(!ok && err.contains("no such file"), "{err}");

    // Evaluation prints Table 2 and writes JSON.
    let json = run.join("eval.json");
    let (ok, out, err) = ria(&[
        "eval",
        "--weights",
        s(&run.join("model.safetensors")),
        "--data",
        s(&data),
        "--split",
        "test",
        "--json",
        s(&json),
    ]);
    assert!(ok, "{out}{err}");
    for column in ["BLEU-4", "F1", "mF1", "cannot turn left", "attention grounding"] {
        assert!(out.contains(column), "no {column} in\n{out}");
    }
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(report["reasons"]["f1"].as_f64().is_some() && report["grounding"]["pointing"].as_f64().is_some());
    // The blind baselines of the same frames beneath the model's row, and in the JSON.
    assert!(out.contains("blind baselines") && out.contains("best constant") && out.contains("ria − best"), "{out}");
    assert_eq!(report["baselines"]["all_true"]["images"], report["images"]);
    // Every figure has its interval beside it, holding it.
    for key in ["bleu4", "reasons/f1", "reasons/mf1", "actions/f1"] {
        let v = report.pointer(&format!("/{key}")).unwrap().as_f64().unwrap();
        let ci = report.pointer(&format!("/{key}_ci95")).unwrap();
        let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
        assert!(lo <= v + 1e-12 && v <= hi + 1e-12, "{key}: {v} outside {lo}–{hi}");
    }
    // An evaluation compared with itself differs by exactly 0, figure by figure.
    let (ok, out, err) = ria(&["compare", s(&json), s(&json), "--bootstrap", "100"]);
    // On 5 test frames, too few to tell two evaluations apart: every figure says so.
    let judged = out.lines().filter(|l| l.ends_with("cannot judge")).count();
    assert!(ok && judged == 8 && out.contains("+0.000 … +0.000"), "{out}{err}");
    assert!(out.contains("Too few frames to tell the two apart: 5 frames, and a verdict needs at least 19"), "{out}");
    let (ok, _, err) = ria(&["compare", s(&json), s(&run.join("config.json"))]);
    assert!(!ok && err.contains("config.json: no \"predictions\""), "{err}");
    // The evaluated split is all that is read: without the training frames' images, the
    // test split still evaluates (the baselines need only the training labels).
    let no_train = dir("data-test-only");
    copy_dir(&data, &no_train);
    let train_labels: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("train_25k_images_reasons.json")).unwrap()).unwrap();
    for entry in train_labels.as_array().unwrap() {
        std::fs::remove_file(no_train.join("lastframe/data").join(entry["file_name"].as_str().unwrap())).unwrap();
    }
    let (ok, out, err) = ria(&["eval", "--weights", s(&run.join("model.safetensors")), "--data", s(&no_train)]);
    assert!(ok && out.contains("blind baselines"), "{out}{err}");
    std::fs::remove_dir_all(&no_train).unwrap();
    // Beam search from the command line; a width of 0 is refused.
    let sentences = |report: &serde_json::Value| -> Vec<(String, String)> {
        let p = report["predictions"].as_array().unwrap().iter();
        p.map(|p| (p["file_name"].to_string(), p["sentence"].to_string())).collect()
    };
    let greedy = sentences(&report);
    let (ok, out, err) = ria(&[
        "eval",
        "--weights",
        s(&run.join("model.safetensors")),
        "--data",
        s(&data),
        "--beam",
        "3",
        "--json",
        s(&json),
        "--force",
    ]);
    assert!(ok && out.contains("BLEU-4"), "{out}{err}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["beam"], 3);
    // On this barely trained model a beam of 3 changes the sentences (the greedy ones run
    // on to the length limit): the frames are the same, the sentences are not, so the
    // width is used, not only recorded.
    let beam = sentences(&report);
    assert_eq!(greedy.iter().map(|g| &g.0).collect::<Vec<_>>(), beam.iter().map(|b| &b.0).collect::<Vec<_>>());
    assert!(greedy.iter().zip(&beam).any(|(g, b)| g.1 != b.1), "beam 3 decoded as greedy: {beam:?}");
    let (ok, _, err) =
        ria(&["eval", "--weights", s(&run.join("model.safetensors")), "--data", s(&data), "--beam", "0"]);
    assert!(!ok && err.contains("'0' for '--beam <BEAM>': must be at least 1"), "{err}");

    // Explanations: one figure per image, an HTML report with the labels marked.
    let exp = dir("explain");
    let image = data.join("lastframe/data/synthetic_000001.jpg");
    let (ok, out, err) = ria(&[
        "explain",
        "--weights",
        s(&run.join("model.safetensors")),
        "--data",
        s(&data),
        "--count",
        "3",
        "--out",
        s(&exp),
        s(&image),
    ]);
    assert!(ok, "{out}{err}");
    let html = std::fs::read_to_string(exp.join("report.html")).unwrap();
    assert_eq!(html.matches("<figure>").count(), 4);
    assert!(html.contains("Is the explanation faithful?"), "the labelled images were not audited");
    let pngs: Vec<String> = std::fs::read_dir(&exp)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".png"))
        .collect();
    let per_image = pngs.iter().filter(|n| n.starts_with("000")).count();
    assert_eq!(per_image, 8, "a per-word and a per-reason figure for each of the 4 images: {pngs:?}");
    // The audit's figures: the sanity curve, and each shown counterfactual beside its frame.
    assert!(pngs.contains(&"sanity.png".to_string()), "{pngs:?}");
    let pairs = pngs.iter().filter(|n| n.starts_with("cf_") && n.ends_with("_counterfactual.png")).count();
    assert_eq!(pairs, pngs.iter().filter(|n| n.starts_with("cf_") && n.ends_with("_frame.png")).count());
    assert!(pairs > 0 && html.contains("class=\"pairs\""), "the pairs are drawn and in the report: {pngs:?}");
    assert!(html.contains("Sanity checks") && html.contains("post-hoc"), "the audit's sections are in the report");
    assert_references_stay_inside(&exp);
    assert!(out.contains("synthetic_000001.jpg:"), "{out}");
    let (ok, _, err) = ria(&["explain", "--weights", s(&run.join("model.safetensors")), "--out", s(&exp), s(&image)]);
    assert!(!ok && err.contains("exists: pass --force"), "{err}");
    // A post-hoc method's maps, drawn the same way; an unknown method is refused.
    for method in ["gradcam", "input-x-gradient", "integrated-gradients"] {
        let weights = run.join("model.safetensors");
        let args = ["explain", "--weights", s(&weights), "--out", s(&exp), "--force", "--method", method, s(&image)];
        let (ok, out, err) = ria(&args);
        assert!(ok && out.contains("synthetic_000001.jpg:"), "{method}: {out}{err}");
        let html = std::fs::read_to_string(exp.join("report.html")).unwrap();
        assert!(html.contains(&format!("maps by {method}")), "{method}: the report names its method");
    }
    let (ok, _, err) = ria(&[
        "explain",
        "--weights",
        s(&run.join("model.safetensors")),
        "--out",
        s(&exp),
        "--method",
        "lime",
        s(&image),
    ]);
    assert!(!ok && err.contains("unknown method \"lime\": expected one of attention, gradcam"), "{err}");
    for d in [data, run, exp] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// A copy of a folder tree.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// Every `src="…"` and `href="…"` of the folder's report.html names a file inside the
/// folder that exists, once percent-decoded as a browser does: the report can be moved
/// or sent as it is.
pub fn assert_references_stay_inside(folder: &Path) {
    let html = std::fs::read_to_string(folder.join("report.html")).unwrap();
    let mut count = 0;
    for attr in ["src=\"", "href=\""] {
        for piece in html.split(attr).skip(1) {
            let target = &piece[..piece.find('"').expect("a closed attribute")];
            assert!(
                !target.contains("..") && !target.starts_with('/') && !target.contains(':'),
                "report.html refers outside its folder: {target}"
            );
            assert!(!target.contains(['#', '?', ' ']), "{target} is not percent-encoded");
            let decoded = percent_encoding::percent_decode_str(target).decode_utf8().expect("UTF-8 once decoded");
            assert!(
                folder.join(&*decoded).is_file(),
                "report.html refers to {target}, which is not in {}",
                folder.display()
            );
            count += 1;
        }
    }
    assert!(count > 0, "report.html refers to nothing");
}

/// `ria audit` prints its verdict and writes its figures under the documented keys.
#[test]
fn audit_writes_every_figure_under_its_stable_key() {
    let data = dir("audit-data");
    assert!(ria(&["generate", "--out", s(&data), "--count", "40", "--size", "64x96", "--seed", "3"]).0);
    let run = dir("audit-run");
    // 30 epochs at a high rate: enough for the tiny model to write some reasons (measured:
    // 9 on the 6 test frames), so the pixel interventions have something to test.
    let mut args = vec!["train", "--data", s(&data), "--out", s(&run), "--epochs", "30", "--lr", "0.01"];
    args.extend(["--attention-supervision", "1"]);
    args.extend(TINY);
    let (ok, out, err) = ria(&args);
    assert!(ok, "{out}{err}");
    let json = run.join("audit.json");
    let weights = run.join("model.safetensors");
    // The sanity checks' models: one trained with another seed, one on permuted labels.
    let others = dir("audit-others");
    for (name, extra) in [("reference", &["--seed", "9"][..]), ("permuted", &["--permute-labels"][..])] {
        let out_dir = others.join(name);
        let mut a: Vec<&str> = args.iter().map(|a| if *a == s(&run) { s(&out_dir) } else { a }).collect();
        a.extend(extra);
        let (ok, out, err) = ria(&a);
        assert!(ok, "{name}: {out}{err}");
    }
    let reference = others.join("reference/model.safetensors");
    let permuted = others.join("permuted/model.safetensors");
    let (ok, out, err) = ria(&[
        "audit",
        "--weights",
        s(&weights),
        "--data",
        s(&data),
        "--deletion-steps",
        "3",
        "--json",
        s(&json),
        "--sanity-reference",
        s(&reference),
        "--sanity-label-randomized",
        s(&permuted),
    ]);
    assert!(ok, "{out}{err}");
    assert!(out.contains("sanity checks on 6 frames") && out.contains("Sanity checks"), "{out}");
    assert!(out.contains("masking the cells"), "{out}");
    // Six frames are too few for any verdict (eval/evidence.rs): each says so.
    assert!(out.contains("Cannot judge") && !out.contains("are faithful") && !out.contains("not faithful"), "{out}");
    assert!(out.contains("counterfactuals of 6 frames") && out.contains("Removing a reason's cause"), "{out}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(report["generated_reasons"].as_u64().unwrap() > 0, "the model wrote no reason: nothing was tested");
    assert_eq!(report["interventions"]["masked_pixels"]["count"], report["generated_reasons"]);
    for key in [
        "grounding.pointing",
        "grounding.mass",
        "grounding.per_reason.no lane on the left.pointing",
        "grounding.teacher_forced.pointing",
        "interventions.uniform.reasons_f1",
        "interventions.permuted.reasons_f1",
        "interventions.zero_context.reasons_f1",
        "interventions.masked_pixels.removed",
        "interventions.random_pixels.removed",
        "deletion.attention_auc",
        "deletion.random_auc",
        "counterfactual.collateral_flip_rate",
        "counterfactual.invariance_flip_rate",
    ] {
        let value = key.split('.').fold(&report, |v, k| &v[k]);
        assert!(value.as_f64().is_some_and(f64::is_finite), "{key} is {value}");
    }
    // The grounding, intervention and deletion figures have intervals over frames too.
    for key in [
        "grounding.pointing",
        "grounding.mass",
        "grounding.teacher_forced.mass",
        "interventions.uniform.f1_drop",
        "interventions.masked_pixels.removed",
        "interventions.random_pixels.removed",
        "deletion.attention_auc",
        "deletion.random_auc",
    ] {
        let (path, last) = key.rsplit_once('.').unwrap();
        let parent = path.split('.').fold(&report, |v, k| &v[k]);
        let v = parent[last].as_f64().unwrap();
        let ci = parent[format!("{last}_ci95")].as_array().unwrap_or_else(|| panic!("{key}_ci95"));
        let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
        assert!(lo <= v + 1e-9 && v <= hi + 1e-9 && lo <= hi, "{key} {v} outside {lo}–{hi}");
    }
    // Each counterfactual figure has its interval beside it, holding it; a figure with
    // nothing to measure (no reason of that class generated) is null with no interval.
    let cf = &report["counterfactual"];
    for key in ["flip_rate", "collateral_flip_rate", "invariance_flip_rate", "log_prob_drop", "attention_spearman"] {
        match (cf[key].as_f64(), cf[format!("{key}_ci95")].as_array()) {
            (Some(v), Some(ci)) => {
                let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
                assert!(lo <= v + 1e-12 && v <= hi + 1e-12, "{key} {v} outside {lo}–{hi}");
            }
            (v, ci) => assert!(v.is_none() && ci.is_none(), "{key}: {v:?} with {ci:?}"),
        }
        assert!(cf[format!("{key}_count")].is_u64(), "{key}_count");
    }
    assert!(cf["per_reason"]["no lane on the left"]["flip_rate_count"].is_u64());
    // The method comparison: every method under its key with every figure.
    for method in ["attention", "gradcam", "input_x_gradient", "integrated_gradients"] {
        for figure in ["pointing", "mass", "deletion_auc", "insertion_auc", "counterfactual_spearman"] {
            let m = &report["methods"][method];
            assert!(m.get(figure).is_some() && m.get(format!("{figure}_ci95")).is_some(), "methods.{method}.{figure}");
        }
        let deletion = report["methods"][method]["deletion_auc"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&deletion), "{method}: deletion AUC {deletion}");
    }
    assert_eq!(report["methods"]["frames"], 6);
    // The sanity checks: the cascade from the decoder's top to the encoder's stem, the
    // label-randomized model and the reference, and a judgement against the band.
    let sanity = &report["sanity"];
    let stages: Vec<&str> = sanity["stages"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert_eq!(stages.first(), Some(&"decoder_output_and_attention"));
    assert_eq!(stages.last(), Some(&"label_randomized"));
    assert!(stages.contains(&"encoder_features_0"), "{stages:?}");
    for stage in &stages {
        assert!(
            sanity[stage]["spearman"].is_number() || sanity[stage]["spearman"].is_null(),
            "sanity.{stage}.spearman"
        );
        assert!(sanity[stage].get("ssim_ci95").is_some() && sanity[stage].get("top_cell").is_some(), "sanity.{stage}");
    }
    assert!(sanity["references"][0]["spearman"].is_number());
    assert!(sanity["passes"].is_null(), "6 frames: the sanity checks neither pass nor fail");
    // A reference that cannot be read is named.
    let (ok, _, err) = ria(&[
        "audit",
        "--weights",
        s(&weights),
        "--data",
        s(&data),
        "--sanity-reference",
        s(&run.join("model.safetensors")).replace("audit-run", "nowhere").as_str(),
    ]);
    assert!(!ok && err.contains("nowhere"), "{err}");
    std::fs::remove_dir_all(&others).unwrap();
    assert_eq!(report["faithfulness"], "cannot judge");
    // A frame that is not its stored scene re-rendered is refused, by name.
    let frame = data.join("lastframe/data/synthetic_000039.jpg");
    let mut bytes = std::fs::read(&frame).unwrap();
    let last = bytes.len() - 3;
    bytes[last] ^= 1;
    std::fs::write(&frame, bytes).unwrap();
    let (ok, _, err) = ria(&["audit", "--weights", s(&weights), "--data", s(&data)]);
    assert!(!ok && err.contains("synthetic_000039.jpg") && err.contains("regenerate"), "{err}");
    assert_eq!(report["deletion"]["fractions"].as_array().unwrap().len(), 4);
    let (ok, _, err) = ria(&["audit", "--weights", s(&weights), "--data", s(&data), "--deletion-steps", "0"]);
    assert!(!ok && err.contains("'0' for '--deletion-steps <DELETION_STEPS>': must be at least 1"), "{err}");
    // Supervision needs masks: without them the run is refused before it trains.
    std::fs::remove_dir_all(data.join("masks")).unwrap();
    let fresh = dir("audit-refused");
    let (ok, _, err) = ria(&args.iter().map(|a| if *a == s(&run) { s(&fresh) } else { a }).collect::<Vec<_>>());
    assert!(!ok && err.contains("--attention-supervision needs reason masks"), "{err}");
    assert!(!fresh.exists(), "a refused run left {} behind", fresh.display());
    for d in [data, run] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn bad_settings_are_refused_with_a_clear_message() {
    let data = dir("bad-data");
    assert!(ria(&["generate", "--out", s(&data), "--count", "6", "--size", "64x96"]).0);
    let out = dir("bad-run");
    let cases: [(&[&str], &str); 7] = [
        (&["--batch-size", "0"], "'0' for '--batch-size <BATCH_SIZE>': must be at least 1"),
        (&["--batch-size", "-3"], "'-3' for '--batch-size <BATCH_SIZE>': must be at least 1"),
        (&["--epochs", "0"], "'0' for '--epochs <EPOCHS>': must be at least 1"),
        (&["--lr", "-0.1"], "--lr -0.1: the learning rate must be positive"),
        (&["--arch", "vgg"], "unknown architecture \"vgg\""),
        (&["--optimizer", "rmsprop"], "'rmsprop' for '--optimizer <OPTIMIZER>': unknown variant `rmsprop`, expected one of `sgd`, `adam`, `adamw`"),
        (&["--size", "10x10"], "expected HEIGHTxWIDTH"),
    ];
    for (extra, expect) in cases {
        let mut args = vec!["train", "--data", s(&data), "--out", s(&out)];
        args.extend(extra);
        let (ok, _, err) = ria(&args);
        assert!(!ok && err.contains(expect), "{extra:?}: {err}");
    }
    let (ok, _, err) = ria(&["train", "--data", "/no/such/folder", "--out", s(&out), "--force"]);
    assert!(!ok && err.contains("/no/such/folder/train_25k_images_actions.json: missing"), "{err}");
    assert!(!out.exists(), "a run refused for its data left {} behind", out.display());
    let (ok, _, err) = ria(&["train", "--data", "/no/such/folder", "--out", s(&out)]);
    assert!(!ok && !err.contains("not empty"), "the refused run blocked the next one: {err}");
    let (ok, _, err) = ria(&["eval", "--weights", "/no/model.safetensors", "--data", s(&data)]);
    assert!(!ok && err.contains("/no/model.safetensors"), "{err}");
    let (ok, _, err) = ria(&["generate", "--out", s(&data), "--count", "6"]);
    assert!(!ok && err.contains("not empty: pass --force"), "{err}");
    std::fs::remove_dir_all(&data).unwrap();
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_frozen_encoder_trains_the_decoder_alone_on_cached_features() {
    let data = dir("frozen-data");
    assert!(ria(&["generate", "--out", s(&data), "--count", "30", "--size", "64x96", "--seed", "8"]).0);
    let tensors = |run: &Path| -> Vec<(String, Vec<f32>)> {
        ria::weights::read_tensors(&run.join("model.safetensors"))
            .unwrap()
            .into_iter()
            .map(|(n, t)| (n, t.data))
            .collect()
    };
    let mut runs = Vec::new();
    for epochs in ["1", "2"] {
        let run = dir(&format!("frozen-{epochs}"));
        let mut args = vec!["train", "--data", s(&data), "--out", s(&run), "--epochs", epochs, "--freeze-encoder"];
        args.extend(TINY);
        let (ok, out, err) = ria(&args);
        assert!(ok, "{out}{err}");
        assert!(err.contains("feature cache:"), "{err}");
        assert!(run.join("cache/train_00000.safetensors").is_file(), "no feature shard");
        runs.push(run);
    }
    let (one, two) = (tensors(&runs[0]), tensors(&runs[1]));
    let mut decoder_moved = false;
    for ((name, a), (_, b)) in one.iter().zip(&two) {
        if name.starts_with("encoder.") {
            assert_eq!(a, b, "{name} changed although the encoder is frozen");
        } else if a != b {
            decoder_moved = true;
        }
    }
    assert!(decoder_moved, "the decoder did not train");
    for d in runs.into_iter().chain([data]) {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// With a frozen encoder the attention targets come from the feature cache: they must be
/// the ones read from the mask files, frame for frame.
#[test]
fn the_feature_cache_holds_the_attention_targets_the_masks_give() {
    use ria::data::bddoia::{load_split, LoadOptions, MissingImages, Sample};
    use ria::data::loader::load_masks;
    use ria::data::masks::{batch_targets, ReasonMasks};
    use ria::data::reasons::{ReasonSet, Vocabulary};
    use ria::models::{EncoderConfig, RiaModel};
    let data = dir("cache-targets");
    assert!(ria(&["generate", "--out", s(&data), "--count", "24", "--size", "64x96", "--seed", "4"]).0);
    let opts = LoadOptions { set: ReasonSet::Six, missing_images: MissingImages::Fail, require_reason: false };
    let samples = load_split(&data, "train", &opts).unwrap().samples;
    let vocab = Vocabulary::new(ReasonSet::Six);
    let encoder = EncoderConfig::from_arch("mobilenet_v2", Some(0.25), Some(1)).unwrap();
    let cfg = common::six_reason_config(encoder, 8, 4, false, (64, 96));
    let mut store = ria::params::ParamStore::<f32>::new();
    let model = RiaModel::new(&mut store, cfg, &mut ria::rng::Rng::new(1));
    let cache_dir = data.join("cache");
    let mut log = Vec::new();
    let cache = ria::train::cache::FeatureCache::build(
        &cache_dir,
        "train",
        &model,
        &mut store,
        &samples,
        5,
        Some(&vocab),
        (0, 1),
        &mut log,
    )
    .unwrap();
    let idx = [3usize, 0, 7];
    let (regions, targets) = cache.features(&idx).unwrap();
    assert_eq!(regions.shape.dims(), &[3, 6, model.cfg.encoder.feature_dim()]);
    let refs: Vec<&Sample> = idx.iter().map(|&i| &samples[i]).collect();
    let masks = load_masks(&refs).unwrap();
    let masks: Vec<Option<&ReasonMasks>> = masks.iter().map(Option::as_ref).collect();
    let direct = batch_targets(&masks, ReasonSet::Six, 6, model.cfg.feature_size());
    let targets = targets.expect("the cache was built with targets");
    assert_eq!(targets.data, direct.data);
    assert!(targets.data.iter().any(|&v| v > 0.0), "no frame has a mask: the test compares nothing");
    std::fs::remove_dir_all(data).unwrap();
}

/// `ria gradcheck --weights W --data DIR`: a checkpoint's training loss (here with the
/// attention penalty and supervision) passes; the same check with a planted fault, the
/// analytic gradient of one tensor 1 % off as a wrong backward would make it, fails and
/// names that tensor.
#[test]
fn gradcheck_of_a_checkpoint_passes_and_catches_a_wrong_backward() {
    use ria::data::bddoia::{load_split, LoadOptions, MissingImages};
    use ria::data::reasons::{ReasonSet, Vocabulary};
    use ria::models::{EncoderConfig, RiaModel};
    use ria::train::check::{check_model_gradients, CheckOptions, LossSettings};
    let data = dir("gradcheck-data");
    assert!(ria(&["generate", "--out", s(&data), "--count", "16", "--size", "64x96", "--seed", "6"]).0);
    let vocab = Vocabulary::new(ReasonSet::Six);
    let encoder = EncoderConfig::from_arch("mobilenet_v2", Some(0.25), Some(1)).unwrap();
    let cfg = common::six_reason_config(encoder, 8, 4, true, (64, 96));
    let mut store = ria::params::ParamStore::<f32>::new();
    let model = RiaModel::new(&mut store, cfg, &mut ria::rng::Rng::new(2));
    let run = dir("gradcheck-run");
    std::fs::create_dir_all(&run).unwrap();
    let weights = run.join("model.safetensors");
    model.save(&store, &weights).unwrap();
    let config = run.join("config.json");
    std::fs::write(&config, r#"{"attention_reg": 0.5, "attention_supervision": 1.0}"#).unwrap();

    let (ok, out, err) = ria(&["gradcheck", "--weights", s(&weights), "--data", s(&data), "--coords", "2"]);
    assert!(ok, "{out}{err}");
    assert!(out.contains("attention supervision λ 1") && out.contains("passed"), "{out}");
    assert!(out.contains("decoder.lstm.weight_hh") && out.contains("input images"), "{out}");
    assert!(!err.contains('\r'), "progress with carriage returns into a log that is no terminal: {err:?}");

    let opts = LoadOptions { set: ReasonSet::Six, missing_images: MissingImages::Fail, require_reason: false };
    let samples = load_split(&data, "train", &opts).unwrap().samples;
    let batch: Vec<_> = samples.iter().take(2).collect();
    let settings =
        LossSettings::of(ria::train::config::TrainConfig::merge(Some(&config), serde_json::json!({})).unwrap());
    let (model, store) = RiaModel::load_as::<f64>(&weights).unwrap();
    let check = |fault: Option<(String, f64)>| {
        let opts = CheckOptions { coords: 2, fault };
        let mut rng = ria::rng::Rng::new(3);
        check_model_gradients(&model, store.clone(), &batch, &vocab, &settings, &opts, &mut rng, &mut |_| {}).unwrap()
    };
    // At initialization some of a small MobileNetV2's units sit exactly on a ReLU6
    // kink; held on their pieces, no coordinate is lost to one.
    let clean = check(None);
    assert!(clean.passed());
    assert!(clean.tensors.iter().all(|t| t.count("kink") == 0), "a coordinate at a kink not held");
    // The encoder tensor to break: the judged one with the largest gradient.
    let encoder_tensor = clean
        .tensors
        .iter()
        .filter(|t| t.name.starts_with("encoder.") && t.max_rel_error.is_some())
        .max_by(|a, b| a.largest_gradient.total_cmp(&b.largest_gradient))
        .expect("some encoder tensor is judged")
        .name
        .clone();
    for tensor in ["decoder.lstm.weight_hh", encoder_tensor.as_str(), "input images"] {
        let planted = check(Some((tensor.to_string(), 1.01)));
        assert!(!planted.passed(), "a 1 % error in {tensor} went unnoticed: {:.2e}", planted.max_rel_error);
        assert_eq!(planted.worst, tensor);
        // The sweep's shortcut (the differences reused, the analytic values scaled)
        // gives the planted check's verdict and error, bit for bit.
        let reused = clean.with_fault(tensor, 1.01);
        assert_eq!((reused.passed(), &reused.worst), (false, &planted.worst));
        assert_eq!(reused.max_rel_error.to_bits(), planted.max_rel_error.to_bits());
    }
    let sweep = clean.fault_sweep(0.01);
    assert!(sweep.missed.is_empty() && sweep.caught > 0, "{sweep:?}");
    std::fs::remove_dir_all(data).unwrap();
    std::fs::remove_dir_all(run).unwrap();
}

/// A ResNet's training loss (ReLUs, a max-pool, residual sums with their ReLU): the
/// check holds every kink, passes with no coordinate lost to one, and a 1 % fault in any
/// tensor it judges fails it.
#[test]
fn gradcheck_holds_a_resnets_kinks_and_catches_a_fault_in_every_judged_tensor() {
    use ria::data::bddoia::{load_split, LoadOptions, MissingImages};
    use ria::data::reasons::{ReasonSet, Vocabulary};
    use ria::models::RiaModel;
    use ria::train::check::{check_model_gradients, CheckOptions, LossSettings};
    let data = dir("gradcheck-resnet-data");
    assert!(ria(&["generate", "--out", s(&data), "--count", "8", "--size", "64x96", "--seed", "9"]).0);
    let vocab = Vocabulary::new(ReasonSet::Six);
    let cfg = common::six_reason_config(common::small_encoder_configs()[0], 8, 4, true, (64, 96));
    let mut store = ria::params::ParamStore::<f64>::new();
    let model = RiaModel::new(&mut store, cfg, &mut ria::rng::Rng::new(4));
    let opts = LoadOptions { set: ReasonSet::Six, missing_images: MissingImages::Fail, require_reason: false };
    let samples = load_split(&data, "train", &opts).unwrap().samples;
    let batch: Vec<_> = samples.iter().take(2).collect();
    let settings = LossSettings::of(ria::train::config::TrainConfig::default());
    let opts = CheckOptions { coords: 2, fault: None };
    let mut rng = ria::rng::Rng::new(5);
    let check = check_model_gradients(&model, store, &batch, &vocab, &settings, &opts, &mut rng, &mut |_| {}).unwrap();
    assert!(check.passed(), "largest error {:.2e} in {}", check.max_rel_error, check.worst);
    assert!(check.held_kinks > 0 && check.tensors.iter().all(|t| t.count("kink") == 0));
    let sweep = check.fault_sweep(0.01);
    assert!(sweep.missed.is_empty(), "1 % faults passed in {:?}", sweep.missed);
    assert!(sweep.caught >= check.tensors.len() / 2, "{sweep:?}");
    std::fs::remove_dir_all(data).unwrap();
}

/// `ria reproduce` end to end on synthetic data with small encoders: three runs, the
/// table beside the paper's figures, the JSON and the figure; interrupted, it continues
/// where it stopped and ends with the weights an uninterrupted reproduction gives.
#[test]
fn reproduce_trains_the_three_rows_and_continues_after_an_interruption() {
    use ria::reproduce::{reproduce, ReproduceConfig, TABLE2};
    use std::sync::atomic::AtomicBool;
    let data = dir("reproduce-data");
    assert!(ria(&["generate", "--out", s(&data), "--count", "40", "--size", "64x96", "--seed", "8"]).0);
    let settings = dir("reproduce-settings.json");
    std::fs::write(
        &settings,
        r#"{"depth": 1, "image_h": 64, "image_w": 96, "hidden": 12, "embed": 8, "epochs": 2, "batch_size": 8,
            "optimizer": "adam", "lr": 0.003, "mobilenet_v2": {"width": 0.25}, "resnet50": {"width": 8}}"#,
    )
    .unwrap();
    let out = dir("reproduce-out");
    let (ok, stdout, err) = ria(&[
        "reproduce",
        "--data",
        s(&data),
        "--out",
        s(&out),
        "--config",
        s(&settings),
        "--audit-count",
        "6",
        "--seeds",
        "2",
        "--bootstrap",
        "200",
    ]);
    assert!(ok, "{stdout}{err}");
    for row in TABLE2 {
        assert!(stdout.contains(row.name), "{stdout}");
        assert!(stdout.contains(&format!("{:.3}", row.figures[1])), "the paper's F1 of {} is not shown", row.name);
    }
    // The baselines come first, then the rows over seeds, then the paired comparisons.
    let (b, m, c) = (
        stdout.find("best constant").unwrap(),
        stdout.find("mean ± std over 2 seeds").unwrap(),
        stdout.find("paired comparisons").unwrap(),
    );
    assert!(b < m && m < c, "{stdout}");
    assert!(out.join("curves.png").is_file());
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("reproduce.json")).unwrap()).unwrap();
    assert!(report["baselines"]["best_constant"]["reasons"]["f1"].is_number());
    assert_eq!(report["comparisons"].as_array().unwrap().len(), 3);
    for (row, paper) in report["rows"].as_array().unwrap().iter().zip(TABLE2) {
        let evals: Vec<serde_json::Value> = row["runs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                let path = std::path::PathBuf::from(r.as_str().unwrap()).join("eval.json");
                serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
            })
            .collect();
        assert_eq!(evals.len(), 2);
        assert_eq!(row["seeds"], serde_json::json!([2022, 2023]));
        let f1s: Vec<f64> = evals.iter().map(|e| e["reasons"]["f1"].as_f64().unwrap()).collect();
        assert_eq!(row["per_seed"][1][1].as_f64(), Some(f1s[1]));
        assert!((row["ours"][1].as_f64().unwrap() - (f1s[0] + f1s[1]) / 2.0).abs() < 1e-12);
        let sd = (f1s[0] - f1s[1]).abs() / 2f64.sqrt();
        assert!((row["ours_std"][1].as_f64().unwrap() - sd).abs() < 1e-12, "{row}");
        let ci = row["ours_ci95"][1].as_array().unwrap();
        let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
        assert!(lo <= row["ours"][1].as_f64().unwrap() + 1e-9 && row["ours"][1].as_f64().unwrap() <= hi + 1e-9);
        assert_eq!(row["paper_inside"][1].as_bool(), Some(lo <= paper.figures[1] && paper.figures[1] <= hi));
        let diff = row["difference"][3].as_f64().unwrap();
        assert!((diff - (row["ours"][3].as_f64().unwrap() - paper.figures[3])).abs() < 1e-12);
        assert!(evals[0]["reasons"]["f1_ci95"].is_array() && evals[0]["baselines"]["all_true"].is_object());
        assert_eq!(row["epochs"], 2);
        assert!(row["audit"]["images"] == 6, "{row}");
        let run = std::path::PathBuf::from(row["runs"][0].as_str().unwrap());
        let config: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
        assert_eq!(config["arch"], paper.arch);
        assert_eq!(config["gate"], paper.gate);
        assert_eq!(config["freeze_encoder"], true);
        assert!(!run.join("../seed-2023/audit.json").exists(), "only the first seed's run is audited");
    }
    // A second call finds everything done and trains nothing.
    let (ok, _, err) =
        ria(&["reproduce", "--data", s(&data), "--out", s(&out), "--config", s(&settings), "--seeds", "2"]);
    assert!(ok && !err.contains("epoch 1/2"), "{err}");
    // Interrupted at its first step, then run again: the same weights.
    let again = dir("reproduce-again");
    let cfg = ReproduceConfig {
        data: data.clone(),
        out: again.clone(),
        resnet50: None,
        mobilenet_v2: None,
        fine_tune: false,
        settings: Some(settings.clone()),
        audit_count: 0,
        seeds: 1,
        bootstrap: 0,
        force: false,
    };
    let mut log = Vec::new();
    assert!(reproduce(&cfg, &AtomicBool::new(true), &mut log).unwrap().is_none());
    assert!(again.join(TABLE2[0].slug).join("seed-2022/state.safetensors").is_file());
    let done = reproduce(&cfg, &AtomicBool::new(false), &mut log).unwrap().expect("finished");
    assert_eq!(done.rows.len(), 3);
    assert!(String::from_utf8_lossy(&log).contains("continuing the run where it stopped"));
    for row in TABLE2 {
        let a = std::fs::read(out.join(row.slug).join("seed-2022/model.safetensors")).unwrap();
        let b = std::fs::read(again.join(row.slug).join("seed-2022/model.safetensors")).unwrap();
        assert!(a == b, "{}: the interrupted reproduction ended with other weights", row.name);
    }
    // Other data, or other settings, into the same folder: refused before anything runs,
    // naming what differs, never printed under the new label; --force recomputes.
    let other = dir("reproduce-other-data");
    assert!(ria(&["generate", "--out", s(&other), "--count", "30", "--size", "64x96", "--seed", "9"]).0);
    let before = std::fs::read(out.join("reproduce.json")).unwrap();
    let again_with = |data: &Path, settings: &Path, extra: &[&str]| {
        let base = ["reproduce", "--data", s(data), "--out", s(&out), "--config", s(settings), "--seeds", "2"];
        ria(&[&base[..], &["--audit-count", "0", "--bootstrap", "0"], extra].concat())
    };
    let (ok, stdout, err) = again_with(&other, &settings, &[]);
    assert!(!ok && err.contains("computed for other data, data labels: pass --force"), "{err}");
    assert!(!stdout.contains("Table 2"), "{stdout}");
    let lr = dir("reproduce-lr.json");
    let text = std::fs::read_to_string(&settings).unwrap().replace("0.003", "0.002");
    std::fs::write(&lr, text).unwrap();
    let (ok, _, err) = again_with(&data, &lr, &[]);
    assert!(!ok && err.contains("computed for other lr: pass --force"), "{err}");
    assert_eq!(std::fs::read(out.join("reproduce.json")).unwrap(), before, "nothing was written");
    let (ok, stdout, err) = again_with(&other, &settings, &["--force"]);
    assert!(ok && err.contains("recomputing it") && err.contains("epoch 2/2"), "{stdout}{err}");
    let (ok, _, err) = again_with(&other, &settings, &[]);
    assert!(ok && !err.contains("epoch 1/2"), "the recomputed runs are reused: {err}");
    std::fs::remove_dir_all(&other).unwrap();

    // One reproduction writes a folder at a time: a second is refused while one holds it.
    let held = ria::train::lock::FolderLock::acquire(&again).unwrap();
    let err = reproduce(&cfg, &AtomicBool::new(false), &mut Vec::new()).unwrap_err().to_string();
    assert!(err.contains("is in use by ria (pid") && err.contains("one run writes a folder at a time"), "{err}");
    drop(held);
    // Settings that do not fit an encoder are refused before anything runs.
    let bad = dir("reproduce-bad.json");
    std::fs::write(&bad, r#"{"width": 0.25}"#).unwrap();
    let (ok, _, err) = ria(&["reproduce", "--data", s(&data), "--out", s(&dir("reproduce-bad")), "--config", s(&bad)]);
    assert!(!ok && err.contains("ResNet") && err.contains("width"), "{err}");
    for d in [data, out, again] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// `ria eval` says how many listed images were missing and skipped, as training does,
/// and with --strict-images refuses the first one by name; an existing --json file is
/// refused (eval, inspect, baselines) unless --force.
#[test]
fn eval_reports_skipped_images_and_accepts_strict_images() {
    let data = dir("eval-missing");
    let (ok, out, err) = ria(&["generate", "--out", s(&data), "--count", "30", "--size", "64x96", "--seed", "3"]);
    assert!(ok, "{out}{err}");
    let test: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("test_25k_images_reasons.json")).unwrap()).unwrap();
    let names: Vec<String> =
        test.as_array().unwrap().iter().map(|r| r["file_name"].as_str().unwrap().to_string()).collect();
    assert!(names.len() >= 4, "{names:?}");
    for name in &names[..2] {
        std::fs::remove_file(data.join("lastframe/data").join(name)).unwrap();
    }
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/demo.safetensors");
    let args = ["eval", "--weights", s(&weights), "--data", s(&data), "--bootstrap", "0"];
    let (ok, out, err) = ria(&args);
    assert!(ok, "{out}{err}");
    assert!(
        err.contains(&format!("test split: {} frames", names.len() - 2)) && err.contains("2 listed images missing"),
        "{err}"
    );
    let (ok, _, err) = ria(&[&args[..], &["--strict-images"]].concat());
    assert!(!ok && err.contains(&names[0]) && err.contains("missing"), "{err}");
    // A --json file that exists is the user's: refused before any work, unless --force.
    let json = data.join("mine.json");
    std::fs::write(&json, "mine").unwrap();
    for command in [&args[..], &["inspect", s(&weights)], &["baselines", "--data", s(&data)]] {
        let (ok, _, err) = ria(&[command, &["--json", s(&json)]].concat());
        assert!(!ok && err.contains("mine.json exists: pass --force"), "{command:?}: {err}");
        assert_eq!(std::fs::read_to_string(&json).unwrap(), "mine");
    }
    let (ok, out, err) = ria(&[&args[..], &["--json", s(&json), "--force"]].concat());
    assert!(ok && std::fs::read_to_string(&json).unwrap().starts_with('{'), "{out}{err}");
    std::fs::remove_dir_all(&data).unwrap();
}

/// A new run refused at set-up leaves nothing behind: a missing --weights file, weights
/// of another architecture and a corrupt frame are each found before the first write,
/// so the folder is as it was (absent, or empty) and the corrected command runs.
#[test]
fn a_refused_run_leaves_nothing_behind() {
    let data = dir("refused-data");
    let (ok, out, err) = ria(&["generate", "--out", s(&data), "--count", "12", "--size", "64x96", "--seed", "4"]);
    assert!(ok, "{out}{err}");
    let absent = dir("refused-run");
    let empty = dir("refused-empty");
    std::fs::create_dir_all(&empty).unwrap();
    let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/demo.safetensors");
    let train = |out: &Path, extra: &[&str]| {
        let mut args = vec!["train", "--data", s(&data), "--out", s(out), "--epochs", "1"];
        args.extend(TINY);
        args.extend(extra);
        ria(&args)
    };
    let cases: [(&[&str], &str); 2] = [
        (&["--weights", "/no/such/init.safetensors"], "init.safetensors"),
        (&["--weights", s(&demo)], "demo.safetensors"),
    ];
    for (extra, named) in cases {
        for out in [&absent, &empty] {
            let (ok, _, err) = train(out, extra);
            assert!(!ok && err.contains(named), "{extra:?}: {err}");
            assert!(!absent.exists(), "{extra:?}: the refused run left {}", absent.display());
            assert_eq!(
                std::fs::read_dir(&empty).unwrap().count(),
                0,
                "{extra:?}: the refused run wrote into the folder"
            );
        }
    }
    // A corrupt frame (a JPEG cut short) is found before anything is written.
    let labels = std::fs::read_to_string(data.join("train_25k_images_reasons.json")).unwrap();
    let labels: serde_json::Value = serde_json::from_str(&labels).unwrap();
    let frame = data.join("lastframe/data").join(labels[0]["file_name"].as_str().unwrap());
    let bytes = std::fs::read(&frame).unwrap();
    std::fs::write(&frame, &bytes[..bytes.len() / 2]).unwrap();
    let name = frame.file_name().unwrap().to_str().unwrap().to_string();
    let (ok, _, err) = train(&absent, &[]);
    assert!(!ok && err.contains(&name) && err.contains("truncated"), "{err}");
    assert!(!absent.exists(), "the refused run left {}", absent.display());
    std::fs::write(&frame, &bytes).unwrap();
    let (ok, out, err) = train(&absent, &[]);
    assert!(ok, "the corrected command runs: {out}{err}");
    for d in [&data, &absent, &empty] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// The feature cache is keyed by everything that made it: a run retrained into the same
/// folder with another encoder recomputes every shard and says why, giving the weights
/// of a fresh run with those settings; the same settings again reuse the shards; a frame
/// file that changed recomputes its shard.
#[test]
fn a_stale_feature_cache_is_recomputed_and_says_why() {
    let data = dir("stale-cache-data");
    assert!(ria(&["generate", "--out", s(&data), "--count", "30", "--size", "64x96", "--seed", "9"]).0);
    let (run, fresh) = (dir("stale-cache-run"), dir("stale-cache-fresh"));
    let train = |out: &Path, width: &str, seed: &str| {
        let mut args =
            vec!["train", "--data", s(&data), "--out", s(out), "--epochs", "1", "--freeze-encoder", "--force"];
        args.extend(TINY.chunks(2).filter(|f| f[0] != "--width").flatten());
        args.extend(["--width", width, "--seed", seed]);
        let (ok, out, err) = ria(&args);
        assert!(ok, "{out}{err}");
        err
    };
    let err = train(&run, "0.35", "2022");
    assert!(err.contains("(21 computed now)"), "{err}");
    let err = train(&run, "0.5", "5");
    assert!(err.contains("was made for another encoder: recomputing it") && err.contains("(21 computed now)"), "{err}");
    train(&fresh, "0.5", "5");
    let model = |d: &Path| std::fs::read(d.join("model.safetensors")).unwrap();
    assert!(model(&run) == model(&fresh), "the retrained run differs from a fresh one with the same settings");
    let shard = |d: &Path| std::fs::read(d.join("cache/train_00000.safetensors")).unwrap();
    assert!(shard(&run) == shard(&fresh), "the recomputed shard differs from a fresh one");
    let err = train(&run, "0.5", "5");
    assert!(err.contains("(0 computed now)") && !err.contains("recomputing"), "the same settings reuse it: {err}");
    // A frame file rewritten (new bytes, so a new size or time) recomputes its shard.
    let labels = std::fs::read_to_string(data.join("train_25k_images_reasons.json")).unwrap();
    let labels: serde_json::Value = serde_json::from_str(&labels).unwrap();
    let frame = data.join("lastframe/data").join(labels[0]["file_name"].as_str().unwrap());
    let img = image::open(&frame).unwrap().to_rgb8();
    std::thread::sleep(std::time::Duration::from_millis(20));
    img.save_with_format(&frame, image::ImageFormat::Jpeg).unwrap();
    let err = train(&run, "0.5", "5");
    assert!(err.contains("made for another files: recomputing it"), "{err}");
    // Each part of a frame's key alone: its time (the same bytes), then its size (the
    // time put back).
    let set_time =
        |t: std::time::SystemTime| std::fs::File::options().write(true).open(&frame).unwrap().set_modified(t).unwrap();
    let time = std::fs::metadata(&frame).unwrap().modified().unwrap();
    set_time(time + std::time::Duration::from_secs(1));
    let err = train(&run, "0.5", "5");
    assert!(err.contains("made for another files: recomputing it"), "a new time alone: {err}");
    let time = std::fs::metadata(&frame).unwrap().modified().unwrap();
    let size = std::fs::metadata(&frame).unwrap().len();
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 40).encode_image(&img).unwrap();
    assert_ne!(jpeg.len() as u64, size);
    std::fs::write(&frame, &jpeg).unwrap();
    set_time(time);
    let err = train(&run, "0.5", "5");
    assert!(err.contains("made for another files: recomputing it"), "a new size alone: {err}");
    for d in [&data, &run, &fresh] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

//! The `ria` binary as a user runs it.

use super::common;

use common::{fresh_dir, ria, s};

#[test]
fn gradcheck_prints_a_passing_row_for_every_op_and_block() {
    let (ok, stdout, stderr) = ria(&["gradcheck", "--cases", "2"]);
    assert!(ok, "gradcheck failed:\n{stdout}\n{stderr}");
    for kind in ria::gradcheck::all_checks() {
        let row = stdout
            .lines()
            .find(|l| l.starts_with(kind.name) && l[kind.name.len()..].starts_with(' '))
            .unwrap_or_else(|| panic!("no row for {}:\n{stdout}", kind.name));
        assert!(row.contains(" pass "), "row for {} does not pass: {row}", kind.name);
    }
    assert!(stdout.contains("all passed"));
}

#[test]
fn gradcheck_refuses_zero_cases_and_unknown_filters() {
    let (ok, _, stderr) = ria(&["gradcheck", "--cases", "0"]);
    assert!(!ok && stderr.contains("--cases must be at least 1"), "{stderr}");
    let (ok, _, stderr) = ria(&["gradcheck", "--only", "no such op"]);
    assert!(!ok && stderr.contains("no check's name contains"), "{stderr}");
    let (ok, _, stderr) = ria(&["--threads", "0", "gradcheck"]);
    assert!(!ok && stderr.contains("--threads (or RIA_THREADS) must be at least 1"), "{stderr}");
}

#[test]
fn summary_totals_match_torchvision() {
    let (ok, stdout, stderr) = ria(&["summary", "--arch", "resnet50", "--input", "224x224"]);
    assert!(ok, "{stderr}");
    // torchvision.models.resnet50 has 25,557,032 parameters; fc holds 2,049,000 of them.
    assert!(stdout.contains("total parameters: 23,508,032"), "{stdout}");
    assert!(stdout.contains("layer4.2.conv3"), "every layer has a row");
    assert!(stdout.contains("output: [1, 2048, 7, 7] → 49 regions of 2048 features"), "{stdout}");
    let (ok, stdout, stderr) = ria(&["summary", "--arch", "mobilenet_v2", "--input", "180x320"]);
    assert!(ok, "{stderr}");
    // torchvision.models.mobilenet_v2: 3,504,872 parameters; classifier.1 holds 1,281,000.
    assert!(stdout.contains("total parameters: 2,223,872"), "{stdout}");
    assert!(stdout.contains("output: [1, 1280, 6, 10] → 60 regions of 1280 features"), "{stdout}");
}

#[test]
fn summary_refuses_bad_arguments() {
    for (args, expect) in [
        (&["summary", "--arch", "vgg16"][..], "unknown architecture \"vgg16\""),
        (&["summary", "--input", "180"], "expected HEIGHTxWIDTH"),
        (&["summary", "--input", "0x320"], "expected HEIGHTxWIDTH"),
        (&["summary", "--arch", "mobilenet_v2", "--width=-1"], "width multiplier"),
        (&["summary", "--depth", "0"], "--depth must be at least 1"),
    ] {
        let (ok, _, stderr) = ria(args);
        assert!(!ok && stderr.contains(expect), "{args:?}: {stderr}");
    }
}

#[test]
fn trace_writes_every_named_value_and_keeps_existing_files() {
    use ria::models::seeded::apply_seeded_weights;
    use ria::models::{EncoderConfig, ResNetConfig, RiaModel};
    let dir = std::env::temp_dir().join(format!("ria-trace-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let encoder = EncoderConfig::ResNet(ResNetConfig { layers: [1, 1, 1, 1], width: 4, output_stride: 32 });
    let cfg = common::six_reason_config(encoder, 8, 4, true, (64, 96));
    let mut store = ria::params::ParamStore::<f32>::new();
    let model = RiaModel::new(&mut store, cfg, &mut ria::rng::Rng::new(0));
    apply_seeded_weights(&mut store);
    let weights = dir.join("model.safetensors");
    model.save(&store, &weights).unwrap();
    let image = dir.join("frame.png");
    image::RgbImage::from_fn(200, 120, |x, y| image::Rgb([(x % 256) as u8, (y * 2 % 256) as u8, 90]))
        .save(&image)
        .unwrap();
    let out = dir.join("trace.safetensors");
    let args = [
        "trace",
        "--weights",
        weights.to_str().unwrap(),
        "--image",
        image.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--max-len",
        "4",
    ];
    let (ok, stdout, stderr) = ria(&args);
    assert!(ok, "{stdout}\n{stderr}");
    let names: Vec<String> = ria::weights::read_tensors(&out).unwrap().into_iter().map(|(n, _)| n).collect();
    for name in [
        "input",
        "encoder.conv1",
        "encoder.bn1",
        "encoder.maxpool",
        "encoder.layer1.0.conv2",
        "encoder.layer4",
        "encoder.features",
        "decoder.init_h",
        "decoder.proj",
        "decoder.step0.attention",
        "decoder.step0.gate",
        "decoder.step0.context",
        "decoder.step0.hidden",
        "decoder.step0.cell",
        "decoder.step0.logits",
        "decoder.step1.logits",
    ] {
        assert!(names.iter().any(|n| n == name), "no {name} in the trace: {names:?}");
    }
    assert!(stdout.contains("encoder.layer4") && stdout.contains("mean"), "{stdout}");
    let (ok, _, stderr) = ria(&args);
    assert!(!ok && stderr.contains("exists: pass --force"), "{stderr}");
    let (ok, _, stderr) = ria(&["trace", "--weights", image.to_str().unwrap(), "--image", image.to_str().unwrap()]);
    assert!(!ok && stderr.contains("frame.png"), "a PNG is not a checkpoint: {stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Settings come from the defaults, then the --config file, then the flags, merged in one
/// place; an unknown name in the file is refused, naming the file.
#[test]
fn train_settings_merge_defaults_then_file_then_flags() {
    use clap::Parser;
    use ria::cli::train::TrainArgs;
    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        train: TrainArgs,
    }
    let dir = std::env::temp_dir().join(format!("ria-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("settings.json");
    std::fs::write(&file, r#"{"arch": "resnet50", "lr": 0.01, "epochs": 3, "optimizer": "adam"}"#).unwrap();
    let parse = |extra: &[&str]| {
        let mut args = vec!["ria", "--config", file.to_str().unwrap()];
        args.extend(extra);
        Cli::try_parse_from(args).unwrap().train.config()
    };
    let cfg = parse(&["--epochs", "7", "--size", "90x160", "--gate", "--init-state", "zeros"]).unwrap();
    let defaults = ria::train::config::TrainConfig::default();
    assert_eq!((cfg.arch.as_str(), cfg.lr), ("resnet50", 0.01), "from the file");
    assert_eq!(cfg.optimizer, ria::train::config::OptimizerKind::Adam, "from the file");
    assert_eq!((cfg.epochs, cfg.image_h, cfg.image_w, cfg.gate), (7, 90, 160, true), "flags over the file");
    assert_eq!(cfg.init_state, ria::models::InitState::Zeros);
    assert_eq!((cfg.batch_size, cfg.momentum, cfg.hidden), (defaults.batch_size, defaults.momentum, defaults.hidden));
    // A flag given with its default's value still overrides the file.
    assert_eq!(parse(&["--lr", "0.001"]).unwrap().lr, 0.001, "--lr 0.001 (the default) over the file's 0.01");
    // The defaults are the authors' prototype's.
    assert_eq!(
        (defaults.arch.as_str(), defaults.lr, defaults.momentum, defaults.weight_decay),
        ("mobilenet_v2", 1e-3, 0.9, 5e-4)
    );
    assert_eq!((defaults.batch_size, defaults.epochs, defaults.hidden, defaults.embed), (10, 15, 128, 128));
    assert_eq!((defaults.image_h, defaults.image_w, defaults.seed, defaults.clip), (180, 320, 2022, 5.0));
    // --resume continues with the run's own settings: another setting is refused by name.
    let resume = |extra: &[&str]| {
        let mut args = vec!["ria", "--resume", "no-such-run"];
        args.extend(extra);
        Cli::try_parse_from(args).unwrap().train.resumed(std::path::Path::new("no-such-run"))
    };
    let err = resume(&["--lr", "0.1"]).unwrap_err().to_string();
    assert!(err.contains("--lr") && err.contains("only --epochs"), "{err}");
    let err = resume(&["--size", "90x160"]).unwrap_err().to_string();
    assert!(err.starts_with("--size"), "{err}");
    let err = resume(&["--epochs", "9"]).unwrap_err().to_string();
    assert!(
        err.contains("config.json") && err.contains("missing"),
        "--epochs is allowed; the folder is not a run: {err}"
    );
    std::fs::write(&file, r#"{"learning_rate": 0.01}"#).unwrap();
    let err = parse(&[]).unwrap_err().to_string();
    assert!(err.contains("settings.json") && err.contains("unknown field `learning_rate`"), "{err}");
    std::fs::remove_dir_all(dir).unwrap();
}

/// `ria trace --f64` on both encoders: every named value of the f32 run set against the
/// f64 run of the same weights; single precision is close but not exact, and the first
/// value, the input, is the same in both.
#[test]
fn trace_f64_compares_every_value_in_both_precisions() {
    use ria::models::seeded::apply_seeded_weights;
    use ria::models::{EncoderConfig, RiaModel};
    let dir = std::env::temp_dir().join(format!("ria-trace64-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let image = dir.join("frame.png");
    image::RgbImage::from_fn(160, 96, |x, y| image::Rgb([(x * 3 % 256) as u8, (y * 5 % 256) as u8, 40]))
        .save(&image)
        .unwrap();
    for arch in ["resnet50", "mobilenet_v2"] {
        let width = if arch == "resnet50" { 8.0 } else { 0.25 };
        let encoder = EncoderConfig::from_arch(arch, Some(width), Some(1)).unwrap();
        let cfg = common::six_reason_config(encoder, 16, 8, true, (64, 96));
        let mut store = ria::params::ParamStore::<f32>::new();
        let model = RiaModel::new(&mut store, cfg, &mut ria::rng::Rng::new(0));
        apply_seeded_weights(&mut store);
        let weights = dir.join(format!("{arch}.safetensors"));
        model.save(&store, &weights).unwrap();
        let json = dir.join(format!("{arch}.json"));
        let (ok, out, err) = ria(&[
            "trace",
            "--weights",
            weights.to_str().unwrap(),
            "--image",
            image.to_str().unwrap(),
            "--max-len",
            "5",
            "--f64",
            "--json",
            json.to_str().unwrap(),
        ]);
        assert!(ok, "{out}{err}");
        assert!(out.contains("largest growth") && out.contains("relative"), "{out}");
        let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let rows = report["rows"].as_array().unwrap();
        let relative = |name: &str| {
            rows.iter().find(|r| r["name"] == name).unwrap_or_else(|| panic!("{arch}: no {name}"))["relative"]
                .as_f64()
                .unwrap()
        };
        assert_eq!(relative("input"), 0.0, "{arch}: the input is the same pixels");
        for name in ["encoder.features", "decoder.proj", "decoder.step0.attention", "decoder.step0.logits"] {
            let e = relative(name);
            assert!(e > 0.0 && e < 1e-4, "{arch}: {name} differs by {e:e} between f32 and f64");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `ria baselines` reads label files alone (here the one-file form, without any image),
/// leaves out frames with none of the six reasons, and writes each baseline's figures
/// under the eval JSON's keys.
#[test]
fn baselines_come_from_the_label_files_alone() {
    let dir = fresh_dir("baselines");
    std::fs::create_dir_all(&dir).unwrap();
    // Reasons 15–20 of BDD-OIA's 21 are the paper's six.
    let frame = |six: [u8; 6]| {
        let mut r = vec![0u8; 21];
        r[15..].copy_from_slice(&six);
        serde_json::json!({"actions": [1, 0, 0, 0], "reason": r})
    };
    let train = serde_json::json!({"a": frame([0, 1, 0, 0, 1, 0]), "b": frame([0, 1, 0, 0, 1, 0]), "c": frame([1, 0, 0, 0, 0, 0]), "z": frame([0; 6])});
    let test = serde_json::json!({"d": frame([0, 1, 0, 0, 1, 0]), "e": frame([0, 1, 0, 0, 0, 0]), "f": frame([0; 6])});
    std::fs::write(dir.join("gt_4a_21r_train.json"), train.to_string()).unwrap();
    std::fs::write(dir.join("gt_4a_21r_test.json"), test.to_string()).unwrap();
    let json = dir.join("baselines.json");
    let (ok, out, err) = ria(&["baselines", "--data", s(&dir), "--json", s(&json)]);
    assert!(ok, "{out}{err}");
    assert!(out.contains("2 test frames") && out.contains("1 frame without any of the reasons left out"), "{out}");
    let b: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for name in ["all_true", "best_constant", "train_mode", "prior_sampling"] {
        for key in ["bleu4", "reasons/f1", "reasons/mf1", "actions/f1", "actions/mf1", "images"] {
            assert!(b[name].pointer(&format!("/{key}")).is_some_and(|v| v.is_number()), "{name}.{key}");
        }
    }
    // The mode of {1, 4}, {1, 4}, {0} is {1, 4}: F1 1 on d, 2/3 on e.
    assert_eq!(b["train_mode"]["reasons"]["set"], serde_json::json!(["no lane on the left", "no lane on the right"]));
    assert!((b["train_mode"]["reasons"]["f1"].as_f64().unwrap() - 5.0 / 6.0).abs() < 1e-12);
    let (ok, _, err) = ria(&["baselines", "--data", s(&dir), "--split", "val"]);
    assert!(!ok && err.contains("val_25k_images_actions.json: missing"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// usage.md names every flag of every command, in that command's section (`## \`ria X`
/// up to the next `## `): a flag added without its doc fails here.
#[test]
fn usage_md_names_every_flag_of_every_command() {
    let usage = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/usage.md")).unwrap();
    let (_, help, _) = common::ria(&["--help"]);
    let commands: Vec<String> = help
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next().map(String::from))
        .filter(|c| c != "help")
        .collect();
    assert!(commands.len() >= 13, "{commands:?}");
    let mut missing = Vec::new();
    for c in &commands {
        // The command's sections (`## \`ria X`, and `## The demo` for the demo) and its
        // bullets (`- \`ria X`, as "For auditors" lists them).
        let mut section = String::new();
        let mut heads = vec![
            format!("\n## `ria {c}"),
            format!("\n### `ria {c}"),
            format!("\n- `ria {c} "),
            format!("\n- `ria {c}`"),
        ];
        if c == "demo" {
            heads.push("\n## The demo".into());
        }
        for head in &heads {
            for (start, _) in usage.match_indices(head.as_str()) {
                let rest = &usage[start + head.len()..];
                let end = if head.starts_with("\n###") {
                    rest.find("\n#")
                } else if head.starts_with("\n##") {
                    rest.find("\n## ")
                } else {
                    rest.find("\n- ").into_iter().chain(rest.find("\n## ")).min()
                };
                section += &rest[..end.unwrap_or(rest.len())];
            }
        }
        if section.is_empty() {
            missing.push(format!("{c}: no section"));
            continue;
        }
        let (_, text, _) = common::ria(&[c, "--help"]);
        for flag in text.split_whitespace().filter(|w| w.starts_with("--")) {
            let flag = flag.trim_end_matches(|ch: char| !ch.is_ascii_alphanumeric());
            if ["--threads", "--help"].contains(&flag) {
                continue;
            }
            let named = section.match_indices(flag).any(|(i, _)| {
                !section[i + flag.len()..].starts_with(|ch: char| ch.is_ascii_alphanumeric() || ch == '-')
            });
            if !named {
                missing.push(format!("{c} {flag}"));
            }
        }
    }
    missing.sort();
    missing.dedup();
    assert!(missing.is_empty(), "usage.md does not name: {missing:?}");
}

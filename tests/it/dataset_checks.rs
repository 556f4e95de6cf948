//! A data set is checked before it is trusted (src/data/checks.rs): a frame listed twice,
//! listed twice with different labels, in two splits, or outside the data folder is
//! refused by `train`, `eval` and `baselines` alike, naming the frames and the files; a
//! label file with a UTF-8 byte-order mark is read.

use super::common::{fresh_dir, generate, ria, s, TINY_MODEL};
use serde_json::Value;
use std::path::Path;

fn read(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn write(p: &Path, v: &Value) {
    std::fs::write(p, v.to_string()).unwrap();
}

/// A split's two label files, edited: the reasons list and the actions file.
fn edit(data: &Path, split: &str, f: impl FnOnce(&mut Vec<Value>, &mut Value)) {
    let (rp, ap) =
        (data.join(format!("{split}_25k_images_reasons.json")), data.join(format!("{split}_25k_images_actions.json")));
    let (mut reasons, mut actions) = (read(&rp), read(&ap));
    f(reasons.as_array_mut().unwrap(), &mut actions);
    write(&rp, &reasons);
    write(&ap, &actions);
}

/// The three commands on `data`: each refuses, saying `says`, and leaves no run behind.
fn refused_by_all(data: &Path, says: &[&str]) {
    let run = data.with_extension("run");
    let mut train = vec!["train", "--data", s(data), "--out", s(&run), "--epochs", "1"];
    train.extend(TINY_MODEL);
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/demo.safetensors");
    let commands: [Vec<&str>; 3] =
        [train, vec!["eval", "--weights", weights, "--data", s(data)], vec!["baselines", "--data", s(data)]];
    for args in commands {
        let (ok, out, err) = ria(&args);
        assert!(!ok, "{} accepted it:\n{out}{err}", args[0]);
        for said in says {
            assert!(err.contains(said), "{} does not say {said:?}:\n{err}", args[0]);
        }
        assert!(!err.contains("panicked"), "{err}");
    }
    assert!(!run.join("model.safetensors").exists());
}

#[test]
fn bad_label_files_are_refused_by_every_command_naming_the_frames() {
    let clean = generate("checks-clean", 60, "64x96", 5);
    let fresh = |name: &str| {
        let d = fresh_dir(name);
        super::validity::copy_without_scenes(&clean, &d);
        std::fs::copy(clean.join("scenes.jsonl"), d.join("scenes.jsonl")).unwrap();
        d
    };
    let first_name = |reasons: &Vec<Value>, i: usize| reasons[i]["file_name"].as_str().unwrap().to_string();

    // A frame listed twice in train, with the same labels.
    let twice = fresh("checks-twice");
    let mut name = String::new();
    edit(&twice, "train", |reasons, _| {
        name = first_name(reasons, 0);
        reasons.push(reasons[0].clone());
    });
    refused_by_all(&twice, &["train_25k_images_reasons.json: 1 frame is listed twice", &name]);

    // The same frame twice with opposite labels.
    let opposite = fresh("checks-opposite");
    edit(&opposite, "train", |reasons, _| {
        let mut other = reasons[0].clone();
        for v in other["reason"].as_array_mut().unwrap() {
            *v = Value::from(1 - v.as_i64().unwrap());
        }
        name = first_name(reasons, 0);
        reasons.push(other);
    });
    refused_by_all(&opposite, &["listed twice with different labels", &name]);

    // A test frame also listed in train (both its reasons and its actions).
    let leaked = fresh("checks-leaked");
    let (mut entry, mut image, mut annotation) = (Value::Null, Value::Null, Value::Null);
    edit(&leaked, "test", |reasons, actions| {
        entry = reasons[0].clone();
        let id = actions["images"][0]["id"].clone();
        image = actions["images"][0].clone();
        annotation = actions["annotations"].as_array().unwrap().iter().find(|a| a["id"] == id).unwrap().clone();
    });
    let leaked_name = entry["file_name"].as_str().unwrap().to_string();
    edit(&leaked, "train", |reasons, actions| {
        reasons.push(entry);
        let fresh_id = Value::from(1_000_000);
        image["id"] = fresh_id.clone();
        annotation["id"] = fresh_id;
        actions["images"].as_array_mut().unwrap().push(image);
        actions["annotations"].as_array_mut().unwrap().push(annotation);
    });
    refused_by_all(&leaked, &["the train and test splits share 1 frame", &leaked_name, "test_25k_images_reasons.json"]);

    // A frame outside the data folder.
    let outside = fresh("checks-outside");
    let photo = outside.join("photos-bus.jpg"); // where lastframe/data/../../ leads
    std::fs::copy(
        clean
            .join("lastframe/data")
            .join(first_name(read(&clean.join("train_25k_images_reasons.json")).as_array().unwrap(), 0)),
        &photo,
    )
    .unwrap();
    edit(&outside, "train", |reasons, actions| {
        let old = first_name(reasons, 0);
        reasons[0]["file_name"] = Value::from("../../photos-bus.jpg");
        for i in actions["images"].as_array_mut().unwrap() {
            if i["file_name"] == old.as_str() {
                i["file_name"] = Value::from("../../photos-bus.jpg");
            }
        }
    });
    refused_by_all(&outside, &["frame \"../../photos-bus.jpg\" lies outside the data folder"]);

    // A byte-order mark: read as if absent.
    let bom = fresh("checks-bom");
    for split in ["train", "val", "test"] {
        for kind in ["reasons", "actions"] {
            let p = bom.join(format!("{split}_25k_images_{kind}.json"));
            let text = std::fs::read_to_string(&p).unwrap();
            std::fs::write(&p, format!("\u{feff}{text}")).unwrap();
        }
    }
    let (ok, out, err) = ria(&["baselines", "--data", s(&bom)]);
    assert!(ok, "{out}{err}");
    let (ok, out, err) = ria(&["baselines", "--data", s(&clean)]);
    assert!(ok, "{out}{err}");
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/demo.safetensors");
    let (ok, out, err) = ria(&["eval", "--weights", weights, "--data", s(&bom)]);
    assert!(ok, "{out}{err}");

    for d in [clean, twice, opposite, leaked, outside, bom] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

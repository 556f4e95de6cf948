//! Every flag and path is checked before any work (docs/reliability.md): non-finite
//! numbers refused naming the flag, output files that could not be written refused
//! before the evaluation or audit runs, a refused run leaving no folder behind (a bad
//! reason mask, no arguments at all), and more threads than cores warned of.

use super::common::{command, fresh_dir, generate, ria, s, TINY_MODEL};

const SHIPPED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/demo.safetensors");

#[test]
fn non_finite_numbers_are_refused_naming_the_flag() {
    let train_flags = [
        "--lr",
        "--momentum",
        "--weight-decay",
        "--clip",
        "--gamma",
        "--attention-reg",
        "--attention-supervision",
        "--width",
    ];
    for flag in train_flags {
        for v in ["nan", "inf", "-inf", "NaN"] {
            let (ok, _, err) = ria(&["train", "--data", "nowhere", "--out", "nowhere-run", flag, v]);
            assert!(!ok, "{flag} {v} accepted");
            assert!(
                err.contains(&format!("invalid value '{v}' for '{flag}")) && err.contains("must be a finite number"),
                "{flag} {v}: {err}"
            );
        }
    }
    for args in [
        &["audit", "--weights", SHIPPED, "--data", "nowhere", "--mask-share", "nan"][..],
        &["summary", "--arch", "mobilenet_v2", "--width", "inf"],
    ] {
        let (ok, _, err) = ria(args);
        assert!(!ok && err.contains("must be a finite number"), "{args:?}: {err}");
    }
    assert!(!std::path::Path::new("nowhere-run").exists());
}

#[test]
fn an_output_file_that_cannot_be_written_is_refused_before_the_work() {
    let data = generate("first-json", 60, "64x96", 3);
    let folder = data.join("lastframe");
    let missing = data.join("no-such-folder/x.json");
    let runs: [Vec<&str>; 4] = [
        vec!["eval", "--weights", SHIPPED, "--data", s(&data)],
        vec!["audit", "--weights", SHIPPED, "--data", s(&data)],
        vec!["baselines", "--data", s(&data)],
        vec!["gradcheck", "--weights", SHIPPED, "--data", s(&data)],
    ];
    for args in runs {
        for (json, says) in
            [(&missing, "no-such-folder does not exist"), (&folder, "is a folder: name the file to write")]
        {
            let mut a = args.clone();
            a.extend(["--json", s(json)]);
            let (ok, out, err) = ria(&a);
            assert!(!ok, "{a:?} accepted");
            assert!(err.contains(says), "{a:?}: {err}");
            assert!(out.is_empty(), "{}: work was done before the refusal:\n{out}", args[0]);
        }
    }
    // gradcheck's --json, like the others', is not overwritten without --force.
    let made = data.join("made.json");
    std::fs::write(&made, "a user's file").unwrap();
    let (ok, out, err) = ria(&["gradcheck", "--weights", SHIPPED, "--data", s(&data), "--json", s(&made)]);
    assert!(!ok && err.contains("exists: pass --force") && out.is_empty(), "{out}{err}");
    assert_eq!(std::fs::read_to_string(&made).unwrap(), "a user's file");
    std::fs::remove_dir_all(data).unwrap();
}

#[test]
fn a_refused_run_leaves_no_folder_behind() {
    // A 16-bit reason mask under --attention-supervision: refused before the first write.
    let data = generate("first-mask", 60, "64x96", 4);
    let mask = std::fs::read_dir(data.join("masks")).unwrap().flatten().map(|e| e.path()).min().unwrap();
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(96, 64, image::Luma([3u16])).save(&mask).unwrap();
    let run = fresh_dir("first-mask-run").join("nested/run");
    let mut args = vec!["train", "--data", s(&data), "--out", s(&run), "--epochs", "1", "--attention-supervision", "1"];
    args.extend(TINY_MODEL);
    let (ok, out, err) = ria(&args);
    assert!(!ok, "{out}{err}");
    assert!(err.contains("a reason mask must be an 8-bit grayscale PNG") && err.contains(s(&mask)), "{err}");
    let top = run.parent().unwrap().parent().unwrap();
    assert!(!top.exists(), "{} was left behind", top.display());

    // No arguments at all: no runs/ folder in the working folder.
    let cwd = fresh_dir("first-cwd");
    std::fs::create_dir_all(&cwd).unwrap();
    let done = command().arg("train").current_dir(&cwd).output().unwrap();
    assert!(!done.status.success());
    assert_eq!(
        std::fs::read_dir(&cwd).unwrap().count(),
        0,
        "ria train left {:?}",
        std::fs::read_dir(&cwd).unwrap().collect::<Vec<_>>()
    );
    for d in [data, cwd] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn more_threads_than_cores_are_warned_of() {
    let cores = std::thread::available_parallelism().unwrap().get();
    let many = (cores * 4).to_string();
    let (ok, _, err) = ria(&["--threads", &many, "summary", "--arch", "mobilenet_v2"]);
    assert!(ok, "{err}");
    assert!(err.contains(&format!("warning: {many} threads on {cores} cores")), "{err}");
    let (ok, _, err) = ria(&["--threads", &cores.to_string(), "summary", "--arch", "mobilenet_v2"]);
    assert!(ok && !err.contains("warning"), "{err}");
}

//! The report shows every file: each image's figures are linked percent-encoded, so that
//! names with `#`, `?`, `%`, a space or non-ASCII letters load in a browser.

use super::common::{fresh_dir, ria, s};
use super::pipeline::assert_references_stay_inside;

#[test]
fn the_report_links_files_whatever_their_names() {
    let dir = fresh_dir("report-names");
    std::fs::create_dir_all(&dir).unwrap();
    let names = ["cam#1.png", "q?x.png", "50%.png", "a b.png", "é voiture.png"];
    let images: Vec<_> = names
        .iter()
        .map(|n| {
            let p = dir.join(n);
            image::RgbImage::from_fn(224, 128, |x, y| image::Rgb([(x % 256) as u8, (y * 2) as u8, 90]))
                .save(&p)
                .unwrap();
            p
        })
        .collect();
    let out = dir.join("report");
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/demo.safetensors");
    let mut args = vec!["explain", "--weights", weights, "--out", s(&out)];
    args.extend(images.iter().map(|p| s(p)));
    let (ok, stdout, err) = ria(&args);
    assert!(ok, "{stdout}{err}");
    assert_references_stay_inside(&out);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    for encoded in ["cam%231", "q%3Fx", "50%25", "a%20b", "%C3%A9%20voiture"] {
        assert!(html.contains(encoded), "no link holds {encoded}");
    }
    std::fs::remove_dir_all(dir).unwrap();
}

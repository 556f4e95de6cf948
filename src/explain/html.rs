//! The HTML report of an explanation run: every figure with its sentence, the actions,
//! and, where labels exist, each reason marked as a true positive, false negative or
//! false positive.

use super::Explained;
use crate::data::reasons::Vocabulary;

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

pub fn report(title: &str, summary_html: &str, items: &[Explained], vocab: &Vocabulary) -> String {
    let phrases = vocab.set.phrases();
    let actions = vocab.set.action_names();
    let mut h = String::new();
    h += "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">";
    h += &format!("<title>{}</title>", escape(title));
    h += "<style>body{font-family:sans-serif;margin:2em;max-width:1100px}figure{margin:1.5em 0;border-top:1px solid #ccc;padding-top:1em}\
          img{max-width:100%}.tp{color:#1a7f37}.fn{color:#b35900}.fp{color:#c62828}.tag{font-weight:bold;margin-right:.4em}\
          table{border-collapse:collapse}td,th{padding:.2em .6em;border-bottom:1px solid #eee;text-align:right}td:first-child,th:first-child{text-align:left}</style></head><body>\n";
    h += &format!("<h1>{}</h1>\n{summary_html}\n", escape(title));
    h += "<p>Each figure shows the frame and, for every word the model wrote, the attention it wrote that word with (red: most). ";
    h += "<span class=\"tp tag\">✓</span>reason generated and true, <span class=\"fn tag\">✗ missed</span>true but not generated, <span class=\"fp tag\">✗ false</span>generated but not true.</p>\n";
    for it in items {
        h += "<figure>\n";
        h += &format!(
            "<img src=\"{}\" alt=\"attention maps for {}\">\n",
            escape(&it.figure),
            escape(&it.image.display().to_string())
        );
        h += &format!(
            "<figcaption><p><b>{}</b>: “{}”</p>\n",
            escape(&it.image.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()),
            escape(if it.sentence.is_empty() { "(no reason)" } else { &it.sentence })
        );
        let acts: Vec<&str> = actions.iter().zip(&it.actions).filter(|(_, &a)| a).map(|(n, _)| *n).collect();
        h += &format!(
            "<p>actions: {}</p>\n",
            if acts.is_empty() { "no restriction".to_string() } else { escape(&acts.join(", ")) }
        );
        if let Some(truth) = &it.truth {
            h += "<ul>\n";
            for (i, p) in phrases.iter().enumerate() {
                let (class, mark) = match (it.reasons[i], truth[i]) {
                    (true, true) => ("tp", "✓"),
                    (false, true) => ("fn", "✗ missed"),
                    (true, false) => ("fp", "✗ false"),
                    _ => continue,
                };
                h += &format!("<li class=\"{class}\"><span class=\"tag\">{mark}</span>{}</li>\n", escape(p));
            }
            h += "</ul>\n";
        }
        h += "</figcaption></figure>\n";
    }
    h += "</body></html>\n";
    h
}

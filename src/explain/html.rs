//! The HTML report of an explanation run: the audit's figures and verdict, the training
//! curves, and every image with its sentence, actions, per-word and per-reason figures,
//! each reason marked as a true positive, false negative or false positive. It refers
//! only to files inside its own folder, so the folder can be moved or sent as it is.

use super::{action_text, Explained};
use crate::audit::AuditReport;
use crate::data::reasons::Vocabulary;

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// What the report shows besides the images.
pub struct ReportParts<'a> {
    pub title: &'a str,
    /// Trusted HTML (ria's own summary of the evaluation).
    pub summary_html: &'a str,
    pub audit: Option<&'a AuditReport>,
    /// A file inside the report folder with the training curves.
    pub curves: Option<&'a str>,
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em;max-width:1150px;line-height:1.4}\
figure{margin:1.5em 0;border-top:1px solid #ccc;padding-top:1em}img{max-width:100%}\
.tp{color:#1a7f37}.fn{color:#b35900}.fp{color:#c62828}.tag{font-weight:bold;margin-right:.4em}\
table{border-collapse:collapse;margin:.6em 0}td,th{padding:.2em .6em;border-bottom:1px solid #eee;text-align:right}\
td:first-child,th:first-child{text-align:left}.verdict{background:#f4f6f8;padding:.6em 1em;border-left:4px solid #567}";

pub fn report(parts: &ReportParts<'_>, items: &[Explained], vocab: &Vocabulary) -> String {
    let mut h = String::new();
    h += "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">";
    h += &format!("<title>{}</title><style>{STYLE}</style></head><body>\n", escape(parts.title));
    h += &format!("<h1>{}</h1>\n{}\n", escape(parts.title), parts.summary_html);
    if let Some(a) = parts.audit {
        h += &audit_section(a);
    }
    if let Some(curves) = parts.curves {
        h += "<h2>Training</h2>\n<p>Losses (top) and validation scores (bottom) per epoch, each on its own axis.</p>\n";
        h += &format!("<img src=\"{}\" alt=\"training curves\">\n", escape(curves));
    }
    h += "<h2>Explanations</h2>\n<p>For each image: the words the model wrote, each with the attention it wrote that word with (red: most); \
          then each generated reason with its pooled attention (the mean of its words' maps), the outline of its true region (cyan) \
          where a mask exists, and the cells the audit masked (white boxes). ";
    h += "<span class=\"tp tag\">✓</span>reason generated and true, <span class=\"fn tag\">✗ missed</span>true but not generated, \
          <span class=\"fp tag\">✗ false</span>generated but not true.</p>\n";
    for it in items {
        h += &item(it, vocab);
    }
    h += "</body></html>\n";
    h
}

fn item(it: &Explained, vocab: &Vocabulary) -> String {
    let name = it.image.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let mut h = String::from("<figure>\n");
    h += &format!("<img src=\"{}\" alt=\"attention of each word for {}\">\n", escape(&it.figure), escape(&name));
    h += &format!(
        "<img src=\"{}\" alt=\"attention of each reason for {}\">\n",
        escape(&it.reasons_figure),
        escape(&name)
    );
    h += &format!(
        "<figcaption><p><b>{}</b>: “{}” → {}</p>\n",
        escape(&name),
        escape(if it.sentence.is_empty() { "(no reason)" } else { &it.sentence }),
        escape(&action_text(vocab, &it.actions))
    );
    if let Some(truth) = &it.truth {
        h += "<ul>\n";
        for (i, p) in vocab.set.phrases().iter().enumerate() {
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
    h + "</figcaption></figure>\n"
}

fn pct(v: f64) -> String {
    format!("{:.1} %", 100.0 * v)
}

/// The audit's verdict and figures (docs/explain.md defines each).
fn audit_section(a: &AuditReport) -> String {
    let mut h = format!(
        "<h2>Is the explanation faithful?</h2>\n<p>The audit of these {} images ({} generated reasons, reasons F1 {:.3}):</p>\n<div class=\"verdict\">",
        a.images, a.generated_reasons, a.reasons_f1
    );
    for line in &a.verdict {
        h += &format!("<p>{}</p>", escape(line));
    }
    h += "</div>\n";
    if let Some(g) = &a.grounding {
        h += "<h3>Grounding on the reason masks</h3>\n<table><tr><th>reason</th><th>reasons</th><th>pointing</th><th>mass in mask</th>\
              <th>word pointing</th><th>word mass</th><th>pointing, true sentence</th><th>mass, true sentence</th></tr>\n";
        let rows = std::iter::once(("all reasons", &g.generated.overall, &g.teacher_forced.overall)).chain(
            g.generated.per_reason.iter().zip(&g.teacher_forced.per_reason).map(|((n, x), (_, y))| (n.as_str(), x, y)),
        );
        for (name, x, y) in rows {
            let f = |count: usize, v: f64| if count == 0 { "–".to_string() } else { format!("{v:.3}") };
            h += &format!(
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
                escape(name),
                x.count,
                f(x.count, x.pointing),
                f(x.count, x.mass),
                f(x.count, x.word_pointing),
                f(x.count, x.word_mass),
                f(y.count, y.pointing),
                f(y.count, y.mass)
            );
        }
        h += "</table>\n";
    }
    let i = &a.interventions;
    h += "<h3>Decoding with the attention changed</h3>\n<table><tr><th>attention</th><th>reasons F1</th><th>drop</th><th>mean drop of a reason's log p</th></tr>\n";
    h += &format!("<tr><td>the model's own</td><td>{:.3}</td><td></td><td></td></tr>\n", a.reasons_f1);
    for (name, f) in
        [("uniform", &i.uniform), ("permuted across regions", &i.permuted), ("zero context", &i.zero_context)]
    {
        h += &format!(
            "<tr><td>{name}</td><td>{:.3}</td><td>{:.3}</td><td>{:.3}</td></tr>\n",
            f.reasons_f1, f.f1_drop, f.log_prob_drop
        );
    }
    h += "</table>\n<h3>Masking what the attention points at</h3>\n<table><tr><th>reason</th><th>reasons</th>\
          <th>gone, attended cells</th><th>gone, random cells</th><th>deletion AUC, attention order</th><th>deletion AUC, random order</th></tr>\n";
    h += &format!(
        "<tr><td>all reasons</td><td>{}</td><td>{}</td><td>{}</td><td>{:.3}</td><td>{:.3}</td></tr>\n",
        i.masked_pixels.count,
        pct(i.masked_pixels.removed),
        pct(i.random_pixels.removed),
        a.deletion.attention_auc,
        a.deletion.random_auc
    );
    let per = i.masked_pixels.per_reason.iter().zip(&i.random_pixels.per_reason).zip(&a.deletion.per_reason);
    for (((name, m), (_, r)), (_, d)) in per {
        if m.count == 0 {
            h += &format!("<tr><td>{}</td><td>0</td><td>–</td><td>–</td><td>–</td><td>–</td></tr>\n", escape(name));
            continue;
        }
        h += &format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.3}</td><td>{:.3}</td></tr>\n",
            escape(name),
            m.count,
            pct(m.removed),
            pct(r.removed),
            d.attention_auc,
            d.random_auc
        );
    }
    h + "</table>\n"
}

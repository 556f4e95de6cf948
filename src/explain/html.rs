//! The HTML report of an explanation run: the audit's figures and verdict, the training
//! curves, and every image with its sentence, actions, per-word and per-reason figures,
//! each reason marked as a true positive, false negative or false positive. It refers
//! only to files inside its own folder, so the folder can be moved or sent as it is.

use super::markup::{escape, url};
use super::{action_text, Explained};
use crate::audit::AuditReport;
use crate::data::reasons::Vocabulary;

/// What the report shows besides the images.
pub struct ReportParts<'a> {
    pub title: &'a str,
    /// Trusted HTML (ria's own summary of the evaluation).
    pub summary_html: &'a str,
    pub audit: Option<&'a AuditReport>,
    /// A file inside the report folder with the training curves.
    pub curves: Option<&'a str>,
    /// The audit's counterfactual pairs and sanity-check curve, drawn inside the folder.
    pub audit_figures: &'a super::audit_html::AuditFigures,
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em;max-width:1150px;line-height:1.4}\
figure{margin:1.5em 0;border-top:1px solid #ccc;padding-top:1em}img{max-width:100%}\
.tp{color:#1a7f37}.fn{color:#b35900}.fp{color:#c62828}.tag{font-weight:bold;margin-right:.4em}.warning{color:#c62828;font-weight:bold}\
table{border-collapse:collapse;margin:.6em 0}td,th{padding:.2em .6em;border-bottom:1px solid #eee;text-align:right}\
td:first-child,th:first-child{text-align:left}.verdict{background:#f4f6f8;padding:.6em 1em;border-left:4px solid #567}\
table.pairs td{vertical-align:top;text-align:left;width:50%}";

pub fn report(parts: &ReportParts<'_>, items: &[Explained], vocab: &Vocabulary) -> String {
    let mut h = String::new();
    h += "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">";
    h += &format!("<title>{}</title><style>{STYLE}</style></head><body>\n", escape(parts.title));
    h += &format!("<h1>{}</h1>\n{}\n", escape(parts.title), parts.summary_html);
    if let Some(a) = parts.audit {
        h += &super::audit_html::audit_section(a, parts.audit_figures);
    }
    if let Some(curves) = parts.curves {
        h += "<h2>Training</h2>\n<p>Losses (top) and validation scores (bottom) per epoch, each on its own axis.</p>\n";
        h += &format!("<img src=\"{}\" alt=\"training curves\">\n", url(curves));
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
    h += &format!("<img src=\"{}\" alt=\"attention of each word for {}\">\n", url(&it.figure), escape(&name));
    h += &format!("<img src=\"{}\" alt=\"attention of each reason for {}\">\n", url(&it.reasons_figure), escape(&name));
    h += &format!(
        "<figcaption><p><b>{}</b>: “{}” → {}</p>\n",
        escape(&name),
        escape(if it.sentence.is_empty() { "(no reason)" } else { &it.sentence }),
        escape(&action_text(vocab, &it.actions))
    );
    if let Some(w) = &it.warning {
        h += &format!("<p class=\"warning\">{}</p>\n", escape(w));
    }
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

/// An evaluation's Table 2 figures as an HTML table: the model's row with each figure's
/// 95 % interval, the blind baselines of the same frames, and the model's margin over the
/// best of them.
pub fn eval_table(report: &crate::eval::report::EvalReport) -> String {
    let show = |v: f64| if v.is_finite() { format!("{v:.3}") } else { "–".into() };
    let ci = |c: Option<[f64; 2]>| {
        c.map_or(String::new(), |[lo, hi]| format!("<br><small style=\"white-space:nowrap\">{lo:.3}–{hi:.3}</small>"))
    };
    let mut h = String::from(
        "<table><tr><th></th><th>BLEU-4</th><th>reasons F1</th><th>reasons mF1</th><th>actions F1</th><th>actions mF1</th></tr>\n",
    );
    let ours = report.five();
    let cis = [
        report.bleu4_ci95,
        report.reasons.f1_ci95,
        report.reasons.mf1_ci95,
        report.actions.f1_ci95,
        report.actions.mf1_ci95,
    ];
    h += "<tr><td><b>the model</b> (95 % interval over frames)</td>";
    for (v, c) in ours.iter().zip(cis) {
        h += &format!("<td><b>{}</b>{}</td>", show(*v), ci(c));
    }
    h += "</tr>\n";
    if let Some(b) = &report.baselines {
        for (name, row) in b.rows() {
            let set = row
                .reasons
                .set
                .as_ref()
                .map_or(String::new(), |s| format!(" <small>{{{}}}</small>", escape(&s.join(", "))));
            h += &format!("<tr><td>blind: {name}{set}</td>");
            for v in row.five() {
                h += &format!("<td>{}</td>", show(v));
            }
            h += "</tr>\n";
        }
        h += "<tr><td>the model − the best baseline</td>";
        for (v, best) in ours.iter().zip(b.best()) {
            h += &format!("<td>{:+.3}</td>", v - best);
        }
        h += "</tr>\n";
    }
    h + "</table>\n"
}

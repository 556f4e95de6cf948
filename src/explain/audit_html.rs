//! The audit's part of the report: the verdict, the counterfactual pairs side by side,
//! the method comparison, the sanity-check curve, grounding, the decoding and pixel
//! interventions.

use super::markup::{escape, url};
use crate::audit::{AuditReport, Estimate};

/// Figures of the audit drawn into the report folder, by file name.
#[derive(Clone, Debug, Default)]
pub struct AuditFigures {
    /// Each shown counterfactual: the frame's per-reason figure, the counterfactual's,
    /// and what the edit did.
    pub pairs: Vec<(String, String, String)>,
    /// The sanity checks' Spearman by stage, with the reference band.
    pub sanity_plot: Option<String>,
}

fn counterfactual_section(a: &AuditReport, figures: &AuditFigures) -> String {
    let Some(c) = &a.counterfactual else { return String::new() };
    let mut h = format!(
        "<h3>Counterfactual scenes</h3>\n<p>The scene generator renders each of the {} frames again with one cause removed and nothing else \
         (an obstacle taken away, a solid line painted dashed, a lane where the verge was), and with edits that change no label. \
         Intervals: 95 % over frames.</p>\n<table><tr><th>cause removed</th><th>cases</th><th>reason gone (flip rate)</th>\
         <th>other reasons changed</th><th>Δ log p</th><th>attention on its region</th><th>after removal</th><th>attention–Δ Spearman</th></tr>\n",
        c.frames
    );
    let row = |name: &str, r: &crate::audit::ReasonCounterfactual| {
        format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            escape(name),
            r.flip_rate.count,
            r.flip_rate.html(),
            r.collateral_flip_rate.html(),
            r.log_prob_drop.html(),
            r.attention_in_region_before.html(),
            r.attention_in_region_after.html(),
            r.attention_spearman.html()
        )
    };
    let all = crate::audit::ReasonCounterfactual {
        flip_rate: c.flip_rate,
        moved_far_flip_rate: Some(c.moved_far_flip_rate),
        collateral_flip_rate: c.collateral_flip_rate,
        log_prob_drop: c.log_prob_drop,
        attention_in_region_before: c.attention_in_region_before,
        attention_in_region_after: c.attention_in_region_after,
        attention_spearman: c.attention_spearman,
    };
    h += &row("all reasons", &all);
    for (name, r) in &c.per_reason {
        h += &row(name, r);
    }
    h += "</table>\n";
    h += &format!(
        "<p>Obstacles moved beyond the near range instead of removed: reason gone {}. Edits that change no label \
         changed some reason in {} of {} cases ({}). The most attended cause is the one whose removal lowers the reason most for {}.</p>\n",
        c.moved_far_flip_rate.html(),
        c.invariance_flip_rate.html(),
        c.invariance_flip_rate.count,
        c.per_invariance_edit.iter().map(|(n, e)| format!("{} {}", escape(n), e.html())).collect::<Vec<_>>().join(", "),
        c.attention_top_cause.html()
    );
    if !figures.pairs.is_empty() {
        h += "<p>Frames and their counterfactuals: each generated reason with its pooled attention and its mask's outline, \
              on the frame (left) and on the same scene with one cause removed (right).</p>\n<table class=\"pairs\">\n";
        for (original, counterfactual, caption) in &figures.pairs {
            h += &format!(
                "<tr><td><img src=\"{}\" alt=\"the frame\"></td><td><img src=\"{}\" alt=\"{}\"></td></tr>\n<tr><td colspan=\"2\">{}</td></tr>\n",
                url(original),
                url(counterfactual),
                escape(caption),
                escape(caption)
            );
        }
        h += "</table>\n";
    }
    h
}

fn methods_section(a: &AuditReport) -> String {
    let Some(m) = &a.methods else { return String::new() };
    let mut h = format!(
        "<h3>The attention against post-hoc explanations</h3>\n<p>Each generated reason explained by the model's own attention \
         and by three post-hoc methods computed with the same tape, scored the same way on the first {} frames \
         (deletion: lower is better; the others: higher).</p>\n<table><tr><th>method</th><th>pointing</th><th>mass in mask</th>\
         <th>deletion AUC</th><th>insertion AUC</th><th>ROAD gap</th><th>Spearman with the counterfactual Δ log p</th><th>top cause</th></tr>\n",
        m.frames
    );
    for (name, s) in &m.per_method {
        let opt = |e: &Option<Estimate>| e.as_ref().map_or("–".to_string(), Estimate::html);
        h += &format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            escape(&name.replace('_', " ")),
            s.pointing.html(),
            s.mass.html(),
            s.deletion_auc.html(),
            s.insertion_auc.html(),
            s.road_gap.html(),
            opt(&s.counterfactual_spearman),
            opt(&s.counterfactual_top_cause)
        );
    }
    h += &match m.ig_completeness_median.is_finite() {
        true => format!(
            "</table>\n<p>Integrated gradients at {} points: the attributions sum to the output's change within 5 % for {:.0} % of the reasons \
             (median error {:.1} %).</p>\n",
            m.ig_steps,
            100.0 * m.ig_complete_share,
            100.0 * m.ig_completeness_median
        ),
        false => "</table>\n<p>Integrated gradients: completeness not measured (no reason was explained).</p>\n".to_string(),
    };
    h
}

fn sanity_section(a: &AuditReport, figures: &AuditFigures) -> String {
    let Some(s) = &a.sanity else { return String::new() };
    let mut h = format!(
        "<h3>Sanity checks</h3>\n<p>The model's parameters replaced by a fresh initialization's, from the decoder's top down to the \
         encoder's first layer; each model's attention for the trained model's words against the trained model's, on {} frames. \
         A map that survives its model's destruction explains nothing about the model.</p>\n",
        s.frames
    );
    if let Some(plot) = &figures.sanity_plot {
        h += &format!("<img src=\"{}\" alt=\"similarity to the trained model's maps, stage by stage\">\n", url(plot));
    }
    h += "<table><tr><th>stage</th><th>model</th><th>Spearman</th><th>SSIM</th><th>top cell agrees</th></tr>\n";
    for (k, r) in s.randomized.iter().chain(&s.references).enumerate() {
        h += &format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            k + 1,
            escape(&r.what),
            r.spearman.html(),
            r.ssim.html(),
            r.top_cell.html()
        );
    }
    h + "</table>\n"
}

fn pct(v: f64) -> String {
    format!("{:.1} %", 100.0 * v)
}

/// The audit's verdict and figures (docs/explain.md defines each).
pub fn audit_section(a: &AuditReport, figures: &AuditFigures) -> String {
    let mut h = format!(
        "<h2>Is the explanation faithful?</h2>\n<p>The audit of these {} images ({} generated reasons, reasons F1 {:.3}):</p>\n<div class=\"verdict\">",
        a.images, a.generated_reasons, a.reasons_f1
    );
    for line in &a.verdict.lines {
        h += &format!("<p>{}</p>", escape(line));
    }
    h += "</div>\n";
    h += &counterfactual_section(a, figures);
    h += &methods_section(a);
    h += &sanity_section(a, figures);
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

//! Box plots of a scenario's metrics, hand-written SVG (boxes, lines and text: no plotting crate
//! for it, as `heli-sim identify`'s figures): one panel per metric that has a number, one box per
//! (airframe, model) column — box from Q1 to Q3, line at the median, whiskers to the extremes, a
//! diamond at the mean, a dot per seed beside the box. Coordinates to 0.1 px, so the text is as
//! deterministic as the statistics.

use std::fmt::Write as _;

use super::report::Group;
use crate::compare::FAMILY_METRICS;

const PANEL_W: f64 = 340.0;
const PANEL_H: f64 = 200.0;
const LEFT: f64 = 56.0;
const RIGHT: f64 = 12.0;
const TOP: f64 = 26.0;
const BOTTOM: f64 = 36.0;
const COLUMNS: usize = 2;
const HEADER_H: f64 = 34.0;

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// The SVG of scenario `name`'s box plots.
pub(super) fn box_plots(name: &str, seeds: &[u64], groups: &[Group]) -> String {
    let panels: Vec<_> = FAMILY_METRICS
        .iter()
        .map(|m| (m, groups.iter().map(|g| g.summary(m)).collect::<Vec<_>>()))
        .filter(|(_, s)| s.iter().any(Option::is_some))
        .collect();
    let rows = panels.len().div_ceil(COLUMNS).max(1);
    let (w, h) = (PANEL_W * COLUMNS as f64, HEADER_H + PANEL_H * rows as f64);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w:.0}\" height=\"{h:.0}\" viewBox=\"0 0 {w:.0} {h:.0}\" font-family=\"sans-serif\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"8\" y=\"16\" font-size=\"13\" font-weight=\"bold\">{} — {} seeds</text>\n\
         <text x=\"8\" y=\"29\" font-size=\"10\">box Q1–Q3, line median, whiskers min–max, ◆ mean, dots: one per seed</text>\n",
        escape(name),
        seeds.len()
    );
    if panels.is_empty() {
        s.push_str(
            "<text x=\"8\" y=\"60\" font-size=\"12\">no flight of this scenario flew</text>\n",
        );
    }
    for (p, (metric, summaries)) in panels.iter().enumerate() {
        let x0 = PANEL_W * (p % COLUMNS) as f64;
        let y0 = HEADER_H + PANEL_H * (p / COLUMNS) as f64;
        let (pw, ph) = (PANEL_W - LEFT - RIGHT, PANEL_H - TOP - BOTTOM);
        let all = summaries
            .iter()
            .flatten()
            .flat_map(|s| s.sorted.iter().copied());
        let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        let pad = match hi - lo {
            d if d > 0.0 => 0.08 * d,
            _ => 0.5 * lo.abs().max(1e-3),
        };
        let (lo, hi) = (lo - pad, hi + pad);
        let y = |v: f64| y0 + TOP + ph * (1.0 - (v - lo) / (hi - lo));
        let _ = writeln!(
            s,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\">{}</text>\n<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{pw:.1}\" height=\"{ph:.1}\" fill=\"none\" stroke=\"#999\"/>",
            x0 + LEFT,
            y0 + TOP - 8.0,
            escape(&metric.heading()),
            x0 + LEFT,
            y0 + TOP
        );
        for k in 0..=3 {
            let v = lo + (hi - lo) * f64::from(k) / 3.0;
            let _ = writeln!(
                s,
                "<line x1=\"{:.1}\" y1=\"{yv:.1}\" x2=\"{:.1}\" y2=\"{yv:.1}\" stroke=\"#ddd\"/><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"9\" text-anchor=\"end\">{v:.2}</text>",
                x0 + LEFT,
                x0 + LEFT + pw,
                x0 + LEFT - 4.0,
                y(v) + 3.0,
                yv = y(v)
            );
        }
        let slot = pw / summaries.len() as f64;
        let bw = (slot * 0.4).min(44.0);
        for (i, (g, sm)) in groups.iter().zip(summaries).enumerate() {
            let cx = x0 + LEFT + slot * (i as f64 + 0.5);
            let _ = writeln!(
                s,
                "<text x=\"{cx:.1}\" y=\"{:.1}\" font-size=\"9\" text-anchor=\"middle\">{}</text>",
                y0 + TOP + ph + 13.0,
                escape(&g.header)
            );
            let Some(sm) = sm else {
                let _ = writeln!(
                    s,
                    "<text x=\"{cx:.1}\" y=\"{:.1}\" font-size=\"9\" text-anchor=\"middle\">n/a</text>",
                    y0 + TOP + ph / 2.0
                );
                continue;
            };
            let (q1, med, q3) = (sm.quantile(0.25), sm.quantile(0.5), sm.quantile(0.75));
            let (min, max) = (sm.quantile(0.0), sm.quantile(1.0));
            let _ = writeln!(
                s,
                "<line x1=\"{cx:.1}\" y1=\"{:.1}\" x2=\"{cx:.1}\" y2=\"{:.1}\" stroke=\"#3182bd\"/>\
                 <line x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"#3182bd\"/>\
                 <line x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"#3182bd\"/>",
                y(max),
                y(min),
                cx - bw / 4.0,
                y(max),
                cx + bw / 4.0,
                y(max),
                cx - bw / 4.0,
                y(min),
                cx + bw / 4.0,
                y(min),
            );
            let _ = writeln!(
                s,
                "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{bw:.1}\" height=\"{:.1}\" fill=\"#9ecae1\" stroke=\"#3182bd\"/>\
                 <line x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"#08519c\" stroke-width=\"2\"/>",
                cx - bw / 2.0,
                y(q3),
                (y(q1) - y(q3)).max(0.5),
                cx - bw / 2.0,
                y(med),
                cx + bw / 2.0,
                y(med),
            );
            let ym = y(sm.mean);
            let _ = writeln!(
                s,
                "<path d=\"M {cx:.1} {:.1} L {:.1} {ym:.1} L {cx:.1} {:.1} L {:.1} {ym:.1} Z\" fill=\"#e6550d\"/>",
                ym - 4.0,
                cx + 4.0,
                ym + 4.0,
                cx - 4.0,
            );
            for v in &sm.sorted {
                let _ = writeln!(
                    s,
                    "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"2\" fill=\"#636363\" fill-opacity=\"0.7\"/>",
                    cx + bw / 2.0 + 6.0,
                    y(*v)
                );
            }
        }
    }
    s.push_str("</svg>\n");
    s
}

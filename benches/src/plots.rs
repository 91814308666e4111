//! The two SVG plots (plotters, SVG backend only): per scene, build time against SAH and
//! against frame time with the Pareto front marked; and build time against triangle count
//! for the procedural series (log-log).

use crate::builders::Family;
use crate::run::Results;
use plotters::prelude::*;
use std::path::Path;

type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn color(f: Family) -> RGBColor {
    match f {
        Family::Ours => RGBColor(214, 39, 40),
        Family::OursOther => RGBColor(255, 127, 14),
        Family::Obvhs => RGBColor(31, 119, 180),
        Family::BvhRs => RGBColor(44, 160, 44),
        Family::Parry => RGBColor(148, 103, 189),
        Family::Embree => RGBColor(60, 60, 60),
    }
}

const FAMILIES: [Family; 6] = [
    Family::Ours,
    Family::OursOther,
    Family::Obvhs,
    Family::BvhRs,
    Family::Parry,
    Family::Embree,
];

/// A short axis label: `1234` -> `1.2K`, `0.5` -> `0.5`, `2000000` -> `2M`.
fn short(v: f64) -> String {
    let (x, unit) = if v >= 1e6 {
        (v / 1e6, "M")
    } else if v >= 1e3 {
        (v / 1e3, "K")
    } else {
        (v, "")
    };
    let digits = if x >= 10.0 || x == x.round() { 0 } else { 1 };
    format!("{x:.digits$}{unit}")
}

/// Tick positions 1, 2, 5 times powers of ten inside `[lo, hi]` (log axes).
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut p = 10f64.powf(lo.log10().floor());
    while p <= hi {
        for m in [1.0, 2.0, 5.0] {
            let v = p * m;
            if v >= lo && v <= hi {
                out.push(v);
            }
        }
        p *= 10.0;
    }
    out
}

/// The points no other point beats on both axes (lower is better on both), by increasing x.
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut sorted: Vec<(f64, f64)> = points.to_vec();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut front: Vec<(f64, f64)> = Vec::new();
    for p in sorted {
        if front.last().is_none_or(|l| p.1 < l.1) {
            front.push(p);
        }
    }
    front
}

fn range(v: impl Iterator<Item = f64> + Clone, log: bool) -> (f64, f64) {
    let lo = v.clone().fold(f64::INFINITY, f64::min);
    let hi = v.fold(f64::NEG_INFINITY, f64::max);
    if log {
        (lo / 1.5, hi * 1.5)
    } else {
        let pad = 0.05 * (hi - lo).max(hi.abs() * 0.01);
        (lo - pad, hi + pad)
    }
}

/// One panel: x = build ms (log), y = the given figure, coloured by family, front in black.
fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    y_desc: &str,
    points: &[(Family, f64, f64)],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    if points.is_empty() {
        return Ok(());
    }
    let (x0, x1) = range(points.iter().map(|p| p.1), true);
    let (y0, y1) = range(points.iter().map(|p| p.2), false);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(52)
        .build_cartesian_2d((x0..x1).log_scale().with_key_points(ticks(x0, x1)), y0..y1)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_labels(8)
        .x_label_formatter(&|v| short(*v))
        .x_desc("build time, ms (log)")
        .y_desc(y_desc)
        .draw()?;
    let front = pareto_front(&points.iter().map(|p| (p.1, p.2)).collect::<Vec<_>>());
    chart
        .draw_series(LineSeries::new(
            front.iter().copied(),
            BLACK.stroke_width(1),
        ))?
        .label("Pareto front")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK));
    for f in FAMILIES {
        let c = color(f);
        let pts: Vec<(f64, f64)> = points
            .iter()
            .filter(|p| p.0 == f)
            .map(|p| (p.1, p.2))
            .collect();
        if pts.is_empty() {
            continue;
        }
        chart
            .draw_series(pts.iter().map(|&(x, y)| Circle::new((x, y), 4, c.filled())))?
            .label(f.label())
            .legend(move |(x, y)| Circle::new((x + 8, y), 4, c.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

/// Writes `pareto-<scene>.svg` per scene and `scaling.svg` into `dir`.
pub fn write_all(res: &Results, dir: &Path) -> DrawResult {
    let mut scenes: Vec<&str> = Vec::new();
    for r in &res.rows {
        if !scenes.contains(&r.scene.as_str()) {
            scenes.push(&r.scene);
        }
    }
    for s in scenes {
        let rows: Vec<_> = res.rows.iter().filter(|r| r.scene == s).collect();
        let sah: Vec<(Family, f64, f64)> = rows
            .iter()
            .filter_map(|r| r.sah().map(|y| (r.family, r.timing.median_ms, y)))
            .collect();
        let frame: Vec<(Family, f64, f64)> = rows
            .iter()
            .filter_map(|r| r.trace.map(|t| (r.family, r.timing.median_ms, t.frame_ms)))
            .collect();
        let path = dir.join(format!("pareto-{s}.svg"));
        let root = SVGBackend::new(&path, (1200, 500)).into_drawing_area();
        root.fill(&WHITE)?;
        let (left, right) = root.split_horizontally(600);
        panel(
            &left,
            &format!("{s}: build time vs SAH cost (K_T = K_I = 1)"),
            "SAH cost",
            &sah,
        )?;
        panel(
            &right,
            &format!("{s}: build time vs frame time (1024x768)"),
            "frame ms",
            &frame,
        )?;
        root.present()?;
    }
    if !res.scaling.is_empty() {
        let path = dir.join("scaling.svg");
        let root = SVGBackend::new(&path, (900, 600)).into_drawing_area();
        root.fill(&WHITE)?;
        let (x0, x1) = range(res.scaling.iter().map(|r| r.triangles as f64), true);
        let (y0, y1) = range(res.scaling.iter().map(|r| r.timing.median_ms), true);
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "build time vs triangles (sahbvh::procedural::soup, log-log)",
                ("sans-serif", 18),
            )
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(
                (x0..x1).log_scale().with_key_points(ticks(x0, x1)),
                (y0..y1).log_scale().with_key_points(ticks(y0, y1)),
            )?;
        chart
            .configure_mesh()
            .light_line_style(WHITE)
            .x_labels(8)
            .y_labels(8)
            .x_label_formatter(&|v| short(*v))
            .y_label_formatter(&|v| short(*v))
            .x_desc("triangles")
            .y_desc("build ms")
            .draw()?;
        let mut names: Vec<(&str, Family)> = Vec::new();
        for r in &res.scaling {
            if !names.iter().any(|n| n.0 == r.builder) {
                names.push((&r.builder, r.family));
            }
        }
        // Builders of one family differ by shade so that every line stays distinguishable.
        for (i, (name, family)) in names.iter().enumerate() {
            let base = color(*family);
            let k = names[..i].iter().filter(|n| n.1 == *family).count() as u8;
            let c = RGBColor(
                base.0.saturating_add(50 * k),
                base.1.saturating_add(50 * k),
                base.2.saturating_add(50 * k),
            );
            let pts: Vec<(f64, f64)> = res
                .scaling
                .iter()
                .filter(|r| r.builder == *name)
                .map(|r| (r.triangles as f64, r.timing.median_ms))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
                .label(*name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2))
                });
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
        root.present()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn front_keeps_only_undominated_points() {
        let pts = [
            (1.0, 10.0),
            (2.0, 5.0),
            (3.0, 7.0),
            (4.0, 4.0),
            (0.5, 20.0),
            (2.0, 6.0),
        ];
        assert_eq!(
            pareto_front(&pts),
            vec![(0.5, 20.0), (1.0, 10.0), (2.0, 5.0), (4.0, 4.0)]
        );
    }
}

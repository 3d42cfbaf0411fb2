//! The figures of the analysis as SVG (plotters; text stays <text>, so no fonts are needed):
//! histograms with a Gaussian (Figs. 5–6), 3-D trajectories (Figs. 7–8), time series (9–11).
//! Long inputs are thinned for drawing only; the tables use every sample.

use anyhow::anyhow;
use magtrack_physics::stats::Summary;
use magtrack_physics::structure::triplet_angles;
use magtrack_physics::{Estimate, Status, Vec3};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::Analysis;
use super::tables::{euler_series, quantile};
use crate::track::structure_of;

/// Time buckets of a thinned time series (two points each).
const TIME_BUCKETS: usize = 1000;
/// Most points drawn of a 3-D trajectory.
const TRAJECTORY_POINTS: usize = 4000;

const FONT: &str = "sans-serif";
const BLUE_15: RGBColor = RGBColor(31, 119, 180);
const ORANGE_9: RGBColor = RGBColor(230, 110, 0);
const AXIS_COLORS: [RGBColor; 3] = [RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44)];

/// One rendered figure.
#[derive(Debug, Clone)]
pub struct Figure {
    /// File name inside `figures/`.
    pub file: &'static str,
    /// Heading in the report.
    pub title: String,
    /// What it shows.
    pub caption: String,
    /// The SVG document.
    pub svg: String,
}

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;
type Plot<T = ()> = anyhow::Result<T>;

fn plot_err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing a figure: {e}")
}

/// Renders an SVG of `size` pixels under `title` through `draw`.
fn svg(size: (u32, u32), title: &str, draw: impl FnOnce(&Area) -> Plot) -> Plot<String> {
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let body = root.titled(title, (FONT, 22)).map_err(plot_err)?;
        draw(&body)?;
        root.present().map_err(plot_err)?;
    }
    Ok(text)
}

/// Every figure of `analysis`, in report order, each drawn on its own thread.
pub fn render(analysis: &Analysis) -> Plot<Vec<Figure>> {
    let makers: [fn(&Analysis) -> Plot<Figure>; 9] = [
        histograms_structure,
        histograms_r,
        trajectories,
        vectors,
        positions,
        fields,
        precision,
        orientation,
        residuals,
    ];
    std::thread::scope(|scope| {
        let handles: Vec<_> = makers.iter().map(|make| scope.spawn(move || make(analysis))).collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic))).collect()
    })
}

// ---- data extraction ------------------------------------------------------------------------

/// (t, value) of every locked sample where `f` gives a value.
fn series(analysis: &Analysis, estimates: &[Estimate], f: impl Fn(usize, &Estimate) -> Option<f64>) -> Vec<(f64, f64)> {
    analysis
        .rows
        .iter()
        .zip(estimates)
        .enumerate()
        .filter(|(_, (_, e))| e.status == Status::Locked)
        .filter_map(|(i, (row, e))| f(i, e).filter(|v| v.is_finite()).map(|v| (row.t_s, v)))
        .collect()
}

/// An angle series in degrees made continuous (multiples of 360° removed between neighbours),
/// so that a full turn is drawn as a ramp rather than as jumps across (−180°, 180°].
fn unwrap_deg(mut points: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    for i in 1..points.len() {
        let previous = points[i - 1].1;
        points[i].1 += 360.0 * ((previous - points[i].1) / 360.0).round();
    }
    points
}

/// At most 2·`buckets` points: the minimum and maximum of each run of consecutive points, in order.
fn thin(points: Vec<(f64, f64)>, buckets: usize) -> Vec<(f64, f64)> {
    if points.len() <= 2 * buckets {
        return points;
    }
    let n = points.len();
    let mut out = Vec::with_capacity(2 * buckets);
    for b in 0..buckets {
        let chunk = &points[b * n / buckets..(b + 1) * n / buckets];
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        out.push(chunk[lo.min(hi)]);
        if lo != hi {
            out.push(chunk[lo.max(hi)]);
        }
    }
    out
}

/// A 3-D curve: every sample joined by lines, or for long inputs a spread of `TRAJECTORY_POINTS`
/// samples as dots (joining samples far apart would draw chords the trajectory never took).
struct Curve {
    label: String,
    color: RGBColor,
    points: Vec<Vec3>,
    /// Samples per point drawn (1: all, as a line).
    stride: usize,
}

fn curve(label: &str, color: RGBColor, points: Vec<Vec3>) -> Curve {
    let n = points.len();
    let stride = n.div_ceil(TRAJECTORY_POINTS).max(1);
    if stride == 1 {
        return Curve { label: label.to_owned(), color, points, stride };
    }
    // Golden-ratio (low-discrepancy) picks: even in time, but not in phase with a periodic
    // motion as a fixed stride would be (a stride in step with a rotation shows a few phases only).
    let golden = 0.5 * (5f64.sqrt() - 1.0);
    let mut picks: Vec<usize> =
        (0..TRAJECTORY_POINTS).map(|k| (((k as f64 * golden).fract()) * n as f64) as usize).collect();
    picks.sort_unstable();
    picks.dedup();
    Curve { label: label.to_owned(), color, points: picks.into_iter().map(|i| points[i]).collect(), stride }
}

/// A vector of each locked sample.
fn vectors_of(estimates: &[Estimate], f: impl Fn(&Estimate) -> Vec3) -> Vec<Vec3> {
    estimates.iter().filter(|e| e.status == Status::Locked).map(f).filter(|v| v.iter().all(|c| c.is_finite())).collect()
}

/// A padded range over `values` that is never empty.
fn range_of(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9 * lo.abs().max(hi.abs())).max(1e-12);
    (lo - pad, hi + pad)
}

/// A tick formatter with as many decimals as a span of `span` needs.
fn ticks(span: f64) -> impl Fn(&f64) -> String {
    let decimals = (2.0 - span.abs().max(1e-300).log10().floor()).clamp(0.0, 12.0) as usize;
    move |v: &f64| {
        let s = format!("{v:.decimals$}");
        if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') { s[1..].to_owned() } else { s }
    }
}

// ---- panels ---------------------------------------------------------------------------------

/// A line in a time-series panel.
struct Line {
    label: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
}

fn line(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Line {
    Line { label: label.into(), color, points: thin(points, TIME_BUCKETS) }
}

fn no_data(area: &Area, title: &str) -> Plot {
    area.draw_text(&format!("{title}: no data"), &(FONT, 16).into_text_style(area), (20, 30)).map_err(plot_err)?;
    Ok(())
}

fn time_panel(area: &Area, title: &str, y_desc: &str, lines: &[Line]) -> Plot {
    if lines.iter().all(|l| l.points.is_empty()) {
        return no_data(area, title);
    }
    let legend = lines.iter().any(|l| !l.label.is_empty());
    let (x0, x1) = range_of(lines.iter().flat_map(|l| l.points.iter().map(|p| p.0)));
    let (y0, mut y1) = range_of(lines.iter().flat_map(|l| l.points.iter().map(|p| p.1)));
    if legend {
        // Headroom for the legend, so that it does not hide the data.
        y1 += 0.08 * (y1 - y0) * (1 + lines.len()) as f64;
    }
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 16))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(plot_err)?;
    let (fx, fy) = (ticks(x1 - x0), ticks(y1 - y0));
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(y_desc)
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .light_line_style(RGBColor(238, 238, 238))
        .label_style((FONT, 12))
        .draw()
        .map_err(plot_err)?;
    for l in lines {
        let color = l.color;
        chart
            .draw_series(LineSeries::new(l.points.iter().copied(), color.stroke_width(1)))
            .map_err(plot_err)?
            .label(l.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
    }
    if legend {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .label_font((FONT, 12))
            .draw()
            .map_err(plot_err)?;
    }
    Ok(())
}

/// A histogram of `values` with the Gaussian of their mean and standard deviation (the
/// maximum-likelihood fit) scaled to the counts. The bins span the 0.1–99.9 % quantiles
/// (Freedman–Diaconis width, 10–80 bins) so that a few outliers do not squash the plot.
fn histogram_panel(area: &Area, title: &str, unit: &str, values: &[f64]) -> Plot {
    let mut v: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let Some(summary) = Summary::of(&v) else {
        return no_data(area, title);
    };
    v.sort_by(f64::total_cmp);
    let q = |p| quantile(&v, p).unwrap_or(0.0);
    let (mut lo, mut hi) = (q(0.001), q(0.999));
    if !(hi > lo) {
        let pad = (1e-6 * lo.abs()).max(1e-12);
        (lo, hi) = (lo - pad, hi + pad);
    }
    let width_fd = 2.0 * (q(0.75) - q(0.25)) / (v.len() as f64).cbrt();
    let bins = if width_fd > 0.0 { ((hi - lo) / width_fd).ceil() as usize } else { 10 }.clamp(10, 80);
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0u64; bins];
    for x in &v {
        if (lo..=hi).contains(x) {
            counts[(((x - lo) / width) as usize).min(bins - 1)] += 1;
        }
    }
    let (mu, sigma) = (summary.mean, summary.std_dev());
    let n = v.len() as f64;
    let gauss = |x: f64| {
        if sigma > 0.0 {
            n * width * (-0.5 * ((x - mu) / sigma).powi(2)).exp() / (sigma * std::f64::consts::TAU.sqrt())
        } else {
            0.0
        }
    };
    let peak = counts.iter().copied().max().unwrap_or(0) as f64;
    let y1 = peak.max(gauss(mu).min(4.0 * peak.max(1.0))) * 1.12 + 1.0;
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 16))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(lo..hi, 0.0..y1)
        .map_err(plot_err)?;
    let fx = ticks(hi - lo);
    let fy = |v: &f64| format!("{v:.0}");
    chart
        .configure_mesh()
        .x_desc(unit)
        .y_desc("count")
        .x_labels(5)
        .y_labels(5)
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .light_line_style(RGBColor(238, 238, 238))
        .label_style((FONT, 12))
        .draw()
        .map_err(plot_err)?;
    chart
        .draw_series(counts.iter().enumerate().map(|(i, c)| {
            let x = lo + i as f64 * width;
            Rectangle::new([(x, 0.0), (x + width, *c as f64)], BLUE_15.mix(0.45).filled())
        }))
        .map_err(plot_err)?
        .label(format!("{} samples", v.len()))
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], BLUE_15.mix(0.45).filled()));
    chart
        .draw_series(LineSeries::new(
            (0..=200).map(|i| {
                let x = lo + (hi - lo) * f64::from(i) / 200.0;
                (x, gauss(x).min(y1))
            }),
            RED.stroke_width(2),
        ))
        .map_err(plot_err)?
        .label(format!("Gaussian μ = {}, σ = {}", fx(&mu), super::tables::significant(sigma, 3)))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED.stroke_width(2)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .label_font((FONT, 11))
        .draw()
        .map_err(plot_err)?;
    Ok(())
}

/// A cube (centre, half side) holding every point: equal scales on the three axes.
fn cube(curves: &[&[Vec3]]) -> (Vec3, f64) {
    let mut lo = Vec3::repeat(f64::INFINITY);
    let mut hi = Vec3::repeat(f64::NEG_INFINITY);
    for p in curves.iter().flat_map(|c| c.iter()) {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    if !(lo.iter().all(|v| v.is_finite())) {
        return (Vec3::zeros(), 1.0);
    }
    let half = ((hi - lo).max() * 0.55).max(1e-9);
    ((lo + hi) * 0.5, half)
}

/// A 3-D curve plot in the array frame, drawn with the vertical x up: plot axes (y, x, z).
fn trajectory_panel(area: &Area, title: &str, unit: &str, curves: &[Curve], bounds: (Vec3, f64)) -> Plot {
    let (c, h) = bounds;
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{title} ({unit})"), (FONT, 15))
        .margin(10)
        .build_cartesian_3d(c.y - h..c.y + h, c.x - h..c.x + h, c.z - h..c.z + h)
        .map_err(plot_err)?;
    chart.with_projection(|mut p| {
        p.yaw = 0.6;
        p.pitch = 0.35;
        p.scale = 0.8;
        p.into_matrix()
    });
    let f = ticks(2.0 * h);
    chart
        .configure_axes()
        .label_style((FONT, 11))
        .light_grid_style(BLACK.mix(0.08))
        .max_light_lines(2)
        .x_formatter(&f)
        .y_formatter(&f)
        .z_formatter(&f)
        .draw()
        .map_err(plot_err)?;
    for c in curves {
        let color = c.color;
        let points = c.points.iter().map(|p| (p.y, p.x, p.z));
        let drawn = if c.stride == 1 {
            chart.draw_series(LineSeries::new(points, color.stroke_width(1)))
        } else {
            chart.draw_series(points.map(|p| Circle::new(p, 1, color.filled())))
        };
        let label =
            if c.stride == 1 { c.label.clone() } else { format!("{} (1 sample in {}, as dots)", c.label, c.stride) };
        drawn
            .map_err(plot_err)?
            .label(label.trim_start())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
    }
    if curves.iter().all(|c| c.label.is_empty() && c.stride == 1) {
        return Ok(());
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .label_font((FONT, 12))
        .draw()
        .map_err(plot_err)?;
    Ok(())
}

// ---- figures --------------------------------------------------------------------------------

fn histograms_structure(a: &Analysis) -> Plot<Figure> {
    let rs: Vec<_> = a.pass15.estimates.iter().filter_map(structure_of).collect();
    let q: [(&str, &str, Vec<f64>); 6] = [
        ("|m1|", "mA·m²", rs.iter().map(|r| r[(0, 0)]).collect()),
        ("|m2|", "mA·m²", rs.iter().map(|r| r.column(2).norm()).collect()),
        ("|D|", "mm", rs.iter().map(|r| r.column(1).norm()).collect()),
        ("α", "rad", rs.iter().map(|r| triplet_angles(r).alpha_rad).collect()),
        ("β", "rad", rs.iter().map(|r| triplet_angles(r).beta_rad).collect()),
        ("γ", "rad", rs.iter().map(|r| triplet_angles(r).gamma_rad).collect()),
    ];
    let svg = svg((1350, 760), "Distributions from the 15-parameter pass", |root| {
        for (area, (name, unit, values)) in root.split_evenly((2, 3)).iter().zip(&q) {
            histogram_panel(area, name, unit, values)?;
        }
        Ok(())
    })?;
    Ok(Figure {
        file: "histograms_15.svg",
        title: "Histograms of the structure (Figs. 5–6)".into(),
        caption: "Moduli |m1|, |m2|, |D| and angles α, β, γ of every locked 15-parameter sample, each with the \
                  Gaussian of the same mean and standard deviation (scaled to the counts). Static data give \
                  near-Gaussian shapes (Fig. 5); motion broadens and distorts them (Fig. 6)."
            .into(),
        svg,
    })
}

fn histograms_r(a: &Analysis) -> Plot<Figure> {
    let rs: Vec<_> = a.pass15.estimates.iter().filter_map(structure_of).collect();
    let entries = [
        ("R11", "mA·m²", 0, 0),
        ("R12", "mm", 0, 1),
        ("R22", "mm", 1, 1),
        ("R13", "mA·m²", 0, 2),
        ("R23", "mA·m²", 1, 2),
        ("R33", "mA·m²", 2, 2),
    ];
    let svg = svg((1350, 760), "Structure matrix entries R_ij from the 15-parameter pass", |root| {
        for (area, (name, unit, i, j)) in root.split_evenly((2, 3)).iter().zip(entries) {
            let values: Vec<f64> = rs.iter().map(|r| r[(i, j)]).collect();
            histogram_panel(area, name, unit, &values)?;
        }
        Ok(())
    })?;
    Ok(Figure {
        file: "histograms_r_15.svg",
        title: "Histograms of the R_ij".into(),
        caption: "The six entries of the upper-triangular R⁽ⁿ⁾ (QR of M = (m1, D, m2), Appendix), with Gaussians."
            .into(),
        svg,
    })
}

fn trajectories(a: &Analysis) -> Plot<Figure> {
    let curves = |e: &[Estimate]| {
        [
            curve("m1 at r", BLUE_15, vectors_of(e, |e| e.pose.r_mm)),
            curve("m2 at r′ = r + D", ORANGE_9, vectors_of(e, |e| e.pose.r2_mm())),
        ]
    };
    let (c15, c9) = (curves(&a.pass15.estimates), curves(&a.pass9.estimates));
    let bounds = cube(&[&c15[0].points, &c15[1].points, &c9[0].points, &c9[1].points]);
    let svg =
        svg((1400, 700), "Spatial trajectories of the two dipoles (vertical: x, horizontal: y, depth: z)", |root| {
            let panels = root.split_evenly((1, 2));
            trajectory_panel(&panels[0], "15 parameters", "mm", &c15, bounds)?;
            trajectory_panel(&panels[1], "9 parameters", "mm", &c9, bounds)
        })?;
    Ok(Figure {
        file: "trajectories.svg",
        title: "Trajectories of the dipoles (Fig. 7)".into(),
        caption: "Positions r of m1 and r′ = r + D of m2, array frame, from the 15-parameter (left) and the \
                  9-parameter pass (right), on the same axes. Fixing ⟨R⟩ tightens the trajectory."
            .into(),
        svg,
    })
}

fn vectors(a: &Analysis) -> Plot<Figure> {
    type Pick = fn(&Estimate) -> Vec3;
    let picks: [(&str, &str, Pick); 3] =
        [("m1", "mA·m²", |e| e.pose.m1_mam2), ("m2", "mA·m²", |e| e.pose.m2_mam2), ("D", "mm", |e| e.pose.d_mm)];
    let svg =
        svg((1400, 940), "Trajectories of the tips of m1, m2 and D (vertical: x, horizontal: y, depth: z)", |root| {
            let panels = root.split_evenly((2, 3));
            for (k, (name, unit, pick)) in picks.iter().enumerate() {
                let p15 = curve("", BLUE_15, vectors_of(&a.pass15.estimates, pick));
                let p9 = curve("", ORANGE_9, vectors_of(&a.pass9.estimates, pick));
                let bounds = cube(&[&p15.points, &p9.points]);
                trajectory_panel(&panels[k], &format!("{name}, 15 parameters"), unit, &[p15], bounds)?;
                trajectory_panel(&panels[3 + k], &format!("{name}, 9 parameters"), unit, &[p9], bounds)?;
            }
            Ok(())
        })?;
    Ok(Figure {
        file: "vectors.svg",
        title: "Trajectories of m1, m2 and D (Fig. 8)".into(),
        caption: "The tips of the vectors m1, m2 (mA·m²) and D (mm), array frame: 15-parameter pass (top), \
                  9-parameter pass (bottom), each pair on the same axes. With ⟨R⟩ fixed the moduli are constant."
            .into(),
        svg,
    })
}

/// Components x, y, z of a vector of the 15-parameter pass (and optionally the 9-parameter one,
/// shifted by `offset` as the paper's Fig. 9 does so that the lines do not overlap).
fn component_panels(
    a: &Analysis,
    panels: &[Area],
    name: &str,
    unit: &str,
    pick: fn(&Estimate) -> Vec3,
    nine: Option<f64>,
) -> Plot {
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        // A single line needs no legend.
        let label = if nine.is_some() { "15 parameters" } else { "" };
        let mut lines = vec![line(label, AXIS_COLORS[k], series(a, &a.pass15.estimates, |_, e| Some(pick(e)[k])))];
        if let Some(offset) = nine {
            lines.push(line(
                format!("9 parameters (+{offset} {unit})"),
                ORANGE_9,
                series(a, &a.pass9.estimates, |_, e| Some(pick(e)[k] + offset)),
            ));
        }
        time_panel(&panels[k], &format!("{name}_{axis}"), unit, &lines)?;
    }
    Ok(())
}

fn positions(a: &Analysis) -> Plot<Figure> {
    let svg = svg((1400, 940), "Positions versus time", |root| {
        let panels = root.split_evenly((3, 3));
        component_panels(a, &panels[0..3], "r", "mm", |e| e.pose.r_mm, Some(0.5))?;
        component_panels(a, &panels[3..6], "r′", "mm", |e| e.pose.r2_mm(), Some(0.5))?;
        component_panels(a, &panels[6..9], "D", "mm", |e| e.pose.d_mm, None)
    })?;
    Ok(Figure {
        file: "positions.svg",
        title: "Absolute and relative positions versus time (Fig. 9)".into(),
        caption: "r (m1), r′ = r + D (m2) and D from the 15-parameter pass; for r and r′ the 9-parameter pass in \
                  orange, displaced by +0.5 mm as in the paper so that the lines do not overlap."
            .into(),
        svg,
    })
}

fn fields(a: &Analysis) -> Plot<Figure> {
    let svg = svg((1400, 940), "Ambient field and dipoles versus time (15 parameters)", |root| {
        let panels = root.split_evenly((3, 3));
        component_panels(a, &panels[0..3], "B_geo", "µT", |e| e.pose.b_geo_ut, None)?;
        component_panels(a, &panels[3..6], "m1", "mA·m²", |e| e.pose.m1_mam2, None)?;
        component_panels(a, &panels[6..9], "m2", "mA·m²", |e| e.pose.m2_mam2, None)
    })?;
    Ok(Figure {
        file: "fields.svg",
        title: "Ambient field and dipoles versus time (Fig. 10)".into(),
        caption: "Components of B_geo, m1 and m2 from the 15-parameter pass.".into(),
        svg,
    })
}

fn precision(a: &Analysis) -> Plot<Figure> {
    let e = series(a, &a.pass15.estimates, |i, _| a.ef[i].map(|v| v.e));
    let f = series(a, &a.pass15.estimates, |i, _| a.ef[i].map(|v| v.f));
    let svg = svg((1400, 620), "Precision along the trajectory", |root| {
        let panels = root.split_evenly((2, 1));
        time_panel(&panels[0], "e = λ1/λ3 − 1 (anisotropy)", "e", &[line("", BLUE_15, e)])?;
        time_panel(&panels[1], "f = √((λ1² + λ2² + λ3²)/3) − 1 (scale)", "f", &[line("", ORANGE_9, f)])
    })?;
    Ok(Figure {
        file: "precision.svg",
        title: "SVD precision e and f versus time (Fig. 11)".into(),
        caption: "e and f of B = M⟨R⟩⁻¹ for every locked 15-parameter sample against the median ⟨R⟩; both are \
                  zero for a pure rotation of the assembly."
            .into(),
        svg,
    })
}

fn orientation(a: &Analysis) -> Plot<Figure> {
    if let Some(g) = &a.gaze {
        let t15 = unwrap_deg(series(a, &a.pass15.estimates, |i, _| g.torsion15_deg[i]));
        let t9 = unwrap_deg(series(a, &a.pass9.estimates, |i, _| g.torsion9_deg[i]));
        let svg = svg((1400, 480), "Torsion versus time", |root| {
            time_panel(
                root,
                "torsion about the gaze (unwrapped)",
                "deg",
                &[line("15 parameters", BLUE_15, t15), line("9 parameters", ORANGE_9, t9)],
            )
        })?;
        let u = g.direction;
        return Ok(Figure {
            file: "torsion.svg",
            title: "Torsion versus time".into(),
            caption: format!(
                "Twist of A = M⁽ⁿ⁾⟨M⁽⁰⁾⟩⁻¹ about the gaze (swing–twist), degrees, right-handed about the gaze; \
                 the reference ⟨M⁽⁰⁾⟩ is the mean of the first {} locked samples of each pass, fixating \
                 ({}, {}, {}).",
                g.samples, u.x, u.y, u.z
            ),
            svg,
        });
    }
    let e15 = euler_series(&a.pass15.estimates);
    let e9 = euler_series(&a.pass9.estimates);
    let svg = svg((1400, 940), "Orientation versus time: z-x-z Euler angles", |root| {
        let panels = root.split_evenly((3, 1));
        for (k, name) in ["θ", "φ (unwrapped)", "ψ (unwrapped)"].iter().enumerate() {
            let l15 = series(a, &a.pass15.estimates, |i, _| e15[i].map(|v| v[k] * 1e3));
            let l9 = series(a, &a.pass9.estimates, |i, _| e9[i].map(|v| v[k] * 1e3));
            time_panel(
                &panels[k],
                name,
                "mrad",
                &[line("15 parameters", BLUE_15, l15), line("9 parameters", ORANGE_9, l9)],
            )?;
        }
        Ok(())
    })?;
    Ok(Figure {
        file: "euler.svg",
        title: "Orientation versus time (no gaze reference: Euler angles instead of torsion)".into(),
        caption: "No --gaze-direction was given, so torsion cannot be defined; shown instead are the z-x-z Euler \
                  angles of U (intrinsic frame → array frame, U = Rz(φ)·Rx(θ)·Rz(ψ)), mrad, from both passes."
            .into(),
        svg,
    })
}

fn residuals(a: &Analysis) -> Plot<Figure> {
    let r15 = series(a, &a.pass15.estimates, |_, e| Some(e.report.rms_ut * 1e3));
    let r9 = series(a, &a.pass9.estimates, |_, e| Some(e.report.rms_ut * 1e3));
    let svg = svg((1400, 480), "Fit residuals versus time", |root| {
        time_panel(
            root,
            "RMS residual",
            "nT",
            &[line("15 parameters", BLUE_15, r15), line("9 parameters", ORANGE_9, r9)],
        )
    })?;
    Ok(Figure {
        file: "residuals.svg",
        title: "Residuals versus time".into(),
        caption: "RMS residual over the 3K field components of each locked sample, nT.".into(),
        svg,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_the_extremes_in_order() {
        let points: Vec<(f64, f64)> = (0..10_000).map(|i| (f64::from(i), if i == 4321 { 99.0 } else { 0.0 })).collect();
        let thinned = thin(points, 100);
        assert!(thinned.len() <= 200);
        assert!(thinned.contains(&(4321.0, 99.0)));
        assert!(thinned.windows(2).all(|w| w[0].0 < w[1].0));
    }
}

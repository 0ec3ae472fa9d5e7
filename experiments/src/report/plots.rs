//! PNG plots with plotters: learning curves and trial paths on the map.
//!
//! Text is drawn in DejaVu Sans, carried in the binary
//! (`experiments/assets/fonts/`, Bitstream Vera licence beside it), so
//! plots look the same on a machine with no fonts installed; AUDITRL_FONT
//! names another TrueType file to use instead.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::Context as _;
use auditrl_env::{Cell, Decision, GridMap, Outcome, Trial};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

/// DejaVu Sans 2.37.
const BUNDLED_FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Registers the font for plotters once; false if it could not be (plots
/// are then drawn without text, and a warning says why).
fn font_ready() -> bool {
    static READY: OnceLock<bool> = OnceLock::new();
    *READY.get_or_init(|| {
        if let Ok(p) = std::env::var("AUDITRL_FONT") {
            match std::fs::read(&p) {
                Ok(bytes) => {
                    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                    if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                        .is_ok()
                    {
                        return true;
                    }
                    tracing::warn!(
                        "AUDITRL_FONT={p} is not a TrueType font; using the bundled one"
                    );
                }
                Err(e) => tracing::warn!("AUDITRL_FONT={p}: {e}; using the bundled one"),
            }
        }
        match plotters::style::register_font("sans-serif", FontStyle::Normal, BUNDLED_FONT) {
            Ok(()) => true,
            Err(_) => {
                tracing::warn!("the bundled font did not load: plots have no text");
                false
            }
        }
    })
}

/// One line of a line chart, with an optional band (lower, upper) around it.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub band: Option<Vec<(f64, f64, f64)>>,
}

/// A line chart of one or more series.
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> anyhow::Result<()> {
    let text = font_ready();
    let pts = finite_points(series);
    let (x0, x1) = bounds(pts.iter().map(|p| p.0));
    let (y0, y1) = bounds(pts.iter().map(|p| p.1));
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(16);
    if text {
        builder
            .caption(title, ("sans-serif", 22))
            .x_label_area_size(40)
            .y_label_area_size(60);
    }
    let mut chart = builder.build_cartesian_2d(x0..x1, y0..y1)?;
    if text {
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style(("sans-serif", 14))
            .draw()?;
    } else {
        chart.configure_mesh().disable_mesh().draw()?;
    }
    for (i, s) in series.iter().enumerate() {
        draw_line(&mut chart, Palette99::pick(i).to_rgba(), s, text)?;
    }
    if text && series.len() > 1 {
        draw_legend(&mut chart)?;
    }
    root.present()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// A chart drawn in metres or in any other pair of real axes.
type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A point both of whose coordinates are finite (NaN marks a gap).
fn finite(&(x, y): &(f64, f64)) -> bool {
    x.is_finite() && y.is_finite()
}

/// Every finite point of the series and their bands: what the axes span.
fn finite_points(series: &[Series]) -> Vec<(f64, f64)> {
    series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .chain(series.iter().flat_map(|s| {
            s.band
                .iter()
                .flatten()
                .flat_map(|&(x, lo, hi)| [(x, lo), (x, hi)])
        }))
        .filter(finite)
        .collect()
}

/// One series: its band shaded, then its line, named in the legend.
fn draw_line(chart: &mut Chart, color: RGBAColor, s: &Series, text: bool) -> anyhow::Result<()> {
    if let Some(band) = &s.band {
        let mut poly: Vec<(f64, f64)> = band.iter().map(|&(x, lo, _)| (x, lo)).collect();
        poly.extend(band.iter().rev().map(|&(x, _, hi)| (x, hi)));
        poly.retain(finite);
        chart.draw_series(std::iter::once(Polygon::new(poly, color.mix(0.2).filled())))?;
    }
    let line: Vec<(f64, f64)> = s.points.iter().copied().filter(finite).collect();
    let drawn = chart.draw_series(LineSeries::new(line, color.stroke_width(2)))?;
    if text {
        drawn.label(s.name.clone()).legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
        });
    }
    Ok(())
}

/// The legend of the labelled series, boxed.
fn draw_legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>) -> anyhow::Result<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()?;
    Ok(())
}

fn bounds(it: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in it {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// Colour of a cell: obstacles dark, dirt from cream (clean) to brown.
fn cell_colour(map: &GridMap, c: Cell) -> RGBColor {
    if map.is_obstacle(c) {
        return RGBColor(60, 60, 60);
    }
    let d = map.dirt(c) as f64;
    let lerp = |a: f64, b: f64| (a + (b - a) * d) as u8;
    RGBColor(lerp(250.0, 140.0), lerp(248.0, 90.0), lerp(235.0, 40.0))
}

/// One or more robots' trials drawn on the map: cells shaded by dirt, each
/// path from the start, samples marked by result (green: dirty sample, red:
/// Type-I), skipped dirty waypoints (Type-II) as orange squares.
pub fn trial_map(
    path: &Path,
    title: &str,
    map: &GridMap,
    trials: &[(&str, &Trial)],
) -> anyhow::Result<()> {
    trial_maps(path, map, &[(title, trials)])
}

/// Several trial maps side by side (e.g. a fleet with and without sharing).
pub fn trial_maps(
    path: &Path,
    map: &GridMap,
    panels: &[(&str, &[(&str, &Trial)])],
) -> anyhow::Result<()> {
    let text = font_ready();
    let cs = map.cell_size as f64;
    let (w, h) = (map.cols() as f64 * cs, map.rows() as f64 * cs);
    let px = 640.0 / w.max(h);
    let panel = (
        (w * px) as u32 + 60,
        (h * px) as u32 + if text { 90 } else { 40 },
    );
    let root = BitMapBackend::new(path, (panel.0 * panels.len().max(1) as u32, panel.1))
        .into_drawing_area();
    root.fill(&WHITE)?;
    for (area, (title, trials)) in root
        .split_evenly((1, panels.len().max(1)))
        .iter()
        .zip(panels)
    {
        draw_trial_map(area, title, map, trials, text, px)?;
    }
    root.present()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn draw_trial_map(
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    map: &GridMap,
    trials: &[(&str, &Trial)],
    text: bool,
    px: f64,
) -> anyhow::Result<()> {
    let cs = map.cell_size as f64;
    let (w, h) = (map.cols() as f64 * cs, map.rows() as f64 * cs);
    let mut builder = ChartBuilder::on(root);
    builder.margin(20);
    if text {
        builder.caption(title, ("sans-serif", 20));
    }
    let mut chart = builder.build_cartesian_2d(0.0..w, 0.0..h)?;
    chart.draw_series(map.cells().map(|c| {
        let (x, y) = map.cell_centre(c);
        let (x, y) = (x as f64, y as f64);
        Rectangle::new(
            [(x - cs / 2.0, y - cs / 2.0), (x + cs / 2.0, y + cs / 2.0)],
            cell_colour(map, c).filled(),
        )
    }))?;
    for (i, (name, trial)) in trials.iter().enumerate() {
        let colour = Palette99::pick(i + 1).to_rgba();
        let (tx, ty) = trial.start_location;
        let mut line = vec![(tx as f64, ty as f64)];
        line.extend(
            trial
                .waypoints
                .iter()
                .map(|w| (w.location.0 as f64, w.location.1 as f64)),
        );
        let drawn = chart.draw_series(LineSeries::new(line, colour.stroke_width(3)))?;
        if text && trials.len() > 1 {
            drawn.label(name.to_string()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
            });
        }
        draw_waypoint_marks(&mut chart, trial, cs, px)?;
    }
    let (sx, sy) = map.cell_centre(map.start());
    chart.draw_series(std::iter::once(TriangleMarker::new(
        (sx as f64, sy as f64),
        (0.25 * cs * px) as i32,
        RGBColor(20, 60, 200).filled(),
    )))?;
    if text && trials.len() > 1 {
        draw_legend(&mut chart)?;
    }
    Ok(())
}

/// A trial's samples by result (green dot: dirty, red cross: Type-I) and
/// the dirty waypoints it passed without sampling (orange square: Type-II).
fn draw_waypoint_marks(chart: &mut Chart, trial: &Trial, cs: f64, px: f64) -> anyhow::Result<()> {
    let r = (0.18 * cs * px) as i32;
    for wp in &trial.waypoints {
        let p = (wp.location.0 as f64, wp.location.1 as f64);
        match (wp.decision, wp.outcome) {
            (Decision::Sample, Outcome::Success) => {
                chart.draw_series(std::iter::once(Circle::new(
                    p,
                    r,
                    RGBColor(30, 160, 60).filled(),
                )))?;
            }
            (Decision::Sample, _) => {
                chart.draw_series(std::iter::once(Cross::new(
                    p,
                    r,
                    RGBColor(210, 30, 30).stroke_width(3),
                )))?;
            }
            (Decision::NotSample, Outcome::TypeII) => {
                let d = 0.15 * cs;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(p.0 - d, p.1 - d), (p.0 + d, p.1 + d)],
                    RGBColor(240, 140, 0).stroke_width(2),
                )))?;
            }
            _ => {}
        }
    }
    Ok(())
}

/// Dirt hot spots (the paper's Fig. 12): the score-weighted kernel-density
/// estimate of `kde.rs` shaded over the map's free space (white to red),
/// obstacles dark, each sample a dot.
pub fn hotspots(
    path: &Path,
    title: &str,
    map: &GridMap,
    points: &[super::kde::ScoredPoint],
    bandwidth: f64,
) -> anyhow::Result<()> {
    let text = font_ready();
    let cs = map.cell_size as f64;
    let (w, h) = (map.cols() as f64 * cs, map.rows() as f64 * cs);
    let px = 640.0 / w.max(h);
    let root = BitMapBackend::new(
        path,
        (
            (w * px) as u32 + 60,
            (h * px) as u32 + if text { 90 } else { 40 },
        ),
    )
    .into_drawing_area();
    root.fill(&WHITE)?;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(20);
    if text {
        builder.caption(title, ("sans-serif", 20));
    }
    let mut chart = builder.build_cartesian_2d(0.0..w, 0.0..h)?;
    // 8 x 8 squares per cell.
    let sub = 8;
    let (nx, ny) = (map.cols() * sub, map.rows() * sub);
    let grid = super::kde::density_grid(points, bandwidth, (w, h), (nx, ny));
    let top = grid.iter().cloned().fold(0.0f64, f64::max);
    let (dx, dy) = (w / nx as f64, h / ny as f64);
    chart.draw_series(
        (0..ny)
            .flat_map(|j| (0..nx).map(move |i| (i, j)))
            .map(|(i, j)| {
                let (x, y) = (i as f64 * dx, j as f64 * dy);
                let cell = map
                    .cell_at((map.rows() - 1 - (y / cs) as usize) * map.cols() + (x / cs) as usize);
                let colour = if map.is_obstacle(cell) {
                    RGBColor(60, 60, 60)
                } else {
                    let v = if top > 0.0 {
                        grid[j * nx + i] / top
                    } else {
                        0.0
                    };
                    let lerp = |a: f64, b: f64| (a + (b - a) * v) as u8;
                    RGBColor(255, lerp(255.0, 30.0), lerp(255.0, 20.0))
                };
                Rectangle::new([(x, y), (x + dx, y + dy)], colour.filled())
            }),
    )?;
    chart.draw_series(
        points
            .iter()
            .map(|p| Circle::new((p.x, p.y), 3, RGBColor(20, 60, 200).filled())),
    )?;
    root.present()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_drawn_with_the_bundled_font_on_any_machine() {
        // No system font is read: what draws here is the font in the binary.
        assert!(font_ready());
        let (w, h) = (200u32, 60u32);
        let mut buf = vec![255u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            root.fill(&WHITE).unwrap();
            let style = ("sans-serif", 30).into_font().color(&BLACK);
            root.draw(&Text::new("Recall", (10, 10), style)).unwrap();
            root.present().unwrap();
        }
        let dark = buf.chunks(3).filter(|p| p[0] < 128).count();
        assert!(dark > 100, "only {dark} dark pixels: no text drawn");
    }
}

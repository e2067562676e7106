//! PNG line plots: stacked panels of series against a shared kind of x axis, with optional
//! shaded x ranges (layers). One function serves every scenario.

use crate::error::{LabError, Result};
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// One curve.
#[derive(Debug)]
pub struct Series {
    pub label: String,
    pub color: RGBColor,
    pub points: Vec<(f64, f64)>,
}

/// A shaded x range with a label (e.g. a bone layer).
#[derive(Debug)]
pub struct Band {
    pub x0: f64,
    pub x1: f64,
    pub color: RGBColor,
    pub label: String,
}

/// One panel of a figure.
#[derive(Debug)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub bands: Vec<Band>,
}

/// Font files tried in order (Debian's fonts-dejavu-core, which the machine image has).
const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// plotters' ab_glyph backend draws text only with a registered font: register DejaVu once.
fn ensure_font() -> Result<()> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let path = FONT_PATHS.iter().find(|p| Path::new(p).exists()).ok_or_else(|| {
            format!("no TrueType font found for plot labels (looked in {FONT_PATHS:?}); install Debian's fonts-dejavu-core")
        })?;
        let bytes = std::fs::read(path).map_err(|e| format!("reading {path}: {e}"))?;
        // Registered fonts must live for the whole process.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).map_err(|_| format!("{path} is not a usable font"))
    })
    .clone()
    .map_err(LabError::Plot)
}

fn range_of(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9 + hi.abs() * 1e-3);
    (lo - pad, hi + pad)
}

/// Draws `panels` stacked vertically into a PNG of `width` × (`panel_height` · panels).
pub fn draw(
    path: &Path,
    title: &str,
    panels: &[Panel],
    width: u32,
    panel_height: u32,
) -> Result<()> {
    ensure_font()?;
    let height = panel_height * panels.len() as u32 + 40;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    for (area, panel) in root.split_evenly((panels.len(), 1)).iter().zip(panels) {
        // The x range holds the series and the bands (a measured range beside a distribution).
        let (x0, x1) = range_of(
            panel
                .series
                .iter()
                .flat_map(|s| s.points.iter().map(|p| p.0))
                .chain(panel.bands.iter().flat_map(|b| [b.x0, b.x1]))
                .filter(|x| x.is_finite()),
        );
        let (y0, y1) = range_of(
            panel
                .series
                .iter()
                .flat_map(|s| s.points.iter().map(|p| p.1)),
        );
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(&panel.x_label)
            .y_desc(&panel.y_label)
            .label_style(("sans-serif", 12))
            .draw()?;
        for band in &panel.bands {
            let (a, b) = (band.x0.max(x0), band.x1.min(x1));
            if a >= b {
                continue;
            }
            let color = band.color;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(a, y0), (b, y1)],
                    color.mix(0.18).filled(),
                )))?
                .label(band.label.clone())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 14, y + 5)], color.mix(0.4).filled())
                });
        }
        for s in &panel.series {
            let color = s.color;
            let drawn = chart.draw_series(LineSeries::new(
                s.points.iter().copied(),
                color.stroke_width(2),
            ))?;
            // An unlabelled series shares the legend entry of the one before it.
            if !s.label.is_empty() {
                drawn.label(s.label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 14, y)], color.stroke_width(2))
                });
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    root.present()
        .map_err(|e| LabError::Plot(format!("writing {}: {e}", path.display())))?;
    Ok(())
}

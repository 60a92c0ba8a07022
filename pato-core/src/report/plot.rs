//! PNG line charts (plotters) with titles, labelled axes and legends: loss curves now, the
//! uncertainty-over-time plots of calibration later. The font ships inside the binary, so plots
//! have text on machines without system fonts.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use crate::files::FileError;

/// A named series of (x, y) points.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    /// Drawn as dots instead of a line.
    pub dots: bool,
}

/// A horizontal line across the plot, e.g. a threshold.
#[derive(Debug, Clone)]
pub struct HLine {
    pub name: String,
    pub y: f64,
    pub color: RGBColor,
}

/// A shaded x-interval, e.g. steps at a decision point.
#[derive(Debug, Clone)]
pub struct Band {
    pub name: String,
    pub ranges: Vec<(f64, f64)>,
    pub color: RGBColor,
}

#[derive(Debug, Clone)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub log_y: bool,
    pub series: Vec<Series>,
    pub hlines: Vec<HLine>,
    pub bands: Vec<Band>,
}

pub const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Share of the data's y span added above it, where the legend sits.
const LEGEND_HEADROOM: f64 = 0.45;

pub(crate) fn register_fonts() {
    static FONTS: Once = Once::new();
    FONTS.call_once(|| {
        // A font that fails to parse would only cost the text, not the plot.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
    });
}

impl LineChart {
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> Self {
        Self { title: title.into(), x_label: x_label.into(), y_label: y_label.into(), log_x: false, log_y: false, series: vec![], hlines: vec![], bands: vec![] }
    }

    pub fn series(mut self, name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        let color = PALETTE[self.series.len() % PALETTE.len()];
        self.series.push(Series { name: name.into(), points, color, dots: false });
        self
    }

    /// Writes the chart to `path` as a 1000 x 560 PNG.
    pub fn draw(&self, path: &Path) -> Result<(), FileError> {
        draw_stacked(path, std::slice::from_ref(self), 560)
    }

    fn draw_on(&self, area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), String> {
        let err = |e: &dyn std::fmt::Display| e.to_string();
        let finite = |v: f64| v.is_finite() && (!self.log_y || v > 0.0);
        let xs = self.series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).chain(self.bands.iter().flat_map(|b| b.ranges.iter().flat_map(|r| [r.0, r.1])));
        let ys = self.series.iter().flat_map(|s| s.points.iter().map(|p| p.1)).chain(self.hlines.iter().map(|h| h.y)).filter(|v| finite(*v));
        let (x0, x1) = if self.log_x {
            let (lo, hi) = xs.filter(|v| v.is_finite() && *v > 0.0).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
            if lo.is_finite() && hi > lo { (lo, hi) } else if lo.is_finite() { (lo / 10.0, lo * 10.0) } else { (1e-6, 1.0) }
        } else {
            bounds(xs, 0.0)
        };
        let (y0, y1) = if self.log_y {
            // Padded by a factor, not an offset: an offset below zero would stretch a log axis
            // down to its floor.
            let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
            let (lo, hi) = if lo.is_finite() { (lo / 1.5, if hi > lo { hi * 1.5 } else { lo * 10.0 }) } else { (1e-6, 1.0) };
            // Headroom above the data for the legend, so it never hides a curve or a band.
            (lo, hi * (hi / lo).powf(LEGEND_HEADROOM))
        } else {
            let (lo, hi) = bounds(ys, 0.05);
            (lo, hi + LEGEND_HEADROOM * (hi - lo))
        };
        let mut builder = ChartBuilder::on(area);
        builder.caption(&self.title, ("sans-serif", 22)).margin(14).x_label_area_size(44).y_label_area_size(86);
        macro_rules! finish {
            ($chart:expr) => {{
                let mut chart = $chart;
                chart.configure_mesh().x_desc(&self.x_label).y_desc(&self.y_label).x_label_formatter(&|v| tick(*v)).y_label_formatter(&|v| tick(*v)).y_labels(8).label_style(("sans-serif", 15)).axis_desc_style(("sans-serif", 17)).draw().map_err(|e| err(&e))?;
                for band in &self.bands {
                    let color = band.color.mix(0.18);
                    let mut first = true;
                    for &(a, b) in &band.ranges {
                        let series = chart.draw_series(std::iter::once(Rectangle::new([(a, y0), (b, y1)], color.filled()))).map_err(|e| err(&e))?;
                        if first {
                            series.label(&band.name).legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 18, y + 6)], color.filled()));
                            first = false;
                        }
                    }
                }
                for s in &self.series {
                    let color = s.color;
                    let points: Vec<(f64, f64)> = s.points.iter().copied().filter(|p| finite(p.1)).collect();
                    if s.dots {
                        chart.draw_series(points.iter().map(|&p| Circle::new(p, 4, color.filled()))).map_err(|e| err(&e))?
                            .label(&s.name).legend(move |(x, y)| Circle::new((x + 9, y), 4, color.filled()));
                    } else {
                        chart.draw_series(LineSeries::new(points, color.stroke_width(2))).map_err(|e| err(&e))?
                            .label(&s.name).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
                    }
                }
                for h in &self.hlines {
                    let color = h.color;
                    chart.draw_series(DashedLineSeries::new(vec![(x0, h.y), (x1, h.y)], 8, 5, color.stroke_width(2))).map_err(|e| err(&e))?
                        .label(&h.name).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
                }
                chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).label_font(("sans-serif", 14)).position(SeriesLabelPosition::UpperRight).draw().map_err(|e| err(&e))?;
            }};
        }
        match (self.log_x, self.log_y) {
            (false, true) => finish!(builder.build_cartesian_2d(x0..x1, (y0..y1).log_scale()).map_err(|e| err(&e))?),
            (false, false) => finish!(builder.build_cartesian_2d(x0..x1, y0..y1).map_err(|e| err(&e))?),
            (true, true) => finish!(builder.build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale()).map_err(|e| err(&e))?),
            (true, false) => finish!(builder.build_cartesian_2d((x0..x1).log_scale(), y0..y1).map_err(|e| err(&e))?),
        }
        Ok(())
    }
}

/// Draws `charts` one above the other into one PNG, `panel_height` pixels each.
pub fn draw_stacked(path: &Path, charts: &[LineChart], panel_height: u32) -> Result<(), FileError> {
    register_fonts();
    // Through a temporary file, so an interrupted run never leaves half a PNG under the name.
    crate::files::write_via_path(path, |tmp| {
        let root = BitMapBackend::new(tmp, (1000, panel_height * charts.len().max(1) as u32)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        for (chart, area) in charts.iter().zip(root.split_evenly((charts.len().max(1), 1))) {
            chart.draw_on(&area)?;
        }
        root.present().map_err(|e| e.to_string())
    })
}

/// A tick label: plain for ordinary magnitudes, scientific for tiny or huge ones.
fn tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if (1e-2..1e4).contains(&a) {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.1e}")
    }
}

/// Min and max of `values` padded by `pad` of the range; a safe range when empty or flat.
fn bounds(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5 * lo.abs().max(1e-6), hi + 0.5 * hi.abs().max(1e-6));
    }
    let p = (hi - lo) * pad;
    (lo - p, hi + p)
}

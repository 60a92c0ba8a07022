//! PNG grouped bar charts with error bars: one group per condition (task, fleet size), one bar
//! per method, mean and spread over seeds, the kind of figure the comparison tables turn into.
//! Same look as the line charts of `plot.rs`: its embedded font, palette and size.

use std::path::Path;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::plot::{PALETTE, register_fonts};
use crate::files::FileError;

/// One method's bars: `values[g]` is (mean, error-bar half-height, e.g. the std) for group g,
/// None for no bar.
#[derive(Debug, Clone)]
pub struct BarSeries {
    pub name: String,
    pub values: Vec<Option<(f64, f64)>>,
    pub color: RGBColor,
}

#[derive(Debug, Clone)]
pub struct BarChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub groups: Vec<String>,
    pub series: Vec<BarSeries>,
    /// Error bars stop here (0 for counts, times and rates, which cannot be negative).
    pub floor: Option<f64>,
}

/// Share of a group's width the bars take; the rest separates groups.
const GROUP_FILL: f64 = 0.8;

impl BarChart {
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>, groups: Vec<String>) -> Self {
        Self { title: title.into(), x_label: x_label.into(), y_label: y_label.into(), groups, series: vec![], floor: None }
    }

    /// Error bars do not reach below `floor` (a std of a non-negative quantity can).
    pub fn floor(mut self, floor: f64) -> Self {
        self.floor = Some(floor);
        self
    }

    fn lower(&self, mean: f64, err: f64) -> f64 {
        self.floor.map_or(mean - err, |f| (mean - err).max(f.min(mean)))
    }

    pub fn series(mut self, name: impl Into<String>, values: Vec<Option<(f64, f64)>>) -> Self {
        let color = PALETTE[self.series.len() % PALETTE.len()];
        self.series.push(BarSeries { name: name.into(), values, color });
        self
    }

    /// The bars that get drawn: (series, group, mean, error half-height), finite means only; a
    /// non-finite or negative error draws no error bar.
    fn bars(&self) -> impl Iterator<Item = (usize, usize, f64, f64)> + '_ {
        self.series.iter().enumerate().flat_map(move |(s, series)| {
            series.values.iter().take(self.groups.len()).enumerate().filter_map(move |(g, v)| {
                let (mean, err) = (*v)?;
                mean.is_finite().then(|| (s, g, mean, if err.is_finite() && err > 0.0 { err } else { 0.0 }))
            })
        })
    }

    /// The y range: from 0 (lower if a bar or error bar goes below) to a little above the
    /// highest mean + error, leaving room for the value labels and the legend.
    fn y_range(&self) -> (f64, f64) {
        let (mut lo, mut hi) = (0.0f64, 0.0f64);
        for (_, _, mean, err) in self.bars() {
            lo = lo.min(self.lower(mean, err));
            hi = hi.max(mean + err);
        }
        if hi - lo < 1e-12 {
            return (lo, lo + 1.0);
        }
        let pad = (hi - lo) * 0.15;
        (if lo < 0.0 { lo - pad } else { 0.0 }, if hi > 0.0 { hi + pad } else { pad * 0.5 })
    }

    /// Writes the chart to `path` as a 1000 x 560 PNG, creating the folder.
    pub fn draw(&self, path: &Path) -> Result<(), FileError> {
        register_fonts();
        // Through a temporary file, so an interrupted run never leaves half a PNG under the name.
        crate::files::write_via_path(path, |tmp| {
            let root = BitMapBackend::new(tmp, (1000, 560)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            self.draw_on(&root)?;
            root.present().map_err(|e| e.to_string())
        })
    }

    fn draw_on(&self, area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), String> {
        let err = |e: &dyn std::fmt::Display| e.to_string();
        let n_groups = self.groups.len().max(1);
        let (y0, y1) = self.y_range();
        let x_range = GroupAxis { linear: (0.0..n_groups as f64).into(), groups: self.groups.len() };
        let group_name = |v: &f64| {
            let g = (v - 0.5).round();
            if g >= 0.0 { self.groups.get(g as usize).cloned().unwrap_or_default() } else { String::new() }
        };
        let mut chart = ChartBuilder::on(area)
            .caption(&self.title, ("sans-serif", 22))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(86)
            .build_cartesian_2d(x_range, y0..y1)
            .map_err(|e| err(&e))?;
        chart.configure_mesh().disable_x_mesh().x_desc(&self.x_label).y_desc(&self.y_label).x_label_formatter(&group_name).y_labels(8).label_style(("sans-serif", 15)).axis_desc_style(("sans-serif", 17)).draw().map_err(|e| err(&e))?;

        let width = GROUP_FILL / self.series.len().max(1) as f64;
        let slot = |s: usize, g: usize| g as f64 + (1.0 - GROUP_FILL) / 2.0 + s as f64 * width;
        let bars: Vec<(usize, usize, f64, f64)> = self.bars().collect();
        for (s, series) in self.series.iter().enumerate() {
            let color = series.color;
            let mine = bars.iter().filter(|b| b.0 == s);
            // A small gap between neighbouring bars of one group.
            let rects = mine.clone().map(|&(_, g, mean, _)| Rectangle::new([(slot(s, g) + width * 0.06, 0.0), (slot(s, g) + width * 0.94, mean)], color.filled()));
            chart.draw_series(rects).map_err(|e| err(&e))?.label(&series.name).legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 18, y + 6)], color.filled()));
            for &(_, g, mean, e) in mine {
                let centre = slot(s, g) + width / 2.0;
                if e > 0.0 {
                    let cap = width * 0.18;
                    let style = BLACK.stroke_width(2);
                    let low = self.lower(mean, e);
                    let lines = [vec![(centre, low), (centre, mean + e)], vec![(centre - cap, low), (centre + cap, low)], vec![(centre - cap, mean + e), (centre + cap, mean + e)]];
                    chart.draw_series(lines.into_iter().map(|l| PathElement::new(l, style))).map_err(|e| err(&e))?;
                }
                // Above the bar and its error bar, or below them for a negative mean.
                let (anchor, offset, vpos) = if mean >= 0.0 { (mean + e, -4, VPos::Bottom) } else { (self.lower(mean, e), 4, VPos::Top) };
                let style = TextStyle::from(("sans-serif", 13).into_font()).pos(Pos::new(HPos::Center, vpos));
                let label = EmptyElement::at((centre, anchor)) + Text::new(value_label(mean), (0, offset), style);
                chart.draw_series(std::iter::once(label)).map_err(|e| err(&e))?;
            }
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).label_font(("sans-serif", 14)).position(SeriesLabelPosition::UpperRight).draw().map_err(|e| err(&e))?;
        Ok(())
    }
}

/// The x axis: group g spans [g, g + 1] with its tick, and name, at the centre. Its own type
/// because plotters' f64 axis picks its own ticks, and its key-point wrapper loses the f64 label
/// formatter the mesh needs.
struct GroupAxis {
    linear: RangedCoordf64,
    groups: usize,
}

impl Ranged for GroupAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.linear.map(value, limit)
    }

    fn key_points<Hint: KeyPointHint>(&self, _hint: Hint) -> Vec<f64> {
        (0..self.groups).map(|g| g as f64 + 0.5).collect()
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.linear.range()
    }
}

/// A bar's value with three significant digits ("28.3", "0.512", "1250"), scientific when tiny
/// or huge.
fn value_label(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if (1e-3..1e5).contains(&a) {
        let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
        format!("{v:.decimals$}")
    } else {
        format!("{v:.2e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_a_grouped_bar_chart() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nested/bars.png");
        let groups = vec!["1 robot".to_string(), "4 robots".to_string(), "16 robots".to_string()];
        let chart = BarChart::new("Demonstrations per hour", "fleet size", "demos / h", groups)
            .series("PATO", vec![Some((28.3, 3.1)), Some((61.0, 5.5)), Some((140.2, 12.0))])
            .series("unassisted", vec![Some((20.1, 2.0)), None, Some((f64::NAN, 1.0))]);
        assert_eq!(chart.series[1].color, PALETTE[1]);
        chart.draw(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.starts_with(&[0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n']));
        assert!(bytes.len() > 5_000, "{} bytes", bytes.len());
        assert_eq!(std::fs::read_dir(path.parent().unwrap()).unwrap().count(), 1, "written through a temporary file that is gone");
        // NaN and None draw no bar.
        assert_eq!(chart.bars().count(), 4);
    }

    #[test]
    fn negative_values_and_empty_charts_draw() {
        let dir = tempfile::tempdir().unwrap();
        let chart = BarChart::new("Return", "task", "return", vec!["a".into(), "b".into()]).series("x", vec![Some((-2.0, 0.5)), Some((3.0, f64::NAN))]);
        let (lo, hi) = chart.y_range();
        assert!(lo < -2.5 && hi > 3.0, "{lo}..{hi}");
        chart.draw(&dir.path().join("neg.png")).unwrap();
        let empty = BarChart::new("Nothing", "x", "y", vec![]);
        assert_eq!(empty.y_range(), (0.0, 1.0));
        empty.draw(&dir.path().join("empty.png")).unwrap();
    }

    #[test]
    fn a_floor_stops_error_bars_of_counts_at_zero() {
        let counts = || BarChart::new("Demonstrations", "method", "demos", vec!["a".into()]).series("x", vec![Some((1.0, 3.0))]);
        assert!(counts().y_range().0 < 0.0, "without a floor the std reaches below zero");
        assert_eq!(counts().floor(0.0).y_range().0, 0.0);
        assert_eq!(counts().floor(0.0).lower(1.0, 3.0), 0.0);
        assert_eq!(counts().floor(0.0).lower(5.0, 3.0), 2.0);
    }

    #[test]
    fn value_labels() {
        assert_eq!(value_label(28.3), "28.3");
        assert_eq!(value_label(28.349), "28.3");
        assert_eq!(value_label(0.5123), "0.512");
        assert_eq!(value_label(1250.0), "1250");
        assert_eq!(value_label(-3.0), "-3.00");
        assert_eq!(value_label(0.0), "0");
    }
}

//! A study table: its rows (ours, the paper's, the paired test) and their Markdown.

use super::*;

/// One row of a study table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// What is measured, or the cell (fleet size, variant, data set).
    pub group: String,
    pub method: String,
    #[serde(flatten)]
    pub ours: Summary,
    pub paper: Option<String>,
    pub paper_mean: Option<f64>,
    /// The paired test against `versus` over the same operators (or seeds).
    pub versus: Option<String>,
    pub p_value: Option<f64>,
    pub pairs: Option<usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Table {
    pub name: String,
    pub title: String,
    pub group_header: String,
    /// How the rows were measured (operators, seeds, sessions).
    pub note: String,
    pub rows: Vec<Row>,
}

pub(super) fn values(cell: &[(usize, &Metrics)], f: &dyn Fn(&Metrics) -> f64) -> BTreeMap<usize, f64> {
    cell.iter().map(|(op, m)| (*op, f(m))).collect()
}

/// A row of `cell`'s values, with a paired test against `reference` where given.
pub(super) fn row(group: &str, method: &str, ours: &BTreeMap<usize, f64>, paper: Option<PaperValue>, versus: Option<(&str, &BTreeMap<usize, f64>)>) -> Row {
    let list: Vec<f64> = ours.values().copied().collect();
    let (mut name, mut p, mut pairs) = (None, None, None);
    if let Some((vname, reference)) = versus {
        let (x, y): (Vec<f64>, Vec<f64>) = ours.iter().filter_map(|(op, v)| reference.get(op).map(|r| (*v, *r))).filter(|(a, b)| a.is_finite() && b.is_finite()).unzip();
        name = Some(vname.to_string());
        pairs = Some(x.len());
        // All pairs equal: no evidence either way.
        p = Some(wilcoxon_signed_rank(&x, &y).map_or(1.0, |w| w.p_value));
    }
    Row { group: group.into(), method: method.into(), ours: summarize(&list), paper: paper.map(|v| v.text()), paper_mean: paper.map(|v| v.mean), versus: name, p_value: p, pairs }
}

/// A row of one cell's values with no paired test.
pub(in crate::study) fn cell_row(group: &str, method: &str, values: &BTreeMap<usize, f64>, paper: Option<PaperValue>) -> Row {
    row(group, method, values, paper, None)
}

pub(super) fn percent(v: f64) -> f64 {
    100.0 * v
}

pub(super) type MetricFn = fn(&Metrics) -> f64;

/// A measure of a session, and where the paper has one, its value per method.
pub(super) type Measure = Box<dyn Fn(&Metrics) -> f64>;
pub(super) type PaperFn = fn(Method) -> Option<PaperValue>;

pub(super) fn fmt_value(v: f64) -> String {
    if !v.is_finite() {
        "–".into()
    } else if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

pub(super) fn fmt_p(p: f64) -> String {
    if p < 0.001 { "p < 0.001".into() } else { format!("p = {p:.3}") }
}

impl Table {
    pub fn markdown(&self) -> String {
        let mut s = format!("### {}\n\n{}.\n\n| {} | method | ours (mean ± std) | 95 % interval | n | paper | paired test |\n| --- | --- | --- | --- | --- | --- | --- |\n", self.title, self.note, self.group_header);
        for r in &self.rows {
            let ours = if r.ours.n == 0 { "–".to_string() } else { format!("{} ± {}", fmt_value(r.ours.mean), fmt_value(r.ours.std)) };
            let interval = if r.ours.n == 0 { "–".to_string() } else { format!("[{}, {}]", fmt_value(r.ours.ci_low), fmt_value(r.ours.ci_high)) };
            let test = match (&r.versus, r.p_value, r.pairs) {
                (Some(v), Some(p), Some(n)) => format!("vs {v}: {} (n = {n})", fmt_p(p)),
                _ => String::new(),
            };
            s.push_str(&format!("| {} | {} | {} | {} | {} | {} | {} |\n", r.group, r.method, ours, interval, r.ours.n, r.paper.as_deref().unwrap_or(""), test));
        }
        s
    }

    fn frame(&self) -> PolarsResult<DataFrame> {
        let n = self.rows.len();
        let text = |f: &dyn Fn(&Row) -> Option<String>| self.rows.iter().map(f).collect::<Vec<Option<String>>>();
        let num = |f: &dyn Fn(&Row) -> Option<f64>| self.rows.iter().map(f).collect::<Vec<Option<f64>>>();
        DataFrame::new(
            n,
            vec![
                Column::new(self.group_header.as_str().into(), text(&|r| Some(r.group.clone()))),
                Column::new("method".into(), text(&|r| Some(r.method.clone()))),
                Column::new("mean".into(), num(&|r| Some(r.ours.mean).filter(|v| v.is_finite()))),
                Column::new("std".into(), num(&|r| Some(r.ours.std).filter(|v| v.is_finite()))),
                Column::new("ci95_low".into(), num(&|r| Some(r.ours.ci_low).filter(|v| v.is_finite()))),
                Column::new("ci95_high".into(), num(&|r| Some(r.ours.ci_high).filter(|v| v.is_finite()))),
                Column::new("n".into(), self.rows.iter().map(|r| r.ours.n as u32).collect::<Vec<_>>()),
                Column::new("paper".into(), text(&|r| r.paper.clone())),
                Column::new("paper_mean".into(), num(&|r| r.paper_mean)),
                Column::new("versus".into(), text(&|r| r.versus.clone())),
                Column::new("wilcoxon_p".into(), num(&|r| r.p_value)),
                Column::new("pairs".into(), self.rows.iter().map(|r| r.pairs.map(|p| p as u32)).collect::<Vec<_>>()),
            ],
        )
    }

    /// Writes `<dir>/<name>.md` and `<dir>/<name>.csv`.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>, Error> {
        let md = dir.join(format!("{}.md", self.name));
        crate::files::write_bytes(&md, self.markdown().as_bytes())?;
        let csv = dir.join(format!("{}.csv", self.name));
        let encode = |e: polars::error::PolarsError| crate::files::FileError::Encode { path: csv.clone(), message: e.to_string() };
        let mut df = self.frame().map_err(encode)?;
        let mut bytes = vec![];
        CsvWriter::new(&mut bytes).finish(&mut df).map_err(encode)?;
        crate::files::write_bytes(&csv, &bytes)?;
        Ok(vec![md, csv])
    }

    pub(super) fn mean_std(&self, group: &str, method: &str) -> Option<(f64, f64)> {
        self.rows.iter().find(|r| r.group == group && r.method == method).filter(|r| r.ours.n > 0 && r.ours.mean.is_finite()).map(|r| (r.ours.mean, if r.ours.std.is_finite() { r.ours.std } else { 0.0 }))
    }

    pub(super) fn paper_of(&self, group: &str, method: &str) -> Option<(f64, f64)> {
        self.rows.iter().find(|r| r.group == group && r.method == method).and_then(|r| r.paper_mean.map(|m| (m, 0.0)))
    }

    pub(super) fn groups(&self) -> Vec<String> {
        let mut g: Vec<String> = vec![];
        for r in &self.rows {
            if !g.contains(&r.group) {
                g.push(r.group.clone());
            }
        }
        g
    }

    pub(super) fn methods(&self) -> Vec<String> {
        let mut m: Vec<String> = vec![];
        for r in &self.rows {
            if !m.contains(&r.method) {
                m.push(r.method.clone());
            }
        }
        m
    }
}

//! Per-feature statistics in LeRobot v3's form, so a LeRobot policy finds its normalisation
//! statistics without recomputing them: each numeric feature gets `min`, `max`, `mean`, `std`
//! (population), `count` (frames) and the quantiles `q01`, `q10`, `q50`, `q90`, `q99`, one value per
//! dimension (`count` is one number). They are stored per episode as `stats/<feature>/<stat>`
//! columns of the episode table and over the whole dataset in `meta/stats.json`.
//!
//! The statistics describe a column as stored, as LeRobot computes them (PATO's sentinels
//! included). A frame holding NaN, which PATO never writes but other datasets may, is not
//! counted: an episode with no value at all has a count of 0 and NaN statistics, and leaves no
//! trace in the dataset's statistics.

use polars::prelude::*;

/// The quantiles LeRobot stores, by the name it stores them under.
pub const QUANTILES: [(&str, f64); 5] = [("q01", 0.01), ("q10", 0.10), ("q50", 0.50), ("q90", 0.90), ("q99", 0.99)];

/// The statistics of one feature over some frames.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// Frames with a value.
    pub count: u64,
    /// One vector per entry of [`QUANTILES`], in that order.
    pub quantiles: Vec<Vec<f64>>,
}

impl FeatureStats {
    /// Statistics of `rows` (row-major, `width` values a frame). A frame holding a non-finite
    /// value has no value and is skipped. Quantiles interpolate linearly between order
    /// statistics; one frame gives its own value for each.
    pub fn compute(width: usize, rows: &[f64]) -> Self {
        let kept: Vec<&[f64]> = rows.chunks(width.max(1)).filter(|r| r.iter().all(|v| v.is_finite())).collect();
        let n = kept.len();
        if n == 0 || width == 0 {
            let nan = vec![f64::NAN; width];
            return Self { min: nan.clone(), max: nan.clone(), mean: nan.clone(), std: nan.clone(), count: 0, quantiles: vec![nan; QUANTILES.len()] };
        }
        let mut out = Self { min: vec![], max: vec![], mean: vec![], std: vec![], count: n as u64, quantiles: vec![vec![]; QUANTILES.len()] };
        for d in 0..width {
            let mut v: Vec<f64> = kept.iter().map(|r| r[d]).collect();
            v.sort_by(f64::total_cmp);
            let mean = v.iter().sum::<f64>() / n as f64;
            let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
            out.min.push(v[0]);
            out.max.push(v[n - 1]);
            out.mean.push(mean);
            out.std.push(var.sqrt());
            for (slot, (_, q)) in out.quantiles.iter_mut().zip(QUANTILES) {
                let h = (n - 1) as f64 * q;
                let lo = h.floor() as usize;
                let hi = (lo + 1).min(n - 1);
                slot.push(v[lo] + (h - lo as f64) * (v[hi] - v[lo]));
            }
        }
        out
    }

    /// The statistics over several sets of frames, by LeRobot's rule: the count-weighted mean,
    /// the pooled variance, the extremes, and for quantiles an envelope (the smallest of the lower
    /// quantiles, q50 included, the largest of the upper ones): a bound, not an estimate, as
    /// exact quantiles cannot be recovered from summaries. Sets without a value are ignored;
    /// `None` if no set has one.
    pub fn aggregate<'a>(parts: impl IntoIterator<Item = &'a FeatureStats>) -> Option<Self> {
        let parts: Vec<&FeatureStats> = parts.into_iter().filter(|p| p.count > 0).collect();
        let first = parts.first()?;
        let width = first.mean.len();
        let total: u64 = parts.iter().map(|p| p.count).sum();
        let fold = |init: f64, pick: &dyn Fn(&FeatureStats, usize) -> f64, op: fn(f64, f64) -> f64| -> Vec<f64> {
            (0..width).map(|d| parts.iter().map(|p| pick(p, d)).fold(init, op)).collect()
        };
        let mean: Vec<f64> = (0..width).map(|d| parts.iter().map(|p| p.mean[d] * p.count as f64).sum::<f64>() / total as f64).collect();
        let std = (0..width)
            .map(|d| {
                let pooled = parts.iter().map(|p| (p.std[d] * p.std[d] + (p.mean[d] - mean[d]).powi(2)) * p.count as f64).sum::<f64>();
                (pooled / total as f64).sqrt()
            })
            .collect();
        let quantiles = QUANTILES
            .iter()
            .enumerate()
            .map(|(k, (_, q))| if *q <= 0.5 { fold(f64::INFINITY, &|p, d| p.quantiles[k][d], f64::min) } else { fold(f64::NEG_INFINITY, &|p, d| p.quantiles[k][d], f64::max) })
            .collect();
        Some(Self {
            min: fold(f64::INFINITY, &|p, d| p.min[d], f64::min),
            max: fold(f64::NEG_INFINITY, &|p, d| p.max[d], f64::max),
            mean,
            std,
            count: total,
            quantiles,
        })
    }

    /// The vector statistics by their stored names (all but `count`).
    fn named(&self) -> Vec<(&'static str, &Vec<f64>)> {
        let mut out = vec![("min", &self.min), ("max", &self.max), ("mean", &self.mean), ("std", &self.std)];
        out.extend(QUANTILES.iter().map(|(name, _)| *name).zip(&self.quantiles));
        out
    }

    /// The entry of `meta/stats.json`: each statistic a list, `count` a list of one.
    pub fn to_json(&self) -> serde_json::Value {
        let mut map = serde_json::Map::new();
        for (name, values) in self.named() {
            map.insert(name.into(), serde_json::json!(values));
        }
        map.insert("count".into(), serde_json::json!([self.count]));
        serde_json::Value::Object(map)
    }

    /// The episode table's `stats/<feature>/...` columns for `rows` (one per episode).
    pub fn columns(feature: &str, rows: &[&FeatureStats]) -> Vec<Column> {
        let n = rows.len();
        let mut out = vec![];
        let names: Vec<&str> = ["min", "max", "mean", "std"].into_iter().chain(QUANTILES.iter().map(|(q, _)| *q)).collect();
        for (k, name) in names.iter().enumerate() {
            let mut b = ListPrimitiveChunkedBuilder::<Float64Type>::new(format!("stats/{feature}/{name}").into(), n, n * 4, DataType::Float64);
            for r in rows {
                b.append_slice(r.named()[k].1);
            }
            out.push(b.finish().into_series().into_column());
        }
        let mut b = ListPrimitiveChunkedBuilder::<Int64Type>::new(format!("stats/{feature}/count").into(), n, n, DataType::Int64);
        for r in rows {
            b.append_slice(&[r.count as i64]);
        }
        out.push(b.finish().into_series().into_column());
        out
    }

    /// Reads row `row` of the episode table's `stats/<feature>/...` columns.
    pub fn from_columns(df: &DataFrame, feature: &str, row: usize) -> Result<Self, String> {
        let list = |name: &str| -> Result<Series, String> {
            let column = format!("stats/{feature}/{name}");
            let c = df.column(&column).map_err(|e| e.to_string())?;
            c.list().map_err(|e| format!("`{column}`: {e}"))?.get_as_series(row).ok_or_else(|| format!("`{column}` has no value in episode row {row}"))
        };
        let floats = |name: &str| -> Result<Vec<f64>, String> {
            let s = list(name)?.cast(&DataType::Float64).map_err(|e| e.to_string())?;
            let ca = s.f64().map_err(|e| e.to_string())?;
            Ok((0..ca.len()).map(|i| ca.get(i).unwrap_or(f64::NAN)).collect())
        };
        let count = list("count")?.cast(&DataType::Int64).map_err(|e| e.to_string())?.i64().map_err(|e| e.to_string())?.get(0).unwrap_or(0).max(0) as u64;
        Ok(Self {
            min: floats("min")?,
            max: floats("max")?,
            mean: floats("mean")?,
            std: floats("std")?,
            count,
            quantiles: QUANTILES.iter().map(|(q, _)| floats(q)).collect::<Result<_, _>>()?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_of_a_column_match_their_definitions() {
        // 0, 1, ..., 100: mean 50, quantile q is 100 q exactly.
        let rows: Vec<f64> = (0..=100).map(f64::from).collect();
        let s = FeatureStats::compute(1, &rows);
        assert_eq!((s.min[0], s.max[0], s.mean[0], s.count), (0.0, 100.0, 50.0, 101));
        let std = ((0..=100).map(|x| (x as f64 - 50.0).powi(2)).sum::<f64>() / 101.0).sqrt();
        assert!((s.std[0] - std).abs() < 1e-12);
        for (k, (_, q)) in QUANTILES.iter().enumerate() {
            assert!((s.quantiles[k][0] - 100.0 * q).abs() < 1e-9, "{q}");
        }
    }

    #[test]
    fn frames_without_a_value_are_not_counted() {
        let s = FeatureStats::compute(2, &[1.0, 2.0, f64::NAN, 5.0, 3.0, 4.0]);
        assert_eq!(s.count, 2);
        assert_eq!(s.mean, vec![2.0, 3.0]);
        let none = FeatureStats::compute(1, &[f64::NAN, f64::NAN]);
        assert_eq!(none.count, 0);
        assert!(none.mean[0].is_nan());
        assert!(FeatureStats::aggregate([&none]).is_none());
    }

    #[test]
    fn aggregating_episodes_gives_the_whole_datasets_mean_std_and_extremes() {
        let a: Vec<f64> = vec![1.0, 2.0, 3.0];
        let b: Vec<f64> = vec![10.0, 20.0];
        let all: Vec<f64> = a.iter().chain(&b).copied().collect();
        let (sa, sb, whole) = (FeatureStats::compute(1, &a), FeatureStats::compute(1, &b), FeatureStats::compute(1, &all));
        let none = FeatureStats::compute(1, &[f64::NAN]);
        let agg = FeatureStats::aggregate([&sa, &none, &sb]).unwrap();
        assert_eq!(agg.count, 5);
        assert!((agg.mean[0] - whole.mean[0]).abs() < 1e-12 && (agg.std[0] - whole.std[0]).abs() < 1e-12);
        assert_eq!((agg.min[0], agg.max[0]), (1.0, 20.0));
        // The envelope: lower quantiles from the lowest episode, upper from the highest.
        assert_eq!(agg.quantiles[0][0], sa.quantiles[0][0]);
        assert_eq!(agg.quantiles[4][0], sb.quantiles[4][0]);
    }

    #[test]
    fn episode_table_columns_read_back() {
        let s = FeatureStats::compute(2, &[1.0, -1.0, 3.0, 0.5, 2.0, 0.25]);
        let none = FeatureStats::compute(2, &[f64::NAN, 0.0]);
        let df = DataFrame::new(2, FeatureStats::columns("action", &[&s, &none])).unwrap();
        assert_eq!(FeatureStats::from_columns(&df, "action", 0).unwrap(), s);
        let back = FeatureStats::from_columns(&df, "action", 1).unwrap();
        assert_eq!(back.count, 0);
        assert!(back.mean.iter().all(|v| v.is_nan()));
        assert_eq!(s.to_json()["count"], serde_json::json!([3]));
        assert_eq!(s.to_json()["q50"], serde_json::json!([2.0, 0.25]));
    }
}

//! What a person reads: plots (and, later, tables).

pub mod bars;
pub mod plot;
pub mod stats;
pub mod verdict;

pub use bars::{BarChart, BarSeries};
pub use plot::{Band, HLine, LineChart, PALETTE, Series, draw_stacked};
pub use stats::{Summary, Wilcoxon, bootstrap_interval, summarize, wilcoxon_signed_rank};
pub use verdict::{Direction, Judgement, Verdict, judge};

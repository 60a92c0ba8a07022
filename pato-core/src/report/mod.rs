//! What a person reads: plots (and, later, tables).

pub mod plot;

pub use plot::{Band, HLine, LineChart, PALETTE, PlotError, Series, draw_stacked};

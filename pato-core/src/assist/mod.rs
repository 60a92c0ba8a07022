//! Deciding when to ask: the two uncertainty signals, the gate, and threshold calibration;
//! the flat ablation's signals and ThriftyDAgger++'s.

mod auto_tune;
pub mod calibrate;
mod flat_signals;
mod gate;
pub mod thrifty;
mod uncertainty;

pub use auto_tune::{AutoTune, MIN_BOUNDARIES};
pub use gate::{AskReason, Decision, Gate, SignalSchedule, SubgoalTracking};
pub use flat_signals::{FlatPolicy, FlatSignals};
pub use uncertainty::{Signals, plan_disagreement, position_spread};
pub use calibrate::{Actor, mark_continual, Calibration, CalibrationData, RuleFallback, calibrate_gate, calibrate_on_dataset, gate_calibrated, CalibrationStamp, CalibrationTrajectory, GateRates, HistoryEntry, InEffect, LabelledFrames, ThresholdSource, gamma_positives, history, history_dir, inputs_fingerprint, restore_calibrated, reuse, stamp_path, trajectory_plot_path, is_trajectory_plot, read_calibration_signals, read_calibration_signals_for, signals_path_for, threshold_sweep_path, write_by_hand, StepSignals, ThresholdChoice, Thresholds, TrajectoryKind, calibrate, labelled_frames, labelled_values, max_margin, target_rate};

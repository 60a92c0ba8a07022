//! Assisted teleoperation: the fleet runtime, the operator (simulated for now), the event log
//! and the metrics computed from it.

mod collect;
mod event_log;
mod metrics;
mod operator;
mod session;
mod simulated_operator;

pub use collect::{CollectOptions, CollectReport, SessionInfo, collect, collect_with, session_dir};
pub use event_log::{Event, EventKind, EventLog};
pub use metrics::Metrics;
pub use operator::{FleetView, OpenRequest, Operator, OperatorCommand, RobotStatus, RobotView};
pub use session::{SessionOutcome, run_session};
pub use simulated_operator::SimulatedOperator;

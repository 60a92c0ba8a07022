//! Assisted teleoperation: the fleet runtime, its operators (simulated, or a person at the web
//! console), the event log and the metrics computed from it.

mod background_writer;
mod collect;
mod console_operator;
pub mod console_protocol;
mod event_log;
mod metrics;
mod operator;
mod session;
mod simulated_operator;

pub use collect::{CollectOptions, CollectReport, SessionHooks, SessionInfo, TunedThresholds, collect, collect_hooked, collect_into, collect_with, record_cameras_with, session_dir};
pub use console_operator::{ConsoleInput, ConsoleOperator, ConsoleSettings, Poses};
pub use event_log::{Event, EventJournal, EventKind, EventLog};
pub use metrics::{Corrections, Metrics, SituationCounts, situation_kind};
pub use operator::{FleetView, OpenRequest, Operator, OperatorCommand, RobotStatus, RobotView};
pub use session::{SessionOutcome, run_session};
pub use simulated_operator::SimulatedOperator;

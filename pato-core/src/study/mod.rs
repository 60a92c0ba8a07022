//! The paper's studies as sweeps of jobs (collection sessions with simulated operators, BC
//! trainings), their result files, a Slurm export, and the reports merged from them.

pub mod bc;
pub mod continual;
pub mod continual_report;
pub mod job;
pub mod methods_table;
pub mod operator_calibration;
pub mod paper;
pub mod report;
pub mod slurm;
pub mod sweep;

pub use bc::{BcOutcome, train_and_evaluate};
pub use continual_report::{Collection, Goal, write_continual_report};
pub use continual::{ContinualEvent, ModelsInUse, Retraining, RoundRecord, read_rounds, retrain_session, run_continual};
pub use job::{BcJob, Job, OperatorSpread, Scale, SessionJob, StudyKind, Work, operator_config, operator_seed, plan};
pub use report::{ReportOutput, ReportSummary, Table, load_results, update_index, write_report};
pub use slurm::{ExportPlan, Resources, SlurmExport, SlurmPaths, SlurmPhase, SlurmTask, TaskState, emit_slurm, study_phases, task_name};
pub use sweep::{Fingerprints, JobResult, StudyTiming, SweepError, SweepSummary, code_version, inputs_fingerprint, is_dirty, pending, read_result, result_path, results_root, run_job, run_sweep};

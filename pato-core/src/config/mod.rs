//! The experiment config: one TOML file per experiment, validated on load.
//!
//! Every section rejects unknown keys, and parse errors name the file, the key and the line, so a
//! typo never silently falls back to a default. Relative paths resolve against the config's folder.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

mod continual;
mod dataset;
mod fleet;
mod gate;
mod model;
mod operator;
mod slurm;
mod studies;
mod thriftydagger;
pub(crate) mod toml_position;
mod train;
mod validate;

pub use continual::{ContinualConfig, RetrainStart};
pub use dataset::{CameraRecording, DatasetConfig, DatasetSource, EnvConfig, LabFeatures, NO_GRIPPER};
pub use fleet::{FleetConfig, Method};
pub use gate::{GateConfig, SignalSchedule, SubgoalTracking, ThresholdRule};
pub use model::{MIN_STD, FlatModelConfig, ModelConfig, QModelConfig, SkillModelConfig, SubgoalModelConfig};
pub use operator::{AttendRule, OperatorConfig, WrongBranchCorrection};
pub use slurm::SlurmConfig;
pub use studies::{AblationsConfig, BcConfig, BcSession, ContinualArm, ContinualStudyConfig, FleetScalingConfig, OperatorCalibrationConfig, RecorderPaceConfig, SensitivityConfig, StudiesConfig, StudyVariant, TimeScale, TimeScaleConfig, UserStudyConfig};
pub use thriftydagger::ThriftyConfig;
pub use train::{Backend, LearningRateSchedule, TrainConfig};

use toml_position::{header_at, key_path_at, line_of_key};

/// Problems with an experiment config.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// toml's message carries the line and column; `key` is the offending key's full dotted
    /// path (`studies.fleet_scaling.operatrs`), where the error points at one.
    #[error("invalid config {path}: {}{message}", key.as_ref().map(|k| format!("`{k}`: ")).unwrap_or_default())]
    Parse { path: PathBuf, key: Option<String>, message: String },
    /// `line` is where the key (or the deepest section of it the file has) is set; none for a
    /// default value that conflicts with another key.
    #[error("invalid config {path}{}: `{key}` {problem}", line.map(|l| format!(", line {l}")).unwrap_or_default())]
    Invalid { path: PathBuf, key: String, line: Option<usize>, problem: String },
}

/// A whole experiment, e.g. `experiments/blocks.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Names the experiment's dataset, run folder and reports.
    pub name: String,
    /// The simulator. Required, except for an experiment on a lab's LeRobot dataset
    /// (`dataset.source = "lerobot"`), which trains and calibrates without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env: Option<EnvConfig>,
    pub dataset: DatasetConfig,
    /// Network sizes, horizons and per-model step budgets (paper defaults for blocks).
    #[serde(default)]
    pub model: ModelConfig,
    /// What all training shares: run folder, backend, batch, optimiser.
    #[serde(default)]
    pub train: TrainConfig,
    /// The uncertainty gate: when signals are computed, thresholds, calibration.
    #[serde(default)]
    pub gate: GateConfig,
    /// Assisted collection sessions: fleet size, length, method.
    #[serde(default)]
    pub fleet: FleetConfig,
    /// The simulated operator's constants.
    #[serde(default)]
    pub operator: OperatorConfig,
    /// The ThriftyDAgger++ baseline's own settings.
    #[serde(default)]
    pub thriftydagger: ThriftyConfig,
    /// The paper's studies, run as sweeps of sessions and merged into reports.
    #[serde(default)]
    pub studies: StudiesConfig,
    /// Collection in rounds with the assistant retrained between them (`pato-train continual`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub continual: Option<ContinualConfig>,
    /// A lab's cluster, for `--emit-slurm`.
    #[serde(default, skip_serializing_if = "SlurmConfig::is_default")]
    pub slurm: SlurmConfig,
    /// Where reports (calibration plots, tables) go; default `../reports/<name>`.
    #[serde(default)]
    pub reports_dir: Option<PathBuf>,
    /// The folder the config was read from; relative paths resolve against it.
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// The config file itself, for error messages.
    #[serde(skip)]
    pub source: PathBuf,
}

impl ExperimentConfig {
    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        Self::parse(&text, path)
    }

    /// Parses `text` as if it were read from `path`.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let mut config: ExperimentConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            key: e.span().and_then(|span| key_path_at(text, span.start).or_else(|| header_at(text, span.start))),
            message: e.to_string().trim_end().to_string(),
        })?;
        config.source = path.to_path_buf();
        config.base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        config.validate().map_err(|e| match e {
            ConfigError::Invalid { path, key, problem, .. } => ConfigError::Invalid { line: line_of_key(text, &key), path, key, problem },
            other => other,
        })?;
        Ok(config)
    }

    fn invalid(&self, key: &str, problem: impl Into<String>) -> ConfigError {
        ConfigError::Invalid { path: self.source.clone(), key: key.into(), line: None, problem: problem.into() }
    }

    /// The simulator `stage` needs: `[env]`, or an error saying that this experiment has none.
    pub fn simulator(&self, stage: &str) -> Result<&EnvConfig, ConfigError> {
        self.env.as_ref().ok_or_else(|| {
            self.invalid("env", format!("is not set, and {stage} needs a simulator: this experiment trains and calibrates on the LeRobot dataset at {} alone", self.dataset_dir().display()))
        })
    }

    /// The environment's name for titles and messages (`lerobot` for a lab dataset without one).
    pub fn env_name(&self) -> &str {
        self.env.as_ref().map_or("lerobot", |e| e.name.as_str())
    }

    /// Whether D_pre is a lab's LeRobot dataset (read, never written).
    pub fn is_lab_dataset(&self) -> bool {
        self.dataset.source == DatasetSource::Lerobot
    }

    /// Whether D_pre is a recorded session's successful episodes (`dataset.source = "session"`).
    pub fn is_session_dataset(&self) -> bool {
        self.dataset.source == DatasetSource::Session
    }

    /// Where sweep jobs write their result files.
    pub fn results_dir(&self) -> PathBuf {
        match &self.studies.results_dir {
            Some(p) => self.resolve(p),
            None => self.resolve(&Path::new("..").join("results").join(&self.name)),
        }
    }

    /// Resolves a path from the config against the config's folder.
    pub fn resolve(&self, path: &Path) -> PathBuf {
        if path.is_absolute() { path.to_path_buf() } else { self.base_dir.join(path) }
    }

    pub fn dataset_dir(&self) -> PathBuf {
        self.resolve(&self.dataset.path)
    }

    pub fn run_dir(&self) -> PathBuf {
        self.resolve(&self.train.run_dir)
    }

    /// The training seeds the studies run over: `train.seed` and the next `train.seeds - 1`.
    pub fn training_seeds(&self) -> Vec<u64> {
        (0..self.train.seeds as u64).map(|k| self.train.seed + k).collect()
    }

    /// This experiment with the models of one training seed: `train.seed = seed` and one seed.
    /// The first seed keeps `train.run_dir`; another trains into a folder beside it named
    /// `<run_dir>-seed<seed>`, so adding seeds leaves the first seed's models where they were,
    /// and its calibration plots stay in that folder (`reports/`): the committed reports show
    /// the first seed's.
    pub fn for_training_seed(&self, seed: u64) -> ExperimentConfig {
        let mut c = self.clone();
        if seed != self.train.seed {
            let mut name = self.train.run_dir.file_name().map(|n| n.to_os_string()).unwrap_or_default();
            name.push(format!("-seed{seed}"));
            c.train.run_dir = self.train.run_dir.with_file_name(name);
            c.reports_dir = Some(c.train.run_dir.join("reports"));
        }
        c.train.seed = seed;
        c.train.seeds = 1;
        c
    }

    /// This experiment as `variant` describes it, on the first training seed: its own models (and,
    /// for a recorder pace, its own dataset) in folders beside the experiment's, named with the
    /// variant's label (`<train.run_dir>-pace1.5`, `<dataset.path>-pace1.5`, `<train.run_dir>-h35l3`),
    /// and its calibration plots in that run folder's `reports/`.
    pub fn for_variant(&self, variant: StudyVariant) -> ExperimentConfig {
        let mut c = self.for_training_seed(self.train.seed);
        let label = variant.label();
        let beside = |p: &Path| {
            let mut name = p.file_name().map(|n| n.to_os_string()).unwrap_or_default();
            name.push(format!("-{label}"));
            p.with_file_name(name)
        };
        c.train.run_dir = beside(&self.train.run_dir);
        c.reports_dir = Some(c.train.run_dir.join("reports"));
        match variant {
            StudyVariant::RecorderPace(pace) => {
                c.dataset.path = beside(&self.dataset.path);
                c.dataset.expert_speed = (pace * f64::from(self.operator.teleop_speed)) as f32;
            }
            StudyVariant::TimeScale(t) => {
                c.model.goal_horizon = t.goal_horizon;
                c.model.skill_horizon = t.skill_horizon;
            }
        }
        c
    }

    /// The variants of `[studies.recorder_pace]` and `[studies.time_scale]`, with each one's
    /// experiment.
    pub fn study_variants(&self) -> Vec<(StudyVariant, ExperimentConfig)> {
        let paces = self.studies.recorder_pace.iter().flat_map(|r| r.paces.iter().map(|&p| StudyVariant::RecorderPace(p)));
        let scales = self.studies.time_scale.iter().flat_map(|t| t.scales.iter().map(|&s| StudyVariant::TimeScale(s)));
        paces.chain(scales).map(|v| (v, self.for_variant(v))).collect()
    }

    pub fn reports_dir(&self) -> PathBuf {
        match &self.reports_dir {
            Some(p) => self.resolve(p),
            None => self.resolve(&Path::new("..").join("reports").join(&self.name)),
        }
    }

    /// Where collection sessions are written.
    pub fn collected_dir(&self) -> PathBuf {
        match &self.fleet.output_dir {
            Some(p) => self.resolve(p),
            None => self.resolve(&Path::new("..").join("collected").join(&self.name)),
        }
    }

    /// Where `pato-train continual` writes its rounds.
    pub fn continual_dir(&self) -> PathBuf {
        match self.continual.as_ref().and_then(|c| c.output_dir.as_ref()) {
            Some(p) => self.resolve(p),
            None => self.resolve(&Path::new("..").join("continual").join(&self.name)),
        }
    }

    /// The operator's intended tasks: `fleet.intended_tasks`, else the dataset's first task.
    pub fn intended_tasks(&self) -> Vec<String> {
        if self.fleet.intended_tasks.is_empty() { self.dataset.tasks.iter().take(1).cloned().collect() } else { self.fleet.intended_tasks.clone() }
    }

    /// Checks the config's subtask names (`operator.redirect_subtasks`) against the
    /// environment's labels.
    pub fn check_subtasks(&self, available: &[String]) -> Result<(), ConfigError> {
        match self.operator.redirect_subtasks.iter().find(|s| !available.contains(s)) {
            Some(s) => Err(self.invalid(
                "operator.redirect_subtasks",
                format!("names `{s}`, which environment `{}` does not label (its subtasks: {})", self.env_name(), available.join(", ")),
            )),
            None => Ok(()),
        }
    }

    /// Checks the config's task names against what the environment offers.
    pub fn check_tasks(&self, available: &[String]) -> Result<(), ConfigError> {
        for task in &self.fleet.intended_tasks {
            if !available.contains(task) {
                return Err(self.invalid(
                    "fleet.intended_tasks",
                    format!("names `{task}`, which environment `{}` does not have (it has: {})", self.env_name(), available.join(", ")),
                ));
            }
        }
        for task in &self.fleet.practice_tasks {
            if !available.contains(task) {
                return Err(self.invalid(
                    "fleet.practice_tasks",
                    format!("names `{task}`, which environment `{}` does not have (it has: {})", self.env_name(), available.join(", ")),
                ));
            }
        }
        for task in &self.dataset.tasks {
            if !available.contains(task) {
                return Err(self.invalid(
                    "dataset.tasks",
                    format!("names `{task}`, which environment `{}` does not have (it has: {})", self.env_name(), available.join(", ")),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;

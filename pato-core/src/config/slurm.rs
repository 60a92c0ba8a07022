//! `[slurm]`: what a lab's cluster needs in the exported job scripts. Nothing here changes a
//! result, so no fingerprint includes it.

use serde::{Deserialize, Serialize};

/// Every key is optional: without them the export asks for what the jobs need (measured where a
/// run exists, else the stated per-phase defaults) on the cluster's default partition.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmConfig {
    /// `#SBATCH --partition`.
    pub partition: Option<String>,
    /// `#SBATCH --account`.
    pub account: Option<String>,
    /// `#SBATCH --qos`.
    pub qos: Option<String>,
    /// Cores per task, for every phase, over the measured or default ones.
    pub cpus_per_task: Option<usize>,
    /// Memory per task in MiB, for every phase.
    pub mem_mib: Option<usize>,
    /// Time limit per task in minutes, for every phase.
    pub time_minutes: Option<usize>,
    /// Further lines for every job script, each written as `#SBATCH <line>`
    /// (e.g. `"--constraint=avx2"`).
    pub extra_sbatch: Vec<String>,
}

impl SlurmConfig {
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

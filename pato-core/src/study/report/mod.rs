//! `pato-train report <config>`: merges the sweep's result files (from one or more folders)
//! into `reports/<experiment>/`: per study a Markdown and a CSV table (mean ± std over
//! operators or seeds, n, the paper's value, a paired Wilcoxon signed-rank test where the paper
//! compares methods per person) and grouped-bar PNGs; `summary.json` with every figure, the
//! config and the code version; `README.md` with the tables, plots, commands and times; and the
//! experiment's block of the top-level `reports/README.md`, comparing each result with the paper.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use polars::prelude::*;
use serde::Serialize;

use super::job::{Job, StudyKind, Work, plan};
use super::paper::{self, PaperValue};
use super::sweep::{Fingerprints, JobResult, StudyTiming, read_timing, results_root};
use crate::Error;
use crate::agent::RequestReason;
use crate::config::{ExperimentConfig, Method};
use crate::fleet::Metrics;
use crate::stored::StoredFileError;
use crate::report::{BarChart, Direction, Judgement, Summary, Verdict, judge, summarize, wilcoxon_signed_rank};
use crate::train::{RunError, RunFolder};

mod by_seed;
mod comparisons;
mod plots;
mod readme;
mod variants;
mod results;
mod study_tables;
mod table;

use by_seed::*;
pub use comparisons::*;
use plots::*;
use readme::*;
use variants::{Choice, variant_table};
pub use results::*;
use study_tables::*;
pub use table::*;

#[derive(Debug, Clone, Serialize)]
pub struct ReportSummary {
    pub experiment: String,
    pub config_file: String,
    pub code_versions: Vec<String>,
    pub inputs_fingerprint: String,
    pub jobs: JobsFound,
    /// Of the sweeps' `timing.json`, only the runs that ran a whole study.
    pub timing: BTreeMap<StudyKind, StudyTiming>,
    /// Per study, the results used and the sum of their jobs' own wall times: what the report
    /// can say of a study whose results come from several sweeps.
    pub job_seconds: BTreeMap<StudyKind, (usize, f64)>,
    pub tables: Vec<Table>,
    pub comparisons: Vec<Comparison>,
    pub config: serde_json::Value,
}

pub struct ReportOutput {
    pub dir: PathBuf,
    pub files: Vec<PathBuf>,
    pub summary: ReportSummary,
}

/// Merges the results found under `dirs` (default: the config's results folder) into the
/// config's reports folder. Reports are committed beside the code that made them, so unless
/// `allow_dirty`, results of uncommitted code (or a report written by it) are refused before
/// anything is written.
pub fn write_report(config: &ExperimentConfig, dirs: &[PathBuf], allow_dirty: bool) -> Result<ReportOutput, Error> {
    let fps = Fingerprints::of(config)?;
    let fp = fps.models.clone();
    let root = results_root(config);
    if let Some(missing) = dirs.iter().find(|d| !d.is_dir()) {
        return Err(Error::Run(RunError::NoResultsFolder(missing.clone())));
    }
    let dirs: Vec<PathBuf> = if dirs.is_empty() { vec![root.clone()] } else { dirs.to_vec() };
    let planned: Vec<Job> = plan(config);
    // Everything the report reads is read before anything is written, so a damaged file stops
    // it with the earlier report untouched.
    let found = load_results(&dirs, &fps, &planned)?;
    let mut timing = BTreeMap::new();
    // The config's own results folder first: its timing wins.
    for d in std::iter::once(&root).chain(&dirs) {
        for (k, v) in read_timing(d)? {
            if v.is_full_run() {
                timing.entry(k).or_insert(v);
            }
        }
    }
    let run_files = RunFiles::read(config)?;
    let (mut used, mut stale, mut missing) = (vec![], 0, vec![]);
    for job in &planned {
        match found.get(&job.id) {
            Some(r) if r.is_current(job, fps.for_job(job)) => used.push(r),
            Some(_) => {
                stale += 1;
                missing.push(job.id.clone());
            }
            None => missing.push(job.id.clone()),
        }
    }
    let dir = config.reports_dir();
    let mut versions: Vec<String> = used.iter().map(|r| r.code_version.clone()).chain(std::iter::once(super::sweep::code_version(config))).collect();
    versions.sort();
    versions.dedup();
    let dirty: Vec<&String> = versions.iter().filter(|v| super::sweep::is_dirty(v)).collect();
    if !allow_dirty && !dirty.is_empty() {
        return Err(Error::DirtyCode { report: dir, versions: dirty.iter().map(|v| v.as_str()).collect::<Vec<_>>().join(", ") });
    }
    crate::files::create_dir_all(&dir)?;
    let mut tables = vec![];
    let mut comparisons = vec![];
    let no_claims = |t: Table| (t, vec![]);
    let studies = [
        super::operator_calibration::table(config, &used),
        user_study(config, &used),
        user_study_by_seed(config, &used).map(no_claims),
        variant_table(config, &used, Choice::RecorderPace).map(no_claims),
        variant_table(config, &used, Choice::TimeScale).map(no_claims),
        fleet_scaling(config, &used),
        fleet_scaling_by_seed(config, &used).map(no_claims),
        ablations(config, &used),
        ablations_by_seed(config, &used).map(no_claims),
        sensitivity(config, &used),
        bc(config, &used),
    ];
    for (table, cmp) in studies.into_iter().flatten() {
        tables.push(table);
        comparisons.extend(cmp);
    }
    let mut files = vec![];
    for t in &tables {
        files.extend(t.write(&dir)?);
        files.extend(plots(config, t, &dir)?);
    }
    files.extend(super::operator_calibration::plot(config, &used, &dir)?);
    files.extend(super::continual_report::write_study_report(config, &used, &dir)?);
    let summary = ReportSummary {
        experiment: config.name.clone(),
        config_file: config.source.display().to_string(),
        code_versions: versions,
        inputs_fingerprint: fp,
        jobs: JobsFound { planned: planned.len(), found: used.len(), stale, missing },
        timing,
        job_seconds: job_seconds(&used),
        tables,
        comparisons,
        config: serde_json::to_value(config).expect("config serialises"),
    };
    let json = dir.join("summary.json");
    crate::files::write_bytes(&json, serde_json::to_string_pretty(&summary).expect("serialises").as_bytes())?;
    files.push(json);
    let readme = dir.join("README.md");
    crate::files::write_bytes(&readme, experiment_readme(config, &summary, &files, run_files).as_bytes())?;
    files.push(readme);
    Ok(ReportOutput { dir, files, summary })
}

/// Rewrites this experiment's block of `reports/README.md` (between its markers), leaving the
/// rest of the page, written by people, as it is.
pub fn update_index(config: &ExperimentConfig, summary: &ReportSummary) -> Result<PathBuf, Error> {
    let dir = config.reports_dir();
    let index = dir.parent().map_or_else(|| PathBuf::from("README.md"), |p| p.join("README.md"));
    let (begin, end) = (format!("<!-- {}: begin (written by pato-train report) -->", config.name), format!("<!-- {}: end -->", config.name));
    let mut block = format!("{begin}\n### {}\n\nCommand: `{}`. Study wall times: {}.\n\n{}", config.name, command(config), timing_line(summary), comparison_table(&summary.comparisons));
    block.push_str(&format!("\nAll tables and plots: [{0}/README.md]({0}/README.md).\n{end}", config.name));
    let old = std::fs::read_to_string(&index).unwrap_or_else(|_| "# Reports\n\n".into());
    let new = match (old.find(&begin), old.find(&end)) {
        (Some(a), Some(b)) if b > a => format!("{}{}{}", &old[..a], block, &old[b + end.len()..]),
        _ => format!("{}\n{}\n", old.trim_end(), block),
    };
    crate::files::write_bytes(&index, new.as_bytes())?;
    Ok(index)
}

#[cfg(test)]
mod tests;

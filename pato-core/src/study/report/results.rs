//! The sweep's result files a report reads, and the sessions' own files beside them.

use super::*;

#[derive(Debug, Clone, Serialize)]
pub struct JobsFound {
    pub planned: usize,
    pub found: usize,
    pub stale: usize,
    pub missing: Vec<String>,
}

/// Every result file under `dirs` (searched recursively), by job id; of several for one id the
/// one with a current fingerprint wins. A file named for a job of `planned` (`<id>.json`) must be
/// a readable result: a damaged one is an error, not a missing job. Other JSON files (sessions'
/// metrics, files of jobs no longer planned) are used when they are results and passed over
/// otherwise; unfinished writes are temporary files without the `.json` name.
pub fn load_results(dirs: &[PathBuf], fingerprints: &Fingerprints, planned: &[Job]) -> Result<HashMap<String, JobResult>, StoredFileError> {
    // Ids have a study folder (`fleet_scaling/...`), so a file is a job's when its path ends so.
    let planned: Vec<PathBuf> = planned.iter().map(|j| PathBuf::from(format!("{}.json", j.id))).collect();
    let mut out: HashMap<String, JobResult> = HashMap::new();
    let mut stack: Vec<PathBuf> = dirs.to_vec();
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "json")
                && let Some(r) = match crate::study::sweep::read_result(&path) {
                    Err(e) if planned.iter().any(|p| path.ends_with(p)) => return Err(e),
                    read => read.ok().flatten(),
                }
            {
                let better = out.get(&r.job.id).is_none_or(|old| old.fingerprint != fingerprints.for_job(&old.job));
                if better {
                    let mut r = r;
                    // A planned job's session files must be readable, as its result must.
                    let planned_job = planned.iter().any(|p| path.ends_with(p));
                    if r.learning.is_none() {
                        r.learning = match session_learning(&path, &r) {
                            Err(e) if planned_job => return Err(e),
                            read => read.ok().flatten(),
                        };
                    }
                    // Figures older results lack, from their event log (read once).
                    let lacks_steps = |m: &Metrics| m.operator_steps_to_completion.is_nan() && m.demonstrations > 0;
                    if r.metrics.as_ref().is_some_and(|m| lacks_steps(m) || m.corrections.is_none()) {
                        let log = match session_log(&path, &r) {
                            Err(e) if planned_job => return Err(e),
                            read => read.ok().flatten(),
                        };
                        let m = r.metrics.as_mut().expect("checked above");
                        if lacks_steps(m) {
                            m.operator_steps_to_completion = log.as_ref().map_or(f64::NAN, Metrics::operator_steps_to_completion_of);
                        }
                        if m.corrections.is_none() {
                            m.corrections = log.as_ref().map(crate::fleet::Corrections::of);
                        }
                    }
                    out.insert(r.job.id.clone(), r);
                }
            }
        }
    }
    Ok(out)
}

/// The session folder of `result`, whose result file is `path` (under the same results folder).
pub(super) fn session_folder(path: &Path, result: &JobResult) -> Option<PathBuf> {
    let root = path.to_str()?.strip_suffix(&format!("{}.json", result.job.id))?;
    Some(Path::new(root).join(result.session_dir.as_ref()?))
}

/// What a user does about a damaged file of a session folder.
const SESSION_FILE: crate::stored::FileKind = crate::stored::FileKind {
    name: "session record",
    remedy: "delete the session's folder and its result file and run `pato-train sweep <config>` to run the session again",
};
const EVENT_LOG_FILE: crate::stored::FileKind = crate::stored::FileKind { name: "session event log", remedy: SESSION_FILE.remedy };

/// What the agent of `result`'s session learned, from the `session.json` in its session folder;
/// none when the folder or the file is absent (a result kept without its session), an error
/// naming the file when it is damaged.
pub(super) fn session_learning(path: &Path, result: &JobResult) -> Result<Option<crate::agent::SessionLearning>, StoredFileError> {
    let Some(folder) = session_folder(path, result) else { return Ok(None) };
    Ok(crate::stored::read_json::<crate::fleet::SessionInfo>(&folder.join("session.json"), SESSION_FILE)?.and_then(|info| info.learning))
}

/// The event log of `result`'s session, for the metrics added after it was written; none when
/// absent, an error naming the file when it is damaged.
pub(super) fn session_log(path: &Path, result: &JobResult) -> Result<Option<crate::fleet::EventLog>, StoredFileError> {
    let Some(folder) = session_folder(path, result) else { return Ok(None) };
    let file = folder.join("events.parquet");
    if !file.exists() {
        return Ok(None);
    }
    crate::fleet::EventLog::read(&file)
        .map(Some)
        .map_err(|e| StoredFileError::Decode { path: file, kind: EVENT_LOG_FILE.name, remedy: EVENT_LOG_FILE.remedy, message: e.to_string() })
}

/// The results of one study's session jobs, keyed by (method, robots, variant label), each a
/// list of (operator, metrics).
pub(super) type Cells<'a> = BTreeMap<(String, usize, String), Vec<(usize, &'a Metrics)>>;

pub(super) fn cells<'a>(results: &[&'a JobResult], study: StudyKind) -> Cells<'a> {
    let mut out: Cells<'a> = BTreeMap::new();
    for r in results.iter().filter(|r| r.job.study == study) {
        if let (Work::Session(s), Some(m)) = (&r.job.work, &r.metrics) {
            let variant = s.scale.as_ref().map_or("base".to_string(), |s| s.label());
            out.entry((s.method.to_string(), s.robots, variant)).or_default().push((s.operator, m));
        }
    }
    for v in out.values_mut() {
        v.sort_by_key(|(op, _)| *op);
    }
    out
}

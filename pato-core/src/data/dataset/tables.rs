//! The Parquet tables of a dataset: frames and episodes as columns, their statistics, the
//! content hash.

use super::*;

/// See [`Dataset::content_hash`]. The order and the bytes hashed are those of the checkpoints
/// already trained, so their fingerprints stay valid.
pub(super) fn content_hash(root: &Path, episodes: &[EpisodeMeta], spec: &EnvSpec) -> Result<String, DatasetError> {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    for m in episodes {
        h.update(format!("{}:{}:{}:{:?};", m.task, m.length, m.from_index, m.seed));
    }
    let mut files: Vec<(usize, usize)> = episodes.iter().map(|m| (m.chunk_index, m.file_index)).collect();
    files.dedup();
    for (chunk, file) in files {
        let path = data_file(root, chunk, file);
        h.update(crate::files::read(&path)?);
    }
    h.update(serde_json::to_string(spec).expect("the spec serialises"));
    Ok(h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect())
}

pub(super) fn list_f32(name: &str, rows: impl ExactSizeIterator<Item = impl AsRef<[f32]>>, width: usize) -> Column {
    let n = rows.len();
    let mut b = ListPrimitiveChunkedBuilder::<Float32Type>::new(name.into(), n, n * width, DataType::Float32);
    for r in rows {
        b.append_slice(r.as_ref());
    }
    b.finish().into_series().into_column()
}

/// The data rows of one episode, with the columns of `info`'s schema.
pub(super) fn episode_frame(spec: &EnvSpec, info: &DatasetInfo, ep: &Episode, episode_index: usize, from_index: usize) -> Result<DataFrame, PolarsError> {
    let n = ep.frames.len();
    let task_index = spec.task_index(&ep.task).expect("checked by the writer") as i64;
    let fr = &ep.frames;
    let (robot, _) = state_split(info);
    let idx = |off: usize| (0..n).map(|i| (i + off) as i64).collect::<Vec<_>>();
    let boolean = |name: &str, f: fn(&Frame) -> bool| Column::new(name.into(), fr.iter().map(f).collect::<Vec<_>>());
    let sentinel = |name: &str, f: fn(&Frame) -> Option<f32>| Column::new(name.into(), fr.iter().map(|x| f(x).unwrap_or(NO_UNCERTAINTY)).collect::<Vec<_>>());
    let mut cols = vec![
        Column::new("index".into(), idx(from_index)),
        Column::new("episode_index".into(), vec![episode_index as i64; n]),
        Column::new("frame_index".into(), idx(0)),
        Column::new("timestamp".into(), (0..n).map(|i| (i as f64 / spec.control_hz) as f32).collect::<Vec<_>>()),
        Column::new("task_index".into(), vec![task_index; n]),
        list_f32("observation.state", fr.iter().map(|f| &f.observation[..robot]), robot),
        list_f32(ENVIRONMENT_STATE, fr.iter().map(|f| &f.observation[robot..]), spec.observation_size - robot),
        list_f32("action", fr.iter().map(|f| f.action.as_slice()), spec.action_size),
        boolean("next.done", |f| f.done),
        boolean("next.success", |f| f.success),
        Column::new("subtask".into(), fr.iter().map(|f| f.subtask.as_str()).collect::<Vec<_>>()),
        boolean("decision_point", |f| f.decision_point),
        boolean("unseen", |f| f.unseen),
        boolean("intervention", |f| f.intervention),
        sentinel("task_uncertainty", |f| f.task_uncertainty),
        sentinel("policy_uncertainty", |f| f.policy_uncertainty),
        Column::new("gate_reason".into(), fr.iter().map(|f| f.gate_reason.as_deref().unwrap_or(NO_GATE_REASON)).collect::<Vec<_>>()),
    ];
    cols.retain(|c| info.features.contains_key(c.name().as_str()));
    DataFrame::new(n, cols)
}

/// The values of feature `name` in `df`, row-major as f64 (booleans as 0 and 1, a missing value
/// as NaN).
pub(super) fn feature_values(df: &DataFrame, name: &str, width: usize) -> Result<Vec<f64>, PolarsError> {
    let column = df.column(name)?;
    let floats = |s: &Series| -> Result<Vec<f64>, PolarsError> {
        let s = s.cast(&DataType::Float64)?;
        let ca = s.f64()?;
        Ok((0..ca.len()).map(|i| ca.get(i).unwrap_or(f64::NAN)).collect())
    };
    if let DataType::List(_) = column.dtype() {
        let list = column.list()?;
        let mut out = Vec::with_capacity(df.height() * width);
        for i in 0..df.height() {
            match list.get_as_series(i) {
                Some(s) if s.len() == width => out.extend(floats(&s)?),
                _ => out.extend(std::iter::repeat_n(f64::NAN, width)),
            }
        }
        Ok(out)
    } else {
        floats(column.as_materialized_series())
    }
}

/// The statistics of every numeric feature of `info` over the rows of `df`.
pub(super) fn frame_stats(info: &DatasetInfo, df: &DataFrame) -> Result<EpisodeStats, PolarsError> {
    let mut out = BTreeMap::new();
    // A camera's statistics come from its video's encoder, not from the rows.
    for (name, feature) in info.features.iter().filter(|(_, f)| f.dtype != "string" && f.dtype != VIDEO) {
        out.insert(name.clone(), FeatureStats::compute(feature.width(), &feature_values(df, name, feature.width())?));
    }
    Ok(out)
}

pub(super) fn episodes_frame(info: &DatasetInfo, metas: &[EpisodeMeta], stats: &[EpisodeStats]) -> Result<DataFrame, PolarsError> {
    let n = metas.len();
    let mut tasks = ListStringChunkedBuilder::new("tasks".into(), n, n);
    for m in metas {
        tasks.append_values_iter(std::iter::once(m.task.as_str()));
    }
    let col = |name: &str, f: &dyn Fn(&EpisodeMeta) -> i64| Column::new(name.into(), metas.iter().map(f).collect::<Vec<_>>());
    let mut cols = vec![
        col("episode_index", &|m| m.episode_index as i64),
        tasks.finish().into_series().into_column(),
        col("length", &|m| m.length as i64),
        col("data/chunk_index", &|m| m.chunk_index as i64),
        col("data/file_index", &|m| m.file_index as i64),
        col("dataset_from_index", &|m| m.from_index as i64),
        col("dataset_to_index", &|m| m.to_index as i64),
        // The episode table itself is one file.
        col("meta/episodes/chunk_index", &|_| 0),
        col("meta/episodes/file_index", &|_| 0),
        Column::new("pato/success".into(), metas.iter().map(|m| m.success).collect::<Vec<_>>()),
        col("pato/seed", &|m| m.seed.map_or(NO_SEED, |s| s as i64)),
    ];
    // Each camera's video of the episode: its file, and where in it the episode lies (all of it).
    for key in camera_keys(info) {
        cols.push(col(&format!("videos/{key}/chunk_index"), &|m| m.episode_index as i64 / CHUNKS_SIZE as i64));
        cols.push(col(&format!("videos/{key}/file_index"), &|m| m.episode_index as i64 % CHUNKS_SIZE as i64));
        cols.push(Column::new(format!("videos/{key}/from_timestamp").into(), vec![0.0f64; n]));
        cols.push(Column::new(format!("videos/{key}/to_timestamp").into(), metas.iter().map(|m| m.length as f64 / info.fps).collect::<Vec<_>>()));
    }
    if let Some(first) = stats.first() {
        for feature in first.keys() {
            let rows: Vec<&FeatureStats> = stats.iter().map(|s| &s[feature]).collect();
            cols.extend(FeatureStats::columns(feature, &rows));
        }
    }
    DataFrame::new(n, cols)
}

/// The episode table, if any episode was committed.
pub(super) fn read_episode_table(root: &Path) -> Result<Option<DataFrame>, DatasetError> {
    let path = episodes_path(root);
    if !path.exists() {
        return Ok(None);
    }
    read_parquet(&path).map(Some)
}

/// The rows of the episode table `path` holds. `pato_columns`: PATO's own `pato/success` and
/// `pato/seed` are required (a LeRobot dataset of a lab has neither: its episodes are
/// successful demonstrations without a seed).
pub(in crate::data) fn episode_metas(path: &Path, df: Option<&DataFrame>, pato_columns: bool) -> Result<Vec<EpisodeMeta>, DatasetError> {
    let Some(df) = df else { return Ok(vec![]) };
    let path = path.to_path_buf();
    let ferr = |e: PolarsError| format_err(&path, e);
    let int = |name: &str| -> Result<Vec<i64>, DatasetError> {
        let c = df.column(name).map_err(ferr)?.i64().map_err(ferr)?;
        (0..c.len()).map(|i| c.get(i).ok_or_else(|| format_err(&path, format!("`{name}` has a missing value")))).collect()
    };
    let uint = |name: &str| -> Result<Vec<usize>, DatasetError> {
        int(name)?.into_iter().map(|v| usize::try_from(v).map_err(|_| format_err(&path, format!("`{name}` has a negative value")))).collect()
    };
    let (index, length, chunk, file, from, to) =
        (uint("episode_index")?, uint("length")?, uint("data/chunk_index")?, uint("data/file_index")?, uint("dataset_from_index")?, uint("dataset_to_index")?);
    let tasks = df.column("tasks").map_err(ferr)?.list().map_err(ferr)?;
    let success = if pato_columns { Some(df.column("pato/success").map_err(ferr)?.bool().map_err(ferr)?) } else { None };
    let seed = if pato_columns { int("pato/seed")? } else { vec![NO_SEED; df.height()] };
    let mut metas = Vec::with_capacity(df.height());
    for i in 0..df.height() {
        let task = tasks
            .get_as_series(i)
            .and_then(|s| s.str().ok().and_then(|s| s.get(0).map(str::to_string)))
            .ok_or_else(|| format_err(&path, format!("episode row {i} has no task")))?;
        metas.push(EpisodeMeta {
            episode_index: index[i],
            task,
            length: length[i],
            success: success.is_none_or(|s| s.get(i).unwrap_or(false)),
            seed: u64::try_from(seed[i]).ok(),
            chunk_index: chunk[i],
            file_index: file[i],
            from_index: from[i],
            to_index: to[i],
        });
        // Episodes follow one another without gaps, in file order: readers index by these.
        let (previous_end, previous_file) = if i == 0 { (0, (0, 0)) } else { (to[i - 1], (chunk[i - 1], file[i - 1])) };
        if index[i] != i || to[i] < from[i] || to[i] - from[i] != length[i] || length[i] == 0 || from[i] != previous_end || (chunk[i], file[i]) < previous_file {
            return Err(format_err(&path, format!("episode row {i} is inconsistent (index {}, frames {}..{}, length {}, file {}/{})", index[i], from[i], to[i], length[i], chunk[i], file[i])));
        }
    }
    Ok(metas)
}

pub(super) fn episode_stats(root: &Path, info: &DatasetInfo, df: Option<&DataFrame>) -> Result<Vec<EpisodeStats>, DatasetError> {
    let Some(df) = df else { return Ok(vec![]) };
    let path = episodes_path(root);
    (0..df.height())
        .map(|row| {
            info.features
                .iter()
                .filter(|(_, f)| f.dtype != "string")
                .map(|(name, _)| FeatureStats::from_columns(df, name, row).map(|s| (name.clone(), s)).map_err(|e| format_err(&path, e)))
                .collect()
        })
        .collect()
}

/// The dataset's statistics from its episodes'.
pub(super) fn dataset_stats(stats: &[EpisodeStats]) -> BTreeMap<String, FeatureStats> {
    let Some(first) = stats.first() else { return BTreeMap::new() };
    first.keys().filter_map(|k| FeatureStats::aggregate(stats.iter().map(|s| &s[k])).map(|agg| (k.clone(), agg))).collect()
}

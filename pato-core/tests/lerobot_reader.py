"""Reads PATO datasets the way LeRobot v3's loader does, with pyarrow and pandas only, and fails
on anything LeRobot would warn about, misread or not collate.

    python lerobot_reader.py DATASET_ROOT [DATASET_ROOT ...]

What LeRobot does with each file, and what is checked here:
- meta/info.json becomes its DatasetInfo: keys it does not know are warned about and dropped, so
  only its keys may appear; fps is an integer; every feature has dtype, shape and names.
- meta/tasks.parquet is read with pandas and its index named "task"; a frame's task text is the
  index label of row `task_index`, so the index must hold the task texts in task-index order.
- meta/stats.json gives the normalisation statistics: per numeric feature min, max, mean, std,
  count and q01 q10 q50 q90 q99, lists as wide as the feature (count: one number), plain JSON.
- meta/episodes/*/*.parquet: the episode index with the frame ranges and files, and the same
  statistics per episode as `stats/<feature>/<stat>` columns.
- A camera (dtype video) is no column of the data files but a video per episode (its file and
  time range in the episode table's `videos/<key>/...` columns), with statistics per colour
  channel shaped [3, 1, 1]; `lerobot_act.py` decodes them.
- data/*/*.parquet is cast to the feature schema: its columns are exactly the features, each of
  the declared type and width, and no value is null (PyTorch's default collate fails on None) or
  NaN (dataset checkers such as lerobot-doctor fail it).
Exits non-zero with the dataset, file and column of the first problem.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

# LeRobot v3's DatasetInfo fields.
INFO_KEYS = {
    "codebase_version", "fps", "features", "total_episodes", "total_frames", "total_tasks",
    "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb", "data_path", "video_path",
    "robot_type", "splits", "tools",
}
QUANTILES = ["q01", "q10", "q50", "q90", "q99"]
STATS = ["min", "max", "mean", "std", "count", *QUANTILES]
EPISODE_COLUMNS = [
    "episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
    "dataset_from_index", "dataset_to_index", "meta/episodes/chunk_index", "meta/episodes/file_index",
]
SCALAR_TYPES = {
    "float32": {pa.float32()},
    "float64": {pa.float64()},
    "int64": {pa.int64()},
    "bool": {pa.bool_()},
    "string": {pa.string(), pa.large_string(), pa.string_view()},
}


class Problem(Exception):
    pass


def require(condition, where, message):
    if not condition:
        raise Problem(f"{where}: {message}")


def strict_json(path):
    def no_constant(name):
        raise Problem(f"{path}: holds {name}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=no_constant)


def width(feature):
    return int(np.prod(feature["shape"]))


def numeric(features):
    return {k: f for k, f in features.items() if f["dtype"] not in ("string", "image", "video")}


def videos(features):
    return [k for k, f in features.items() if f["dtype"] == "video"]


def concat_parquet(folder):
    files = sorted(folder.glob("*/*.parquet"))
    require(files, folder, "has no parquet file")
    return pa.concat_tables([pq.read_table(f) for f in files]), files


def check_info(root):
    path = root / "meta/info.json"
    info = strict_json(path)
    unknown = sorted(set(info) - INFO_KEYS)
    require(not unknown, path, f"keys LeRobot does not know (it warns and drops them): {unknown}")
    require(info.get("codebase_version") == "v3.0", path, f"codebase_version is {info.get('codebase_version')!r}")
    require(isinstance(info.get("fps"), int) and info["fps"] > 0, path, f"fps is {info.get('fps')!r}, not a positive integer")
    for name, ft in info["features"].items():
        require({"dtype", "shape", "names"} <= set(ft), path, f"feature {name} lacks dtype, shape or names")
        require(ft["dtype"] in SCALAR_TYPES or ft["dtype"] == "video", path, f"feature {name} has dtype {ft['dtype']}")
        if ft["dtype"] == "video":
            require(ft["names"] == ["height", "width", "channels"] and len(ft["shape"]) == 3, path, f"video feature {name} is not height x width x channels")
            require(isinstance(ft.get("info"), dict) and ft["info"].get("video.codec"), path, f"video feature {name} has no encoding info")
            require(info.get("video_path"), path, f"has video feature {name} but no video_path")
    for name in ["timestamp", "frame_index", "episode_index", "index", "task_index"]:
        require(name in info["features"], path, f"LeRobot's default feature {name} is missing")
    return info


def check_tasks(root, info):
    path = root / "meta/tasks.parquet"
    tasks = pd.read_parquet(path)
    tasks.index.name = "task"
    require(list(tasks.columns) == ["task_index"], path, f"columns are {list(tasks.columns)}, LeRobot's are ['task_index'] with the task as the index")
    require(all(isinstance(t, str) and t for t in tasks.index), path, f"the index is not the task texts: {list(tasks.index)[:3]}")
    require(tasks["task_index"].tolist() == list(range(len(tasks))), path, "task_index is not 0..n in row order")
    require(len(tasks) == info["total_tasks"], path, f"{len(tasks)} tasks, info.json says {info['total_tasks']}")
    return tasks


def check_episodes(root, info):
    table, files = concat_parquet(root / "meta/episodes")
    where = files[0]
    for column in EPISODE_COLUMNS:
        require(column in table.column_names, where, f"column {column} is missing")
    for name in table.column_names:
        require(table[name].null_count == 0, where, f"column {name} has {table[name].null_count} nulls")
    episodes = table.to_pandas()
    require(len(episodes) == info["total_episodes"], where, f"{len(episodes)} rows, info.json says {info['total_episodes']} episodes")
    require(int(episodes["length"].sum()) == info["total_frames"], where, f"lengths sum to {episodes['length'].sum()}, info.json says {info['total_frames']} frames")
    for name in videos(info["features"]):
        for part in ("chunk_index", "file_index", "from_timestamp", "to_timestamp"):
            require(f"videos/{name}/{part}" in episodes.columns, where, f"column videos/{name}/{part} is missing")
    for name, ft in numeric(info["features"]).items():
        for stat in STATS:
            column = f"stats/{name}/{stat}"
            require(column in episodes.columns, where, f"column {column} is missing")
            n = 1 if stat == "count" else width(ft)
            lengths = {len(v) for v in episodes[column]}
            require(lengths == {n}, where, f"{column} holds lists of {sorted(lengths)} values, the feature has {n}")
        counts = np.array([c[0] for c in episodes[f"stats/{name}/count"]])
        require((counts <= episodes["length"].to_numpy()).all(), where, f"stats/{name}/count exceeds an episode's length")
    return episodes


def check_data(root, info, tasks, episodes):
    table, files = concat_parquet(root / "data")
    where = files[0]
    features = {k: f for k, f in info["features"].items() if f["dtype"] != "video"}
    require(set(table.column_names) == set(features), where, f"columns {sorted(set(table.column_names) ^ set(features))} are not both in the data and the features")
    require(table.num_rows == info["total_frames"], where, f"{table.num_rows} rows, info.json says {info['total_frames']} frames")
    for name, ft in features.items():
        column = table[name]
        require(column.null_count == 0, where, f"column {name} has {column.null_count} nulls (collate fails on None)")
        if ft["shape"] == [1]:
            require(column.type in SCALAR_TYPES[ft["dtype"]], where, f"column {name} is {column.type}, the feature says {ft['dtype']}")
        else:
            require(pa.types.is_list(column.type) or pa.types.is_large_list(column.type) or pa.types.is_fixed_size_list(column.type), where, f"column {name} is {column.type}, not a list")
            require(column.type.value_type in SCALAR_TYPES[ft["dtype"]], where, f"column {name} holds {column.type.value_type}, the feature says {ft['dtype']}")
            lengths = set(pc.unique(pc.list_value_length(column)).to_pylist())
            require(lengths == {width(ft)}, where, f"column {name} has rows of {sorted(lengths)} values, the feature has {width(ft)}")
            require(ft["names"] is None or len(ft["names"]) == width(ft), root / "meta/info.json", f"feature {name} has {len(ft['names'])} names for {width(ft)} values")
    # No NaN either: LeRobot would load it, but dataset checkers fail a column holding one.
    for name, ft in numeric(features).items():
        values = table[name].to_numpy(zero_copy_only=False)
        values = np.stack(values) if width(ft) > 1 else values
        require(np.isfinite(np.asarray(values, dtype=np.float64)).all(), where, f"column {name} has a NaN or infinite value")

    # The task text of every frame as LeRobot's __getitem__ finds it, against its episode's.
    frame_tasks = [tasks.iloc[i].name for i in table["task_index"].to_pylist()]
    episode_of = table["episode_index"].to_pylist()
    episode_task = {int(e): list(t) for e, t in zip(episodes["episode_index"], episodes["tasks"])}
    for i, (task, e) in enumerate(zip(frame_tasks, episode_of)):
        require(isinstance(task, str) and task in episode_task[e], where, f"frame {i} reads task {task!r}, its episode's tasks are {episode_task[e]}")
    return table


def check_stats(root, info, episodes, table):
    path = root / "meta/stats.json"
    stats = strict_json(path)
    for name in videos(info["features"]):
        require(name in stats, path, f"camera {name} has no statistics")
        for stat in ("min", "max", "mean", "std"):
            shape = np.asarray(stats[name][stat]).shape
            require(shape == (3, 1, 1), path, f"{name}/{stat} has shape {shape}, LeRobot's image statistics are (3, 1, 1)")
            values = np.asarray(stats[name][stat])
            require(((values >= 0) & (values <= 1)).all(), path, f"{name}/{stat} is outside [0, 1]")
    for name, ft in numeric(info["features"]).items():
        counts = sum(c[0] for c in episodes[f"stats/{name}/count"])
        if counts == 0:
            require(name not in stats, path, f"{name} has no value in any frame but has statistics")
            continue
        require(name in stats, path, f"{name} has no statistics")
        s = stats[name]
        require(sorted(s) == sorted(STATS), path, f"{name} has statistics {sorted(s)}, LeRobot's are {sorted(STATS)}")
        for stat in STATS:
            n = 1 if stat == "count" else width(ft)
            require(isinstance(s[stat], list) and len(s[stat]) == n, path, f"{name}/{stat} is not a list of {n}")
        require(s["count"] == [counts], path, f"{name}/count is {s['count']}, the episodes count {counts}")
        # Against the data itself.
        column = table[name]
        values = np.stack(column.to_numpy(zero_copy_only=False)) if width(ft) > 1 or pa.types.is_list(column.type) else column.to_numpy(zero_copy_only=False)
        values = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
        values = values[np.isfinite(values).all(axis=1)]
        for stat, expected in [("min", values.min(axis=0)), ("max", values.max(axis=0)), ("mean", values.mean(axis=0)), ("std", values.std(axis=0))]:
            got = np.asarray(s[stat])
            require(np.allclose(got, expected, rtol=1e-5, atol=1e-6), path, f"{name}/{stat} is {got[:4]}, the data gives {expected[:4]}")
        lo, hi = np.asarray(s["min"]), np.asarray(s["max"])
        ordered = [lo, *[np.asarray(s[q]) for q in QUANTILES], hi]
        for a, b in zip(ordered, ordered[1:]):
            require((a <= b + 1e-9).all(), path, f"{name}: min, quantiles and max are not in order")


def check(root):
    info = check_info(root)
    tasks = check_tasks(root, info)
    episodes = check_episodes(root, info)
    table = check_data(root, info, tasks, episodes)
    check_stats(root, info, episodes, table)
    return f"{root}: OK ({info['total_episodes']} episodes, {info['total_frames']} frames, {len(info['features'])} features, tasks {list(tasks.index)})"


def main(roots):
    failed = 0
    for root in roots:
        try:
            print(check(Path(root)))
        except Problem as e:
            failed += 1
            print(f"FAILED {e}")
    print(f"{len(roots) - failed} of {len(roots)} datasets read as LeRobot reads them")
    return 1 if failed or not roots else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""Checks what LeRobot's ACT policy requires of a dataset before it trains on it, with pyarrow
and the standard library only (LeRobot itself stays out of the project's Python):

    python lerobot_act.py DATASET_ROOT [DATASET_ROOT ...]

What ACT takes from a LeRobot v3 dataset, and what is checked here:
- Its inputs are found by feature name and type: `observation.state` is the robot's state,
  `observation.environment_state` the scene's, `observation.images.*` (dtype `video` or
  `image`) the cameras; `action` is its output. ACT refuses a dataset with neither a camera nor
  the environment state ("You must provide at least one image or the environment state among
  the inputs"), so at least one of them must be there. The state and the action must be 1-D
  float features with per-dimension names.
- Each of them is normalised by the dataset's statistics (`meta/stats.json`: mean and std, min and
  max), so each must have them, as wide as the feature, finite, with a std not below zero.
- A camera feature must be decodable: a `video` feature's files (`video_path` with the episode
  table's `videos/<key>/chunk_index` and `file_index`) must exist and hold frames of the
  declared height and width for every episode's time range; an `image` feature's values must
  decode as images of the declared shape. Video frames are decoded with PyAV where the Python
  has it (LeRobot's own decoder); without it the check says so and fails.
Exits non-zero naming the dataset, the file and the feature of the first problem.
"""

import io
import json
import math
import sys
from pathlib import Path

import pyarrow.parquet as pq

FLOATS = {"float32", "float64"}
CAMERA_TYPES = {"video", "image"}


class Problem(Exception):
    pass


def require(condition, where, message):
    if not condition:
        raise Problem(f"{where}: {message}")


def vector_feature(info, info_path, name):
    feature = info["features"].get(name)
    require(feature is not None, info_path, f"has no `{name}` feature")
    require(feature["dtype"] in FLOATS, info_path, f"`{name}` is {feature['dtype']}, not a float feature")
    require(len(feature["shape"]) == 1 and feature["shape"][0] > 0, info_path, f"`{name}` has shape {feature['shape']}, not a vector")
    names = feature.get("names")
    require(isinstance(names, list) and len(names) == feature["shape"][0], info_path, f"`{name}` has no name per dimension: {names!r}")
    return feature["shape"][0]


def check_stats(stats, stats_path, name, width):
    s = stats.get(name)
    require(s is not None, stats_path, f"has no statistics for `{name}`, which ACT normalises")
    for key in ("mean", "std", "min", "max"):
        values = s.get(key)
        require(isinstance(values, list) and len(values) == width, stats_path, f"`{name}`'s {key} is {values!r}, not {width} values")
        require(all(isinstance(v, (int, float)) and math.isfinite(v) for v in values), stats_path, f"`{name}`'s {key} is not finite: {values}")
    require(all(v >= 0 for v in s["std"]), stats_path, f"`{name}` has a negative std")


def episode_rows(root):
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    require(files, root / "meta" / "episodes", "has no episode table")
    rows = []
    for f in files:
        rows.extend(pq.read_table(f).to_pylist())
    return rows


def check_video(root, info, key, feature, episodes):
    try:
        import av
    except ImportError:
        raise Problem(f"{root}: `{key}` is a video feature, and this Python has no PyAV to decode it with (LeRobot decodes with it)")
    height, width = feature["shape"][0], feature["shape"][1]
    template = info.get("video_path")
    require(template, root / "meta" / "info.json", f"has video feature `{key}` but no video_path")
    fps = info["fps"]
    for ep in episodes:
        chunk, file = ep.get(f"videos/{key}/chunk_index"), ep.get(f"videos/{key}/file_index")
        start, end = ep.get(f"videos/{key}/from_timestamp"), ep.get(f"videos/{key}/to_timestamp")
        where = root / "meta" / "episodes"
        require(None not in (chunk, file, start, end), where, f"episode {ep['episode_index']} has no videos/{key}/ file and time range")
        path = root / template.format(video_key=key, chunk_index=chunk, file_index=file)
        require(path.exists(), path, f"is missing (episode {ep['episode_index']}'s `{key}`)")
        frames = 0
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            for frame in container.decode(stream):
                t = float(frame.pts * stream.time_base)
                if t < start - 0.5 / fps:
                    continue
                if t >= end - 0.5 / fps:
                    break
                require((frame.height, frame.width) == (height, width), path, f"frame at {t:.3f} s is {frame.height}x{frame.width}, the schema says {height}x{width}")
                frames += 1
        require(frames == ep["length"], path, f"holds {frames} frames of episode {ep['episode_index']} in [{start}, {end}), the episode has {ep['length']}")


def check_images(root, info, key, feature):
    from PIL import Image
    height, width = feature["shape"][0], feature["shape"][1]
    for path in sorted((root / "data").glob("chunk-*/file-*.parquet")):
        column = pq.read_table(path, columns=[key]).column(key).to_pylist()
        for i, value in enumerate(column):
            require(isinstance(value, dict) and value.get("bytes"), path, f"row {i}: `{key}` holds no image bytes")
            image = Image.open(io.BytesIO(value["bytes"]))
            require(image.size == (width, height), path, f"row {i}: `{key}` is {image.size[0]}x{image.size[1]}, the schema says {width}x{height}")


def check(root: Path) -> str:
    info_path, stats_path = root / "meta" / "info.json", root / "meta" / "stats.json"
    info = json.loads(info_path.read_text())
    stats = json.loads(stats_path.read_text())
    features = info["features"]
    cameras = {k: f for k, f in features.items() if f["dtype"] in CAMERA_TYPES}
    for key in cameras:
        require(key.startswith("observation.images."), info_path, f"camera feature `{key}` is not under observation.images., where ACT looks for cameras")
    has_scene = "observation.environment_state" in features
    require(has_scene or cameras, info_path,
            "has neither a camera (observation.images.*) nor observation.environment_state: ACT stops with "
            "'You must provide at least one image or the environment state among the inputs'")
    inputs = ["observation.state", "action"] + (["observation.environment_state"] if has_scene else [])
    widths = {name: vector_feature(info, info_path, name) for name in inputs}
    for name, width in widths.items():
        check_stats(stats, stats_path, name, width)
    episodes = episode_rows(root) if cameras else []
    for key, feature in cameras.items():
        require(len(feature["shape"]) == 3 and feature["shape"][2] == 3, info_path, f"`{key}` has shape {feature['shape']}, not height x width x 3")
        if feature["dtype"] == "video":
            check_video(root, info, key, feature, episodes)
        else:
            check_images(root, info, key, feature)
    parts = ", ".join(f"{n} ({w})" for n, w in widths.items())
    return f"{root}: ACT's inputs and output present with statistics: {parts}; cameras: {', '.join(cameras) or 'none'}"


def main(roots):
    ok = 0
    for root in map(Path, roots):
        try:
            print(check(root))
            ok += 1
        except Problem as p:
            print(f"FAIL {p}")
    print(f"{ok} of {len(roots)} datasets meet ACT's requirements")
    return 0 if ok == len(roots) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""The worker protocol (version 1, see ../PROTOCOL.md): message types, parsing and validation.

Every request type is a small dataclass with a `parse(obj)` classmethod that validates the
decoded JSON object and raises `ProtocolError` with a message naming the problem. Answers are
built by the `*_message` functions, so the field names live only in this file.

Leniency, on purpose: unknown extra fields are ignored (forward compatibility); in `reset`,
`seed` and `task` may be omitted (same as null) and `perturb` defaults to false. Integers are
accepted where floats are expected (JSON does not distinguish 1 from 1.0); booleans are never
accepted as numbers. NaN/Infinity literals and nulls inside an action are rejected.
"""

import base64
import dataclasses
import json
import math
import os
from collections.abc import Sequence
from typing import Any

from pato_sim import PROTOCOL_VERSION


class ProtocolError(ValueError):
    """A request the worker cannot serve; its message goes back in an `error` answer."""


# -- field validators ---------------------------------------------------------------------

_MISSING = object()


def _field(obj, name, default=_MISSING):
    if name in obj:
        return obj[name]
    if default is _MISSING:
        raise ProtocolError(f"{obj.get('type')}: missing field '{name}'")
    return default


def _is_int(v):
    return isinstance(v, int) and not isinstance(v, bool)


def _finite_float(v, what):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProtocolError(f"{what} must be a number, got {json.dumps(v)}")
    f = float(v)
    if not math.isfinite(f):
        raise ProtocolError(f"{what} must be finite, got {f}")
    return f


def validate_action(action: Any, size: int) -> list[float]:
    """Returns the action as a list of finite floats of length `size`."""
    if not isinstance(action, list):
        raise ProtocolError(f"step: 'action' must be a list of {size} numbers")
    if len(action) != size:
        raise ProtocolError(f"step: 'action' has {len(action)} values, expected {size}")
    return [_finite_float(v, f"step: action[{i}]") for i, v in enumerate(action)]


def validate_task(task: Any, tasks: Sequence[str], what: str, allow_none: bool) -> str | None:
    if task is None and allow_none:
        return None
    if not isinstance(task, str):
        raise ProtocolError(f"{what}: 'task' must be a string{' or null' if allow_none else ''}")
    if task not in tasks:
        raise ProtocolError(f"{what}: unknown task {task!r}, expected one of {list(tasks)}")
    return task


# -- requests -----------------------------------------------------------------------------

@dataclasses.dataclass
class Hello:
    protocol: int

    @classmethod
    def parse(cls, obj: dict) -> "Hello":
        p = _field(obj, "protocol")
        if not _is_int(p):
            raise ProtocolError("hello: 'protocol' must be an integer")
        if p != PROTOCOL_VERSION:
            raise ProtocolError(
                f"hello: unsupported protocol version {p}, this worker speaks {PROTOCOL_VERSION}")
        return cls(p)


def _parse_expert(obj, what):
    """The optional `expert` field of reset/step: {task, noise} asks for the expert's action in
    the resulting state, saving a round trip per control step."""
    expert = _field(obj, "expert", None)
    if expert is None:
        return None
    if not isinstance(expert, dict):
        raise ProtocolError(f"{what}: 'expert' must be an object {{task, noise}} or null")
    return ExpertAction.parse(expert)


@dataclasses.dataclass
class Reset:
    seed: int | None
    task: str | None
    perturb: bool
    expert: "ExpertAction | None" = None

    @classmethod
    def parse(cls, obj: dict) -> "Reset":
        seed = _field(obj, "seed", None)
        if seed is not None and (not _is_int(seed) or seed < 0):
            raise ProtocolError("reset: 'seed' must be a non-negative integer or null")
        task = _field(obj, "task", None)
        if task is not None and not isinstance(task, str):
            raise ProtocolError("reset: 'task' must be a string or null")
        perturb = _field(obj, "perturb", False)
        if not isinstance(perturb, bool):
            raise ProtocolError("reset: 'perturb' must be a boolean")
        return cls(seed, task, perturb, _parse_expert(obj, "reset"))


@dataclasses.dataclass
class Step:
    action: list  # validated against the environment's action size by the worker
    expert: "ExpertAction | None" = None

    @classmethod
    def parse(cls, obj: dict) -> "Step":
        action = _field(obj, "action")
        if not isinstance(action, list):
            raise ProtocolError("step: 'action' must be a list of numbers")
        return cls(action, _parse_expert(obj, "step"))


@dataclasses.dataclass
class ExpertAction:
    task: str
    noise: float

    @classmethod
    def parse(cls, obj: dict) -> "ExpertAction":
        task = _field(obj, "task")
        if not isinstance(task, str):
            raise ProtocolError("expert_action: 'task' must be a string")
        noise = _finite_float(_field(obj, "noise"), "expert_action: 'noise'")
        if noise < 0.0:
            raise ProtocolError(f"expert_action: 'noise' must be >= 0, got {noise}")
        return cls(task, noise)


@dataclasses.dataclass
class GetState:
    @classmethod
    def parse(cls, obj: dict) -> "GetState":
        return cls()


@dataclasses.dataclass
class SetState:
    state: dict

    @classmethod
    def parse(cls, obj: dict) -> "SetState":
        state = _field(obj, "state")
        if not isinstance(state, dict):
            raise ProtocolError("set_state: 'state' must be an object from get_state")
        return cls(state)


# Image sides a `render` may ask for: a thumbnail up to the paper's 224 and a large view.
MIN_SIDE, MAX_SIDE = 16, 1024


@dataclasses.dataclass
class Render:
    cameras: list
    width: int
    height: int
    pose: list | None

    @classmethod
    def parse(cls, obj: dict) -> "Render":
        cameras = _field(obj, "cameras")
        if not isinstance(cameras, list) or not cameras or not all(isinstance(c, str) for c in cameras):
            raise ProtocolError("render: 'cameras' must be a non-empty list of camera names")
        sides = []
        for name in ("width", "height"):
            v = _field(obj, name)
            if not _is_int(v) or not MIN_SIDE <= v <= MAX_SIDE:
                raise ProtocolError(f"render: '{name}' must be an integer from {MIN_SIDE} to {MAX_SIDE}, got {json.dumps(v)}")
            sides.append(v)
        pose = _field(obj, "pose", None)
        if pose is not None:
            if not isinstance(pose, list):
                raise ProtocolError("render: 'pose' must be a list of numbers or null")
            pose = [_finite_float(v, f"render: pose[{i}]") for i, v in enumerate(pose)]
        return cls(cameras, sides[0], sides[1], pose)


@dataclasses.dataclass
class EncodeVideo:
    """One camera's frames of one episode, rendered from `poses` and written as a video at
    `path` (see `pato_sim.recording`)."""
    camera: str
    width: int
    height: int
    fps: float
    poses: list
    path: str

    @classmethod
    def parse(cls, obj: dict) -> "EncodeVideo":
        camera = _field(obj, "camera")
        if not isinstance(camera, str):
            raise ProtocolError("encode_video: 'camera' must be a camera name")
        sides = []
        for name in ("width", "height"):
            v = _field(obj, name)
            # yuv420p halves both sides: they must be even.
            if not _is_int(v) or not MIN_SIDE <= v <= MAX_SIDE or v % 2:
                raise ProtocolError(f"encode_video: '{name}' must be an even integer from {MIN_SIDE} to {MAX_SIDE}, got {json.dumps(v)}")
            sides.append(v)
        fps = _finite_float(_field(obj, "fps"), "encode_video: fps")
        if fps <= 0:
            raise ProtocolError(f"encode_video: 'fps' must be positive, got {fps}")
        poses = _field(obj, "poses")
        if not isinstance(poses, list) or not poses or not all(isinstance(p, list) for p in poses):
            raise ProtocolError("encode_video: 'poses' must be a non-empty list of poses (lists of numbers)")
        poses = [[_finite_float(v, f"encode_video: poses[{i}][{j}]") for j, v in enumerate(p)] for i, p in enumerate(poses)]
        path = _field(obj, "path")
        if not isinstance(path, str) or not os.path.isabs(path) or not path.endswith(".mp4"):
            raise ProtocolError("encode_video: 'path' must be an absolute path ending in .mp4")
        return cls(camera, sides[0], sides[1], fps, poses, path)


@dataclasses.dataclass
class Close:
    @classmethod
    def parse(cls, obj: dict) -> "Close":
        return cls()


Request = Hello | Reset | Step | ExpertAction | GetState | SetState | Render | EncodeVideo | Close

REQUESTS = {
    "hello": Hello, "reset": Reset, "step": Step, "expert_action": ExpertAction,
    "get_state": GetState, "set_state": SetState, "render": Render, "encode_video": EncodeVideo,
    "close": Close,
}


def _reject_constant(name):
    raise ProtocolError(f"malformed JSON: {name} is not valid JSON")


def parse_request(line: str) -> "Request":
    """Decodes one request line into one of the request dataclasses."""
    try:
        obj = json.loads(line, parse_constant=_reject_constant)
    except ProtocolError:
        raise
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise ProtocolError(f"malformed JSON: {e}") from None
    if not isinstance(obj, dict):
        raise ProtocolError("malformed request: expected a JSON object")
    kind = obj.get("type", _MISSING)
    if kind is _MISSING:
        raise ProtocolError("malformed request: missing field 'type'")
    if not isinstance(kind, str) or kind not in REQUESTS:
        raise ProtocolError(
            f"unknown message type {json.dumps(kind)}, expected one of {list(REQUESTS)}")
    return REQUESTS[kind].parse(obj)


# -- answers ------------------------------------------------------------------------------

@dataclasses.dataclass
class Transition:
    observation: list
    subtask: str
    decision_point: bool
    unseen: bool
    achieved: str | None
    success: bool
    done: bool
    step: int
    # The episode's tasks this state is still consistent with: every task before the robot
    # commits to a branch, then the ones its progress allows (see PROTOCOL.md).
    consistent: list
    # The task failed (an object off the table, ...): no action can reach success from here.
    # Unlike `done`, it says nothing about the step limit, so a client that runs longer
    # episodes than `max_episode_steps` (the fleet runtime's own cap) can tell the two apart.
    failed: bool = False
    # What the state asks of D_pre (the task's own key, see labels.Labels); "" where none.
    situation: str = ""


def hello_message(spec: dict, views: dict | None = None) -> dict:
    """`views`: the cameras `render` can show and the length of a `pose`; none by default."""
    return {"type": "hello", "protocol": PROTOCOL_VERSION, "spec": spec,
            "views": views or {"cameras": [], "pose_size": 0}}


def transition_message(t: Transition) -> dict:
    # Built by hand: dataclasses.asdict deep-copies, which costs more than the rest of a step.
    return {
        "type": "transition", "observation": t.observation, "subtask": t.subtask,
        "decision_point": t.decision_point, "unseen": t.unseen, "achieved": t.achieved,
        "success": t.success, "done": t.done, "step": t.step, "consistent": t.consistent,
        "failed": t.failed, "situation": t.situation,
    }


def action_message(action: list[float]) -> dict:
    return {"type": "action", "action": action}


def state_message(state: dict) -> dict:
    return {"type": "state", "state": state}


def frames_message(frames: list[bytes], seconds: float) -> dict:
    """JPEG images in base64, in the order of the request's cameras, and the time they took."""
    return {"type": "frames", "frames": [base64.b64encode(f).decode("ascii") for f in frames],
            "seconds": seconds}


def video_message(video: dict) -> dict:
    """What an `encode_video` wrote: frames, per-channel statistics, render and encode time."""
    return {"type": "video", **video}


def closed_message() -> dict:
    return {"type": "closed"}


def error_message(message: str) -> dict:
    return {"type": "error", "message": message}


def encode(message: dict) -> str:
    """One protocol line. allow_nan=False: the JSON standard has no NaN, and a client must never
    see one (it is turned into an error answer instead)."""
    return json.dumps(message, allow_nan=False, separators=(",", ":")) + "\n"

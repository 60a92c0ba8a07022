"""A simulated environment as the worker serves it: one task (a `tasks.base.LabelledTask`, a
dm_control composer task), its scripted expert, a random generator and the episode bookkeeping.

It plays the part of `composer.Environment`: it compiles the task's MJCF model once
(`mjcf.Physics`), calls the task's `after_compile`, `initialize_episode` and `before_step`, and
reads the observation from the task's entity observables. The hot path is plain MuJoCo, though:
`mj_step` with the task's `physics_steps_per_control_step` substeps on the raw MjModel/MjData
(composer's per-substep callbacks, observation buffers and physics checks cost time and are not
needed), then one `mj_forward` so that contacts (used by the labels) describe the state being
returned rather than the state one substep earlier. `mj_forward` does not change the
integration state, so it does not alter the trajectory, and it makes `set_state` return exactly
the transition that was returned when the state was reached.

Each transition first advances the task's episode record (`update_episode`, e.g. a lift origin),
then labels the state (`labels`, a pure function).

State (`get_state`) is JSON but carries every float losslessly: the MuJoCo integration state
(mj_getState with mjSTATE_INTEGRATION: time, qpos, qvel, act, warm start, ctrl, applied forces,
mocap, equality activations, ...) as base64 of little-endian float64, other floats as
`float.hex` strings and the 128-bit generator state as decimal strings. A client that parses
JSON numbers through f64 or i64 can therefore store it and hand it back unchanged.
"""

import base64
from collections.abc import Sequence

import mujoco
import numpy as np
from dm_control import mjcf

from pato_sim.experts.scripted import ScriptedExpert
from pato_sim.protocol import Transition
from pato_sim.tasks.base import LabelledTask

STATE_VERSION = 1
_STATE_SIG = mujoco.mjtState.mjSTATE_INTEGRATION


def _encode_floats(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype="<f8").tobytes()).decode("ascii")


def _decode_floats(s: str, n: int) -> np.ndarray:
    a = np.frombuffer(base64.b64decode(s.encode("ascii"), validate=True), dtype="<f8")
    if a.size != n:
        raise ValueError(f"expected {n} floats, got {a.size}")
    return a.astype(np.float64)


def _rng_state(rng: np.random.Generator) -> dict:
    st = rng.bit_generator.state
    return {
        "bit_generator": st["bit_generator"],
        "state": str(st["state"]["state"]), "inc": str(st["state"]["inc"]),
        "has_uint32": int(st["has_uint32"]), "uinteger": str(st["uinteger"]),
    }


def _set_rng_state(rng: np.random.Generator, s: dict) -> None:
    if s["bit_generator"] != rng.bit_generator.state["bit_generator"]:
        raise ValueError(f"unsupported generator {s['bit_generator']!r}")
    rng.bit_generator.state = {
        "bit_generator": s["bit_generator"],
        "state": {"state": int(s["state"]), "inc": int(s["inc"])},
        "has_uint32": int(s["has_uint32"]), "uinteger": int(s["uinteger"]),
    }


class NonFiniteState(FloatingPointError):
    """The simulation blew up: a state value is NaN or infinite. Its message names the step and
    the observation dimension; the worker answers it as an `error`."""


class Environment:
    def __init__(self, task: LabelledTask, expert: ScriptedExpert, seed: int | None):
        # Tests only: a value put into the next observation (see the worker's PATO_SIM_NONFINITE).
        self.inject_nonfinite: float | None = None
        self.task = task
        self.expert = expert
        self.rng = np.random.default_rng(seed)
        self.physics = mjcf.Physics.from_mjcf_model(task.root_entity.mjcf_model)
        self.model, self.data = self.physics.model.ptr, self.physics.data.ptr
        task.after_compile(self.physics, self.rng)
        self.n_substeps = task.physics_steps_per_control_step
        self.tasks = tuple(task.tasks)
        self.action_size = len(task.action_names)
        self._state_buf = np.empty(mujoco.mj_stateSize(self.model, _STATE_SIG))
        self.spec = {
            "name": task.name,
            "observation_size": task.observation_size,
            "observation_slices": [dict(s) for s in task.observation_slices],
            "observation_names": list(task.observation_names),
            "action_size": self.action_size,
            "action_low": [float(v) for v in task.action_low],
            "action_high": [float(v) for v in task.action_high],
            "action_names": list(task.action_names),
            "control_hz": task.control_hz,
            "max_episode_steps": task.max_episode_steps,
            "tasks": list(task.tasks),
            "subtasks": list(task.subtasks),
            "default_expert_noise": task.default_expert_noise,
            "robot_state_size": task.robot_state_size,
            "gripper": bool(task.gripper),
        }
        # What a person can watch (`render`), beside the spec: images are never observations.
        self.views = {"cameras": list(getattr(task, "cameras", ())), "pose_size": int(self.model.nq)}
        if getattr(task, "workspace", None) is not None:
            # Where the gripper can go, and the fixed things a schematic draws.
            self.views["workspace"] = [[float(v) for v in corner] for corner in task.workspace]
            self.views["fixtures"] = [{"name": f["name"], "centre": [float(v) for v in f["centre"]], "half": [float(v) for v in f["half"]]}
                                      for f in getattr(task, "fixtures", ())]
        self._frames = None
        expert.use_action_spec(self.spec["action_names"], self.spec["action_low"],
                               self.spec["action_high"])
        self.reset(seed=None)

    # -- episode --------------------------------------------------------------------------

    @property
    def episode_task(self) -> str | None:
        return self.task.episode_task

    @property
    def perturb(self) -> bool:
        return self.task.perturb

    def reset(self, seed: int | None = None, task: str | None = None,
              perturb: bool = False) -> Transition:
        if task is not None and task not in self.tasks:
            raise ValueError(f"unknown task {task!r}")
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.task.episode_task = task
        self.task.perturb = bool(perturb)
        self.steps = 0
        self.task.initialize_episode(self.physics, self.rng)
        self.expert.reset(self.rng)
        return self._transition()

    def step(self, action: Sequence[float] | np.ndarray) -> Transition:
        """Advances one control step with an already validated action (finite, right size)."""
        self.task.before_step(self.physics, np.asarray(action, dtype=np.float64), self.rng)
        mujoco.mj_step(self.model, self.data, self.n_substeps)
        mujoco.mj_forward(self.model, self.data)
        self.steps += 1
        return self._transition()

    def expert_action(self, task: str, noise: float) -> list[float]:
        if task not in self.tasks:
            raise ValueError(f"unknown task {task!r}")
        a = self.expert.act(self._features, task, float(noise), self.steps, self.rng)
        return a.tolist()

    def _transition(self) -> Transition:
        f = self.task.features(self.physics)
        self._features = f  # reused by expert_action for the same state
        # The one change of episode state a transition makes; the labels only read it.
        self.task.update_episode(f)
        lab = self.task.labels(f)
        achieved = lab.achieved
        success = self.task.is_success(lab)
        obs = self.task.observation(self.physics)
        if self.inject_nonfinite is not None:
            obs = np.array(obs, dtype=np.float64)
            obs[0], self.inject_nonfinite = self.inject_nonfinite, None
        bad = np.flatnonzero(~np.isfinite(obs))
        if bad.size:
            j = int(bad[0])
            raise NonFiniteState(
                f"step {self.steps}: the simulation produced a non-finite observation: "
                f"`{self.spec['observation_names'][j]}` (dimension {j}) is {obs[j]}")
        return Transition(
            observation=obs.tolist(), subtask=lab.subtask, decision_point=bool(lab.decision_point),
            unseen=bool(self.perturb if lab.unseen is None else lab.unseen), achieved=achieved,
            success=bool(success),
            done=bool(success or lab.failed or self.steps >= self.task.max_episode_steps),
            step=self.steps, consistent=list(lab.consistent), failed=bool(lab.failed),
            situation=lab.situation,
        )

    # -- views ----------------------------------------------------------------------------

    def pose(self) -> list[float]:
        """The joint positions, all a camera view needs of the state."""
        return self.data.qpos.tolist()

    def render(self, cameras, width: int, height: int, pose=None) -> list[bytes]:
        """JPEG bytes of each named camera, of this state or of `pose` (another robot's)."""
        from pato_sim.cameras import Frames

        if self._frames is None:
            self._frames = Frames(self.model, self.data)
        return self._frames.render(cameras, width, height, pose)

    def encode_video(self, camera: str, width: int, height: int, fps: float, poses, path: str) -> dict:
        """One camera's frames at `poses`, written as a video at `path` (`pato_sim.recording`)."""
        from pato_sim.cameras import Frames
        from pato_sim.recording import encode_video

        if self._frames is None:
            self._frames = Frames(self.model, self.data)
        return encode_video(self._frames, camera, width, height, fps, poses, path)

    # -- state ----------------------------------------------------------------------------

    def get_state(self) -> dict:
        mujoco.mj_getState(self.model, self.data, self._state_buf, _STATE_SIG)
        return {
            "version": STATE_VERSION,
            "env": self.task.name,
            "physics": _encode_floats(self._state_buf),
            "step": self.steps,
            "task": self.episode_task,
            "perturb": self.perturb,
            "episode": _encode_floats(self.task.episode.ravel()),
            "rng": _rng_state(self.rng),
            "expert": self.expert.get_state(),
        }

    def set_state(self, s: dict) -> Transition:
        """Restores a `get_state` object. Everything is decoded and checked before anything is
        changed, so a bad state leaves the environment as it was."""
        try:
            if s.get("version") != STATE_VERSION or s.get("env") != self.task.name:
                raise ValueError(
                    f"state is not from a version-{STATE_VERSION} '{self.task.name}' environment")
            physics = _decode_floats(s["physics"], self._state_buf.size)
            steps = s["step"]
            if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
                raise ValueError("'step' must be a non-negative integer")
            task = s["task"]
            if task is not None and task not in self.tasks:
                raise ValueError(f"unknown task {task!r}")
            perturb = s["perturb"]
            if not isinstance(perturb, bool):
                raise ValueError("'perturb' must be a boolean")
            shape = self.task.episode.shape
            episode = _decode_floats(s["episode"], self.task.episode.size).reshape(shape)
            rng = np.random.default_rng()
            _set_rng_state(rng, s["rng"])
            expert_state = s["expert"]
            type(self.expert)().set_state(expert_state)  # validate on a scratch expert
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            name = f"missing key {e}" if isinstance(e, KeyError) else str(e)
            raise ValueError(f"invalid state: {name}") from None
        mujoco.mj_setState(self.model, self.data, physics, _STATE_SIG)
        mujoco.mj_forward(self.model, self.data)
        self.steps, self.task.episode_task, self.task.perturb = steps, task, perturb
        self.task.episode, self.rng = episode, rng
        self.expert.set_state(expert_state)
        return self._transition()

"""Any Gymnasium environment with a flat continuous observation and action, behind the worker's
environment interface: `[env] factory = "pato_sim.adapters.gymnasium:make"` with
`[env.options] id = "Reacher-v5"` (and any other keyword `gymnasium.make` takes).

It has one task, named by the id, and one subtask (`episode`); no decision points and no
scripted expert, so demonstrations come from a dataset or the console. Success is the step's
`info["is_success"]` by default, never where the environment reports none (Gymnasium's MuJoCo
robots don't: say what success is with `success_key` and `success_at_least`, e.g. Reacher's
`info["reward_dist"]`, the negative fingertip-to-target distance, at least -0.02); an episode ends when
Gymnasium terminates or truncates it (a termination without success is a failure). Saving and
restoring a state needs a MuJoCo environment (`unwrapped.model` and `.data`, as Gymnasium's own
MuJoCo environments have): its integration state, the step count and the random generator.
After a restore the observation is the environment's own `_get_obs()`, so observation wrappers
are not applied to it; leave them out (Gymnasium's `make` adds none). A restored transition
reports neither success nor termination: Gymnasium computes those in `step`, not from a state.

`observation_slices` names parts of the observation in order, e.g. `[["eef_pos", 3],
["rest", 7]]`, for the parts PATO reads by name (`eef_pos`); by default the whole observation is
one slice, `observation`.

Two facts about the robot only the experiment knows, each an option:
- `robot_state_size`: how many leading observation dimensions are the robot's own (they must
  end a slice); the rest are the scene's. Datasets store them apart (`observation.state` and
  `observation.environment_state`, as LeRobot's policies expect). Unset, the whole observation
  is the robot's state.
- `gripper`: whether the action's last dimension is a gripper command (above 0: close). False by
  default: Gymnasium's MuJoCo robots act by joint torques, with no gripper.
"""

from typing import Any

import gymnasium
import mujoco
import numpy as np

from pato_sim.env import NonFiniteState, _decode_floats, _encode_floats, _rng_state, _set_rng_state
from pato_sim.protocol import Transition

STATE_VERSION = 1
SUBTASK = "episode"
_STATE_SIG = mujoco.mjtState.mjSTATE_INTEGRATION


def make(seed: int | None = None, id: str | None = None, observation_slices: list | None = None,
         robot_state_size: int | None = None, gripper: bool = False,
         success_key: str = "is_success", success_at_least: float | None = None,
         **kwargs: Any) -> "GymnasiumEnvironment":
    if not id:
        raise ValueError("the Gymnasium adapter needs the environment's `id` among the options")
    if not isinstance(gripper, bool):
        raise ValueError(f"gripper must be true or false, got {gripper!r}")
    if not isinstance(success_key, str) or not success_key:
        raise ValueError(f"success_key must name a key of the step's info, got {success_key!r}")
    if success_at_least is not None and (isinstance(success_at_least, bool) or not isinstance(success_at_least, (int, float))
                                         or not np.isfinite(success_at_least)):
        raise ValueError(f"success_at_least must be a finite number, got {success_at_least!r}")
    env = GymnasiumEnvironment(gymnasium.make(id, **kwargs), id, seed, observation_slices,
                               robot_state_size, gripper)
    env.success_key, env.success_at_least = success_key, success_at_least
    return env


def _flat_box(space, what):
    if not isinstance(space, gymnasium.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"its {what} space must be a flat Box, got {space}")
    return space


def _slices(named, size):
    if named is None:
        return [{"name": "observation", "start": 0, "size": size}]
    out, start = [], 0
    for item in named:
        if not (isinstance(item, (list, tuple)) and len(item) == 2 and isinstance(item[0], str) and isinstance(item[1], int) and item[1] > 0):
            raise ValueError(f"observation_slices: each entry must be [name, size > 0], got {item!r}")
        out.append({"name": item[0], "start": start, "size": item[1]})
        start += item[1]
    if start != size:
        raise ValueError(f"observation_slices cover {start} of the observation's {size} dimensions")
    return out


class GymnasiumEnvironment:
    def __init__(self, env: gymnasium.Env, env_id: str, seed: int | None,
                 observation_slices: list | None = None, robot_state_size: int | None = None,
                 gripper: bool = False):
        self.inject_nonfinite = None
        self.env = env
        self.env_id = env_id
        obs_space = _flat_box(env.observation_space, "observation")
        act_space = _flat_box(env.action_space, "action")
        if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
            raise ValueError(f"its action space must be bounded, got {act_space}")
        n, m = int(obs_space.shape[0]), int(act_space.shape[0])
        unwrapped = env.unwrapped
        dt = getattr(unwrapped, "dt", None)
        fps = env.metadata.get("render_fps")
        hz = 1.0 / dt if dt else float(fps) if fps else None
        if not hz:
            raise ValueError("it states no control rate (no `unwrapped.dt`, no `render_fps`)")
        cap = env.spec.max_episode_steps if env.spec is not None else None
        self.max_episode_steps = int(cap) if cap else 1000
        self.tasks = (env_id,)
        self.action_size = m
        slices = _slices(observation_slices, n)
        if robot_state_size is not None and robot_state_size not in {s["start"] + s["size"] for s in slices}:
            ends = ", ".join(f"{s['name']} ends at {s['start'] + s['size']}" for s in slices)
            raise ValueError(f"robot_state_size {robot_state_size!r} must end one of the observation slices ({ends})")
        if gripper and m < 2:
            raise ValueError(f"gripper = true needs a continuous action dimension before it; the action has {m}")
        self.spec = {
            "name": env_id,
            "observation_size": n,
            "observation_slices": slices,
            "observation_names": [f"observation_{i}" for i in range(n)],
            "action_size": m,
            "action_low": [float(v) for v in act_space.low],
            "action_high": [float(v) for v in act_space.high],
            "action_names": [f"action_{i}" for i in range(m)],
            "control_hz": float(hz),
            "max_episode_steps": self.max_episode_steps,
            "tasks": [env_id],
            "subtasks": [SUBTASK],
            "default_expert_noise": 0.0,
            "gripper": gripper,
        }
        if robot_state_size is not None:
            self.spec["robot_state_size"] = int(robot_state_size)
        self._mujoco = hasattr(unwrapped, "model") and hasattr(unwrapped, "data")
        self.success_key, self.success_at_least = "is_success", None
        self.reset(seed=seed)

    def reset(self, seed: int | None = None, task: str | None = None,
              perturb: bool = False) -> Transition:
        if task is not None and task not in self.tasks:
            raise ValueError(f"unknown task {task!r}")
        obs, _ = self.env.reset(seed=seed)
        self.steps, self.perturb = 0, bool(perturb)
        return self._transition(obs, success=False, terminated=False, truncated=False)

    def step(self, action: list[float]) -> Transition:
        a = np.asarray(action, dtype=self.env.action_space.dtype)
        obs, _, terminated, truncated, info = self.env.step(a)
        self.steps += 1
        return self._transition(obs, self._success(info), bool(terminated), bool(truncated))

    def _success(self, info: dict) -> bool:
        """The step's success by the options: the info value itself, or it compared to a bound."""
        value = info.get(self.success_key)
        if self.success_at_least is None:
            return bool(value) if value is not None else False
        if value is None:
            raise ValueError(f"success_key {self.success_key!r} is not in {self.env_id}'s step info (its keys: {', '.join(sorted(info)) or 'none'})")
        return float(value) >= self.success_at_least

    def expert_action(self, task: str, noise: float) -> list[float]:
        raise ValueError(f"{self.env_id} has no scripted expert: its demonstrations come from a dataset or the console")

    def _transition(self, obs, success, terminated, truncated):
        obs = np.array(obs, dtype=np.float64).ravel()
        if self.inject_nonfinite is not None:
            obs[0], self.inject_nonfinite = self.inject_nonfinite, None
        bad = np.flatnonzero(~np.isfinite(obs))
        if bad.size:
            j = int(bad[0])
            raise NonFiniteState(f"step {self.steps}: {self.env_id} produced a non-finite observation: dimension {j} is {obs[j]}")
        failed = terminated and not success
        return Transition(
            observation=obs.tolist(), subtask=SUBTASK, decision_point=False, unseen=self.perturb,
            achieved=self.env_id if success else None, success=success,
            done=bool(success or terminated or truncated or self.steps >= self.max_episode_steps),
            step=self.steps, consistent=[self.env_id], failed=failed,
        )

    # -- state: MuJoCo environments only ------------------------------------------------------

    def _physics(self):
        if not self._mujoco:
            raise ValueError(f"{self.env_id} is not a MuJoCo environment, so its state cannot be saved")
        u = self.env.unwrapped
        return u.model, u.data

    def get_state(self) -> dict:
        model, data = self._physics()
        buf = np.empty(mujoco.mj_stateSize(model, _STATE_SIG))
        mujoco.mj_getState(model, data, buf, _STATE_SIG)
        return {
            "version": STATE_VERSION, "env": self.env_id, "physics": _encode_floats(buf),
            "step": self.steps, "perturb": self.perturb, "rng": _rng_state(self.env.unwrapped.np_random),
        }

    def set_state(self, s: dict) -> Transition:
        """Restores a `get_state` object; everything is checked before anything changes."""
        model, data = self._physics()
        try:
            if s.get("version") != STATE_VERSION or s.get("env") != self.env_id:
                raise ValueError(f"state is not from a version-{STATE_VERSION} '{self.env_id}' environment")
            physics = _decode_floats(s["physics"], mujoco.mj_stateSize(model, _STATE_SIG))
            steps = s["step"]
            if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
                raise ValueError("'step' must be a non-negative integer")
            perturb = s["perturb"]
            if not isinstance(perturb, bool):
                raise ValueError("'perturb' must be a boolean")
            rng = np.random.default_rng()
            _set_rng_state(rng, s["rng"])
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            name = f"missing key {e}" if isinstance(e, KeyError) else str(e)
            raise ValueError(f"invalid state: {name}") from None
        mujoco.mj_setState(model, data, physics, _STATE_SIG)
        mujoco.mj_forward(model, data)
        self.env.unwrapped.np_random.bit_generator.state = rng.bit_generator.state
        self._set_elapsed_steps(steps)
        self.steps, self.perturb = steps, perturb
        return self._transition(self.env.unwrapped._get_obs(), success=False, terminated=False, truncated=False)

    def _set_elapsed_steps(self, steps):
        """Gymnasium's TimeLimit wrapper counts steps itself; it must agree with the restored state."""
        e = self.env
        while isinstance(e, gymnasium.Wrapper):
            if isinstance(e, gymnasium.wrappers.TimeLimit):
                e._elapsed_steps = steps
            e = e.env

"""What the tasks share: a dm_control `composer.Task` that also labels every state.

A task composes entities into its arena (`root_entity`) and, in composer's shape, binds to the
compiled physics (`after_compile`), lays out an episode (`initialize_episode`), applies an action
(`before_step`) and says when an episode ends (`should_terminate_episode`, `get_reward`). The
environment (`pato_sim.env.Environment`) compiles the physics once and steps it with raw
`mujoco.mj_step` rather than through `composer.Environment`, for speed.

Per-episode state lives on the task, in documented attributes:
- `episode_task` and `perturb`, set by the environment before `initialize_episode` (the task
  the episode is reset for, or None, and whether the scene is perturbed);
- `episode`, a float array `initialize_episode` fills (e.g. start positions, lift origins) and
  `update_episode` advances from each state reached; the environment saves it with the state.
`labels` is a pure function of a state's `Features` and `episode`: the environment's transition
calls `update_episode` first, then `labels`.

Observations are entity observables (`entities/observables.py`): each task hands its base class
the observables of the observation vector in order, with their slice names, and `observation`
concatenates their values.
"""

from collections.abc import Callable

import numpy as np
from dm_control import composer, mjcf
from dm_control.composer.observation.observable import Observable

from pato_sim.labels import Labels


def observation_layout(slices) -> tuple[list[dict], list[str]]:
    """`slices`: (name, size, axis letters or None) in order. Returns the spec's
    `observation_slices` (name, start, size) and `observation_names` (`name.axis`, or `name`)."""
    out, names, start = [], [], 0
    for name, size, axes in slices:
        out.append({"name": name, "start": start, "size": size})
        names.extend([name] if axes is None else [f"{name}.{a}" for a in axes])
        start += size
    return out, names


def element_ids(physics: mjcf.Physics, elements, attr: str) -> np.ndarray:
    """`attr` (an index such as qposadr, dofadr or element_id) of each MJCF element."""
    return np.array([getattr(physics.bind(e), attr) for e in elements], dtype=np.int64)


class LabelledTask(composer.Task):
    # The spec (see PROTOCOL.md, `hello`); each task sets these.
    name: str
    tasks: tuple[str, ...]
    subtasks: tuple[str, ...]
    control_hz: int
    max_episode_steps: int
    default_expert_noise: float
    action_names: tuple[str, ...]
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    # The action's last dimension closes the gripper (above 0) or opens it.
    gripper: bool = True

    observed: list[Observable]  # the observation vector's entity observables, in order

    # Per-episode state (see the module docstring).
    episode_task: str | None = None
    perturb: bool = False
    episode: np.ndarray

    def __init__(self, arena: composer.Arena, observed: list[tuple[str, Observable, str | None]],
                 robot: int):
        """`observed`: the observation vector's entity observables in order, each with its slice
        name and axis letters (None for a single value); the first `robot` of them are the
        robot's own state, the rest the scene's (datasets keep the two apart)."""
        self.arena = arena
        self.control_timestep = 1.0 / self.control_hz
        self.observed = [obs for _, obs, _ in observed]
        for obs in self.observed:
            obs.enabled = True  # what composer's Environment would hand an agent
        self.observation_slices, self.observation_names = observation_layout(
            (name, len(axes) if axes else 1, axes) for name, _, axes in observed)
        self.observation_size = len(self.observation_names)
        self.robot_state_size = sum(s["size"] for s in self.observation_slices[:robot])
        self._observed_physics = None
        self._observation_readers: list[Callable[[], np.ndarray]] = []

    @property
    def root_entity(self) -> composer.Arena:
        return self.arena

    def observation(self, physics: mjcf.Physics) -> np.ndarray:
        """The observation vector: the observed entity observables' values, concatenated."""
        if physics is not self._observed_physics:
            # Readers are made once per physics: they hold its element indices.
            self._observation_readers = [o.observation_callable(physics) for o in self.observed]
            self._observed_physics = physics
        return np.concatenate([read() for read in self._observation_readers])

    # -- per state: each task's own -------------------------------------------------------

    def features(self, physics: mjcf.Physics):
        """The physical quantities labels and the expert are computed from."""
        raise NotImplementedError

    def update_episode(self, features) -> None:
        """Advances `episode` to the state of `features` (idempotent: a function of the
        state, so calling it twice for the same state changes nothing the second time)."""
        raise NotImplementedError

    def labels(self, features) -> Labels:
        """The state's labels, from `features` and `episode`; changes nothing."""
        raise NotImplementedError

    # -- episode end, in composer's terms -------------------------------------------------

    def is_success(self, labels: Labels) -> bool:
        """The episode's task achieved, or any task for an episode reset without one."""
        if self.episode_task is None:
            return labels.achieved is not None
        return labels.achieved == self.episode_task

    def should_terminate_episode(self, physics: mjcf.Physics) -> bool:
        """Success or failure in the current state (`episode` up to date with it); the step
        limit is the environment's."""
        labels = self.labels(self.features(physics))
        return self.is_success(labels) or labels.failed

    def get_reward(self, physics: mjcf.Physics) -> float:
        """Sparse: 1 in a successful state. PATO learns from demonstrations, not rewards."""
        return float(self.is_success(self.labels(self.features(physics))))

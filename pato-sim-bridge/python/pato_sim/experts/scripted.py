"""What the scripted experts share: their memory (phase, the control step the phase began at,
pause end, last step seen, per-episode style, grasp point), saved and restored with the
environment, and the human-like variation applied to each action (short pauses, Gaussian
noise). The random draws are a fixed number per call, so an episode is reproducible from
(seed, task, noise) whatever the phase.

The action's layout is the environment's: `use_action_spec` (called by `pato_sim.env`) finds the
end-effector deltas (`dx`, `dy`, `dz`) and the gripper command (`gripper`) by name in the spec's
`action_names` and takes the bounds from `action_low`/`action_high`.
"""

import dataclasses
from collections.abc import Sequence

import numpy as np

N_STEP_NORMAL = 4       # per call: action noise
N_STEP_UNIFORM = 2      # per call: pause trigger, pause length
MOTION_NAMES = ("dx", "dy", "dz")
GRIPPER_NAME = "gripper"


@dataclasses.dataclass(frozen=True)
class ActionLayout:
    """Where the expert's commands go in the environment's action vector, and its bounds."""
    size: int
    motion: np.ndarray   # indices of dx, dy, dz
    gripper: int
    low: np.ndarray
    high: np.ndarray

    @classmethod
    def from_spec(cls, names: Sequence[str], low: Sequence[float],
                  high: Sequence[float]) -> "ActionLayout":
        names = list(names)
        missing = [n for n in MOTION_NAMES + (GRIPPER_NAME,) if n not in names]
        if missing:
            raise ValueError(f"the action has no {', '.join(missing)} (action_names {names})")
        return cls(len(names), np.array([names.index(n) for n in MOTION_NAMES]),
                   names.index(GRIPPER_NAME), np.array(low, dtype=np.float64),
                   np.array(high, dtype=np.float64))

    @property
    def max_delta(self) -> float:
        """The largest end-effector step per control step an action can command."""
        return float(self.high[self.motion].max())


class ScriptedExpert:
    PHASES: tuple[str, ...] = ()
    N_STYLE = 7         # per-episode style draws (unit normal; scaled at use by noise)

    def __init__(self):
        self.actions: ActionLayout | None = None
        self._forget()
        self.style = np.zeros(self.N_STYLE)

    def use_action_spec(self, names: Sequence[str], low: Sequence[float],
                        high: Sequence[float]) -> None:
        """Takes the action layout from the environment's spec (`action_names`, `action_low`,
        `action_high`)."""
        self.actions = ActionLayout.from_spec(names, low, high)

    def _forget(self) -> None:
        """Back to the memory of an episode's start (the style aside)."""
        self.phase = self.PHASES[0]
        self.phase_step = 0
        self.pause_until = -1
        self.last_step = -1
        self.grasp_xy = np.zeros(2)

    def reset(self, rng: np.random.Generator) -> None:
        self._forget()
        self.style = rng.standard_normal(self.N_STYLE)

    def get_state(self) -> dict:
        return {
            "phase": self.phase, "phase_step": self.phase_step, "pause_until": self.pause_until,
            "last_step": self.last_step,
            "style": [float(v).hex() for v in self.style],
            "grasp_xy": [float(v).hex() for v in self.grasp_xy],
        }

    def set_state(self, s: dict) -> None:
        if s["phase"] not in self.PHASES:
            raise ValueError(f"unknown expert phase {s['phase']!r}")
        self.phase = s["phase"]
        self.phase_step = int(s["phase_step"])
        self.pause_until = int(s["pause_until"])
        self.last_step = int(s["last_step"])
        self.style = np.array([float.fromhex(v) for v in s["style"]])
        self.grasp_xy = np.array([float.fromhex(v) for v in s["grasp_xy"]])
        if self.style.size != self.N_STYLE or self.grasp_xy.size != 2:
            raise ValueError("bad expert style or grasp point")

    def _enter(self, phase: str, step: int) -> None:
        self.phase = phase
        self.phase_step = step

    @staticmethod
    def _draw(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """This call's random numbers: always drawn, whatever the task, noise or phase."""
        return rng.standard_normal(N_STEP_NORMAL), rng.random(N_STEP_UNIFORM)

    def _finish(self, delta: np.ndarray, grip: float, noise: float, j: float, step: int,
                draws: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """The action from the planned motion `delta` and gripper command `grip`: with a rare
        hesitation (hold still 1-3 steps, gripper unchanged; more likely with noise scale `j`)
        and Gaussian noise scaled by the action bounds, clipped to them."""
        layout = self.actions
        if layout is None:
            raise RuntimeError("the expert has no action layout: call use_action_spec first")
        normal, uniform = draws
        if step != self.last_step and step > self.pause_until:
            if uniform[0] < 0.04 * min(j, 2.5):
                self.pause_until = step + int(uniform[1] * 3)
        self.last_step = step
        if step <= self.pause_until:
            delta = np.zeros(3)
        action = np.zeros(layout.size)
        action[layout.motion] = delta + noise * layout.high[layout.motion] * normal[:3]
        action[layout.gripper] = grip + noise * normal[3]
        np.clip(action, layout.low, layout.high, out=action)
        return action

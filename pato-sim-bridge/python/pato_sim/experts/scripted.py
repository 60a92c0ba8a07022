"""What the scripted experts share: their memory (phase, the control step the phase began at,
pause end, last step seen, per-episode style, grasp point), saved and restored with the
environment, and the human-like variation applied to each action (short pauses, Gaussian
noise). The random draws are a fixed number per call, so an episode is reproducible from
(seed, task, noise) whatever the phase.
"""

import numpy as np

N_STEP_NORMAL = 4       # per call: action noise
N_STEP_UNIFORM = 2      # per call: pause trigger, pause length


class ScriptedExpert:
    PHASES = ()
    N_STYLE = 7         # per-episode style draws (unit normal; scaled at use by noise)

    def __init__(self):
        self.phase = self.PHASES[0]
        self.phase_step = 0
        self.pause_until = -1
        self.last_step = -1
        self.style = np.zeros(self.N_STYLE)
        self.grasp_xy = np.zeros(2)

    def reset(self, rng):
        self.__init__()
        self.style = rng.standard_normal(self.N_STYLE)

    def get_state(self):
        return {
            "phase": self.phase, "phase_step": self.phase_step, "pause_until": self.pause_until,
            "last_step": self.last_step,
            "style": [float(v).hex() for v in self.style],
            "grasp_xy": [float(v).hex() for v in self.grasp_xy],
        }

    def set_state(self, s):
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

    def _enter(self, phase, step):
        self.phase = phase
        self.phase_step = step

    @staticmethod
    def _draw(rng):
        """This call's random numbers: always drawn, whatever the task, noise or phase."""
        return rng.standard_normal(N_STEP_NORMAL), rng.random(N_STEP_UNIFORM)

    def _finish(self, delta, grip, noise, j, step, draws, max_delta):
        """The action from the planned motion `delta` and gripper command `grip`: with a rare
        hesitation (hold still 1-3 steps, gripper unchanged; more likely with noise scale `j`)
        and Gaussian noise, clipped to the action bounds."""
        normal, uniform = draws
        if step != self.last_step and step > self.pause_until:
            if uniform[0] < 0.04 * min(j, 2.5):
                self.pause_until = step + int(uniform[1] * 3)
        self.last_step = step
        if step <= self.pause_until:
            delta = np.zeros(3)
        action = np.empty(4)
        action[:3] = delta + noise * max_delta * normal[:3]
        action[3] = grip + noise * normal[3]
        np.clip(action, (-max_delta,) * 3 + (-1.0,), (max_delta,) * 3 + (1.0,), out=action)
        return action

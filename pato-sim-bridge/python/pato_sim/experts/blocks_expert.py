"""Scripted block-stacking expert: reach the middle block, descend, close, lift straight up,
carry over the target block, lower, open, retreat upwards.

It is a small phase machine driven by the physical state (`tasks.blocks.Features`), so it also
recovers from a dropped block (back to approach) and can take over mid-episode: with the block
in hand it carries on from there, and with the block stacked on the wrong block it picks it up
again (the simulated operator's undo of a wrong branch). Its memory
(phase, the control step at which the phase began, pause end, per-episode style) is keyed on
the environment's step counter, so asking twice for an action in the same state does not
advance count-based phases twice; the state is saved/restored with the environment.

Noise (`noise`, std of Gaussian action noise as a fraction of the action bound) also scales
human-like variation: random short pauses, a per-episode speed and per-episode waypoint offsets
(grasp point, carrying height, placement point). All random numbers come from the
environment's generator: the per-episode draws at reset, and a fixed number of draws per call,
independently of task and noise. So an episode is reproducible from (seed, task, noise), and the
left and right tasks produce exactly the same trajectory until the decision point (the target
block is first used by the carry phase).
"""

import numpy as np

from pato_sim.experts.scripted import ScriptedExpert
from pato_sim.tasks.blocks import BLOCK_HALF_SIZE, ON_TARGET_XY, TASK_TARGET, Features

PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "open", "retreat")

NOMINAL_SPEED = 0.014   # metres per control step: a calm teleoperator, well below the bound
GRASP_DZ = 0.01         # eef above the block centre when grasping (pads cover the upper part)
HOVER_DZ = 0.06         # approach point above the grasp point
CARRY_Z = 0.125         # eef height while carrying: block bottom ~4 cm above the other tops
PLACE_CLEARANCE = 0.003
RETREAT_DZ = 0.08
NOISE_REFERENCE = 0.1   # noise level at which the style variation below has unit scale

# Per-episode style (ScriptedExpert.style), 7 unit normals in this order, scaled at use by the
# noise: grasp dx, dy, place dx, dy, carry dz, hover dz, speed.


def _rests_on_other(f: Features, task: str) -> bool:
    """Whether the middle block sits on the block that is not the task's target."""
    other = f.blocks[2 - TASK_TARGET[task]]
    return (np.hypot(*(f.middle[:2] - other[:2])) < ON_TARGET_XY
            and f.middle[2] > other[2] + BLOCK_HALF_SIZE)


class BlocksExpert(ScriptedExpert):
    PHASES = PHASES

    def act(self, f: Features, task: str, noise: float, step: int,
            rng: np.random.Generator) -> np.ndarray:
        """Action for the state `f` at control step `step` of the episode."""
        draws = self._draw(rng)
        j = noise / NOISE_REFERENCE
        s = self.style
        speed = NOMINAL_SPEED * float(np.clip(1.0 - 0.1 * j * abs(s[6]), 0.6, 1.0))
        grasp_off = np.clip(0.003 * j * s[0:2], -0.006, 0.006)
        place_off = np.clip(0.003 * j * s[2:4], -0.006, 0.006)
        carry_z = CARRY_Z + float(np.clip(0.008 * j * s[4], -0.012, 0.012))
        hover_dz = HOVER_DZ + float(np.clip(0.01 * j * s[5], -0.015, 0.015))

        # Waypoint tolerances grow with the noise: a noisy hand never lands within millimetres.
        tol = 0.005 + self.actions.max_delta * noise
        mid = f.middle
        eef = f.eef
        target_block = f.blocks[TASK_TARGET[task]]
        grip = -1.0
        wp = eef.copy()

        # Lost the block while it should be held: start over.
        if self.phase in ("lift", "carry", "lower") and not f.held:
            self._enter("approach", step)
        elif self.phase in ("approach", "descend") and f.held:
            # Taken over with the block in hand (the robot lifted it, or was carrying it to the
            # other block): carry on from here instead of opening the hand in mid-air. Never
            # met in the expert's own episodes, whose approach follows an open hand.
            self.grasp_xy = eef[:2].copy()
            self._enter("lift", step)
        elif self.phase == "retreat" and _rests_on_other(f, task):
            # The block was stacked on the wrong block (by the robot, after the expert last
            # acted): pick it up again. The expert never stacks there itself.
            self._enter("approach", step)

        grasp_point = np.array([mid[0] + grasp_off[0], mid[1] + grasp_off[1], mid[2] + GRASP_DZ])
        ph = self.phase
        if ph == "approach":
            wp = grasp_point + (0.0, 0.0, hover_dz)
            if np.hypot(*(eef[:2] - wp[:2])) < tol and abs(eef[2] - wp[2]) < 0.015:
                self._enter("descend", step)
                ph = "descend"
        if ph == "descend":
            wp = grasp_point
            if np.hypot(*(eef[:2] - wp[:2])) > 0.01 + 2 * tol:
                self._enter("approach", step)  # the block moved away; line up again
                wp = grasp_point + (0.0, 0.0, hover_dz)
            # Height must be right whatever the noise: a grasp low on the pads is weak.
            elif np.hypot(*(eef[:2] - wp[:2])) < tol and abs(eef[2] - wp[2]) < 0.004:
                self._enter("close", step)
                self.grasp_xy = eef[:2].copy()
                ph = "close"
        if ph == "close":
            wp = f.eef_target.copy()
            grip = 1.0
            if f.held and step - self.phase_step >= 2:
                self._enter("lift", step)
                ph = "lift"
            elif step - self.phase_step >= 6:
                self._enter("approach", step)  # closed on nothing: open and retry
                grip = -1.0
        if ph == "lift":
            grip = 1.0
            wp = np.array([self.grasp_xy[0], self.grasp_xy[1], carry_z])
            if eef[2] >= carry_z - 0.006:
                self._enter("carry", step)
                ph = "carry"
        if ph == "carry":
            grip = 1.0
            # Line the *block* up with the target; it may sit off-centre between the pads.
            goal_xy = target_block[:2] + place_off + (eef[:2] - mid[:2])
            wp = np.array([goal_xy[0], goal_xy[1], carry_z])
            if np.hypot(*(mid[:2] - target_block[:2] - place_off)) < tol:
                self._enter("lower", step)
                ph = "lower"
        if ph == "lower":
            grip = 1.0
            goal_xy = target_block[:2] + place_off + (eef[:2] - mid[:2])
            rest_z = target_block[2] + 2 * BLOCK_HALF_SIZE + (eef[2] - mid[2]) + PLACE_CLEARANCE
            wp = np.array([goal_xy[0], goal_xy[1], rest_z])
            if abs(eef[2] - rest_z) < 0.8 * tol and abs(f.eef_vel[2]) < 0.02 + noise * 0.2:
                self._enter("open", step)
                ph = "open"
        if ph == "open":
            wp = f.eef_target.copy()
            grip = -1.0
            if step - self.phase_step >= 2 and f.opening > 0.7:
                self._enter("retreat", step)
                ph = "retreat"
        if ph == "retreat":
            grip = -1.0
            wp = np.array([f.eef_target[0], f.eef_target[1], mid[2] + RETREAT_DZ])

        # Deltas are taken from the commanded position so the hand lands on the waypoint
        # instead of overshooting by the servo lag.
        delta = np.clip(wp - f.eef_target, -speed, speed)
        return self._finish(delta, grip, noise, j, step, draws)

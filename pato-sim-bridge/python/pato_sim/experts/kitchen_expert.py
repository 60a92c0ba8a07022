"""Scripted kitchen expert: for the meat, then the vegetable, reach above it, descend, close,
lift straight up, carry to its destination (oven or plate, from the task name), lower, open,
retreat upwards. A one-subtask task moves one food: the meat alone (then it holds still above
it), or the vegetable alone with the meat already in place.

Like the blocks expert it is a small phase machine driven by the physical state
(`tasks.kitchen.Features`): it restarts a food's pick when the food is lost, goes back to the
meat when the meat is not (or no longer) in its destination, moves on when the meat lands in
its destination by itself (dropped there), and can take over mid-episode. Its
memory (food, phase, the control step at which the phase began, pause end, per-episode style) is
keyed on the environment's step counter, so asking twice in the same state does not advance
count-based phases twice; it is saved and restored with the environment.

Noise (`noise`, std of Gaussian action noise as a fraction of the action bound) also scales
human-like variation: random short pauses, a per-episode speed and per-episode waypoint offsets.
All random numbers come from the environment's generator, a fixed number per call whatever the
task and noise, so an episode is reproducible from (seed, task, noise), and tasks that share a
prefix (same layout and meat destination) produce the same trajectory until they branch.
"""

import numpy as np

from pato_sim.experts.scripted import ScriptedExpert
from pato_sim.tasks.kitchen import (
    DEST_XY, DESTINATIONS, FOOD_HALF, PLACE_OFFSET, Features, in_destination, surface, task_spec,
)

PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "open", "retreat")

NOMINAL_SPEED = 0.02    # metres per control step, half the action bound
GRASP_DZ = 0.0          # pinch site at the food's centre when grasping
HOVER_DZ = 0.08         # approach point above the grasp point
CARRY_Z = 0.17          # pinch-site height while carrying: clears the oven walls
PLACE_CLEARANCE = 0.0
RETREAT_DZ = 0.1
CLOSE_MIN, CLOSE_TIMEOUT = 3, 14   # control steps
NOISE_REFERENCE = 0.1

# Per-episode style (ScriptedExpert.style), 7 unit normals in this order, scaled at use by the
# noise: grasp dx, dy, place dx, dy, carry dz, hover dz, speed.


class KitchenExpert(ScriptedExpert):
    PHASES = PHASES

    def _forget(self) -> None:
        super()._forget()
        self.food = 0   # 0 meat, 1 vegetable

    def get_state(self) -> dict:
        return {"food": self.food, **super().get_state()}

    def set_state(self, s: dict) -> None:
        if s["food"] not in (0, 1):
            raise ValueError(f"unknown expert food {s['food']!r}")
        super().set_state(s)
        self.food = int(s["food"])

    def act(self, f: Features, task: str, noise: float, step: int,
            rng: np.random.Generator) -> np.ndarray:
        """Action for the state `f` at control step `step` of the episode."""
        draws = self._draw(rng)
        j = noise / NOISE_REFERENCE
        s = self.style
        speed = NOMINAL_SPEED * float(np.clip(1.0 - 0.1 * j * abs(s[6]), 0.6, 1.0))
        grasp_off = np.clip(0.003 * j * s[0:2], -0.006, 0.006)
        place_off = np.clip(0.004 * j * s[2:4], -0.008, 0.008)
        carry_z = CARRY_Z + float(np.clip(0.01 * j * s[4], -0.015, 0.015))
        hover_dz = HOVER_DZ + float(np.clip(0.01 * j * s[5], -0.015, 0.015))
        tol = 0.005 + self.actions.max_delta * noise * 0.5

        spec = task_spec(task)
        # Where each food goes; the meat of a vegetable-only task is already where it stays.
        dest_names = (spec.meat or spec.meat_on, spec.veg)
        # The meat comes first: back to it whenever it is not where the task wants it, unless
        # it has just been put there (the hand is still opening or leaving).
        meat_done = in_destination(f, 0) == dest_names[0] and not f.held(0)
        if self.food == 1 and not meat_done:
            self.food = 0
            self._enter("approach", step)
        elif self.food == 0 and meat_done and self.phase in ("approach", "descend"):
            # Dropped into its destination on the way (or put there by the operator): done.
            self.food = 1
            self._enter("approach", step)
        food = self.food
        if dest_names[food] is None:
            # The meat alone, put away: the task is done once the hand has opened; hold still.
            return self._finish(np.zeros(3), -1.0, noise, j, step, draws)
        dest = DESTINATIONS.index(dest_names[food])
        p = f.pos[food]
        eef = f.eef
        grip = -1.0
        wp = eef.copy()

        if self.phase in ("lift", "carry", "lower") and not f.held(food):
            self._enter("approach", step)
        elif self.phase in ("approach", "descend") and f.held(food):
            # Taken over with the food already in hand (the robot picked it): carry on from
            # there instead of opening the hand wherever it is. Never met in the expert's own
            # episodes, whose approach follows an opened hand.
            self.grasp_xy = f.eef[:2].copy()
            self._enter("lift", step)

        grasp_point = np.array([p[0] + grasp_off[0], p[1] + grasp_off[1], p[2] + GRASP_DZ])
        goal = DEST_XY[dest] + PLACE_OFFSET[food] + place_off
        ph = self.phase
        if ph == "approach":
            wp = grasp_point + (0.0, 0.0, hover_dz)
            if np.hypot(*(eef[:2] - wp[:2])) < tol and abs(eef[2] - wp[2]) < 0.02:
                self._enter("descend", step)
                ph = "descend"
        if ph == "descend":
            wp = grasp_point
            if np.hypot(*(eef[:2] - wp[:2])) > 0.01 + 2 * tol:
                self._enter("approach", step)
                wp = grasp_point + (0.0, 0.0, hover_dz)
            elif np.hypot(*(eef[:2] - wp[:2])) < tol and abs(eef[2] - wp[2]) < 0.005:
                self._enter("close", step)
                self.grasp_xy = eef[:2].copy()
                ph = "close"
        if ph == "close":
            wp = f.eef_target.copy()
            grip = 1.0
            if f.held(food) and step - self.phase_step >= CLOSE_MIN:
                self._enter("lift", step)
                ph = "lift"
            elif step - self.phase_step >= CLOSE_TIMEOUT:
                self._enter("approach", step)
                grip = -1.0
        if ph == "lift":
            grip = 1.0
            wp = np.array([self.grasp_xy[0], self.grasp_xy[1], carry_z])
            if eef[2] >= carry_z - 0.01:
                self._enter("carry", step)
                ph = "carry"
        if ph == "carry":
            grip = 1.0
            # Line the *food* up with the goal; it may sit off-centre in the hand.
            goal_xy = goal + (eef[:2] - p[:2])
            wp = np.array([goal_xy[0], goal_xy[1], carry_z])
            if np.hypot(*(p[:2] - goal)) < tol:
                self._enter("lower", step)
                ph = "lower"
        if ph == "lower":
            grip = 1.0
            goal_xy = goal + (eef[:2] - p[:2])
            rest_z = (surface(DESTINATIONS[dest]) + FOOD_HALF[food] + (eef[2] - p[2])
                      + PLACE_CLEARANCE)
            wp = np.array([goal_xy[0], goal_xy[1], rest_z])
            if abs(eef[2] - rest_z) < 0.006 and abs(f.eef_vel[2]) < 0.03 + noise * 0.2:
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
            wp = np.array([f.eef_target[0], f.eef_target[1], p[2] + RETREAT_DZ])
            if food == 0 and eef[2] > p[2] + RETREAT_DZ - 0.02:
                self.food = 1
                self._enter("approach", step)

        delta = np.clip(wp - f.eef_target, -speed, speed)
        return self._finish(delta, grip, noise, j, step, draws)

"""Can the scripted expert, as the simulated operator's hands, undo a wrong branch from where the
robot left the scene? This decides `[operator] wrong_branch_correction` in the experiment
configs: "undo" where it reliably can, "reset" where it cannot.

The robot's wrong branch is played by the expert of the wrong task (D_pre's noise, full speed);
then the operator's hands take over with a fresh memory (as after the robot drove): the expert
of the intended task at the operator's noise and speed. `python -m pato_sim.tests.test_undo
[seeds]` prints the rates the configs quote.
"""

import sys
import unittest

import numpy as np

from pato_sim import registry

# [operator] teleop_noise, and a faster operator than the calibrated ones (0.22 blocks, 0.12
# kitchen), which keeps these runs short; what decides an undo is where the scene is left.
OPERATOR_NOISE, OPERATOR_SPEED = 0.2, 0.7
ROBOT_NOISE = 0.1                          # D_pre's expert noise
LIMIT = 2000                               # operator steps allowed for the undo and the task


def _operator_action(env, task):
    a = np.array(env.expert_action(task, OPERATOR_NOISE))
    a[:3] *= OPERATOR_SPEED
    return a


def _forget(env):
    """The expert's memory as the operator takes over from the robot: back to its first phase."""
    e = env.expert
    e.phase, e.phase_step, e.pause_until = e.PHASES[0], env.steps, -1
    if hasattr(e, "food"):
        e.food = 0


def _drive(env, t, task):
    """Steps the operator toward `task`; the steps it took, or None if it never got there."""
    start = env.steps
    while env.steps - start < LIMIT:
        if t.achieved == task:
            return env.steps - start
        if t.failed:
            return None
        t = env.step(_operator_action(env, task))
    return None


def undo(env, seed, intended, wrong, until):
    """Steps to reach `intended` after the robot pursued `wrong` until `until(env, t)`; None
    if the operator never gets there, "skip" if the robot's branch never got that far."""
    t = env.reset(seed=seed, task=intended)
    for _ in range(600):
        if until(env, t):
            break
        t = env.step(np.array(env.expert_action(wrong, ROBOT_NOISE)))
    else:
        return "skip"
    if t.failed:
        return "skip"
    _forget(env)
    return _drive(env, t, intended)


def fresh(env, seed, task):
    return _drive(env, env.reset(seed=seed, task=task), task)


class _Committed:
    """True `steps` control steps after the state narrowed to at most `tasks` tasks."""

    def __init__(self, tasks, steps):
        self.tasks, self.steps, self.n = tasks, steps, 0

    def __call__(self, env, t):
        self.n = self.n + 1 if len(t.consistent) <= self.tasks else 0
        return self.n >= self.steps


def scenarios(env_name):
    """(name, function of (env, seed)) for each situation a wrong branch leaves."""
    if env_name == "blocks":
        return [
            ("from a fresh scene", lambda env, s: fresh(env, s, "stack_left")),
            ("after the block was stacked right", lambda env, s: undo(
                env, s, "stack_left", "stack_right", lambda env, t: t.achieved == "stack_right")),
            ("taken over 1 s into the carry to the right", lambda env, s: undo(
                env, s, "stack_left", "stack_right", _Committed(1, 10))),
        ]
    return [
        ("from a fresh scene", lambda env, s: fresh(env, s, "meat_plate_veg_plate_1")),
        ("after the meat went to the oven (wanted: plate)", lambda env, s: undo(
            env, s, "meat_plate_veg_plate_1", "meat_oven_veg_plate_1", lambda env, t: env.expert.food == 1)),
        ("taken over 1 s into the meat's carry to the oven", lambda env, s: undo(
            env, s, "meat_plate_veg_plate_1", "meat_oven_veg_plate_1", _Committed(2, 10))),
        ("taken over 1 s into the vegetable's carry to the oven", lambda env, s: undo(
            env, s, "meat_oven_veg_plate_1", "meat_oven_veg_oven_1", _Committed(1, 10))),
        ("after the vegetable went to the oven (wanted: plate)", lambda env, s: undo(
            env, s, "meat_oven_veg_plate_1", "meat_oven_veg_oven_1", lambda env, t: t.achieved == "meat_oven_veg_oven_1")),
    ]


def rates(env_name, seeds):
    env = registry.make(env_name, 0)
    out = {}
    for name, run in scenarios(env_name):
        results = [r for r in (run(env, s) for s in range(seeds)) if r != "skip"]
        done = [r for r in results if r is not None]
        out[name] = (len(done), len(results), float(np.median(done)) if done else float("nan"))
    return out


class BlocksUndo(unittest.TestCase):
    def test_the_operator_undoes_a_wrong_stack_by_teleoperation(self):
        # Measured: 99/100 seeds in every scenario (fresh 99, stacked right 99, mid-carry 99),
        # median 59 steps after a wrong stack; blocks.toml undoes by teleoperation.
        for name, (done, total, _) in rates("blocks", 40).items():
            with self.subTest(name):
                self.assertGreaterEqual(done / total, 0.9, f"{done}/{total}")


class KitchenUndo(unittest.TestCase):
    def test_the_operator_undoes_a_wrong_placement_by_teleoperation(self):
        # Measured (20 seeds), since the grasp stopped creeping (kitchen IMPRATIO and
        # NOSLIP_ITERATIONS): fresh 19/20; meat in the oven 19/20, taken over mid-carry 20/20,
        # vegetable taken over mid-carry 20/20 (median 51 steps), vegetable in the oven 19/20
        # (before: 23-28 of 30). kitchen.toml resets once a food lies in the wrong place and
        # redirects a food still in hand: see its [operator] wrong_branch_correction.
        for name, (done, total, _) in rates("kitchen", 20).items():
            with self.subTest(name):
                self.assertGreaterEqual(done / total, 0.8, f"{done}/{total}")


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    for env_name in ("blocks", "kitchen"):
        for name, (done, total, median) in rates(env_name, n).items():
            print(f"{env_name:8s} {name:55s} {done:3d}/{total:<3d} median {median:.0f} steps")

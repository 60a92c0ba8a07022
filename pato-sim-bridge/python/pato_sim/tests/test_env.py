"""Environment API: spec, actions, failure, get_state/set_state."""

import json
import unittest

import numpy as np

from pato_sim import registry
from pato_sim.tests.test_expert import DEFAULT_NOISE


class Spec(unittest.TestCase):
    def test_layout(self):
        spec = registry.make("blocks", 0).spec
        self.assertEqual(spec["observation_size"], 28)
        self.assertEqual(len(spec["observation_names"]), 28)
        names = [s["name"] for s in spec["observation_slices"]]
        self.assertEqual(names, [
            "eef_pos", "eef_vel", "gripper",
            "block_left_pos", "block_left_quat", "block_middle_pos", "block_middle_quat",
            "block_right_pos", "block_right_quat"])
        start = 0
        for s in spec["observation_slices"]:
            self.assertEqual(s["start"], start)
            start += s["size"]
        self.assertEqual(start, 28)
        self.assertEqual(spec["observation_names"][:7],
                         ["eef_pos.x", "eef_pos.y", "eef_pos.z", "eef_vel.x", "eef_vel.y",
                          "eef_vel.z", "gripper"])
        self.assertEqual(spec["observation_names"][13], "block_left_quat.z")
        # The robot's own state (end effector, velocity, fingers) before the blocks'.
        self.assertEqual((spec["robot_state_size"], spec["gripper"]), (7, True))
        self.assertEqual(spec["action_size"], 4)
        self.assertEqual(spec["action_low"], [-0.03, -0.03, -0.03, -1.0])
        self.assertEqual(spec["action_high"], [0.03, 0.03, 0.03, 1.0])
        self.assertEqual(spec["control_hz"], 10)
        self.assertEqual(spec["tasks"], ["stack_left", "stack_right"])
        self.assertEqual(spec["subtasks"], ["reach", "grasp", "lift", "carry", "place", "release"])
        json.dumps(spec, allow_nan=False)

    def test_registry(self):
        self.assertIn("blocks", registry.names())
        with self.assertRaises(KeyError):
            registry.make("nope", 0)


class Dynamics(unittest.TestCase):
    def setUp(self):
        self.env = registry.make("blocks", 0)

    def test_reset_layout(self):
        obs = np.array(self.env.reset(seed=4, task="stack_left").observation)
        for i, x in enumerate((-0.12, 0.0, 0.12)):
            pos = obs[7 + 7 * i: 10 + 7 * i]
            self.assertLess(abs(pos[0] - x), 0.0101)
            self.assertLess(abs(pos[1]), 0.0101)
            self.assertAlmostEqual(pos[2], 0.025, places=6)
        self.assertEqual(obs[6], 1.0)  # gripper open

    def test_action_is_clipped_delta(self):
        t0 = self.env.reset(seed=0)
        t1 = self.env.step([0.5, 0.0, 0.0, -1.0])  # clipped to 3 cm
        dx = t1.observation[0] - t0.observation[0]
        self.assertTrue(0.02 < dx < 0.0305, dx)
        for _ in range(3):
            t = self.env.step([0.0, 0.0, 0.0, -1.0])
        self.assertAlmostEqual(t.observation[0] - t0.observation[0], 0.03, delta=0.002)

    def test_gripper_closes(self):
        self.env.reset(seed=0)
        t = self.env.step([0.0, 0.0, 0.0, 1.0])
        t = self.env.step([0.0, 0.0, 0.0, 1.0])
        self.assertLess(t.observation[6], 0.05)

    def test_step_limit(self):
        t = self.env.reset(seed=0, task="stack_left")
        while not t.done:
            t = self.env.step([0.0, 0.0, 0.0, -1.0])
        self.assertEqual(t.step, self.env.spec["max_episode_steps"])
        self.assertFalse(t.success)

    def test_failure_when_knocking_a_block_off(self):
        # Lower the closed gripper into the gap between the left and middle blocks and sweep
        # the left block away along -x.
        env = self.env
        t = env.reset(seed=0, task="stack_left")

        def goto(target, steps):
            nonlocal t
            for _ in range(steps):
                delta = np.clip(np.array(target) - t.observation[:3], -0.03, 0.03)
                t = env.step([*delta, 1.0])
                if t.done:
                    break

        goto((-0.06, 0.0, 0.18), 8)
        goto((-0.06, 0.0, 0.03), 8)
        self.assertFalse(t.done)
        goto((-0.35, 0.0, 0.03), 30)
        self.assertTrue(t.done)
        self.assertFalse(t.success)
        self.assertLess(t.step, env.spec["max_episode_steps"])

    def test_no_task_succeeds_on_either(self):
        env = self.env
        for task in env.tasks:
            t = env.reset(seed=2, task=None)
            while not t.done:
                t = env.step(env.expert_action(task, 0.0))
            self.assertTrue(t.success)
            self.assertEqual(t.achieved, task)

    def test_unknown_task(self):
        with self.assertRaises(ValueError):
            self.env.expert_action("stack_up", 0.0)
        with self.assertRaises(ValueError):
            self.env.reset(task="stack_up")


class State(unittest.TestCase):
    def rollout(self, env, n, task, noise):
        out = []
        for _ in range(n):
            a = env.expert_action(task, noise)
            t = env.step(a)
            out.append((a, t))
        return out

    def test_round_trip_reproduces_trajectory(self):
        env = registry.make("blocks", 0)
        for k in (0, 5, 14, 22):  # reach, grasp/lift, around the decision point, carry
            with self.subTest(k=k):
                t = env.reset(seed=11, task="stack_left")
                self.rollout(env, k, "stack_left", DEFAULT_NOISE)
                saved = json.loads(json.dumps(env.get_state(), allow_nan=False))
                current = env._transition()
                ref = self.rollout(env, 40, "stack_left", DEFAULT_NOISE)
                t = env.set_state(saved)
                self.assertEqual(t, current)
                again = self.rollout(env, 40, "stack_left", DEFAULT_NOISE)
                self.assertEqual(again, ref)

    def test_restore_into_another_instance(self):
        a = registry.make("blocks", 0)
        b = registry.make("blocks", 99)
        a.reset(seed=5, task="stack_right", perturb=True)
        self.rollout(a, 17, "stack_right", DEFAULT_NOISE)
        state = json.loads(json.dumps(a.get_state()))
        t = b.set_state(state)
        self.assertTrue(t.unseen)
        self.assertEqual(t.step, 17)
        self.assertEqual(self.rollout(a, 30, "stack_right", DEFAULT_NOISE),
                         self.rollout(b, 30, "stack_right", DEFAULT_NOISE))

    def test_state_is_plain_json(self):
        env = registry.make("blocks", 0)
        s = env.get_state()
        # No numbers that a client might round through f64: every float travels as text.
        def walk(v):
            if isinstance(v, dict):
                for x in v.values():
                    walk(x)
            elif isinstance(v, list):
                for x in v:
                    walk(x)
            else:
                self.assertNotIsInstance(v, float)
                if isinstance(v, int) and not isinstance(v, bool):
                    self.assertLess(abs(v), 2 ** 53)
        walk(s)

    def test_bad_state_leaves_env_unchanged(self):
        env = registry.make("blocks", 0)
        env.reset(seed=3)
        self.rollout(env, 5, "stack_left", 0.0)
        before = env.get_state()
        bad = dict(before, physics="AAAA")
        with self.assertRaises(ValueError):
            env.set_state(bad)
        for key in ("rng", "expert", "step"):
            broken = dict(before)
            del broken[key]
            with self.assertRaises(ValueError):
                env.set_state(broken)
        self.assertEqual(env.get_state(), before)


if __name__ == "__main__":
    unittest.main()

"""Environments from outside pato_sim: the factory loader's errors and the Gymnasium adapter on
Gymnasium's own MuJoCo Reacher (installed from PyPI with the bridge's requirements)."""

import json
import os
import subprocess
import sys
import unittest

import numpy as np

from pato_sim import registry
from pato_sim.registry import FactoryError

GYM = "pato_sim.adapters.gymnasium:make"
def not_an_environment(seed=None):
    """A factory that builds something other than an environment."""
    return {"seed": seed}


PYTHON_DIR = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class Factories(unittest.TestCase):
    def assert_refused(self, factory, options, *words):
        with self.assertRaises(FactoryError) as cm:
            registry.load(factory, 0, options)
        for w in (factory,) + words:
            self.assertIn(w, str(cm.exception))

    def test_the_built_in_environments_go_through_the_factory_loader(self):
        env = registry.load("pato_sim.registry:blocks", 0)
        self.assertEqual(env.spec["name"], "blocks")

    def test_a_bad_factory_is_an_error_naming_it_and_what_is_wrong(self):
        self.assert_refused("no_such_package_xyz.envs:make", None, "cannot import", "no_such_package_xyz")
        self.assert_refused("pato_sim.registry", None, "package.module:callable")
        self.assert_refused("pato_sim.registry:no_such_factory", None, "no callable", "no_such_factory")
        self.assert_refused(GYM, {}, "raised ValueError", "`id`")
        self.assert_refused(GYM, {"id": "NoSuchEnv-v0"}, "raised")
        # A discrete action space does not fit a continuous policy.
        self.assert_refused(GYM, {"id": "CartPole-v1"}, "action space must be a flat Box")
        # The factory returns something, but not an environment.
        self.assert_refused("pato_sim.tests.test_adapters:not_an_environment", None, "returned a dict without", "reset")


class GymnasiumReacher(unittest.TestCase):
    def setUp(self):
        self.env = registry.load(GYM, 3, {"id": "Reacher-v5"})

    def test_its_spec_comes_from_the_gymnasium_environment(self):
        spec = self.env.spec
        self.assertEqual((spec["observation_size"], spec["action_size"]), (10, 2))
        self.assertEqual(spec["control_hz"], 50.0)  # dt = 0.02 s
        self.assertEqual(spec["max_episode_steps"], 50)
        self.assertEqual(spec["tasks"], ["Reacher-v5"])
        self.assertEqual(spec["action_low"], [-1.0, -1.0])

    def test_a_seeded_reset_repeats_and_another_seed_differs(self):
        a = self.env.reset(seed=5).observation
        b = self.env.reset(seed=5).observation
        c = self.env.reset(seed=6).observation
        self.assertEqual(a, b)
        self.assertNotEqual(a, c)

    def test_a_restored_state_continues_exactly_as_the_original(self):
        env = self.env
        env.reset(seed=1)
        rng = np.random.default_rng(0)
        actions = [rng.uniform(-1, 1, 2).tolist() for _ in range(20)]
        for a in actions[:10]:
            env.step(a)
        state = json.loads(json.dumps(env.get_state()))  # as the client stores it
        first = [env.step(a) for a in actions[10:]]
        restored = env.set_state(state)
        self.assertEqual(restored.step, 10)
        again = [env.step(a) for a in actions[10:]]
        self.assertEqual([t.observation for t in first], [t.observation for t in again])
        self.assertEqual([t.done for t in first], [t.done for t in again])
        # The environment's own reset noise continues from the same generator state too.
        self.assertEqual(env.reset().observation, (env.set_state(state), env.reset())[1].observation)

    def test_an_episode_ends_at_gymnasiums_time_limit(self):
        self.env.reset(seed=0)
        t = None
        for _ in range(50):
            t = self.env.step([0.0, 0.0])
        self.assertTrue(t.done and not t.success and not t.failed, t)

    def test_named_observation_slices_must_cover_the_observation(self):
        env = registry.load(GYM, 0, {"id": "Reacher-v5", "observation_slices": [["eef_pos", 3], ["rest", 7]]})
        self.assertEqual(env.spec["observation_slices"][1], {"name": "rest", "start": 3, "size": 7})
        with self.assertRaises(FactoryError) as cm:
            registry.load(GYM, 0, {"id": "Reacher-v5", "observation_slices": [["eef_pos", 3]]})
        self.assertIn("cover 3 of the observation's 10", str(cm.exception))

    def test_the_robots_state_and_gripper_are_stated_not_assumed(self):
        self.assertFalse(self.env.spec["gripper"], "Gymnasium's robots act by torques")
        self.assertNotIn("robot_state_size", self.env.spec)
        env = registry.load(GYM, 0, {"id": "Reacher-v5", "observation_slices": [["eef_pos", 3], ["rest", 7]],
                                     "robot_state_size": 3})
        self.assertEqual(env.spec["robot_state_size"], 3)
        with self.assertRaises(FactoryError) as cm:
            registry.load(GYM, 0, {"id": "Reacher-v5", "robot_state_size": 4})
        self.assertIn("robot_state_size 4 must end one of the observation slices", str(cm.exception))

    def test_success_is_what_the_experiment_says_it_is(self):
        # Reacher reports no `is_success`: by default no episode succeeds.
        self.env.reset(seed=0)
        self.assertFalse(any(self.env.step([0.0, 0.0]).success for _ in range(50)))
        # Its negative fingertip-to-target distance, at least -1 m (every state): the first
        # step succeeds and ends the episode as a demonstration.
        env = registry.load(GYM, 0, {"id": "Reacher-v5", "success_key": "reward_dist", "success_at_least": -1.0})
        env.reset(seed=0)
        t = env.step([0.0, 0.0])
        self.assertTrue(t.success and t.done and not t.failed and t.achieved == "Reacher-v5", t)
        # At least 0 m, never.
        env = registry.load(GYM, 0, {"id": "Reacher-v5", "success_key": "reward_dist", "success_at_least": 0.0})
        env.reset(seed=0)
        self.assertFalse(env.step([0.0, 0.0]).success)
        # A key the step's info lacks is named with the keys it has.
        env = registry.load(GYM, 0, {"id": "Reacher-v5", "success_key": "distance", "success_at_least": -0.02})
        env.reset(seed=0)
        with self.assertRaises(ValueError) as cm:
            env.step([0.0, 0.0])
        self.assertIn("'distance' is not in Reacher-v5's step info", str(cm.exception))
        self.assertIn("reward_dist", str(cm.exception))
        with self.assertRaises(FactoryError) as cm:
            registry.load(GYM, 0, {"id": "Reacher-v5", "success_key": "reward_dist", "success_at_least": "near"})
        self.assertIn("success_at_least must be a finite number", str(cm.exception))

    def test_it_has_no_expert(self):
        with self.assertRaises(ValueError) as cm:
            self.env.expert_action("Reacher-v5", 0.0)
        self.assertIn("no scripted expert", str(cm.exception))

    def test_a_state_from_another_environment_is_refused(self):
        with self.assertRaises(ValueError) as cm:
            self.env.set_state({"version": 1, "env": "blocks"})
        self.assertIn("Reacher-v5", str(cm.exception))


class Worker(unittest.TestCase):
    def run_worker(self, *args, stdin=""):
        environ = dict(os.environ, PYTHONPATH=PYTHON_DIR)
        return subprocess.run([sys.executable, "-m", "pato_sim.worker", *args], input=stdin,
                              capture_output=True, text=True, env=environ, cwd=PYTHON_DIR, timeout=120)

    def test_the_worker_serves_a_factory_environment(self):
        out = self.run_worker("--env", "reacher", "--factory", GYM, "--options", '{"id": "Reacher-v5"}',
                              stdin=json.dumps({"type": "hello", "protocol": 1}) + "\n")
        self.assertEqual(out.returncode, 0, out.stderr)
        hello = json.loads(out.stdout.splitlines()[0])
        self.assertEqual(hello["spec"]["name"], "Reacher-v5")

    def test_a_factory_that_fails_stops_the_worker_with_its_reason(self):
        out = self.run_worker("--env", "mine", "--factory", "no_such_package_xyz:make")
        self.assertEqual(out.returncode, 2)
        self.assertIn("no_such_package_xyz:make", out.stderr)
        self.assertIn("cannot import", out.stderr)


if __name__ == "__main__":
    unittest.main()

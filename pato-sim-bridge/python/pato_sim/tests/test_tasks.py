"""The tasks as dm_control composer tasks: their composer interface, the observation read from
entity observables, labels without side effects, and the expert's action layout taken from the
environment's spec. Both environments."""

import unittest

import mujoco
import numpy as np
from dm_control import composer

from pato_sim import registry
from pato_sim.env import _encode_floats
from pato_sim.tasks.base import LabelledTask

ENVS = ("blocks", "kitchen")


def expert_episode(env, seed, noise=0.1, perturb=False):
    """Yields each transition of an expert episode of the env's first task."""
    task = env.tasks[0]
    t = env.reset(seed=seed, task=task, perturb=perturb)
    yield t
    while not t.done:
        t = env.step(env.expert_action(task, noise))
        yield t


class ComposerInterface(unittest.TestCase):
    def test_the_tasks_are_composer_tasks(self):
        for name in ENVS:
            with self.subTest(env=name):
                env = registry.make(name, 0)
                task = env.task
                self.assertIsInstance(task, composer.Task)
                self.assertIsInstance(task, LabelledTask)
                self.assertIsInstance(task.root_entity, composer.Arena)
                self.assertAlmostEqual(task.control_timestep, 1.0 / env.spec["control_hz"])
                self.assertEqual(task.physics_steps_per_control_step, 20)
                self.assertEqual(env.n_substeps, 20)
                # The raw MuJoCo structures the hot path steps are the compiled physics' own.
                self.assertIs(env.model, env.physics.model.ptr)
                self.assertIs(env.data, env.physics.data.ptr)

    def test_termination_and_reward_follow_the_transition(self):
        for name in ENVS:
            with self.subTest(env=name):
                env = registry.make(name, 0)
                for t in expert_episode(env, seed=1):
                    if t.step < env.spec["max_episode_steps"]:
                        self.assertEqual(env.task.should_terminate_episode(env.physics), t.done)
                    self.assertEqual(env.task.get_reward(env.physics), float(t.success))
                self.assertTrue(t.success)


class Observables(unittest.TestCase):
    def test_the_observation_is_the_enabled_entity_observables_in_order(self):
        for name in ENVS:
            with self.subTest(env=name):
                env = registry.make(name, 0)
                task = env.task
                enabled = [o for o in task.observables.values() if o.enabled]
                self.assertEqual(len(enabled), len(env.spec["observation_slices"]))
                env.reset(seed=2, task=env.tasks[0])
                for _ in range(12):
                    t = env.step(env.expert_action(env.tasks[0], 0.1))
                    # Read through dm_control's own call path, slice by slice.
                    for s, obs in zip(env.spec["observation_slices"], task.observed):
                        value = np.asarray(obs(env.physics), dtype=np.float64).ravel()
                        self.assertEqual(value.tolist(),
                                         t.observation[s["start"]:s["start"] + s["size"]])
                    self.assertTrue(all(o.enabled for o in task.observed))

    def test_quaternions_are_canonical(self):
        env = registry.make("blocks", 0)
        names = env.spec["observation_names"]
        w = [i for i, n in enumerate(names) if n.endswith("_quat.w")]
        for t in expert_episode(env, seed=4):
            self.assertTrue(all(t.observation[i] >= 0.0 for i in w))


class PureLabels(unittest.TestCase):
    def test_labels_leave_the_episode_state_unchanged(self):
        for name in ENVS:
            with self.subTest(env=name):
                env = registry.make(name, 0)
                task = env.task
                for t in expert_episode(env, seed=3):
                    before = task.episode.copy()
                    first = task.labels(env._features)
                    self.assertEqual(task.labels(env._features), first)
                    np.testing.assert_array_equal(task.episode, before)

    def test_the_lift_origin_moves_in_update_episode_only(self):
        """Push the object standing on the table: its lift origin follows in `update_episode`,
        which the environment's transition calls, never in `labels`."""
        for name, row, joint in (("blocks", 3, 1), ("kitchen", 3, 0)):
            with self.subTest(env=name):
                env = registry.make(name, 0)
                task = env.task
                env.reset(seed=0, task=env.tasks[0])
                qadr = (task.block_qadr if name == "blocks" else task.food_qadr)[joint]
                env.data.qpos[qadr] += 0.03
                mujoco.mj_forward(env.model, env.data)
                f = task.features(env.physics)
                before = task.episode.copy()
                task.labels(f)
                np.testing.assert_array_equal(task.episode, before)
                task.update_episode(f)
                self.assertEqual(task.episode[row, 0], env.data.qpos[qadr])
                self.assertEqual(task.episode[row, 1], before[row, 1])
                # ... and a transition (here set_state's, from a state saved with the old
                # origin) applies it.
                state = dict(env.get_state(), episode=_encode_floats(before.ravel()))
                env.set_state(state)
                self.assertEqual(task.episode[row, 0], env.data.qpos[qadr])


class ExpertActionLayout(unittest.TestCase):
    def test_the_expert_follows_the_spec_action_order(self):
        for name in ENVS:
            with self.subTest(env=name):
                env = registry.make(name, 0)
                task = env.tasks[-1]
                env.reset(seed=6, task=task)
                for _ in range(5):
                    env.step(env.expert_action(task, 0.1))
                rng, expert = env.rng.bit_generator.state, env.expert.get_state()
                a = env.expert_action(task, 0.1)
                order = [3, 1, 0, 2]
                spec = env.spec
                env.expert.use_action_spec([spec["action_names"][i] for i in order],
                                           [spec["action_low"][i] for i in order],
                                           [spec["action_high"][i] for i in order])
                env.rng.bit_generator.state = rng
                env.expert.set_state(expert)
                self.assertEqual(env.expert_action(task, 0.1), [a[i] for i in order])

    def test_an_action_without_the_expert_commands_is_refused(self):
        env = registry.make("blocks", 0)
        with self.assertRaises(ValueError) as cm:
            env.expert.use_action_spec(["dx", "dy", "grip"], [-1.0] * 3, [1.0] * 3)
        self.assertIn("dz, gripper", str(cm.exception))


if __name__ == "__main__":
    unittest.main()


class BlocksLabelsFollowTheTrainingSet(unittest.TestCase):
    """With one side alone in the training set (`seen_tasks`), the lift is no choice and a
    carry to the other side is unseen."""

    def run_episode(self, env, task):
        t = env.reset(seed=0, task=task)
        ep = [t]
        while not t.done:
            t = env.step(env.expert_action(task, 0.0))
            ep.append(t)
        return ep

    def test_one_side_seen(self):
        both = registry.make("blocks", 0)
        left = registry.load("pato_sim.registry:blocks", 0, {"seen_tasks": ["stack_left"]})
        for task in ("stack_left", "stack_right"):
            with self.subTest(task=task):
                usual, one_side = self.run_episode(both, task), self.run_episode(left, task)
                self.assertTrue(any(t.decision_point for t in usual) and not any(t.unseen for t in usual))
                self.assertFalse(any(t.decision_point for t in one_side))
                self.assertEqual(any(t.unseen for t in one_side), task == "stack_right")
        with self.assertRaisesRegex(Exception, "seen_tasks"):
            registry.load("pato_sim.registry:blocks", 0, {"seen_tasks": ["meat_plate_1"]})

"""Kitchen environment: expert success, the labels along expert episodes (decision points,
unseen transitions, consistent tasks), IK tracking and clipping, reproducibility and state
round trips. Few seeds, to keep the suite fast; `python -m pato_sim.kitchen_bench` runs the full
count."""

import unittest

import numpy as np

from pato_sim import registry
from pato_sim.tasks import kitchen

NOISY_SEEDS = range(5)
CLEAN_SEEDS = range(2)
DEFAULT_NOISE = 0.1


def run_episode(env, seed, task, noise):
    t = env.reset(seed=seed, task=task)
    transitions = [t]
    while not t.done:
        t = env.step(env.expert_action(task, noise))
        transitions.append(t)
    return transitions


def layout_of(task):
    return kitchen.parse_task(task)[2]


class ExpertEpisodes(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.env = registry.make("kitchen", 0)
        cls.episodes = {}
        for task in cls.env.tasks:
            cls.episodes[task, 0.0] = [run_episode(cls.env, s, task, 0.0) for s in CLEAN_SEEDS]
            cls.episodes[task, DEFAULT_NOISE] = [
                run_episode(cls.env, s, task, DEFAULT_NOISE) for s in NOISY_SEEDS]

    def successful(self):
        for (task, noise), eps in self.episodes.items():
            for ep in eps:
                if ep[-1].success:
                    yield task, noise, ep

    def test_spec(self):
        spec = self.env.spec
        self.assertEqual(spec["tasks"], list(kitchen.TASKS))
        self.assertEqual(len(spec["tasks"]), 8)
        self.assertIn("meat_oven_veg_plate_1", spec["tasks"])
        self.assertTrue(set(kitchen.DPRE_TASKS) < set(spec["tasks"]))
        self.assertEqual(spec["default_expert_noise"], DEFAULT_NOISE)
        self.assertEqual(spec["control_hz"], 10)
        names = [s["name"] for s in spec["observation_slices"]]
        self.assertEqual(names, ["eef_pos", "eef_vel", "gripper", "meat_pos", "meat_quat",
                                 "vegetable_pos", "vegetable_quat"])
        self.assertEqual(spec["observation_size"], 21)
        self.assertEqual(len(spec["observation_names"]), 21)

    def test_noise_free_success(self):
        for task in self.env.tasks:
            with self.subTest(task=task):
                self.assertTrue(all(ep[-1].success for ep in self.episodes[task, 0.0]))

    def test_default_noise_success(self):
        for task in self.env.tasks:
            with self.subTest(task=task):
                ok = sum(ep[-1].success for ep in self.episodes[task, DEFAULT_NOISE])
                self.assertGreaterEqual(ok, len(NOISY_SEEDS) - 1)

    def test_success_means_achieved_task(self):
        for task, _, ep in self.successful():
            self.assertEqual(ep[-1].achieved, task)
            self.assertLess(ep[-1].step, 300)

    def test_layout_follows_task(self):
        for task in ("meat_oven_veg_oven_1", "meat_oven_veg_oven_2"):
            t = self.env.reset(seed=3, task=task)
            meat_xy = np.array(t.observation[7:9])
            expected = np.array(kitchen.START_XY[layout_of(task)][0])
            self.assertLess(np.abs(meat_xy - expected).max(), 0.011)
            self.assertEqual(set(t.consistent),
                             {x for x in kitchen.TASKS if layout_of(x) == layout_of(task)})

    def test_consistent_narrows_to_task(self):
        for task, _, ep in self.successful():
            self.assertEqual(len(ep[0].consistent), 4)
            self.assertEqual(ep[-1].consistent, [task])
            sizes = [len(t.consistent) for t in ep]
            self.assertEqual(sizes, sorted(sizes, reverse=True), task)
            self.assertTrue(all(task in t.consistent for t in ep), task)

    def test_decision_points_where_d_pre_branches(self):
        for (task, noise), eps in self.episodes.items():
            for ep in eps:
                if not ep[-1].success:
                    continue
                dp = [t.subtask for t in ep if t.decision_point]
                with self.subTest(task=task, noise=noise):
                    self.assertFalse(any(t.decision_point and t.unseen for t in ep))
                    # D_pre takes the meat to both destinations in both layouts, the vegetable
                    # to one only: the meat lift branches, the vegetable lift never.
                    self.assertIn("lift_meat", dp)
                    self.assertEqual(set(dp), {"lift_meat"})

    def test_unseen_only_outside_d_pre(self):
        dpre_veg = {kitchen.parse_task(t)[2]: kitchen.parse_task(t)[1] for t in kitchen.DPRE_TASKS}
        for (task, noise), eps in self.episodes.items():
            _, v, layout = kitchen.parse_task(task)
            for ep in eps:
                unseen = {t.subtask for t in ep if t.unseen}
                with self.subTest(task=task, noise=noise):
                    if task in kitchen.DPRE_TASKS:
                        self.assertEqual(unseen, set())
                    elif ep[-1].success:
                        self.assertNotEqual(v, dpre_veg[layout])
                        self.assertIn("carry_veg", unseen)
                        self.assertFalse(unseen & {"lift_meat", "carry_meat", "lift_veg"}, unseen)
                        # A food's unseen stretch starts with the carry that commits it; a reach
                        # is unseen only when the food fell short on the way and is fetched again.
                        for i, t in enumerate(ep):
                            if t.unseen and t.subtask.startswith("reach_"):
                                food = t.subtask.removeprefix("reach_")
                                self.assertTrue(any(u.unseen and u.subtask == f"carry_{food}" for u in ep[:i]), t.subtask)

    def test_every_study_task_meets_a_decision_point_and_an_unseen_carry(self):
        for task in set(kitchen.TASKS) - set(kitchen.DPRE_TASKS):
            eps = [ep for ep in self.episodes[task, DEFAULT_NOISE] if ep[-1].success]
            with self.subTest(task=task):
                self.assertTrue(eps)
                for ep in eps:
                    self.assertTrue(any(t.decision_point for t in ep))
                    self.assertTrue(any(t.unseen for t in ep))

    def test_subtask_order(self):
        order = self.env.spec["subtasks"]
        for task, noise, ep in self.successful():
            seen = [t.subtask for t in ep]
            self.assertEqual(seen[0], "reach_meat")
            self.assertEqual(seen[-1], "release_veg")
            firsts = sorted(set(seen), key=seen.index)
            self.assertEqual(firsts, sorted(firsts, key=order.index), (task, noise, seen))
            self.assertEqual(set(seen), set(order))

    def test_episode_lengths(self):
        for task, _, ep in self.successful():
            self.assertLess(ep[-1].step, 250, task)


class Control(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.env = registry.make("kitchen", 0)

    def test_ik_tracks_commanded_position(self):
        env = self.env
        t = env.reset(seed=1, task="meat_oven_veg_oven_1")
        goal = np.array(t.observation[:3])
        for delta in ((0.03, 0.0, 0.0), (0.0, -0.03, 0.02), (-0.02, 0.02, -0.03),
                      (0.0, 0.03, 0.0)):
            goal = goal + delta
            env.step(list(delta) + [-1.0])
            for _ in range(3):
                t = env.step([0.0, 0.0, 0.0, -1.0])
            eef = np.array(t.observation[:3])
            self.assertLess(np.linalg.norm(eef - goal), 0.01, (eef, goal))
            self.assertLess(np.linalg.norm(env._features.eef_target - goal), 0.005)

    def test_unreachable_command_is_clipped(self):
        env = self.env
        env.reset(seed=2, task="meat_plate_veg_plate_2")
        low = np.array(kitchen.WORKSPACE_LOW) - 0.02
        high = np.array(kitchen.WORKSPACE_HIGH) + 0.02
        for direction in ((1, 1, 1), (-1, -1, 1), (1, -1, -1), (-1, 1, -1)):
            for _ in range(40):
                t = env.step([10.0 * d for d in direction] + [1.0])
                obs = np.array(t.observation)
                self.assertTrue(np.all(np.isfinite(obs)))
                self.assertTrue(np.all(obs[:3] >= low) and np.all(obs[:3] <= high), obs[:3])
                self.assertLess(np.linalg.norm(obs[3:6]), 2.0)

    def test_reproducible(self):
        env = self.env
        a = [t.observation for t in run_episode(env, 7, "meat_plate_veg_oven_1", 0.1)[:80]]
        b = [t.observation for t in run_episode(env, 7, "meat_plate_veg_oven_1", 0.1)[:80]]
        self.assertEqual(a, b)

    def test_tasks_share_prefix_until_branch(self):
        env = self.env
        a = run_episode(env, 4, "meat_oven_veg_oven_1", 0.1)
        b = run_episode(env, 4, "meat_oven_veg_plate_1", 0.1)
        first_veg = next(i for i, t in enumerate(a) if t.subtask == "reach_veg")
        self.assertEqual([t.observation for t in a[:first_veg]],
                         [t.observation for t in b[:first_veg]])

    def test_state_round_trip(self):
        env = self.env
        task, noise = "meat_oven_veg_plate_2", 0.1
        env.reset(seed=5, task=task)
        for _ in range(40):
            env.step(env.expert_action(task, noise))
        state = env.get_state()
        first = []
        for _ in range(30):
            first.append(env.step(env.expert_action(task, noise)).observation)
        t = env.set_state(state)
        self.assertEqual(t.step, 40)
        second = [env.step(env.expert_action(task, noise)).observation for _ in range(30)]
        self.assertEqual(first, second)


if __name__ == "__main__":
    unittest.main()


class TakeoverWithFoodInHand(unittest.TestCase):
    def test_expert_carries_on_instead_of_opening_the_hand(self):
        """An operator taking over a robot that holds the meat drives through the expert, whose
        memory is stale (it last acted before the robot picked the meat): it must keep the hand
        closed and still complete the task, not drop the meat where it is."""
        env = registry.make("kitchen", 0)
        task = "meat_oven_veg_oven_1"
        t = env.reset(seed=3, task=task)
        stale = env.expert.get_state()
        while t.subtask != "carry_meat":
            t = env.step(env.expert_action(task, 0.0))
            self.assertFalse(t.done)
        env.expert.set_state(stale)
        first = env.expert_action(task, 0.0)
        self.assertGreater(first[-1], 0.0, "the hand stays closed")
        while not t.done:
            t = env.step(env.expert_action(task, 0.0))
        self.assertTrue(t.success)


class Perturbed(unittest.TestCase):
    def test_shifted_scene_is_unseen_and_the_expert_still_succeeds(self):
        env = registry.make("kitchen", 0)
        for seed in range(3):
            task = kitchen.DPRE_TASKS[seed]
            plain = env.reset(seed=seed, task=task)
            t = env.reset(seed=seed, task=task, perturb=True)
            shift = abs(t.observation[8] - plain.observation[8])
            with self.subTest(seed=seed):
                self.assertGreaterEqual(shift, kitchen.PERTURB_SHIFT[0] - 1e-9)
                self.assertLessEqual(shift, kitchen.PERTURB_SHIFT[1] + 1e-9)
                ep = [t]
                while not t.done:
                    t = env.step(env.expert_action(task, DEFAULT_NOISE))
                    ep.append(t)
                self.assertTrue(ep[-1].success)
                self.assertTrue(all(u.unseen for u in ep))


class SlowCarries(unittest.TestCase):
    def test_the_grasp_holds_at_a_humans_pace(self):
        # At a tenth of the expert's speed and the operator's noise a friction grasp crept
        # before IMPRATIO and NOSLIP_ITERATIONS; `python -m pato_sim.kitchen_bench --speed 0.1
        # --noise 0.2 [--soft-grip]` counts both. Allows one failure in 6.
        env = registry.make("kitchen", 0)
        ok = 0
        for seed in range(6):
            task = kitchen.TASKS[seed]
            t = env.reset(seed=seed, task=task)
            while not t.done:
                a = np.array(env.expert_action(task, 0.2))
                a[:3] *= 0.1
                t = env.step(a)
            ok += t.success
        self.assertGreaterEqual(ok, 5)

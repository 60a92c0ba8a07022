"""Expert success rates and the per-step labels along expert episodes (blocks environment)."""

import unittest

import numpy as np

from pato_sim import registry

SEEDS = range(100)
DEFAULT_NOISE = 0.1


def run_episode(env, seed, task, noise, perturb=False):
    t = env.reset(seed=seed, task=task, perturb=perturb)
    transitions = [t]
    while not t.done:
        t = env.step(env.expert_action(task, noise))
        transitions.append(t)
    return transitions


class ExpertEpisodes(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.env = registry.make("blocks", 0)
        cls.episodes = {}
        for task in cls.env.tasks:
            for noise in (0.0, DEFAULT_NOISE):
                cls.episodes[task, noise] = [run_episode(cls.env, s, task, noise) for s in SEEDS]

    def rate(self, task, noise):
        eps = self.episodes[task, noise]
        return sum(ep[-1].success for ep in eps) / len(eps)

    def test_default_noise_matches_spec(self):
        self.assertEqual(self.env.spec["default_expert_noise"], DEFAULT_NOISE)

    def test_noise_free_success(self):
        for task in self.env.tasks:
            with self.subTest(task=task):
                self.assertGreaterEqual(self.rate(task, 0.0), 0.98)

    def test_default_noise_success(self):
        for task in self.env.tasks:
            with self.subTest(task=task):
                self.assertGreaterEqual(self.rate(task, DEFAULT_NOISE), 0.90)

    def test_success_means_achieved_task(self):
        for (task, _), eps in self.episodes.items():
            for ep in eps:
                last = ep[-1]
                if last.success:
                    self.assertEqual(last.achieved, task)
                    self.assertTrue(last.done)

    def test_both_outcomes_reachable(self):
        achieved = {ep[-1].achieved for eps in self.episodes.values() for ep in eps}
        self.assertIn("stack_left", achieved)
        self.assertIn("stack_right", achieved)

    def test_decision_point_in_every_episode_never_in_reach(self):
        for (task, noise), eps in self.episodes.items():
            for seed, ep in zip(SEEDS, eps):
                with self.subTest(task=task, noise=noise, seed=seed):
                    self.assertTrue(any(t.decision_point for t in ep))
                    self.assertFalse(any(t.decision_point and t.subtask == "reach" for t in ep))

    def test_subtask_order(self):
        order = self.env.spec["subtasks"]
        for (task, noise), eps in self.episodes.items():
            for ep in eps[:20]:
                seen = [t.subtask for t in ep]
                self.assertEqual(seen[0], "reach")
                # Expert episodes enter the subtasks in order. (Labels are per state, so a
                # noisy hand may flicker across a threshold, e.g. place/carry at the edge of
                # "over the target"; only the first entries are ordered.)
                firsts = sorted(set(seen), key=seen.index)
                self.assertEqual(firsts, sorted(firsts, key=order.index), (task, noise, seen))
                if ep[-1].success:
                    self.assertEqual(set(seen), set(order))

    def test_episode_lengths(self):
        for (task, noise), eps in self.episodes.items():
            lengths = [ep[-1].step for ep in eps]
            self.assertTrue(25 <= np.mean(lengths) <= 60, (task, noise, np.mean(lengths)))

    def test_not_unseen(self):
        for eps in self.episodes.values():
            self.assertFalse(any(t.unseen for ep in eps for t in ep))

    def test_consistent_tasks_narrow_after_the_decision_point(self):
        both = set(self.env.tasks)
        for (task, noise), eps in self.episodes.items():
            for ep in eps:
                if not ep[-1].success:
                    continue
                self.assertEqual(ep[-1].consistent, [task])
                k = next(i for i, t in enumerate(ep) if t.decision_point)
                self.assertTrue(all(set(t.consistent) == both for t in ep[:k + 1]), (task, noise))
                # Once narrowed, an expert episode never points at the other task.
                self.assertTrue(all(t.consistent in ([task], list(self.env.tasks)) for t in ep))

    def test_tasks_identical_until_decision_point(self):
        for noise in (0.0, DEFAULT_NOISE):
            for seed in range(10):
                left = self.episodes["stack_left", noise][seed]
                right = self.episodes["stack_right", noise][seed]
                k = next(i for i, t in enumerate(left) if t.decision_point)
                for a, b in zip(left[:k + 1], right[:k + 1]):
                    self.assertEqual(a.observation, b.observation)
                    self.assertEqual(a.subtask, b.subtask)
                # ... and they diverge once the decision region is left behind.
                end = max(i for i, t in enumerate(left) if t.decision_point)
                self.assertNotEqual(left[end + 4].observation, right[end + 4].observation)

    def test_reproducible_given_seed_task_noise(self):
        again = run_episode(self.env, 7, "stack_right", DEFAULT_NOISE)
        first = self.episodes["stack_right", DEFAULT_NOISE][7]
        self.assertEqual([t.observation for t in again], [t.observation for t in first])

    def test_noise_changes_trajectory(self):
        a = self.episodes["stack_left", 0.0][3]
        b = self.episodes["stack_left", DEFAULT_NOISE][3]
        self.assertNotEqual([t.observation for t in a], [t.observation for t in b])


class Perturbed(unittest.TestCase):
    def test_perturb_sets_unseen_and_expert_still_succeeds(self):
        env = registry.make("blocks", 0)
        for task in env.tasks:
            eps = [run_episode(env, s, task, DEFAULT_NOISE, perturb=True) for s in range(30)]
            self.assertTrue(all(t.unseen for ep in eps for t in ep))
            # The middle block is clearly off the usual row (8..10 cm in y).
            for ep in eps:
                y = ep[0].observation[env.spec["observation_names"].index("block_middle_pos.y")]
                self.assertGreater(abs(y), 0.065)
            rate = sum(ep[-1].success for ep in eps) / len(eps)
            self.assertGreaterEqual(rate, 0.9, task)
        t = env.reset(seed=1, task="stack_left", perturb=False)
        self.assertFalse(t.unseen)


if __name__ == "__main__":
    unittest.main()

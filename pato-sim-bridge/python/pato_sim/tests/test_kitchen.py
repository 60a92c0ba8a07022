"""Kitchen environment: expert success, the labels along expert episodes (decision points,
unseen transitions, consistent tasks), IK tracking and clipping, reproducibility and state
round trips. Few seeds, to keep the suite fast; `python -m pato_sim.kitchen_bench` runs the full
count."""

import unittest

import numpy as np

from pato_sim import registry
from pato_sim.tasks import kitchen

NOISY_SEEDS = range(3)
CLEAN_SEEDS = range(1)
DEFAULT_NOISE = 0.1
# Every task without noise; with noise, the ones the experiments record and collect.
NOISY_TASKS = kitchen.DPRE_TASKS + kitchen.STUDY_TASKS


def run_episode(env, seed, task, noise):
    t = env.reset(seed=seed, task=task)
    transitions = [t]
    while not t.done:
        t = env.step(env.expert_action(task, noise))
        transitions.append(t)
    return transitions


def layout_of(task):
    return kitchen.task_spec(task).layout


def situations(ep):
    """The episode's situations in order, each once."""
    out = []
    for t in ep:
        if not out or out[-1] != t.situation:
            out.append(t.situation)
    return out


class ExpertEpisodes(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.env = registry.make("kitchen", 0)
        cls.episodes = {}
        for task in cls.env.tasks:
            cls.episodes[task, 0.0] = [run_episode(cls.env, s, task, 0.0) for s in CLEAN_SEEDS]
        for task in NOISY_TASKS:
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
        self.assertEqual(len(spec["tasks"]), 8 + 4 + 8)
        self.assertIn("meat_oven_veg_plate_1", spec["tasks"])
        self.assertTrue(set(kitchen.DPRE_TASKS) < set(spec["tasks"]))
        self.assertTrue(set(kitchen.STUDY_TASKS) < set(spec["tasks"]))
        self.assertFalse(set(kitchen.STUDY_TASKS) & set(kitchen.DPRE_TASKS))
        self.assertEqual(spec["default_expert_noise"], DEFAULT_NOISE)
        self.assertEqual(spec["control_hz"], 10)
        names = [s["name"] for s in spec["observation_slices"]]
        self.assertEqual(names, ["eef_pos", "eef_vel", "gripper", "meat_pos", "meat_quat",
                                 "vegetable_pos", "vegetable_quat"])
        self.assertEqual(spec["observation_size"], 21)
        self.assertEqual(len(spec["observation_names"]), 21)
        self.assertEqual((spec["robot_state_size"], spec["gripper"]), (7, True))
        for task in spec["tasks"]:
            self.assertIn(kitchen.task_spec(task).kind, (kitchen.TWO_SUBTASKS, kitchen.MEAT_ALONE, kitchen.VEG_ALONE))
        with self.assertRaises(ValueError):
            kitchen.task_spec("meat_grill_1")

    def test_noise_free_success(self):
        for task in self.env.tasks:
            with self.subTest(task=task):
                self.assertTrue(all(ep[-1].success for ep in self.episodes[task, 0.0]))

    def test_default_noise_success(self):
        for task in NOISY_TASKS:
            with self.subTest(task=task):
                ok = sum(ep[-1].success for ep in self.episodes[task, DEFAULT_NOISE])
                self.assertGreaterEqual(ok, len(NOISY_SEEDS) - 1)

    def test_success_means_achieved_task(self):
        for task, _, ep in self.successful():
            self.assertEqual(ep[-1].achieved, task)
            self.assertLess(ep[-1].step, 300)
            # Nothing else was achieved on the way: a two-subtask episode passes through "the
            # meat put away", which is no task of its kind.
            self.assertEqual({t.achieved for t in ep[:-1]} - {None}, set(), task)

    def test_layout_and_kind_follow_task(self):
        for task in ("meat_oven_veg_oven_1", "meat_oven_veg_oven_2", "meat_plate_1", "veg_oven_2_meat_on_plate"):
            spec = kitchen.task_spec(task)
            t = self.env.reset(seed=3, task=task)
            meat_xy = np.array(t.observation[7:9])
            expected = np.array(kitchen.START_XY[spec.layout][0])
            if spec.meat_on is not None:
                expected = kitchen.DEST_XY[kitchen.DESTINATIONS.index(spec.meat_on)] + kitchen.PLACE_OFFSET[0]
            self.assertLess(np.abs(meat_xy - expected).max(), 0.011, task)
            same = {x for x in kitchen.TASKS if kitchen.task_spec(x).layout == spec.layout and kitchen.task_spec(x).kind == spec.kind
                    and kitchen.task_spec(x).meat_on == spec.meat_on}
            self.assertEqual(set(t.consistent), same, task)
            self.assertEqual(t.subtask, "reach_veg" if spec.meat_on else "reach_meat")

    def test_consistent_narrows_to_task(self):
        for task, _, ep in self.successful():
            self.assertEqual(len(ep[0].consistent), 4 if kitchen.task_spec(task).kind == kitchen.TWO_SUBTASKS else 2)
            self.assertEqual(ep[-1].consistent, [task])
            sizes = [len(t.consistent) for t in ep]
            self.assertEqual(sizes, sorted(sizes, reverse=True), task)
            self.assertTrue(all(task in t.consistent for t in ep), task)

    def test_every_lift_is_a_decision_point_and_none_is_unseen(self):
        # D_pre carries the meat both ways from the table, and the vegetable both ways with the
        # meat in either destination (after the oven in the two-subtask tasks, after the plate
        # in the vegetable-only ones): every lift branches.
        for task, noise, ep in self.successful():
            with self.subTest(task=task, noise=noise):
                self.assertFalse(any(t.decision_point and t.unseen for t in ep))
                lifts = [t for t in ep if t.subtask.startswith("lift_")]
                self.assertTrue(lifts)
                self.assertTrue(all(t.decision_point for t in lifts))
                self.assertTrue(all(t.situation.endswith("/lift") for t in ep if t.decision_point))

    def test_d_pre_is_seen_throughout(self):
        for task in kitchen.DPRE_TASKS:
            for noise in (0.0, DEFAULT_NOISE):
                for ep in self.episodes[task, noise]:
                    with self.subTest(task=task, noise=noise):
                        self.assertFalse(any(t.unseen for t in ep), situations(ep))

    def test_every_study_task_meets_the_papers_three_situations_where_d_pre_makes_them(self):
        """Walks each study task's expert episodes through the labels: (1) the meat's lift, a
        decision point; (2) reaching the vegetable right after placing the meat, unseen; (3) the
        vegetable's lift with the meat on the plate, a decision point. And finds, in D_pre's own
        episodes, what makes each one so."""
        dpre = {task: [ep for (t, _), eps in self.episodes.items() if t == task for ep in eps if ep[-1].success]
                for task in kitchen.DPRE_TASKS}

        def carried(ep, food):
            """Where an episode's `food` ends."""
            return (ep[-1].achieved or "").split("_")

        for task in kitchen.STUDY_TASKS:
            spec = kitchen.task_spec(task)
            L = spec.layout
            meat_lift, transition, veg_lift = f"{L}/meat/lift", f"{L}/veg@plate/transition", f"{L}/veg@plate/lift"
            eps = [ep for ep in self.episodes[task, DEFAULT_NOISE] if ep[-1].success]
            with self.subTest(task=task):
                self.assertTrue(eps)
                for ep in eps:
                    order = situations(ep)
                    for s in (meat_lift, transition, veg_lift):
                        self.assertIn(s, order)
                    self.assertLess(order.index(meat_lift), order.index(transition))
                    self.assertLess(order.index(transition), order.index(veg_lift))
                    at = lambda s: [t for t in ep if t.situation == s]
                    self.assertTrue(all(t.decision_point and not t.unseen for t in at(meat_lift)))
                    self.assertTrue(all(t.unseen and not t.decision_point for t in at(transition)))
                    self.assertTrue(all(t.decision_point and not t.unseen for t in at(veg_lift)))
                    # Outside the transition the study task is seen behaviour.
                    self.assertFalse(any(t.unseen for t in ep if t.situation != transition), order)
                # (1) D_pre lifts the meat from the table and takes it to both destinations.
                ends = {task_ for task_, e in dpre.items() for ep in e if meat_lift in situations(ep)
                        and kitchen.task_spec(task_).layout == L}
                self.assertEqual({kitchen.task_spec(t).meat for t in ends}, {"oven", "plate"}, ends)
                # (2) D_pre places the meat on the plate (meat_plate_L, which ends there) and
                # reaches the vegetable with the meat on the plate (veg_*_meat_on_plate, from the
                # start), but never the one after the other.
                self.assertTrue(all(f"{L}/meat/carry" in situations(ep) and situations(ep)[-1] == f"{L}/meat/carry"
                                    for ep in dpre[f"meat_plate_{L}"]))
                self.assertTrue(all(situations(ep)[0] == f"{L}/veg@plate/reach"
                                    for v in kitchen.DESTINATIONS for ep in dpre[f"veg_{v}_{L}_meat_on_plate"]))
                self.assertFalse(any(transition in situations(ep) for e in dpre.values() for ep in e))
                # (3) From the vegetable's lift with the meat on the plate D_pre goes both ways.
                both = {kitchen.task_spec(t).veg for t, e in dpre.items() for ep in e if veg_lift in situations(ep)}
                self.assertEqual(both, {"oven", "plate"})

    def test_subtask_order(self):
        order = self.env.spec["subtasks"]
        for task, noise, ep in self.successful():
            spec = kitchen.task_spec(task)
            foods = [f for f, moved in (("meat", spec.meat), ("veg", spec.veg)) if moved]
            seen = [t.subtask for t in ep]
            self.assertEqual(seen[0], f"reach_{foods[0]}")
            self.assertEqual(seen[-1], f"release_{foods[-1]}")
            firsts = sorted(set(seen), key=seen.index)
            self.assertEqual(firsts, sorted(firsts, key=order.index), (task, noise, seen))
            self.assertEqual(set(seen), {f"{skill}_{food}" for food in foods for skill in kitchen.SKILLS})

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


class LabelsFollowTheTrainingSet(unittest.TestCase):
    """A continual round's models learnt from D_pre plus the tasks collected so far: its
    labels call seen what that training set shows (`seen_tasks`), not D_pre's fixed split."""

    def test_a_taught_study_task_makes_its_transition_seen_and_the_meats_lift_no_longer_a_choice(self):
        task = "meat_plate_veg_oven_1"
        d_pre = registry.make("kitchen", 0)
        taught = registry.load("pato_sim.registry:kitchen", 0, {"seen_tasks": list(kitchen.DPRE_TASKS) + [task]})
        # Only the plate for the meat: the meat's lift continues to one destination.
        plate_only = registry.load("pato_sim.registry:kitchen", 0, {"seen_tasks": [task]})
        episodes = [run_episode(env, 0, task, 0.0) for env in (d_pre, taught, plate_only)]
        for ep in episodes:
            self.assertTrue(ep[-1].success)
        at = lambda ep, s: [t for t in ep if t.situation == s]
        self.assertTrue(all(t.unseen for t in at(episodes[0], "1/veg@plate/transition")), "unseen for D_pre's models")
        self.assertFalse(any(t.unseen for t in episodes[1]), "seen, once the training set holds the task")
        self.assertTrue(all(t.decision_point for t in at(episodes[1], "1/meat/lift")), "D_pre's oven tasks still branch there")
        self.assertFalse(any(t.decision_point for t in at(episodes[2], "1/meat/lift")), "with the plate alone, no choice")
        self.assertFalse(any(t.decision_point for t in at(episodes[2], "1/veg@plate/lift")))

    def test_a_name_that_is_no_kitchen_task_is_refused(self):
        with self.assertRaisesRegex(Exception, "stack_left"):
            registry.load("pato_sim.registry:kitchen", 0, {"seen_tasks": ["stack_left"]})

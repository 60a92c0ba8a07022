"""Kitchen (the PATO paper's real-robot kitchen, simulated with the Kinova Jaco of dm_control).

Scene: a table (top at z = 0) with the Jaco arm at its back edge (base at y = -0.38), an
open-top oven (24 x 24 cm inside, 4.5 cm walls) at (-0.22, 0.22) and a plate (10 cm radius) at
(+0.22, 0.22), and two foods, "meat" (a brown 4 x 7 x 4 cm box) and "vegetable" (a green
5 x 5 x 6 cm upright block). Two starting layouts, each with +-1 cm position noise and a small
yaw per seed (the layout is the reset task's; see `KitchenTask.initialize_episode`):
  layout 1: meat at (-0.10, -0.05), vegetable at (+0.10, -0.05)
  layout 2: meat at (+0.15, -0.02), vegetable at (-0.12, -0.04)
From every start the oven and the plate lie in directions at least 70 degrees apart, so a carry
has clearly committed to one of them 7 cm from its start.

Tasks: a long-horizon task is a meat subtask (cook = put it in the oven, serve = put it on the
plate) then a vegetable subtask, from one layout: `meat_{oven|plate}_veg_{oven|plate}_{1|2}`, 8
tasks. Each subtask chains the skills reach, grasp, lift, carry, place, release. The one-subtask
tasks are real tasks too, with their own success and the same expert: `meat_{oven|plate}_{1|2}`
puts the meat away and leaves the vegetable where it stands; `veg_{oven|plate}_{1|2}_meat_on_
{oven|plate}` starts with the meat already in that destination and puts the vegetable away.
The paper's D_pre is made of such demonstrations of seen behaviour; its study tasks are unseen
combinations of them.

Action (4): delta end-effector (pinch site) position, clipped to +-0.04 m per axis per control
step, and a gripper command (> 0 close). The delta moves the *commanded* position, which is the
forward kinematics of the arm's servo targets; the new target is clipped to 4 cm around the
measured position (anti wind-up) and to the workspace box, then one damped-least-squares IK
solve (3 Gauss-Newton iterations from the current servo targets, position and a fixed
fingers-down orientation) gives the joint targets. A solution whose pinch site would leave the
workspace (an unreachable target, where the damped solve trades position for orientation) is
discarded and the servo targets are kept. The IK runs on a scratch MjData, so it never
disturbs the simulation state. 10 Hz control: 20 physics steps of 5 ms.

Observation (21 floats), the entities' observables: eef_pos (3), eef_vel (3), gripper (1: finger
opening, 0 closed .. 1 open), meat_pos (3), meat_quat (4), vegetable_pos (3), vegetable_quat (4)
(quaternions w x y z, sign chosen so that w >= 0).

Grasping is real physics: friction between the Jaco fingers (force-limited velocity actuators
that keep squeezing when closed, at twice dm_control's torque limit) and the food (mu 1.5,
torsional friction). No weld or other grasp constraint is used; the foods are boxes sized so
that all three fingers close on them (an upright cylinder vegetable tipped over and rolled away
on release too often, and a 3 cm thin meat slipped out under noisy carries).

Labels (from the physical state only; "held" = the gripper is commanded closed and at least two
fingers touch the food):
- active food: the meat, until it lies in a destination and the hand has left it; then the
  vegetable.
- subtask (`{skill}_{meat|veg}` for the active food): held and over a destination -> place;
  held and still on the table -> grasp; held, lifted and within 4 cm (xy) of where it last stood
  on the table (its lift origin, part of the episode state `KitchenTask.episode`, which
  `update_episode` advances before the labels are read) -> lift; held otherwise -> carry; in a
  destination and not held -> release; gripper closed around it -> grasp; otherwise reach.
- commitment of a food to a destination: it is over it (xy, at any height: carried, falling
  or lying in it), or it is held and 7 cm or more (xy) from its lift origin, then the
  destination it has made more progress towards.
- situation: what D_pre is asked about a state, `{layout}/{food}[@{where the meat lies}]/{phase}`:
  the layout, the active food, for the vegetable where the meat already lies, and the phase:
  `reach` (reaching and grasping the food), `transition` (the vegetable's reach and grasp right
  after the robot placed the meat in this episode), `lift` or `carry` (carry, place, release).
  Both labels below are keyed on it, with what D_pre shows from it (`_situations`): the
  destinations it carries the food to, and whether it shows the transition.
- decision_point: lift states whose situation D_pre continues to both destinations.
- unseen: a situation D_pre never shows: the food committed to a destination D_pre never
  carries it to from this situation, or lifted where D_pre never carries it at all, or a
  transition D_pre never makes (it shows placing the meat there, and reaching the vegetable
  with the meat lying there, but never the one followed by the other); and every state of a
  perturbed scene.
- consistent: the tasks of the episode's layout and kind (two subtasks, the meat's alone, the
  vegetable's alone), narrowed by the meat's and then the vegetable's commitment.
- achieved: the episode's kind done, both foods at rest (slower than 5 cm/s, untouched) and the
  hand open (opening > 0.6): for two subtasks both foods in their destinations; for the meat's
  alone the meat in its destination and the vegetable on the table; for the vegetable's alone
  the vegetable in its destination and the meat still in its own. An episode reset without a
  task is one of two subtasks.
- failed: a food fell off the table (or left its 0.4 m half-square).

The D_pre split (DPRE_TASKS; the experiment's config names the same tasks). Per layout, D_pre
holds the meat to the oven then the vegetable to either destination, the meat to the plate as a
one-subtask demonstration, and the vegetable to either destination with the meat already on the
plate. The study collects the meat to the plate then the vegetable to either destination
(STUDY_TASKS), which meets the three situations of the paper's figure, each strictly:

| situation of a study task        | what D_pre shows there                                 | label            |
|----------------------------------|--------------------------------------------------------|------------------|
| (1) the meat lifted              | meat to the oven (4 tasks), to the plate (meat_plate)  | decision point   |
| (2) the vegetable reached right  | meat_plate ends at its release; veg_*_meat_on_plate   | unseen           |
|     after placing the meat       | starts with the meat there: never one after the other  | (the transition) |
| (3) the vegetable lifted, the    | veg_oven_ and veg_plate_*_meat_on_plate: both          | decision point   |
|     meat on the plate            |                                                        |                  |

(1) and (3) are frames 2 and 4 of the paper's figure (task uncertainty: both targets proposed),
(2) its frame 3 (policy uncertainty: a transition that was not part of the training data).
`tests/test_kitchen.py` walks each study task's expert episodes through the labels and finds the
three, and the D_pre tasks that make each seen or unseen.

A reset with `perturb` shifts the foods that start on the table 5-7 cm towards or away from the
arm (beyond the layouts' 1 cm noise), a scene D_pre never shows: the gate's calibration calibrates gamma on such
episodes of D_pre's own tasks, so it never sees the study's tasks. Its whole episode is unseen.
"""

import dataclasses
import functools

import mujoco
import numpy as np
from dm_control import mjcf

from pato_sim.entities.jaco import FINGER_OPEN, FINGER_SPEED, build_jaco, finger_opening
from pato_sim.entities.kitchen_props import (
    MEAT_HALF, OVEN_HEIGHT, OVEN_INNER_HALF, OVEN_WALL, PLATE_HALF_HEIGHT, PLATE_RADIUS, VEG_HALF, Food,
    Oven, Plate,
)
from pato_sim.cameras import look_at
from pato_sim.entities.table import Table
from pato_sim.labels import Labels
from pato_sim.tasks.base import LabelledTask, element_ids

FOODS = ("meat", "veg")
DESTINATIONS = ("oven", "plate")
LAYOUTS = (1, 2)
TASKS = (tuple(f"meat_{m}_veg_{v}_{layout}"
               for layout in LAYOUTS for m in DESTINATIONS for v in DESTINATIONS)
         + tuple(f"meat_{m}_{layout}" for layout in LAYOUTS for m in DESTINATIONS)
         + tuple(f"veg_{v}_{layout}_meat_on_{m}"
                 for layout in LAYOUTS for m in DESTINATIONS for v in DESTINATIONS))
DPRE_TASKS = tuple(t for layout in LAYOUTS for t in (
    f"meat_oven_veg_oven_{layout}", f"meat_oven_veg_plate_{layout}", f"meat_plate_{layout}",
    f"veg_oven_{layout}_meat_on_plate", f"veg_plate_{layout}_meat_on_plate"))
STUDY_TASKS = tuple(f"meat_plate_veg_{v}_{layout}" for layout in LAYOUTS for v in DESTINATIONS)
SKILLS = ("reach", "grasp", "lift", "carry", "place", "release")
SUBTASKS = tuple(f"{s}_{food}" for food in FOODS for s in SKILLS)

ARM_BASE = (0.0, -0.38, 0.0)
OVEN_XY = (-0.22, 0.22)
PLATE_XY = (0.22, 0.22)
START_XY = {1: ((-0.10, -0.05), (0.10, -0.05)), 2: ((0.15, -0.02), (-0.12, -0.04))}
# Where each food goes within a destination (offset from its centre), so both fit.
PLACE_OFFSET = ((0.0, -0.04), (0.0, 0.04))

CONTROL_HZ = 10
TIMESTEP = 0.005  # 20 physics steps per 0.1 s control step
# MuJoCo's soft contacts let a friction grasp creep: at a human's pace with a gamepad (about a
# tenth of the expert's speed) a carried food slides out of the hand, and one dropped on its side
# or against the oven cannot be picked again. Friction 10x harder than the normal impedance (the
# value MuJoCo's gripper models use) and a noslip pass hold it. Compare:
#   python -m pato_sim.kitchen_bench --seeds 10 --speed 0.12 --noise 0.2 [--soft-grip]
# The blocks' gripper pads hold without them.
IMPRATIO = 10.0
NOSLIP_ITERATIONS = 3
# The step cap of D_pre's and calibration's episodes: 6 minutes, the session's cap (the expert at
# full speed needs ~15 s, at a human's pace ~2 minutes).
MAX_EPISODE_STEPS = 3600
MAX_DELTA = 0.04
DEFAULT_EXPERT_NOISE = 0.1
ANTI_WINDUP = 0.04
WORKSPACE_LOW = (-0.32, -0.15, 0.01)
WORKSPACE_HIGH = (0.32, 0.32, 0.35)
WORKSPACE_SLACK = 0.005
EEF_START = (0.0, 0.05, 0.25)
EEF_START_NOISE = (0.04, 0.04, 0.02)
POS_NOISE = 0.01
PERTURB_SHIFT = (0.05, 0.07)  # both foods, along y (towards or away from the arm)
YAW_NOISE = 0.15
IK_ITERS = 3
IK_DAMPING = 1e-3
IK_MAX_STEP = 0.2  # rad per iteration
HOME_SEED = (np.pi / 2, 3.5, 1.2, 0.0, 0.0, 0.0)  # elbow-up posture the home IK starts from
# Fingers down (site z along -z world), fingers closing along world x.
HAND_ROTATION = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])

# Label thresholds (metres, m/s).
LIFTED = 0.01
NEAR_START = 0.04  # the grip settling can shift a lifted food by 2-3 cm
COMMIT_DIST = 0.07
IN_DEST_Z = 0.012
DEST_MARGIN = 0.01
RESTING_SPEED = 0.05
OPEN_FOR_SUCCESS = 0.6
OFF_TABLE = 0.4
RELEASE_ZONE_XY = 0.05
RELEASE_ZONE_Z = 0.07


# The kinds of task, as `episode[0, 2]` holds them.
TWO_SUBTASKS, MEAT_ALONE, VEG_ALONE = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """What a task asks: where each food is carried (None: it is not moved), the layout, and
    where the meat starts (None: on the table; else already in that destination)."""
    meat: str | None
    veg: str | None
    layout: int
    meat_on: str | None = None

    @property
    def kind(self) -> int:
        return TWO_SUBTASKS if self.meat and self.veg else (MEAT_ALONE if self.meat else VEG_ALONE)


def task_spec(task: str) -> TaskSpec:
    """'meat_oven_veg_plate_2', 'meat_plate_1' or 'veg_oven_1_meat_on_plate' -> its TaskSpec."""
    p = task.split("_")
    spec = None
    if len(p) == 5 and p[0] == "meat" and p[2] == "veg":
        spec = TaskSpec(p[1], p[3], p[4])
    elif len(p) == 3 and p[0] == "meat":
        spec = TaskSpec(p[1], None, p[2])
    elif len(p) == 6 and p[0] == "veg" and p[3:5] == ["meat", "on"]:
        spec = TaskSpec(None, p[1], p[2], p[5])
    places = [x for x in (spec.meat, spec.veg, spec.meat_on) if x is not None] if spec else []
    if spec is None or not all(x in DESTINATIONS for x in places) or spec.layout not in ("1", "2"):
        raise ValueError(f"not a kitchen task: {task!r}")
    return dataclasses.replace(spec, layout=int(spec.layout))


def parse_task(task: str) -> tuple[str, str, int]:
    """A two-subtask task's destinations and layout: 'meat_oven_veg_plate_2' ->
    ('oven', 'plate', 2)."""
    s = task_spec(task)
    if s.kind != TWO_SUBTASKS:
        raise ValueError(f"{task!r} is not a two-subtask task")
    return s.meat, s.veg, s.layout


def _situations(dpre):
    """What D_pre shows, by situation: the destinations it carries each food to, keyed
    (layout, food, where the meat lies: None for the meat itself), and the transitions from
    placing the meat to reaching the vegetable it makes, keyed (layout, meat's destination)."""
    continuations, transitions = {}, set()
    for task in dpre:
        s = task_spec(task)
        if s.meat is not None:
            continuations.setdefault((s.layout, 0, None), set()).add(s.meat)
        placed = s.meat if s.meat is not None else s.meat_on
        if s.veg is not None:
            continuations.setdefault((s.layout, 1, placed), set()).add(s.veg)
            if s.meat is not None:
                transitions.add((s.layout, placed))
    return continuations, transitions


CONTINUATIONS, TRANSITIONS = _situations(DPRE_TASKS)
FOOD_HALF = np.array([MEAT_HALF[2], VEG_HALF[2]])  # half heights
DEST_XY = np.array([OVEN_XY, PLATE_XY])


def over_destination(p: np.ndarray) -> str | None:
    """The destination whose area (xy, with a small margin) the point is over, or None."""
    if (abs(p[0] - OVEN_XY[0]) < OVEN_INNER_HALF[0] + DEST_MARGIN
            and abs(p[1] - OVEN_XY[1]) < OVEN_INNER_HALF[1] + DEST_MARGIN):
        return "oven"
    if np.hypot(p[0] - PLATE_XY[0], p[1] - PLATE_XY[1]) < PLATE_RADIUS + DEST_MARGIN:
        return "plate"
    return None


def surface(dest: str | None) -> float:
    """Height of the surface food rests on in a destination (the table elsewhere)."""
    return 2 * PLATE_HALF_HEIGHT if dest == "plate" else 0.0


def in_destination(f: "Features", food: int) -> str | None:
    """The destination the food lies in (over it and down on its surface), or None."""
    dest = over_destination(f.pos[food])
    if dest is None:
        return None
    height = f.pos[food, 2] - FOOD_HALF[food] - surface(dest)
    return dest if height < IN_DEST_Z else None


@dataclasses.dataclass
class Features:
    eef: np.ndarray          # measured pinch-site position
    eef_vel: np.ndarray
    eef_target: np.ndarray   # commanded position (forward kinematics of the servo targets)
    opening: float           # 0 closed .. 1 open
    closed_cmd: bool
    pos: np.ndarray          # (2, 3) meat, vegetable
    speed: np.ndarray        # (2,)
    touch: np.ndarray        # (2, 3) bool: food x finger

    def held(self, food: int) -> bool:
        return self.closed_cmd and int(self.touch[food].sum()) >= 2


def add_cameras(arena, hand) -> None:
    """The paper's two views: a front view facing the robot across the table, framing the foods,
    the oven and the plate, and an in-hand view from the wrist toward the fingertips."""
    front = (0.0, 0.68, 0.58)
    arena.mjcf_model.worldbody.add("camera", name="front", pos=front, fovy=62,
                                   xyaxes=look_at(front, (0.0, -0.12, 0.12)))
    # In the hand's frame the fingers point along -z; the pinch point is 0.19 m down it.
    wrist = (0.015, -0.12, -0.06)
    hand.mjcf_model.find("body", "hand").add("camera", name="wrist", pos=wrist, fovy=75,
                                             xyaxes=look_at(wrist, (0.015, 0.0, -0.26), up=(0, 1, 0)))


class KitchenTask(LabelledTask):
    """The Jaco arm, the oven, the plate and the two foods on the table. `episode` (see
    `initialize_episode`): row 0 [layout, perturbed, 0], rows 1-2 the food start positions,
    rows 3-4 their lift origins."""

    name = "kitchen"
    tasks = TASKS
    subtasks = SUBTASKS
    control_hz = CONTROL_HZ
    max_episode_steps = MAX_EPISODE_STEPS
    default_expert_noise = DEFAULT_EXPERT_NOISE
    action_names = ("dx", "dy", "dz", "gripper")
    action_low = (-MAX_DELTA, -MAX_DELTA, -MAX_DELTA, -1.0)
    action_high = (MAX_DELTA, MAX_DELTA, MAX_DELTA, 1.0)
    cameras = ("front", "wrist")
    workspace = (WORKSPACE_LOW, WORKSPACE_HIGH)
    # The destinations a schematic draws: centre and half sizes (the plate as its square).
    fixtures = (
        {"name": "oven", "centre": (*OVEN_XY, OVEN_HEIGHT / 2),
         "half": (OVEN_INNER_HALF[0] + 2 * OVEN_WALL, OVEN_INNER_HALF[1] + 2 * OVEN_WALL, OVEN_HEIGHT / 2)},
        {"name": "plate", "centre": (*PLATE_XY, PLATE_HALF_HEIGHT), "half": (PLATE_RADIUS, PLATE_RADIUS, PLATE_HALF_HEIGHT)},
    )

    def __init__(self, seen_tasks=None):
        # What the labels call seen: D_pre's split, or the tasks of the training set a
        # continual round's models learnt from (which grows as the rounds teach new tasks).
        seen = DPRE_TASKS if seen_tasks is None else tuple(seen_tasks)
        for task in seen:
            task_spec(task)  # a name that is no kitchen task is refused here, naming it
        self.seen_tasks = seen
        self.continuations, self.transitions = _situations(seen)
        arena = Table(timestep=TIMESTEP, impratio=IMPRATIO, noslip_iterations=NOSLIP_ITERATIONS)
        self.arm, self.hand, self._arm_actuators = build_jaco()
        arena.attach(self.arm).pos = ARM_BASE
        arena.attach(Oven()).pos = OVEN_XY + (0.0,)
        arena.attach(Plate()).pos = PLATE_XY + (0.0,)
        add_cameras(arena, self.hand)
        self.foods = [Food(name="meat", half_size=MEAT_HALF, rgba=(0.55, 0.2, 0.15, 1)),
                      Food(name="vegetable", half_size=VEG_HALF, rgba=(0.2, 0.65, 0.2, 1))]
        self._food_joints = [arena.add_free_entity(f).freejoint for f in self.foods]
        hand = self.hand.observables.get_observable
        meat, veg = (f.observables for f in self.foods)
        super().__init__(arena, [
            ("eef_pos", hand("pinch_site_pos"), "xyz"), ("eef_vel", hand("pinch_site_vel"), "xyz"),
            ("gripper", hand("opening"), None),
            ("meat_pos", meat.position, "xyz"), ("meat_quat", meat.orientation, "wxyz"),
            ("vegetable_pos", veg.position, "xyz"), ("vegetable_quat", veg.orientation, "wxyz")],
            robot=3)
        self.ws_low = np.array(WORKSPACE_LOW)
        self.ws_high = np.array(WORKSPACE_HIGH)

    def after_compile(self, physics: mjcf.Physics, random_state: np.random.Generator) -> None:
        """Looks up the element indices the hot path reads and writes raw MjData with, and
        solves the home posture the episodes start from."""
        m = self.model = physics.model.ptr
        self._scratch = mujoco.MjData(m)  # IK and forward kinematics of the servo targets
        ids = functools.partial(element_ids, physics)
        self.arm_qadr = ids(self.arm.joints, "qposadr")
        self.arm_dadr = ids(self.arm.joints, "dofadr")
        self.arm_act = ids(self._arm_actuators, "element_id")
        self.finger_qadr = ids(self.hand.joints, "qposadr")
        self.finger_act = ids(self.hand.actuators, "element_id")
        self.site = int(physics.bind(self.hand.pinch_site).element_id)
        food_qadr = ids(self._food_joints, "qposadr")
        food_dadr = ids(self._food_joints, "dofadr")
        self.food_qadr = food_qadr
        self.food_pos_idx = (food_qadr[:, None] + np.arange(3)).ravel()
        self.food_vel_idx = (food_dadr[:, None] + np.arange(3)).ravel()
        # Geom -> finger index (0..2) and geom -> food index (0..1), -1 elsewhere.
        self.geom_finger = np.full(m.ngeom, -1, dtype=np.int64)
        for g in self.hand.finger_geoms:
            self.geom_finger[physics.bind(g).element_id] = int(g.name[-1]) - 1
        self.geom_food = np.full(m.ngeom, -1, dtype=np.int64)
        for i, f in enumerate(self.foods):
            self.geom_food[physics.bind(f.geom).element_id] = i
        self.ctrl_low = m.actuator_ctrlrange[self.arm_act, 0].copy()
        self.ctrl_high = m.actuator_ctrlrange[self.arm_act, 1].copy()
        self.ctrl_limited = m.actuator_ctrllimited[self.arm_act].astype(bool)
        self._jp = np.zeros((3, m.nv))
        self._jr = np.zeros((3, m.nv))
        self._vel = np.zeros(6)
        self.home, err = self.ik(np.array(HOME_SEED), np.array(EEF_START), iters=300)
        if err > 1e-4:
            raise RuntimeError(f"kitchen: home posture IK did not converge ({err:.3g} m)")

    # -- kinematics -----------------------------------------------------------------------

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Pinch-site position for arm joint positions `q` (on the scratch data)."""
        s = self._scratch
        s.qpos[self.arm_qadr] = q
        mujoco.mj_kinematics(self.model, s)
        return s.site_xpos[self.site].copy()

    def ik(self, q0: np.ndarray, target: np.ndarray,
           iters: int = IK_ITERS) -> tuple[np.ndarray, float]:
        """Damped least squares on the pinch site (position + fixed orientation) from q0.
        Returns (joint targets, remaining position error of the last iterate)."""
        m, s = self.model, self._scratch
        q = np.array(q0, dtype=np.float64)
        Rd = HAND_ROTATION
        err = 0.0
        for _ in range(iters):
            s.qpos[self.arm_qadr] = q
            mujoco.mj_kinematics(m, s)
            mujoco.mj_comPos(m, s)
            ep = target - s.site_xpos[self.site]
            R = s.site_xmat[self.site].reshape(3, 3)
            er = 0.5 * (np.cross(R[:, 0], Rd[:, 0]) + np.cross(R[:, 1], Rd[:, 1])
                        + np.cross(R[:, 2], Rd[:, 2]))
            err = float(np.linalg.norm(ep))
            mujoco.mj_jacSite(m, s, self._jp, self._jr, self.site)
            J = np.vstack([self._jp[:, self.arm_dadr], self._jr[:, self.arm_dadr]])
            e = np.concatenate([ep, er])
            dq = J.T @ np.linalg.solve(J @ J.T + IK_DAMPING * np.eye(6), e)
            biggest = np.abs(dq).max()
            if biggest > IK_MAX_STEP:
                dq *= IK_MAX_STEP / biggest
            q = q + dq
            q = np.where(self.ctrl_limited, np.clip(q, self.ctrl_low, self.ctrl_high), q)
        return q, err

    # -- episode --------------------------------------------------------------------------

    def initialize_episode(self, physics: mjcf.Physics, random_state: np.random.Generator) -> None:
        """New random initial state of a random layout's scene, perturbed if `perturb`; sets
        `episode`. The layout and the kind are those of `episode_task` (a random layout and two
        subtasks without a task); a vegetable-only task starts with the meat already in its
        destination. The layout is drawn either way, and so is the perturbation, so the random
        stream (`random_state`, the environment's generator) depends on neither the task nor
        `perturb`."""
        rng, perturb = random_state, self.perturb
        m, d = physics.model.ptr, physics.data.ptr
        mujoco.mj_resetData(m, d)
        layout = LAYOUTS[int(rng.integers(len(LAYOUTS)))]
        spec = task_spec(self.episode_task) if self.episode_task is not None else None
        if spec is not None:
            layout = spec.layout
        kind = spec.kind if spec is not None else TWO_SUBTASKS
        episode = np.zeros((5, 3))
        episode[0] = (layout, float(perturb), float(kind))
        on_table = [True, True]
        for i, xy in enumerate(START_XY[layout]):
            p = np.array(xy) + rng.uniform(-POS_NOISE, POS_NOISE, size=2)
            yaw = rng.uniform(-YAW_NOISE, YAW_NOISE)
            z = FOOD_HALF[i]
            if i == 0 and kind == VEG_ALONE:
                # Where the expert puts it, within the same noise.
                dest = DESTINATIONS.index(spec.meat_on)
                p = p - np.array(xy) + DEST_XY[dest] + PLACE_OFFSET[0]
                z += surface(spec.meat_on)
                on_table[0] = False
            episode[1 + i] = (p[0], p[1], z)
            adr = self.food_qadr[i]
            d.qpos[adr:adr + 3] = episode[1 + i]
            d.qpos[adr + 3:adr + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        episode[3:5] = episode[1:3]
        eef = np.array(EEF_START) + rng.uniform(-1, 1, size=3) * EEF_START_NOISE
        shift = rng.uniform(*PERTURB_SHIFT) * (1.0 if rng.uniform() < 0.5 else -1.0)
        if perturb:
            # The foods on the table move off their layout; one already put away stays.
            for i in range(2):
                if on_table[i]:
                    episode[[1 + i, 3 + i], 1] += shift
                    d.qpos[self.food_qadr[i] + 1] = episode[1 + i, 1]
        q, _ = self.ik(self.home, eef, iters=30)
        d.qpos[self.arm_qadr] = q
        d.ctrl[self.arm_act] = q
        d.qpos[self.finger_qadr] = FINGER_OPEN
        d.ctrl[self.finger_act] = -FINGER_SPEED
        mujoco.mj_forward(m, d)
        self.episode = episode

    def before_step(self, physics: mjcf.Physics, action: np.ndarray,
                    random_state: np.random.Generator) -> None:
        """Sets the arm's servo targets (one IK solve) and the finger command from a validated
        action."""
        d = physics.data.ptr
        q_cmd = d.ctrl[self.arm_act]
        measured = d.site_xpos[self.site]
        target = self.fk(q_cmd) + np.clip(action[:3], -MAX_DELTA, MAX_DELTA)
        target = np.clip(target, measured - ANTI_WINDUP, measured + ANTI_WINDUP)
        target = np.clip(target, self.ws_low, self.ws_high)
        q, _ = self.ik(q_cmd, target)
        # An unreachable target makes the damped solve trade position for orientation; never
        # let that carry the hand out of the workspace.
        p = self.fk(q)
        if (np.all(p >= self.ws_low - WORKSPACE_SLACK)
                and np.all(p <= self.ws_high + WORKSPACE_SLACK)):
            d.ctrl[self.arm_act] = q
        d.ctrl[self.finger_act] = FINGER_SPEED if action[3] > 0.0 else -FINGER_SPEED

    # -- measurements ---------------------------------------------------------------------

    def features(self, physics: mjcf.Physics) -> Features:
        m, d = physics.model.ptr, physics.data.ptr
        touch = np.zeros((2, 3), dtype=bool)
        ncon = d.ncon
        if ncon:
            geom = d.contact.geom[:ncon]
            for a, b in ((0, 1), (1, 0)):
                finger = self.geom_finger[geom[:, a]]
                food = self.geom_food[geom[:, b]]
                hit = (finger >= 0) & (food >= 0)
                touch[food[hit], finger[hit]] = True
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, self.site, self._vel, 0)
        fingers = d.qpos[self.finger_qadr]
        return Features(
            eef=d.site_xpos[self.site].copy(),
            eef_vel=self._vel[3:].copy(),
            eef_target=self.fk(d.ctrl[self.arm_act]),
            opening=finger_opening(fingers),
            closed_cmd=bool(d.ctrl[self.finger_act[0]] > 0.0),
            pos=d.qpos[self.food_pos_idx].reshape(2, 3).copy(),
            speed=np.linalg.norm(d.qvel[self.food_vel_idx].reshape(2, 3), axis=1),
            touch=touch,
        )

    # -- labels ---------------------------------------------------------------------------

    def update_episode(self, f: Features) -> None:
        """A food's lift origin follows it while it stands on the table outside the
        destinations."""
        for i in range(2):
            p = f.pos[i]
            if p[2] - FOOD_HALF[i] < LIFTED and over_destination(p) is None:
                self.episode[3 + i, :2] = p[:2]

    def _commitment(self, f, food, in_dest):
        if in_dest is not None:
            return in_dest
        p = f.pos[food]
        over = over_destination(p)
        if over is not None:
            return over
        if not f.held(food):
            return None
        origin = self.episode[3 + food, :2]
        if (p[2] - FOOD_HALF[food] < LIFTED
                or np.hypot(*(p[:2] - origin)) < COMMIT_DIST):
            return None
        progress = (np.hypot(*(DEST_XY - origin).T)
                    - np.hypot(*(DEST_XY - p[:2]).T))
        return DESTINATIONS[int(np.argmax(progress))]

    def labels(self, f: Features) -> Labels:
        episode = self.episode
        layout = int(round(episode[0, 0]))
        kind = int(round(episode[0, 2]))
        in_dest = [in_destination(f, i) for i in range(2)]
        commit = [self._commitment(f, i, in_dest[i]) for i in range(2)]

        meat_placed = in_dest[0] is not None and not f.held(0)
        near_meat = (np.hypot(*(f.eef[:2] - f.pos[0, :2])) < RELEASE_ZONE_XY
                     and f.eef[2] - f.pos[0, 2] < RELEASE_ZONE_Z)
        active = 1 if meat_placed and not (near_meat or f.touch[0].any()) else 0
        name = FOODS[active]
        p = f.pos[active]
        if f.held(active):
            over = over_destination(p)
            height = p[2] - FOOD_HALF[active] - surface(over)
            if over is not None:
                skill = "place"
            elif height < LIFTED:
                skill = "grasp"
            elif np.hypot(*(p[:2] - episode[3 + active, :2])) < NEAR_START:
                skill = "lift"
            else:
                skill = "carry"
        elif in_dest[active] is not None:
            skill = "release"
        elif (f.closed_cmd and np.hypot(*(f.eef[:2] - p[:2])) < 0.03
              and abs(f.eef[2] - p[2]) < 0.03):
            skill = "grasp"
        else:
            skill = "reach"

        # The situation, and what D_pre shows from it.
        placed = in_dest[0] if active == 1 else None
        shown = self.continuations.get((layout, active, placed), set())
        meat_moved = over_destination(episode[1, :2]) is None  # it started on the table
        if skill in ("reach", "grasp"):
            phase = "transition" if active == 1 and meat_moved else "reach"
        else:
            phase = "lift" if skill == "lift" else "carry"
        situation = f"{layout}/{name}" + (f"@{placed}" if active == 1 else "") + f"/{phase}"
        decision = phase == "lift" and len(shown) >= 2
        if episode[0, 1] > 0.5:
            unseen = True
        elif phase in ("reach", "transition"):
            unseen = not shown or (phase == "transition" and (layout, placed) not in self.transitions)
        else:
            unseen = not shown or (commit[active] is not None and commit[active] not in shown)

        def fits(t):
            s = task_spec(t)
            return (s.layout == layout and s.kind == kind
                    and (kind != VEG_ALONE or s.meat_on == over_destination(episode[1, :2]))
                    and (commit[0] is None or kind == VEG_ALONE or s.meat == commit[0])
                    and (commit[1] is None or kind == MEAT_ALONE or s.veg == commit[1]))
        consistent = tuple(t for t in TASKS if fits(t))

        achieved = None
        resting = not f.touch.any() and f.opening > OPEN_FOR_SUCCESS and np.all(f.speed < RESTING_SPEED)
        if resting:
            if kind == TWO_SUBTASKS and in_dest[0] is not None and in_dest[1] is not None and meat_moved:
                achieved = f"meat_{in_dest[0]}_veg_{in_dest[1]}_{layout}"
            elif kind == MEAT_ALONE and in_dest[0] is not None and in_dest[1] is None:
                achieved = f"meat_{in_dest[0]}_{layout}"
            elif (kind == VEG_ALONE and in_dest[1] is not None
                  and in_dest[0] == over_destination(episode[1, :2])):
                achieved = f"veg_{in_dest[1]}_{layout}_meat_on_{in_dest[0]}"
        failed = bool(np.any(f.pos[:, 2] < -0.05) or np.any(np.abs(f.pos[:, :2]) > OFF_TABLE))
        return Labels(f"{skill}_{name}", decision, achieved, failed, consistent, bool(unseen), situation)

"""Block stacking (the PATO paper's simulated multi-robot task, after the IKEA furniture
assembly environment's block stacking).

Scene: a table (top at z = 0), three 5 cm cubes in a row along x -- left at x = -0.12, middle at
0, right at +0.12, each with +-1 cm position noise and a small yaw at reset -- and a floating
parallel gripper (see `entities/gripper.py`). The goal is to put the middle block on the left
block (task "stack_left") or on the right block ("stack_right"). The two tasks share everything
up to the moment the middle block has been lifted; that is the decision point.

Action (4): delta end-effector position in metres per control step, clipped to +-0.03 per axis,
and a gripper command in [-1, 1] (> 0 close, <= 0 open). The delta moves the *commanded* hand
position (the servo targets), not the measured one, so a zero action holds the hand still even
under load. The commanded position is kept within 4 cm of the measured one (anti wind-up when
pushing against something) and inside the workspace.

Control runs at 10 Hz: 20 physics steps of 5 ms per control step (4 ms gave the same expert
success at 25% more cost; at 10 ms most grasps fail).

Observation (28 floats), the entities' observables: eef_pos (3), eef_vel (3), gripper (1: finger
opening, 0 closed .. 1 open), then for the left, middle and right block: pos (3) and quat (4,
w x y z, sign chosen so that w >= 0).

Grasping is real physics: the fingers are force-limited position servos that keep squeezing
(15 N each) when closed on a block, and the block is held by pad friction (mu 1.5, torsional
friction via condim 4). No weld or other grasp constraint is used.

Per-step labels come from the physical state, never from the expert:
- held: both finger pads touch the middle block and the gripper is commanded closed.
- subtask, in this order of precedence:
  held and the block is over a target block (xy within 2.5 cm)          -> place
  held and the block is still on the table (lifted < 1 cm)             -> grasp
  held and the block is within 2.5 cm (xy) of its lift origin         -> lift
  held otherwise                                                        -> carry
  not held and the block rests on a target block                        -> release
  not held, the gripper is around the block and commanded closed        -> grasp
  otherwise                                                             -> reach
  The lift origin is where the middle block last stood on the table (its reset position
  unless it was pushed or dropped and picked up again); it is part of the episode state
  (`BlocksTask.episode`), which `update_episode` advances before the labels are read.
- decision_point: the "lift" states: held, off the table (lifted at least 1 cm) and still within
  2.5 cm of the lift origin, before the carry commits to a side. From every one of them D_pre
  continues both left and right, and the subgoal H steps ahead already lies on one side, so this
  is where PATO must ask.
- achieved: "stack_left"/"stack_right" when the middle block rests on that block (xy within
  2 cm, its bottom on the other's top within 8 mm, moving slower than 5 cm/s) and the gripper
  is open (opening > 0.6) and not touching it.
- failure: a block fell off the table or left the 0.35 m square around the table centre, or
  the left or right block was pushed more than 8 cm from where the episode put it.
- consistent: both tasks, except in carry, place and release states, where only the task of the
  target nearer to the middle block (the side the carry has committed to).
- unseen: the episode was reset with perturb = true, which turns the middle block 26..34 degrees
  about z and shifts it 8..10 cm in
  y (random side), outside the training distribution.
"""

import dataclasses
import functools

import mujoco
import numpy as np
from dm_control import mjcf

from pato_sim.entities.block import BLOCK_HALF_SIZE, Block
from pato_sim.entities.gripper import (
    FINGER_TRAVEL, WORKSPACE_HIGH, WORKSPACE_LOW, Gripper, finger_opening,
)
from pato_sim.cameras import look_at
from pato_sim.entities.table import Table
from pato_sim.labels import Labels
from pato_sim.tasks.base import LabelledTask, element_ids

BLOCK_NAMES = ("left", "middle", "right")
BLOCK_X = (-0.12, 0.0, 0.12)
BLOCK_COLORS = ((0.2, 0.4, 0.9, 1), (0.9, 0.7, 0.1, 1), (0.2, 0.7, 0.3, 1))
TASKS = ("stack_left", "stack_right")
TASK_TARGET = {"stack_left": 0, "stack_right": 2}  # index into BLOCK_NAMES
SUBTASKS = ("reach", "grasp", "lift", "carry", "place", "release")

CONTROL_HZ = 10
TIMESTEP = 0.005  # 20 physics steps per 0.1 s control step
MAX_EPISODE_STEPS = 120
MAX_DELTA = 0.03
DEFAULT_EXPERT_NOISE = 0.1

POS_NOISE = 0.01
YAW_NOISE = 0.15
PERTURB_Y = (0.08, 0.10)
PERTURB_YAW = (0.45, 0.6)  # rad, about 26..34 degrees
EEF_START = (0.0, 0.0, 0.18)
EEF_START_NOISE = (0.05, 0.05, 0.02)
ANTI_WINDUP = 0.04

# Label thresholds (metres).
NEAR_START = 0.025
LIFTED = 0.01
OVER_TARGET_XY = 0.025
ON_TARGET_XY = 0.02
ON_TARGET_Z = 0.008
RESTING_SPEED = 0.05
OPEN_FOR_SUCCESS = 0.6
TARGET_MOVED = 0.08
OFF_TABLE = 0.35


@dataclasses.dataclass
class Features:
    """The physical quantities labels and the expert are computed from (one per state)."""
    eef: np.ndarray          # measured end-effector position
    eef_vel: np.ndarray
    eef_target: np.ndarray   # commanded end-effector position (servo targets)
    opening: float           # 0 closed .. 1 open
    closed_cmd: bool
    blocks: np.ndarray       # (3, 3) positions left, middle, right
    middle_speed: float
    touch: tuple             # (left pad touches middle block, right pad touches middle block)

    @property
    def middle(self) -> np.ndarray:
        return self.blocks[1]

    @property
    def held(self) -> bool:
        return self.touch[0] and self.touch[1] and self.closed_cmd


def add_cameras(arena, gripper) -> None:
    """A front view across the table, a top view of the whole workspace with the
    targets, and an in-hand view from above the palm down between the fingers."""
    front = (0.0, -0.75, 0.55)
    arena.mjcf_model.worldbody.add("camera", name="front", pos=front, fovy=50, xyaxes=look_at(front, (0.0, 0.0, 0.1)))
    arena.mjcf_model.worldbody.add("camera", name="top", pos=(0.0, 0.0, 0.8), fovy=45,
                                   xyaxes=look_at((0.0, 0.0, 0.8), (0.0, 0.0, 0.0), up=(0, 1, 0)))
    wrist = (-0.09, 0.0, 0.05)
    gripper.hand.add("camera", name="wrist", pos=wrist, fovy=75,
                     xyaxes=look_at(wrist, (0.0, 0.0, -0.05)))


class BlocksTask(LabelledTask):
    """The gripper and the three blocks on the table. `episode` (see `initialize_episode`):
    rows 0..2 the block start positions, row 3 the middle block's lift origin."""

    name = "blocks"
    tasks = TASKS
    subtasks = SUBTASKS
    control_hz = CONTROL_HZ
    max_episode_steps = MAX_EPISODE_STEPS
    default_expert_noise = DEFAULT_EXPERT_NOISE
    action_names = ("dx", "dy", "dz", "gripper")
    action_low = (-MAX_DELTA, -MAX_DELTA, -MAX_DELTA, -1.0)
    action_high = (MAX_DELTA, MAX_DELTA, MAX_DELTA, 1.0)
    cameras = ("front", "wrist", "top")
    workspace = (WORKSPACE_LOW, WORKSPACE_HIGH)
    # The targets are the left and right blocks, drawn as objects.
    fixtures = ()

    def __init__(self, seen_tasks=None):
        # The tasks the training set shows (both, in D_pre): the lift is a decision point only
        # where it continues both ways, and a carry to a side it never shows is unseen.
        seen = TASKS if seen_tasks is None else tuple(seen_tasks)
        unknown = [t for t in seen if t not in TASKS]
        if unknown or not seen:
            raise ValueError(f"seen_tasks must name blocks tasks ({', '.join(TASKS)}), got {list(seen)}")
        self.seen_tasks = seen
        arena = Table(timestep=TIMESTEP)
        self.gripper = Gripper()
        arena.attach(self.gripper)
        add_cameras(arena, self.gripper)
        self.blocks = [Block(name=f"block_{n}", rgba=c) for n, c in zip(BLOCK_NAMES, BLOCK_COLORS)]
        self._block_joints = [arena.add_free_entity(b).freejoint for b in self.blocks]
        g = self.gripper.observables
        super().__init__(arena, [
            ("eef_pos", g.eef_pos, "xyz"), ("eef_vel", g.eef_vel, "xyz"),
            ("gripper", g.opening, None),
            *[obs for name, b in zip(BLOCK_NAMES, self.blocks)
              for obs in ((f"block_{name}_pos", b.observables.position, "xyz"),
                          (f"block_{name}_quat", b.observables.orientation, "wxyz"))]],
            robot=3)
        self.ws_low = np.array(WORKSPACE_LOW)
        self.ws_high = np.array(WORKSPACE_HIGH)

    def after_compile(self, physics: mjcf.Physics, random_state: np.random.Generator) -> None:
        """Looks up the element indices the hot path reads and writes raw MjData with."""
        ids = functools.partial(element_ids, physics)
        self.hand_qadr = ids(self.gripper.hand_joints, "qposadr")
        self.hand_dadr = ids(self.gripper.hand_joints, "dofadr")
        self.finger_qadr = ids(self.gripper.finger_joints, "qposadr")
        self.hand_act = ids(self.gripper.hand_actuators, "element_id")
        self.finger_act = ids(self.gripper.finger_actuators, "element_id")
        self.pad_geoms = ids(self.gripper.pads, "element_id")
        self.block_geoms = ids([b.geom for b in self.blocks], "element_id")
        block_qadr = ids(self._block_joints, "qposadr")
        block_dadr = ids(self._block_joints, "dofadr")
        self.block_pos_idx = (block_qadr[:, None] + np.arange(3)).ravel()
        self.block_qadr = block_qadr
        self.middle_vel_idx = block_dadr[1] + np.arange(3)

    # -- episode --------------------------------------------------------------------------

    def initialize_episode(self, physics: mjcf.Physics, random_state: np.random.Generator) -> None:
        """Resets the physics to a new random initial state (perturbed if `perturb`) and sets
        `episode`. `random_state` is the environment's generator."""
        rng, perturb = random_state, self.perturb
        m, d = physics.model.ptr, physics.data.ptr
        mujoco.mj_resetData(m, d)
        starts = np.zeros((4, 3))
        for i, x in enumerate(BLOCK_X):
            xy = np.array([x, 0.0]) + rng.uniform(-POS_NOISE, POS_NOISE, size=2)
            yaw = rng.uniform(-YAW_NOISE, YAW_NOISE)
            starts[i] = (xy[0], xy[1], BLOCK_HALF_SIZE)
            adr = self.block_qadr[i]
            d.qpos[adr:adr + 3] = starts[i]
            d.qpos[adr + 3:adr + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        # Always drawn so that the random stream does not depend on the perturb flag.
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        shift = rng.uniform(*PERTURB_Y)
        turn = rng.uniform(*PERTURB_YAW) * (1.0 if rng.uniform() < 0.5 else -1.0)
        if perturb:
            starts[1, 1] += side * shift
            adr = self.block_qadr[1]
            d.qpos[adr + 1] = starts[1, 1]
            d.qpos[adr + 3:adr + 7] = (np.cos(turn / 2), 0.0, 0.0, np.sin(turn / 2))
        starts[3] = starts[1]
        eef = np.array(EEF_START) + rng.uniform(-1, 1, size=3) * EEF_START_NOISE
        d.qpos[self.hand_qadr] = eef
        d.ctrl[self.hand_act] = eef
        d.ctrl[self.finger_act] = 0.0
        mujoco.mj_forward(m, d)
        self.episode = starts

    def before_step(self, physics: mjcf.Physics, action: np.ndarray,
                    random_state: np.random.Generator) -> None:
        """Sets the actuator controls for one control step from a validated action."""
        d = physics.data.ptr
        measured = d.qpos[self.hand_qadr]
        target = d.ctrl[self.hand_act] + np.clip(action[:3], -MAX_DELTA, MAX_DELTA)
        target = np.clip(target, measured - ANTI_WINDUP, measured + ANTI_WINDUP)
        d.ctrl[self.hand_act] = np.clip(target, self.ws_low, self.ws_high)
        d.ctrl[self.finger_act] = FINGER_TRAVEL if action[3] > 0.0 else 0.0

    # -- measurements ---------------------------------------------------------------------

    def features(self, physics: mjcf.Physics) -> Features:
        d = physics.data.ptr
        qpos = d.qpos
        ncon = d.ncon
        touch_l = touch_r = False
        if ncon:
            geom = d.contact.geom[:ncon]
            mid = self.block_geoms[1]
            for pad_index, pad in enumerate(self.pad_geoms):
                hit = bool(np.any(((geom[:, 0] == pad) & (geom[:, 1] == mid))
                                  | ((geom[:, 1] == pad) & (geom[:, 0] == mid))))
                if pad_index == 0:
                    touch_l = hit
                else:
                    touch_r = hit
        fingers = qpos[self.finger_qadr]
        return Features(
            eef=qpos[self.hand_qadr].copy(),
            eef_vel=d.qvel[self.hand_dadr].copy(),
            eef_target=d.ctrl[self.hand_act].copy(),
            opening=finger_opening(fingers),
            closed_cmd=bool(d.ctrl[self.finger_act[0]] > 0.5 * FINGER_TRAVEL),
            blocks=qpos[self.block_pos_idx].reshape(3, 3),
            middle_speed=float(np.linalg.norm(d.qvel[self.middle_vel_idx])),
            touch=(touch_l, touch_r),
        )

    # -- labels ---------------------------------------------------------------------------

    def update_episode(self, f: Features) -> None:
        """The lift origin follows the middle block while it stands on the table."""
        mid = f.middle
        if mid[2] - BLOCK_HALF_SIZE < LIFTED:
            self.episode[3, :2] = mid[:2]

    def labels(self, f: Features) -> Labels:
        starts = self.episode
        mid = f.middle
        lift = mid[2] - BLOCK_HALF_SIZE
        on_target = [None, None]
        over_target = False
        target_dist = [0.0, 0.0]
        achieved = None
        for k, ti in enumerate((0, 2)):
            t = f.blocks[ti]
            dxy = np.hypot(mid[0] - t[0], mid[1] - t[1])
            target_dist[k] = dxy
            on = dxy < ON_TARGET_XY and abs(mid[2] - t[2] - 2 * BLOCK_HALF_SIZE) < ON_TARGET_Z
            on_target[k] = on
            over_target = over_target or dxy < OVER_TARGET_XY
            if (on and not (f.touch[0] or f.touch[1]) and f.opening > OPEN_FOR_SUCCESS
                    and f.middle_speed < RESTING_SPEED):
                achieved = TASKS[k]
        near_start = np.hypot(mid[0] - starts[3, 0], mid[1] - starts[3, 1]) < NEAR_START
        decision = False
        if f.held:
            if over_target:
                subtask = "place"
            elif lift < LIFTED:
                subtask = "grasp"
            elif near_start:
                subtask = "lift"
                # The whole lift: from here the demonstrations continue left or right, and the
                # H-step future the subgoal predictor sees already branches.
                decision = len(self.seen_tasks) == len(TASKS)
            else:
                subtask = "carry"
        elif on_target[0] or on_target[1]:
            subtask = "release"
        elif (f.closed_cmd and np.hypot(f.eef[0] - mid[0], f.eef[1] - mid[1]) < 0.02
              and -0.01 < f.eef[2] - mid[2] < 0.03):
            subtask = "grasp"
        else:
            subtask = "reach"

        b = f.blocks
        failed = bool(np.any(b[:, 2] < -BLOCK_HALF_SIZE) or np.any(np.abs(b[:, :2]) > OFF_TABLE)
                      or np.hypot(*(b[0, :2] - starts[0, :2])) > TARGET_MOVED
                      or np.hypot(*(b[2, :2] - starts[2, :2])) > TARGET_MOVED)
        if subtask in ("carry", "place", "release"):
            # Committed: the block is carried to, or rests on, the nearer target.
            consistent = (TASKS[int(target_dist[1] < target_dist[0])],)
        else:
            consistent = TASKS
        # One choice per episode: the middle block's, reached, lifted (where D_pre goes both
        # ways), then carried.
        phase = {"reach": "reach", "grasp": "reach", "lift": "lift"}.get(subtask, "carry")
        # Committed to a side the training set never carries to: unseen (None: as the reset
        # says, unseen where it perturbed the scene).
        unseen = True if len(consistent) == 1 and consistent[0] not in self.seen_tasks else None
        return Labels(subtask, decision, achieved, failed, consistent, unseen=unseen, situation=f"middle/{phase}")

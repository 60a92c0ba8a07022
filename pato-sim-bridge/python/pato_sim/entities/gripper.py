"""A floating parallel gripper: a hand on three position-servoed slide joints (x, y, z) with
two position-controlled fingers closing along the world y axis.

The hand's origin is the end-effector point (`eef` site): the centre between the finger pads,
so the joint positions of `hand_x/y/z` are the end-effector position in the arena frame. The
fingers close along y because the blocks are laid out along x: the open fingers never reach into
the gaps between neighbouring blocks.

Gravity compensation on the hand and fingers means the servos only fight the payload, so a held
block sags the hand by well under a millimetre.

Observables: `eef_pos` and `eef_vel` (the hand joints' positions and velocities, which are the
end-effector's in the arena frame) and `opening` (0 closed .. 1 open, from the finger joints).
"""

import numpy as np
from dm_control import composer, mjcf
from dm_control.composer import define

from pato_sim.entities.observables import PerPhysics, joint_values

# Finger travel: q = 0 is fully open (inner pad faces 4.5 cm from the centre), q = FINGER_TRAVEL
# is fully closed (0.5 cm). A 5 cm block is gripped at q ~ 0.02, so a closed command keeps
# pushing with the (force-limited) servo: that force is what holds the block by friction.
FINGER_TRAVEL = 0.04
FINGER_OPEN_GAP = 0.045
PAD_HALF = (0.012, 0.005, 0.02)
PAD_CENTER_Z = 0.005  # pads span eef z - 0.015 .. eef z + 0.025
FINGER_FORCE = 15.0

WORKSPACE_LOW = (-0.3, -0.3, 0.02)
WORKSPACE_HIGH = (0.3, 0.3, 0.4)


def finger_opening(finger_qpos: np.ndarray) -> float:
    """Finger opening, 0 closed .. 1 open, from the two finger joint positions."""
    return float(1.0 - (finger_qpos[0] + finger_qpos[1]) / (2 * FINGER_TRAVEL))


class GripperObservables(composer.Observables):
    @define.observable
    def eef_pos(self):
        return joint_values("qpos", self._entity.hand_joints, "qposadr")

    @define.observable
    def eef_vel(self):
        return joint_values("qvel", self._entity.hand_joints, "dofadr")

    @define.observable
    def opening(self):
        fingers = joint_values("qpos", self._entity.finger_joints, "qposadr")

        def make(physics):
            read = fingers.observation_callable(physics)
            return lambda: np.array([finger_opening(read())])
        return PerPhysics(make)


class Gripper(composer.Entity):
    def _build(self, name: str = "gripper") -> None:
        root = mjcf.RootElement(model=name)
        self._mjcf_root = root
        self.hand = root.worldbody.add("body", name="hand", gravcomp=1)
        self.hand_joints = []
        for axis_name, axis, lo, hi in zip("xyz", ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
                                           WORKSPACE_LOW, WORKSPACE_HIGH):
            self.hand_joints.append(self.hand.add(
                "joint", name=f"hand_{axis_name}", type="slide", axis=axis, range=(lo, hi),
                limited=True, damping=70.0, armature=0.01,
            ))
        self.palm = self.hand.add(
            "geom", name="palm", type="box", size=(0.02, 0.065, 0.01), pos=(0, 0, 0.04),
            mass=0.5, rgba=(0.3, 0.3, 0.35, 1),
        )
        self.eef_site = self.hand.add("site", name="eef", size=(0.005,), rgba=(1, 0, 0, 0.5))

        self.fingers, self.finger_joints, self.pads = [], [], []
        for side, sign in (("left", 1.0), ("right", -1.0)):
            finger = self.hand.add(
                "body", name=f"finger_{side}", gravcomp=1,
                pos=(0, sign * (FINGER_OPEN_GAP + PAD_HALF[1]), 0),
            )
            # The joint axis points to the centre, so a positive position closes either finger.
            joint = finger.add(
                "joint", name=f"finger_{side}", type="slide", axis=(0, -sign, 0),
                range=(0.0, FINGER_TRAVEL), limited=True, damping=4.0, armature=0.001,
            )
            # A thin stem up to the palm (visual and collision) and the pad that touches blocks.
            finger.add("geom", name=f"stem_{side}", type="box", size=(0.008, 0.004, 0.008),
                       pos=(0, 0, 0.032), mass=0.01, rgba=(0.3, 0.3, 0.35, 1),
                       contype=0, conaffinity=0)
            pad = finger.add(
                "geom", name=f"pad_{side}", type="box", size=PAD_HALF, pos=(0, 0, PAD_CENTER_Z),
                mass=0.04, rgba=(0.8, 0.2, 0.2, 1), friction=(1.5, 0.02, 0.0002), condim=4,
            )
            self.fingers.append(finger)
            self.finger_joints.append(joint)
            self.pads.append(pad)

        # Hand servos: stiff enough to follow a 3 cm step within one 0.1 s control step,
        # damped close to critically by the joint damping above.
        self.hand_actuators = [
            root.actuator.add("position", name=f"hand_{j.name[-1]}", joint=j, kp=2500.0,
                              ctrlrange=j.range, ctrllimited=True)
            for j in self.hand_joints
        ]
        self.finger_actuators = [
            root.actuator.add("position", name=f"finger_{side}", joint=j, kp=800.0,
                              ctrlrange=(0.0, FINGER_TRAVEL), ctrllimited=True,
                              forcerange=(-FINGER_FORCE, FINGER_FORCE), forcelimited=True)
            for side, j in zip(("left", "right"), self.finger_joints)
        ]

    def _build_observables(self) -> GripperObservables:
        return GripperObservables(self)

    @property
    def mjcf_model(self) -> mjcf.RootElement:
        return self._mjcf_root

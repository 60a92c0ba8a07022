"""The Kinova Jaco arm with its three-finger hand, as dm_control ships them, adapted for
delta end-effector control through inverse kinematics.

Changes to dm_control's entities, and why:
- The arm's joint-velocity actuators are replaced by joint position servos (with damping), so
  that an IK solution written to `ctrl` is where the arm goes, and a zero action holds it still.
- Gravity compensation on every arm and hand body: the servos only fight payload and contacts,
  so tracking stays sub-millimetre with moderate gains.
- The arm links (not the hand and fingers) do not collide: with a fixed downward hand the links
  stay well above the table, and skipping their mesh collisions keeps the step cheap.
The hand keeps dm_control's finger velocity actuators (force-limited: a closed command keeps
squeezing, which is what holds an object by friction), with twice their torque limit.

Observables used by the kitchen: the hand's own `pinch_site_pos` (dm_control's), and two added
here: `pinch_site_vel` (the pinch site's linear velocity in the world frame) and `opening`
(0 closed .. 1 open, from the three finger joints).
"""

import mujoco
import numpy as np
from dm_control.entities.manipulators.kinova import JacoArm, JacoHand

from pato_sim.entities.observables import PerPhysics, joint_values

LARGE_JOINTS = ("joint_1", "joint_2", "joint_3")
# Servo gains (N m / rad, N m s / rad): close to critically damped with the joints' armature,
# so a 2 cm end-effector step settles within one 0.1 s control step.
LARGE_KP, LARGE_KV, LARGE_FORCE = 3000.0, 250.0, 60.0
SMALL_KP, SMALL_KV, SMALL_FORCE = 800.0, 80.0, 20.0
FINGER_OPEN, FINGER_CLOSED = 0.15, 1.35  # finger joint range (rad)
FINGER_SPEED = 5.0                       # finger velocity command (rad/s)
FINGER_TORQUE = 2.0  # N m; dm_control's 1 N m let a carried object slip under jerky motion


def finger_opening(finger_qpos: np.ndarray) -> float:
    """Hand opening, 0 closed .. 1 open, from the finger joint positions (their mean)."""
    return float(np.clip(1.0 - (finger_qpos.mean() - FINGER_OPEN) / (FINGER_CLOSED - FINGER_OPEN),
                         0.0, 1.0))


def site_linear_velocity(site) -> PerPhysics:
    """The site's linear velocity in the world frame (mj_objectVelocity, world-aligned)."""
    def make(physics):
        model, data = physics.model.ptr, physics.data.ptr
        site_id = int(physics.bind(site).element_id)
        velocity = np.zeros(6)  # angular, linear

        def read():
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, site_id, velocity, 0)
            return velocity[3:].copy()
        return read
    return PerPhysics(make)


def hand_opening(hand: JacoHand) -> PerPhysics:
    fingers = joint_values("qpos", hand.joints, "qposadr")

    def make(physics):
        read = fingers.observation_callable(physics)
        return lambda: np.array([finger_opening(read())])
    return PerPhysics(make)


def build_jaco() -> tuple[JacoArm, JacoHand, list]:
    """Returns (arm, hand, arm_actuators); the hand is attached to the arm's wrist."""
    arm = JacoArm()
    hand = JacoHand(use_pinch_site_as_tcp=True)
    for actuator in list(arm.mjcf_model.actuator.all_children()):
        actuator.remove()
    for entity in (arm, hand):
        for body in entity.mjcf_model.find_all("body"):
            body.gravcomp = 1
    for geom in arm.mjcf_model.find_all("geom"):
        geom.contype = 0
        geom.conaffinity = 0
    actuators = []
    for joint in arm.joints:
        large = joint.name in LARGE_JOINTS
        kp, kv, force = ((LARGE_KP, LARGE_KV, LARGE_FORCE) if large
                         else (SMALL_KP, SMALL_KV, SMALL_FORCE))
        kwargs = {}
        if joint.range is not None:
            kwargs = {"ctrllimited": True, "ctrlrange": joint.range}
        actuators.append(arm.mjcf_model.actuator.add(
            "position", name=joint.name, joint=joint, kp=kp, kv=kv,
            forcelimited=True, forcerange=(-force, force), **kwargs))
    for actuator in hand.actuators:
        actuator.forcerange = (-FINGER_TORQUE, FINGER_TORQUE)
    hand.observables.add_observable("pinch_site_vel", site_linear_velocity(hand.pinch_site),
                                  enabled=False)
    hand.observables.add_observable("opening", hand_opening(hand), enabled=False)
    arm.attach(hand)
    return arm, hand, actuators

"""Observables the entities share, in dm_control's form (`composer.Observables`).

They read the raw MjData with element indices looked up once per physics (`PerPhysics`): a
dm_control binding read (`MJCFFeature`) costs about 3 us, a numpy index well under one, and the
observation is read every control step. The values are the same as a binding would give.
"""

from collections.abc import Callable

import numpy as np
from dm_control import composer, mjcf
from dm_control.composer import define
from dm_control.composer.observation import observable


class PerPhysics(observable.Generic):
    """A `Generic` observable whose reading function is made for one physics at a time:
    `make(physics)` looks up what it needs (element indices, buffers) and returns a function
    of no arguments that reads the current value. composer's observation updater makes its
    callables once per episode, the tasks once per compiled physics."""

    def __init__(self, make: Callable[[mjcf.Physics], Callable[[], np.ndarray]]):
        super().__init__(make)

    def _callable(self, physics):
        return self._raw_callable(physics)


def canonical_quaternion(q: np.ndarray) -> np.ndarray:
    """The rotation's quaternion with w >= 0 (q and -q are the same rotation)."""
    return q * (-1.0 if q[0] < 0.0 else 1.0)


def joint_values(field: str, joints, address: str) -> PerPhysics:
    """`data.<field>` (qpos or qvel) of one-dimensional joints, at their `address` (qposadr or
    dofadr), in the joints' order."""
    def make(physics):
        data = physics.data.ptr
        index = np.array([getattr(physics.bind(j), address) for j in joints], dtype=np.int64)
        return lambda: getattr(data, field)[index]
    return PerPhysics(make)


class FreeBodyObservables(composer.Observables):
    """Pose of an entity attached to the arena with a free joint (`Arena.add_free_entity`):
    the joint's position and orientation coordinates (qpos), not the body's `xpos`/`xquat`,
    which MuJoCo recomputes (and normalises) from them."""

    def _qpos_index(self, physics, start, stop):
        joint = mjcf.get_frame_freejoint(self._entity.mjcf_model)
        return int(physics.bind(joint).qposadr) + np.arange(start, stop)

    @define.observable
    def position(self):
        def make(physics):
            data, index = physics.data.ptr, self._qpos_index(physics, 0, 3)
            return lambda: data.qpos[index]
        return PerPhysics(make)

    @define.observable
    def orientation(self):
        """Quaternion w x y z with w >= 0."""
        def make(physics):
            data, index = physics.data.ptr, self._qpos_index(physics, 3, 7)
            return lambda: canonical_quaternion(data.qpos[index])
        return PerPhysics(make)

"""The arena: a table whose top surface is the plane z = 0, plus global simulation options.

Everything else (gripper, blocks) is attached to this arena by the task. The table top at z = 0
keeps all heights in the tasks simple: a block resting on the table has its centre at its
half-size.
"""

from dm_control import composer, mjcf

TABLE_HALF_SIZE = (0.4, 0.4, 0.02)


class Table(composer.Arena):
    """Table arena. Holds the global options (timestep, integrator) because only the root model
    of a composed MJCF tree may define them."""

    def _build(self, name: str = "table", timestep: float = 0.005, impratio: float = 1.0,
               noslip_iterations: int = 0) -> None:
        # Built in code rather than from composer's default arena XML: that one brings a skybox
        # texture and a large floor we do not need.
        root = mjcf.RootElement(model=name)
        # implicitfast integrates joint damping implicitly, which keeps the stiff position
        # servos of the gripper stable at a 5 ms step (a larger step means fewer substeps per
        # 0.1 s control step, which is most of our cost).
        root.option.timestep = timestep
        root.option.integrator = "implicitfast"
        root.option.cone = "elliptic"
        # Harder friction than normal impedance, and a slip-removing pass: see the tasks that
        # set them (a slowly carried object otherwise creeps out of a friction grasp).
        root.option.impratio = impratio
        root.option.noslip_iterations = noslip_iterations
        root.compiler.angle = "radian"
        root.visual.headlight.ambient = (0.4, 0.4, 0.4)
        root.asset.add(
            "texture", name="grid", type="2d", builtin="checker", width=256, height=256,
            rgb1=(0.55, 0.45, 0.35), rgb2=(0.5, 0.4, 0.3),
        )
        root.asset.add("material", name="wood", texture="grid", texrepeat=(4, 4))
        self.top = root.worldbody.add(
            "geom", name="top", type="box", size=TABLE_HALF_SIZE,
            pos=(0.0, 0.0, -TABLE_HALF_SIZE[2]), material="wood", friction=(0.8, 0.005, 0.0001),
        )
        root.worldbody.add("light", name="light", pos=(0.0, -0.4, 1.2), dir=(0.0, 0.3, -1.0))
        self._mjcf_root = root

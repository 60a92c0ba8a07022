"""A cube the gripper can pick up. Attached to the arena as a free body by the task; its
observables are its pose (`FreeBodyObservables`: position, orientation)."""

from dm_control import composer, mjcf

from pato_sim.entities.observables import FreeBodyObservables

BLOCK_HALF_SIZE = 0.025  # 5 cm cube
BLOCK_MASS = 0.1


class Block(composer.Entity):
    def _build(self, name: str, rgba: tuple[float, float, float, float]) -> None:
        self._mjcf_root = mjcf.RootElement(model=name)
        self.body = self._mjcf_root.worldbody.add("body", name="body")
        # condim 4 adds torsional friction so a block held by two pads does not spin about the
        # pad normal while being carried.
        self.geom = self.body.add(
            "geom", name="geom", type="box", size=(BLOCK_HALF_SIZE,) * 3, mass=BLOCK_MASS,
            rgba=rgba, friction=(1.0, 0.01, 0.0001), condim=4,
        )

    def _build_observables(self) -> FreeBodyObservables:
        return FreeBodyObservables(self)

    @property
    def mjcf_model(self) -> mjcf.RootElement:
        return self._mjcf_root

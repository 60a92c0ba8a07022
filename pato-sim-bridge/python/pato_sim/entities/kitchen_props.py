"""Kitchen props: the food (a free body the hand picks up), an open-top oven and a plate.

The oven is an open-top box (four walls on the table, no lid): the hand, which always points
down, lowers food into it from above. Its walls are low enough that the hand clears them while
carrying and wide enough apart that the open fingers do not touch them when releasing.

The food's observables are its pose (`FreeBodyObservables`: position, orientation).
"""

from dm_control import composer, mjcf

from pato_sim.entities.observables import FreeBodyObservables

# Food shapes (half sizes, metres): boxes, which neither roll away nor tip over easily when
# released. The meat is long along y so that the two fingers on one side of the Jaco hand
# (spread along y) both land on it; the vegetable is an upright block.
MEAT_HALF = (0.02, 0.035, 0.02)
VEG_HALF = (0.025, 0.025, 0.03)
FOOD_MASS = 0.1
FOOD_FRICTION = (1.5, 0.01, 0.0001)

OVEN_INNER_HALF = (0.12, 0.12)  # interior half size (x, y): room for the open Jaco fingers
OVEN_WALL = 0.006               # wall half thickness
OVEN_HEIGHT = 0.045             # wall height above the table
PLATE_RADIUS = 0.1
PLATE_HALF_HEIGHT = 0.006


class Food(composer.Entity):
    def _build(self, name: str, half_size: tuple[float, float, float],
               rgba: tuple[float, float, float, float]) -> None:
        self._mjcf_root = mjcf.RootElement(model=name)
        body = self._mjcf_root.worldbody.add("body", name="body")
        self.half_size = half_size
        # condim 4: torsional friction, so a pinched object does not spin about the grip axis.
        self.geom = body.add("geom", name="geom", type="box", size=half_size, mass=FOOD_MASS,
                             rgba=rgba, friction=FOOD_FRICTION, condim=4)

    def _build_observables(self) -> FreeBodyObservables:
        return FreeBodyObservables(self)

    @property
    def mjcf_model(self) -> mjcf.RootElement:
        return self._mjcf_root


class Oven(composer.Entity):
    def _build(self, name: str = "oven") -> None:
        self._mjcf_root = mjcf.RootElement(model=name)
        body = self._mjcf_root.worldbody.add("body", name="body")
        hx, hy = OVEN_INNER_HALF
        w, hz = OVEN_WALL, OVEN_HEIGHT / 2
        rgba = (0.25, 0.25, 0.28, 1)
        for i, (px, py, sx, sy) in enumerate((
                (hx + w, 0.0, w, hy + 2 * w), (-hx - w, 0.0, w, hy + 2 * w),
                (0.0, hy + w, hx, w), (0.0, -hy - w, hx, w))):
            body.add("geom", name=f"wall_{i}", type="box", size=(sx, sy, hz), pos=(px, py, hz),
                     rgba=rgba)
        # A thin heating plate on the floor, visual only (food rests on the table inside).
        body.add("geom", name="floor", type="box", size=(hx, hy, 0.001), pos=(0, 0, 0.001),
                 rgba=(0.6, 0.2, 0.1, 1), contype=0, conaffinity=0)

    @property
    def mjcf_model(self) -> mjcf.RootElement:
        return self._mjcf_root


class Plate(composer.Entity):
    def _build(self, name: str = "plate") -> None:
        self._mjcf_root = mjcf.RootElement(model=name)
        body = self._mjcf_root.worldbody.add("body", name="body")
        self.geom = body.add("geom", name="geom", type="cylinder",
                             size=(PLATE_RADIUS, PLATE_HALF_HEIGHT), pos=(0, 0, PLATE_HALF_HEIGHT),
                             rgba=(0.92, 0.92, 0.95, 1), friction=(1.0, 0.01, 0.0001))

    @property
    def mjcf_model(self) -> mjcf.RootElement:
        return self._mjcf_root

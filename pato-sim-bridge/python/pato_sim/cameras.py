"""Camera views of a scene for a person watching the robots: named MJCF cameras, rendered with
MuJoCo's offscreen renderer and encoded as JPEG by Pillow.

A renderer needs an OpenGL backend, which the worker only gets when started with
`MUJOCO_GL=egl` (or `osmesa`); `pato_sim` defaults to none, as nothing on the simulation's path
renders. A view can be rendered of a pose other than the worker's own state (a `qpos` from
another worker), into scratch data, so the worker's episode is never touched.

Shadows are off: with Mesa's software renderer the shadow pass was most of a frame's cost
(a 224x224 kitchen frame measured 87 ms with shadows and 13 ms without, on a 2-core machine).
"""

import io
import os

import mujoco
import numpy as np


class NoRenderer(RuntimeError):
    """The process has no OpenGL backend, or the scene has no such camera."""


def look_at(pos, target, up=(0.0, 0.0, 1.0)) -> tuple[float, ...]:
    """An MJCF camera's `xyaxes` so that a camera at `pos` looks at `target` with `up` upward in
    the image. (MuJoCo cameras look along their -z; x is the image's right, y its up.)"""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, float))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("a camera's up direction must not be along its view")
    right /= np.linalg.norm(right)
    image_up = np.cross(right, forward)
    return tuple(float(v) for v in (*right, *image_up))


def backend() -> str:
    """The OpenGL backend MuJoCo uses in this process ('disable' when none)."""
    return os.environ.get("MUJOCO_GL", "disable")


class Frames:
    """Renders a model's named cameras. One renderer per image size, made on first use."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData):
        self.model, self.data = model, data
        self.scratch = mujoco.MjData(model)
        self.renderers: dict[tuple[int, int], mujoco.Renderer] = {}

    def camera_id(self, name: str) -> int:
        """A camera by its name, or by its name inside an attached entity (`jaco_hand/wrist`)."""
        cam = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        if cam >= 0:
            return cam
        inside = [i for i in range(self.model.ncam) if self.model.camera(i).name.endswith("/" + name)]
        if len(inside) != 1:
            raise NoRenderer(f"no camera {name!r} in the scene")
        return inside[0]

    def pixels(self, cameras, width: int, height: int, qpos=None) -> list[np.ndarray]:
        """`height x width x 3` RGB arrays of each camera in `cameras`, of the worker's state
        or of `qpos`."""
        if backend() in ("disable", ""):
            raise NoRenderer("this worker was started without a renderer (MUJOCO_GL=disable); "
                             "start it with MUJOCO_GL=egl or osmesa to render cameras")
        ids = [self.camera_id(c) for c in cameras]
        data = self.data
        if qpos is not None:
            self.scratch.qpos[:] = qpos
            mujoco.mj_kinematics(self.model, self.scratch)
            mujoco.mj_camlight(self.model, self.scratch)
            data = self.scratch
        key = (width, height)
        if key not in self.renderers:
            self.renderers[key] = mujoco.Renderer(self.model, height, width)
        renderer = self.renderers[key]
        out = []
        for cam in ids:
            renderer.update_scene(data, camera=cam)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            out.append(renderer.render())
        return out

    def render(self, cameras, width: int, height: int, qpos=None, quality: int = 80) -> list[bytes]:
        """JPEG bytes of each camera in `cameras`, of the worker's state or of `qpos`."""
        # Pillow comes with the venv (imageio, which the Gymnasium adapter's extra installs).
        from PIL import Image

        out = []
        for pixels in self.pixels(cameras, width, height, qpos):
            buffer = io.BytesIO()
            Image.fromarray(pixels).save(buffer, format="JPEG", quality=quality)
            out.append(buffer.getvalue())
        return out

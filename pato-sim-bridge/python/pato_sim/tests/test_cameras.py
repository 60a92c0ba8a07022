"""Camera views over a real worker subprocess: started with MuJoCo's EGL backend, it renders each
environment's cameras as JPEG, of its own state or of another worker's pose; started without
one (the default), it refuses to render and says how to start it."""

import base64
import io
import json
import os
import subprocess
import sys
import unittest

import numpy as np
from PIL import Image

from pato_sim.cameras import look_at

PYTHON_DIR = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class Process:
    def __init__(self, env, gl, *args):
        environ = dict(os.environ, PYTHONPATH=PYTHON_DIR, MUJOCO_GL=gl)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "pato_sim.worker", "--env", env, "--seed", "0", *args],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, env=environ, cwd=PYTHON_DIR,
        )

    def send(self, msg):
        self.proc.stdin.write(json.dumps(msg) + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self):
        self.proc.kill()
        self.proc.wait(timeout=10)
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            f.close()


def pixels(b64):
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(b64))).convert("RGB"), dtype=np.float64)


class Cameras(unittest.TestCase):
    def test_each_environment_renders_its_cameras_of_its_state_and_of_a_pose(self):
        for env, cameras in (("blocks", ["front", "wrist", "top"]), ("kitchen", ["front", "wrist"])):
            with self.subTest(env=env):
                worker, posed = Process(env, "egl"), Process(env, "egl", "--with-pose")
                try:
                    views = worker.send({"type": "hello", "protocol": 1})["views"]
                    self.assertEqual(views["cameras"], cameras)
                    first = worker.send({"type": "render", "cameras": cameras, "width": 224, "height": 224})
                    self.assertEqual(first["type"], "frames", first)
                    self.assertEqual(len(first["frames"]), len(cameras))
                    for frame in first["frames"]:
                        image = Image.open(io.BytesIO(base64.b64decode(frame)))
                        self.assertEqual((image.format, image.size), ("JPEG", (224, 224)))
                        self.assertGreater(pixels(frame).std(), 10.0, "an image of a scene, not a blank")
                    # The other worker moves its arm up for 10 steps; its pose, rendered here,
                    # changes this worker's views, and this worker's own state is unchanged.
                    posed.send({"type": "hello", "protocol": 1})
                    for _ in range(10):
                        moved = posed.send({"type": "step", "action": [0.0, 0.0, 0.02, 0.0]})
                    self.assertEqual(len(moved["pose"]), views["pose_size"])
                    there = worker.send({"type": "render", "cameras": cameras, "width": 224, "height": 224, "pose": moved["pose"]})
                    change = np.abs(pixels(there["frames"][0]) - pixels(first["frames"][0])).mean()
                    self.assertGreater(change, 0.5, "the front view shows the arm where the pose has it")
                    again = worker.send({"type": "render", "cameras": cameras, "width": 224, "height": 224})
                    self.assertLess(np.abs(pixels(again["frames"][0]) - pixels(first["frames"][0])).mean(), 0.5)
                    small = worker.send({"type": "render", "cameras": ["front"], "width": 96, "height": 64})
                    self.assertEqual(Image.open(io.BytesIO(base64.b64decode(small["frames"][0]))).size, (96, 64))
                finally:
                    worker.close()
                    posed.close()

    def test_bad_render_requests_are_refused_by_name(self):
        worker = Process("blocks", "egl")
        try:
            worker.send({"type": "hello", "protocol": 1})
            for request, words in (
                ({"cameras": ["side"], "width": 64, "height": 64}, "no camera 'side'"),
                ({"cameras": [], "width": 64, "height": 64}, "non-empty list"),
                ({"cameras": ["front"], "width": 8, "height": 64}, "'width' must be an integer from 16"),
                ({"cameras": ["front"], "width": 64, "height": 1e9}, "'height'"),
                ({"cameras": ["front"], "width": 64, "height": 64, "pose": [0.0]}, "'pose' has 1 values"),
                ({"cameras": ["front"], "width": 64, "height": 64, "pose": ["x"]}, "pose[0] must be a number"),
            ):
                answer = worker.send({"type": "render", **request})
                self.assertEqual(answer["type"], "error", answer)
                self.assertIn(words, answer["message"])
            self.assertEqual(worker.send({"type": "get_state"})["type"], "state", "the worker serves on")
        finally:
            worker.close()

    def test_a_worker_without_a_renderer_says_how_to_start_one(self):
        worker = Process("blocks", "disable")
        try:
            answer = worker.send({"type": "render", "cameras": ["front"], "width": 64, "height": 64})
            self.assertEqual(answer["type"], "error", answer)
            self.assertIn("MUJOCO_GL=egl", answer["message"])
        finally:
            worker.close()

    def test_look_at_points_the_camera_at_the_target(self):
        # MuJoCo cameras look along -z of their frame: z = x cross y must point away from the target.
        pos, target = np.array([0.3, -0.7, 0.45]), np.array([0.0, 0.1, 0.0])
        axes = np.array(look_at(pos, target)).reshape(2, 3)
        z = np.cross(axes[0], axes[1])
        forward = (target - pos) / np.linalg.norm(target - pos)
        np.testing.assert_allclose(-z, forward, atol=1e-12)
        self.assertAlmostEqual(axes[0] @ axes[1], 0.0)
        with self.assertRaises(ValueError):
            look_at((0, 0, 1), (0, 0, 0), up=(0, 0, 1))


if __name__ == "__main__":
    unittest.main()


class Recording(unittest.TestCase):
    """An episode's camera frames written as LeRobot's writer writes a video feature."""

    def test_an_episodes_poses_become_an_av1_video_with_its_statistics(self):
        import tempfile

        import av

        worker = Process("kitchen", "egl", "--with-pose")
        try:
            worker.send({"type": "hello", "protocol": 1})
            poses = [worker.send({"type": "reset", "seed": 3, "task": None, "perturb": False})["pose"]]
            for _ in range(5):
                poses.append(worker.send({"type": "step", "action": [0.02, 0.0, 0.01, -1.0]})["pose"])
            with tempfile.TemporaryDirectory() as d:
                path = os.path.join(d, "front.mp4")
                video = worker.send({"type": "encode_video", "camera": "front", "width": 96, "height": 64,
                                     "fps": 10, "poses": poses, "path": path})
                self.assertEqual((video["type"], video["frames"]), ("video", 6), video)
                with av.open(path) as container:
                    stream = container.streams.video[0]
                    self.assertEqual(stream.codec_context.name in ("libdav1d", "av1", "libaom-av1"), True, stream.codec_context.name)
                    decoded = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
                self.assertEqual([f.shape for f in decoded], [(64, 96, 3)] * 6)
                # The arm moved: the last frame is not the first.
                self.assertGreater(np.abs(decoded[-1].astype(float) - decoded[0].astype(float)).mean(), 0.1)
                stats = video["stats"]
                self.assertEqual(stats["count"], 6)
                for key in ("min", "max", "mean", "std", "q01", "q50", "q99"):
                    self.assertEqual(len(stats[key]), 3, key)
                    self.assertTrue(all(0.0 <= v <= 1.0 for v in stats[key]), (key, stats[key]))
                # A pose of another environment, an odd side and a relative path are refused.
                for bad, words in ((dict(poses=[[0.0]]), "poses[0] has 1 values"), (dict(width=95), "even integer"),
                                   (dict(path="front.mp4"), "absolute path"), (dict(camera="top"), "no camera 'top'")):
                    request = {"type": "encode_video", "camera": "front", "width": 96, "height": 64, "fps": 10,
                               "poses": poses, "path": path, **bad}
                    answer = worker.send(request)
                    self.assertEqual(answer["type"], "error", answer)
                    self.assertIn(words, answer["message"])
        finally:
            worker.close()

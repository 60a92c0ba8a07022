"""Camera frames recorded into a dataset, as LeRobot's own writer stores them: one camera's
frames of one episode rendered from the episode's poses (each frame's joint positions) and
encoded as a video feature, AV1 (SVT-AV1) in yuv420p in an MP4 container with a keyframe every
2 frames and CRF 30, the settings of LeRobot v3's `encode_video_frames`. The encoder is PyAV's
(LeRobot's own decoder and encoder library), whose wheels bundle FFmpeg with SVT-AV1.

The frames never cross the pipe: the client sends the poses and the path, and gets back what
LeRobot keeps per episode of a video feature: its statistics per channel (pixel values in
[0, 1], over a sample of the frames, as LeRobot samples them) and the time it took.
"""

import os
import time
from fractions import Fraction

import numpy as np

from pato_sim.cameras import Frames

# LeRobot v3's video settings (lerobot.datasets.video_utils.encode_video_frames).
CODEC, CODEC_NAME, PIX_FMT, GOP, CRF = "libsvtav1", "av1", "yuv420p", 2, 30
# The frames the statistics are computed over, at most (LeRobot samples an episode's too), and
# the stride they are subsampled by within a frame.
STATS_FRAMES, STATS_STRIDE = 100, 4
QUANTILES = (("q01", 0.01), ("q10", 0.10), ("q50", 0.50), ("q90", 0.90), ("q99", 0.99))


def channel_stats(sample: np.ndarray) -> dict:
    """`sample`: `[n, h, w, 3]` uint8. Per channel, in [0, 1]: LeRobot's image statistics."""
    values = sample.reshape(-1, 3).astype(np.float64) / 255.0
    out = {
        "min": values.min(axis=0).tolist(), "max": values.max(axis=0).tolist(),
        "mean": values.mean(axis=0).tolist(), "std": values.std(axis=0).tolist(),
        "count": int(sample.shape[0]),
    }
    for name, q in QUANTILES:
        out[name] = np.quantile(values, q, axis=0).tolist()
    return out


def encode_video(frames: Frames, camera: str, width: int, height: int, fps: float, poses, path: str) -> dict:
    """Renders `camera` at each pose of `poses` and writes them as one video at `path`."""
    import av  # only a recording needs it

    # SVT-AV1 prints its configuration on every stream it opens; errors only.
    os.environ.setdefault("SVT_LOG", "1")
    render_seconds = encode_seconds = 0.0
    keep = set(np.linspace(0, len(poses) - 1, min(len(poses), STATS_FRAMES)).round().astype(int).tolist())
    sample = []
    with av.open(path, "w", format="mp4") as container:
        rate = int(fps) if float(fps).is_integer() else Fraction(fps).limit_denominator(1000)
        stream = container.add_stream(CODEC, rate=rate, options={"g": str(GOP), "crf": str(CRF)})
        stream.width, stream.height, stream.pix_fmt = width, height, PIX_FMT
        for i, pose in enumerate(poses):
            start = time.perf_counter()
            (pixels,) = frames.pixels([camera], width, height, pose)
            render_seconds += time.perf_counter() - start
            if i in keep:
                sample.append(pixels[::STATS_STRIDE, ::STATS_STRIDE])
            start = time.perf_counter()
            for packet in stream.encode(av.VideoFrame.from_ndarray(pixels, format="rgb24")):
                container.mux(packet)
            encode_seconds += time.perf_counter() - start
        start = time.perf_counter()
        for packet in stream.encode():
            container.mux(packet)
        encode_seconds += time.perf_counter() - start
    return {"frames": len(poses), "render_seconds": render_seconds, "encode_seconds": encode_seconds,
            "stats": channel_stats(np.stack(sample))}

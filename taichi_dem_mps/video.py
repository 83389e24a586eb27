"""Video output: MP4 (H.264 through imageio-ffmpeg) and a smaller GIF, written side by side.

Frames are sampled in simulated time (``frame_times``), not per solver step, so a video plays at a
known speed whatever the time step.
"""

import math
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
from PIL import Image

from . import affinity
from .outputs import whole_name, written_whole

MP4_CRF = 20  # x264 constant quality: visually clean particle edges at modest size
GIF_MAX_FPS = 15  # GIFs keep every k-th frame so they stay small; browsers clamp faster ones
# GIF frames are scaled down to this width: a landslide's 1280 px frame at 480 px was 114 px tall
# and its time stamp unreadable; at 960 px it reads, and 2.5 s at 12 fps stays near 1 MB.
GIF_MAX_WIDTH = 960


def frame_times(t_end, fps, speed=1.0):
    """Simulated times (s) of the frames of a video at ``fps`` frames per second of playback
    covering [0, t_end]; ``speed`` is simulated seconds per playback second (0.5: slow motion)."""
    if t_end < 0 or fps <= 0 or speed <= 0:
        raise ValueError("need t_end >= 0, fps > 0 and speed > 0")
    dt = speed / fps
    # the tolerance keeps t_end itself when it falls on a frame despite round-off
    n = int(math.floor(t_end / dt + 1e-9)) + 1
    return np.arange(n) * dt


class VideoWriter:
    """Context manager writing ``out_dir/name.mp4`` and/or ``out_dir/name.gif``.

    ``append`` takes (H, W, 3) uint8 frames of one size. ``close`` (also run on leaving the
    with-block, exception or not) finishes every file so what was appended so far plays back.
    Files appear under their names once closed (the MP4 grows under a hidden temporary name:
    a disk that fills leaves no truncated video named as a finished one); a writer closed with
    no frames writes nothing.
    """

    def __init__(self, out_dir, name, fps=30, formats=("mp4", "gif"), gif_max_width=GIF_MAX_WIDTH):
        unknown = set(formats) - {"mp4", "gif"}
        if unknown or not formats:
            raise ValueError(f"formats must be drawn from ('mp4', 'gif'), got {formats!r}")
        self.fps = float(fps)
        self.formats = tuple(formats)
        self.gif_max_width = int(gif_max_width)
        self.gif_step = max(1, math.ceil(self.fps / GIF_MAX_FPS))
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        self.paths = {fmt: out_dir / f"{name}.{fmt}" for fmt in self.formats}
        self.n_frames = 0
        self._size = None
        self._mp4 = None
        self._gif_frames = []
        self._closed = False

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close()
        return False

    def append(self, frame):
        if self._closed:
            raise RuntimeError("VideoWriter is closed")
        frame = _as_rgb8(frame)
        if self._size is None:
            self._size = frame.shape[:2]
        elif frame.shape[:2] != self._size:
            raise ValueError(f"frame size {frame.shape[:2]} differs from the first {self._size}")
        if "mp4" in self.formats:
            self._append_mp4(frame)
        if "gif" in self.formats and self.n_frames % self.gif_step == 0:
            self._gif_frames.append(_gif_frame(frame, self.gif_max_width))
        self.n_frames += 1

    def replay(self, path, n):
        """Append the first n frames of an earlier MP4 (a resumed run carries its interrupted
        part over this way: an MP4 cannot be appended to in place, so those frames are decoded
        and encoded again, once more through x264 at MP4_CRF)."""
        reader = imageio.get_reader(path, format="FFMPEG")
        try:
            copied = 0
            for frame in reader:
                if copied == n:
                    break
                self.append(frame)
                copied += 1
        finally:
            reader.close()
        if copied < n:
            raise ValueError(f"{path} holds {copied} frames, fewer than the {n} expected")

    def close(self):
        if self._closed:
            return
        self._closed = True
        try:
            if self._mp4 is not None:
                with written_whole(self.paths["mp4"]):  # the writer's file is whole_name's
                    self._mp4.close()
            if self._gif_frames:
                self._write_gif()
        finally:
            self._gif_frames = []

    def _append_mp4(self, frame):
        if self._mp4 is not None:
            self._mp4.append_data(_pad_to_even(frame))
            return
        # ffmpeg starts with the first frame, free of the core a one-thread run keeps to
        with affinity.unpinned():
            self._mp4 = imageio.get_writer(
                whole_name(self.paths["mp4"]), format="FFMPEG", mode="I", fps=self.fps, codec="libx264",
                pixelformat="yuv420p", quality=None, output_params=["-crf", str(MP4_CRF)],
                macro_block_size=1, ffmpeg_log_level="error")
            self._mp4.append_data(_pad_to_even(frame))

    def _write_gif(self):
        first, *rest = self._gif_frames
        with written_whole(self.paths["gif"]) as tmp:
            first.save(tmp, save_all=True, append_images=rest, loop=0,
                       duration=gif_durations_ms(len(self._gif_frames), self.gif_step / self.fps),
                       disposal=1)


def gif_durations_ms(n, frame_dt):
    """Per-frame GIF delays (ms, multiples of 10 because GIF counts centiseconds) whose running
    sum tracks n * frame_dt, so playback speed is right on average (30 fps every other frame:
    60, 70, 70, ... rather than 70 throughout, which would play 5 % slow)."""
    ends = np.round(np.arange(1, n + 1) * frame_dt * 100.0).astype(np.int64)
    return [int(10 * d) for d in np.diff(ends, prepend=0)]


def _as_rgb8(frame):
    frame = np.asarray(frame)
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"frames must be (H, W, 3) uint8, got {frame.dtype} {frame.shape}")
    return frame


def _pad_to_even(frame):
    """yuv420p needs even sides; repeat the last row/column rather than rescale the frame."""
    h, w = frame.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return frame
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def _gif_frame(frame, max_width):
    """Downscaled, palette-quantised copy (quantised now so the held frames cost 1 byte/pixel).
    Pillow's fast octree: 1.9 ms a landslide frame (960 x 228) against median cut's 17 ms, 1.2 s
    over a 5 s run's 75 GIF frames; mean error 0.49 of 255 on that frame (tests/test_render.py
    holds it to its frame's colours)."""
    image = Image.fromarray(frame)
    if image.width > max_width:
        height = max(1, round(image.height * max_width / image.width))
        image = image.resize((max_width, height), Image.Resampling.LANCZOS)
    return image.quantize(colors=256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)

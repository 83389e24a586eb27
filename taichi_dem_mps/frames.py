"""The pictures a run makes: video frames (and the VTK files written at their times) and the
snapshots the scene file asks for, all drawn by render_frame.

Taichi, the renderers and the image writers are imported where a picture is made, so the
command line can refuse a bad flag without loading them.
"""

import math
import os

from .config import ConfigError
from .outputs import written_whole


def frame_size(view, width=960):
    """(W, H) pixels for a view: 960 wide, tall enough for its aspect plus the time stamp,
    a multiple of 16 (what video encoders want) and at least 240."""
    (x0, x1), (y0, y1) = view
    if (x1 - x0) / (y1 - y0) > 3:
        width = 1280
    height = width * (y1 - y0) / (x1 - x0) + 48
    return width, int(max(240, min(width, 16 * math.ceil(height / 16))))


def open_discs(renderer):
    """render_frame's disc drawing for --renderer: None for numpy, or GGUI's, which looks for a
    Vulkan device now (VulkanMissing if none), before the run builds or writes anything."""
    if renderer == "numpy":
        return None
    from .render_ggui import GGUIDiscs
    return GGUIDiscs()


def open_vtk(folder, name):
    """The ParaView series written at the frame times, in ``folder/vtk/``."""
    from .vtk import VTKSeries
    (folder / "vtk").mkdir(exist_ok=True)
    return VTKSeries(folder / "vtk", name)


class Frames:
    """Outputs sampled in simulated time at the frame rate: video frames and/or VTK files."""

    def __init__(self, writer, vtk, view, l0, gauges=(), discs=None):
        self.writer = writer
        self.vtk = vtk
        self.view = view
        self.l0 = l0
        self.gauges = gauges
        self.discs = discs  # render_frame's disc drawing (None: numpy)

    def render(self, t, snap):
        from .render import render_frame
        if self.writer is not None:
            self.writer.append(render_frame(snap, self.view, t=t, size=frame_size(self.view), l0=self.l0,
                                            gauges=self.gauges, discs=self.discs))
        if self.vtk is not None:
            self.vtk.write(t, snap)

    def state(self):
        return {"video_frames": self.writer.n_frames if self.writer is not None else 0,
                "vtk_files": list(self.vtk.files) if self.vtk is not None else []}

    def resume(self, state, folder, name):
        """Carry on from a checkpoint's ``state``: the video frames written up to it go into the
        new video first (the interrupted MP4 is moved aside while it is read, so a resume that
        is itself interrupted finds it again), and the VTK index keeps its files."""
        if self.vtk is not None:
            self.vtk.files = list(state["vtk_files"])
        if self.writer is None or not state["video_frames"]:
            return
        old, aside = folder / f"{name}.mp4", folder / f"{name}.interrupted.mp4"
        try:
            if not aside.exists():
                os.replace(old, aside)
            self.writer.replay(aside, state["video_frames"])
        except (OSError, RuntimeError, ValueError) as err:
            raise ConfigError(f"--resume: cannot carry the partial video over ({err}); "
                              f"start over with --force") from None
        aside.unlink()


def snapshot_name(t):
    return f"snapshot_{t:.2f}s.png"


class Snapshots:
    """PNG pictures of the scene at the times the scene file asks for (``output.snapshots``),
    named by the time asked for, stamped with the time of the step that reached it."""

    def __init__(self, folder, view, l0, gauges=(), discs=None):
        self.folder = folder
        self.view = view
        self.l0 = l0
        self.gauges = gauges
        self.discs = discs

    def write(self, t_asked, t, snap):
        import imageio.v3 as iio
        from .render import render_frame
        frame = render_frame(snap, self.view, t=t, size=frame_size(self.view, 1600), l0=self.l0,
                             gauges=self.gauges, discs=self.discs)
        with written_whole(self.folder / snapshot_name(t_asked)) as tmp:
            iio.imwrite(tmp, frame)

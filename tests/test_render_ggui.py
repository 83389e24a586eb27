"""The GGUI offscreen renderer (render_ggui.GGUIDiscs): the kind colours where the particles are,
the requested size, repeatable pixels, the numpy renderer's viewport, and a scene run that draws
its video with it and no X display. Needs a Vulkan device (.ci/run installs Mesa's CPU one);
without one these tests fail, as they should on CI.

Tolerance: GGUI's circles are drawn by the Vulkan driver, which may smooth (antialias) a disc's
edge pixels; pixels well inside a disc are the disc's colour, give or take the one rounding from
the float colour GGUI takes to the 8-bit image (1 level). So colours are read at particle
centres to +-1 level, and pixels that differ from numpy's frame must lie on a disc edge (Mesa's
lavapipe gives numpy's pixels exactly: no pixel differs in these frames)."""

import os
import subprocess
import sys
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest

from taichi_dem_mps import runtime
from taichi_dem_mps.particles import DUMMY, SEDIMENT, WALL, WATER
from taichi_dem_mps.render import BACKGROUND, KIND_COLORS, body_color, render_frame, viewport_for
from taichi_dem_mps.render_ggui import GGUIDiscs
from taichi_dem_mps.scene import EXIT_NO_DEVICE

from test_render import BODY_ID, L0, SIZE, VIEW, _scene

# ggui, a module fixture, holds one GGUI window for every test (tests/conftest.py).
KEEPS_TAICHI_FIELDS = True

REPO = Path(__file__).resolve().parent.parent
COLOUR_TOLERANCE = 1  # 8-bit levels: the float -> 8-bit rounding (see the module docstring)


@pytest.fixture(scope="module")
def ggui():
    runtime.init("cpu", "float32", threads=1)
    discs = GGUIDiscs()
    yield discs
    discs.close()


def _pixel(frame, point, size=SIZE):
    col, row = viewport_for(VIEW, size).to_pixel(point)
    return frame[int(np.floor(row)), int(np.floor(col))].astype(int)


def _assert_colour(frame, point, rgb):
    assert np.abs(_pixel(frame, point) - rgb).max() <= COLOUR_TOLERANCE, (point, rgb)


def _disc_edges(frame):
    """Pixels whose 3 x 3 neighbourhood holds more than one colour."""
    padded = np.pad(frame.astype(int), ((1, 1), (1, 1), (0, 0)), mode="edge")
    h, w = frame.shape[:2]
    edge = np.zeros((h, w), dtype=bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            edge |= np.any(padded[1 + dr:1 + dr + h, 1 + dc:1 + dc + w] != frame, axis=-1)
    return edge


@pytest.mark.parametrize("size", [SIZE, (320, 180)])
def test_frame_has_the_requested_size(ggui, size):
    frame = render_frame(_scene(), VIEW, t=0.3, size=size, l0=L0, discs=ggui)
    assert frame.shape == (size[1], size[0], 3) and frame.dtype == np.uint8


def test_kind_colours_at_particle_positions(ggui):
    frame = render_frame(_scene(), VIEW, size=SIZE, l0=L0, discs=ggui)
    _assert_colour(frame, (0.10, 0.08), KIND_COLORS[WATER])  # not hidden by the removed one
    _assert_colour(frame, (0.32, 0.06), KIND_COLORS[SEDIMENT])
    _assert_colour(frame, (0.20, -0.01), KIND_COLORS[WALL])
    _assert_colour(frame, (0.20, -0.02), KIND_COLORS[DUMMY])
    _assert_colour(frame, (0.46, 0.11), body_color(BODY_ID))  # an interior member of the body
    _assert_colour(frame, (0.40, 0.25), BACKGROUND)  # removed: not drawn
    _assert_colour(frame, (0.20, 0.25), BACKGROUND)  # empty space


def test_same_state_renders_identical_pixels(ggui):
    kwargs = dict(t=0.3, size=SIZE, l0=L0, gauges=(0.2, (0.5, "G2")), discs=ggui)
    for color_by in ("kind", "speed", "pressure"):
        a = render_frame(_scene(), VIEW, color_by=color_by, **kwargs)
        b = render_frame(_scene(), VIEW, color_by=color_by, **kwargs)
        assert np.array_equal(a, b), color_by


@pytest.mark.parametrize("color_by", ["kind", "speed"])
def test_frames_match_the_numpy_renderer_but_at_disc_edges(ggui, color_by):
    """Same viewport, disc sizes, layer order, outlines, markers and labels: only a disc's edge
    pixels may differ. The scene is shifted by a fraction of a pixel so that disc centres do not
    sit on pixel corners."""
    snap = _scene()
    snap["x"] = snap["x"] + 0.37 / viewport_for(VIEW, SIZE).scale
    kwargs = dict(t=0.3, size=SIZE, l0=L0, gauges=(0.2,), color_by=color_by)
    numpy_frame = render_frame(snap, VIEW, **kwargs)
    ggui_frame = render_frame(snap, VIEW, discs=ggui, **kwargs)
    differ = np.any(np.abs(ggui_frame.astype(int) - numpy_frame) > COLOUR_TOLERANCE, axis=-1)
    assert not (differ & ~_disc_edges(numpy_frame)).any()
    assert differ.mean() < 0.01


def test_particles_outside_the_view_are_clipped(ggui):
    snap = _scene()
    snap["x"] = snap["x"] + np.array([0.4, 0.0])  # push the right-hand part past xmax
    frame = render_frame(snap, VIEW, size=SIZE, l0=L0, discs=ggui)
    vp = viewport_for(VIEW, SIZE)
    assert np.all(frame[:, vp.left + vp.width + 1:] == BACKGROUND)
    assert np.any(frame[vp.top:vp.top + vp.height, vp.left + vp.width - 20:vp.left + vp.width]
                  != BACKGROUND)  # drawn up to the view's edge


def _run_scene(out, renderer, env):
    return subprocess.run([sys.executable, "-m", "taichi_dem_mps.scene", "drop_test", "--duration",
                           "0.1", "--threads", "1", "--quiet", "--renderer", renderer, "--out",
                           str(out)], env={**env, "PYTHONPATH": str(REPO)}, capture_output=True,
                          text=True, timeout=300)


def _env_without_display():
    return {k: v for k, v in os.environ.items() if k != "DISPLAY"}


def test_a_scene_run_draws_its_video_with_ggui_and_no_display(tmp_path):
    """A subprocess each (Taichi restarts for the run's own precision, which would take the
    fixture's windows with it), with DISPLAY unset: a hidden GGUI window needs no X server."""
    env = _env_without_display()
    runs = {}
    for renderer in ("numpy", "ggui"):
        result = _run_scene(tmp_path / renderer, renderer, env)
        assert result.returncode == 0, result.stderr[-3000:]
        runs[renderer] = imageio.mimread(tmp_path / renderer / "drop_test.mp4", format="FFMPEG")
    assert len(runs["ggui"]) == len(runs["numpy"]) == 4  # 0.1 s at 30 frames/s
    for a, b in zip(runs["ggui"], runs["numpy"]):
        assert a.shape == b.shape
        # through x264 either way; edge differences are a few pixels, a wrong frame far more
        assert np.mean(np.abs(a.astype(int) - b) > 30) < 0.01


def test_without_vulkan_a_ggui_run_says_what_to_install_and_writes_nothing(tmp_path):
    nowhere = "/nonexistent/icd.json"  # the Vulkan loader finds no driver
    env = {**_env_without_display(), "VK_ICD_FILENAMES": nowhere, "VK_DRIVER_FILES": nowhere}
    result = _run_scene(tmp_path / "out", "ggui", env)
    assert result.returncode == EXIT_NO_DEVICE
    errors = result.stderr.strip().splitlines()
    assert len(errors) == 1 and errors[0].startswith("error: ")
    assert "apt-get install mesa-vulkan-drivers" in errors[0] and "--renderer numpy" in errors[0]
    assert "Traceback" not in result.stderr + result.stdout
    assert not (tmp_path / "out").exists() and not (tmp_path / ".out.partial").exists()

"""Renderer and video writer: pixels where the particles are, and videos that decode back."""

import imageio.v2 as imageio
import numpy as np
import pytest
from PIL import Image

from taichi_dem_mps.particles import BODY, DUMMY, REMOVED, SEDIMENT, WALL, WATER
from taichi_dem_mps.render import (BACKGROUND, KIND_COLORS, body_color, estimate_spacing,
                                   render_frame, viewport_for)
from taichi_dem_mps.video import VideoWriter, _gif_frame, frame_times, gif_durations_ms

L0 = 0.01
VIEW = ((-0.05, 0.65), (-0.05, 0.35))
SIZE = (700, 400)
BODY_ID = 3


def _lattice(x0, y0, nx, ny):
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    return np.c_[x0 + i.ravel() * L0, y0 + j.ravel() * L0]


def _scene():
    """Water block, a wall row over a dummy row, a sediment patch and one 4 x 3 body, far enough
    apart that their discs do not touch, and two removed particles: one alone, one parked on a
    water particle (as a removed gate's particles may be)."""
    parts = [
        (_lattice(0.0, -0.02, 60, 1), DUMMY, -1),
        (_lattice(0.0, -0.01, 60, 1), WALL, -1),
        (_lattice(0.05, 0.05, 10, 8), WATER, -1),
        (_lattice(0.30, 0.05, 6, 4), SEDIMENT, -1),
        (_lattice(0.45, 0.10, 4, 3), BODY, BODY_ID),
        (np.array([[0.40, 0.25], [0.10, 0.08]]), REMOVED, -1),
    ]
    x = np.concatenate([p for p, _, _ in parts])
    kind = np.concatenate([np.full(len(p), k, np.int32) for p, k, _ in parts])
    body = np.concatenate([np.full(len(p), b, np.int32) for p, _, b in parts])
    v = np.zeros_like(x)
    moving = np.isin(kind, (WATER, SEDIMENT, BODY))
    v[moving, 0] = 0.1 + 2.0 * x[moving, 1]  # a shear profile, so speeds differ with height
    p = np.where(kind <= WALL, 1000.0 * 9.81 * np.clip(0.15 - x[:, 1], 0.0, None), 0.0)
    return {"x": x, "v": v, "p": p, "kind": kind, "body": body}


def _pixel(frame, point, size=SIZE, color_by="kind"):
    col, row = viewport_for(VIEW, size, color_by).to_pixel(point)
    return tuple(int(c) for c in frame[int(np.floor(row)), int(np.floor(col))])


def _first(snap, kind):
    return snap["x"][np.flatnonzero(snap["kind"] == kind)[0]]


def test_frame_has_requested_size_and_dtype():
    frame = render_frame(_scene(), VIEW, t=0.3, size=SIZE, l0=L0)
    assert frame.shape == (SIZE[1], SIZE[0], 3)
    assert frame.dtype == np.uint8


def test_kind_colours_at_particle_positions():
    snap = _scene()
    frame = render_frame(snap, VIEW, size=SIZE, l0=L0)
    assert _pixel(frame, (0.10, 0.08)) == KIND_COLORS[WATER]  # not hidden by the removed one
    assert _pixel(frame, (0.32, 0.06)) == KIND_COLORS[SEDIMENT]
    assert _pixel(frame, (0.20, -0.01)) == KIND_COLORS[WALL]
    assert _pixel(frame, (0.20, -0.02)) == KIND_COLORS[DUMMY]
    # an interior member of the 4 x 3 body (second column, middle row)
    assert _pixel(frame, (0.46, 0.11)) == body_color(BODY_ID)
    assert _pixel(frame, (0.40, 0.25)) == BACKGROUND  # removed: not drawn
    assert _pixel(frame, (0.20, 0.25)) == BACKGROUND  # empty space


def test_body_is_outlined_darker():
    snap = _scene()
    frame = render_frame(snap, VIEW, size=SIZE, l0=L0)
    vp = viewport_for(VIEW, SIZE)
    col, row = vp.to_pixel((0.45, 0.11))  # left column, middle row of the body
    line = frame[int(row), int(col) - int(vp.scale * L0): int(col) + 1].astype(int)
    is_body_edge = np.any(line != BACKGROUND, axis=1)
    edge = line[np.argmax(is_body_edge)]  # first non-background pixel coming from the left
    assert edge.sum() < 0.8 * sum(body_color(BODY_ID))


def test_distinct_bodies_get_distinct_deterministic_shades():
    assert body_color(0) != body_color(1)
    assert body_color(5) == body_color(5)


def test_same_state_renders_identical_pixels():
    kwargs = dict(t=0.3, size=SIZE, l0=L0, gauges=(0.2, (0.5, "G2")))
    for color_by in ("kind", "speed", "pressure"):
        a = render_frame(_scene(), VIEW, color_by=color_by, **kwargs)
        b = render_frame(_scene(), VIEW, color_by=color_by, **kwargs)
        assert np.array_equal(a, b), color_by


def test_speed_colours_moving_particles_but_not_walls():
    snap = _scene()
    by_kind = render_frame(snap, VIEW, size=SIZE, l0=L0, color_by="speed")
    plain = render_frame(snap, VIEW, size=SIZE, l0=L0)
    low, high = (0.10, 0.05), (0.10, 0.12)  # bottom and top of the sheared water block
    assert _pixel(by_kind, low, color_by="speed") != KIND_COLORS[WATER]
    assert _pixel(by_kind, low, color_by="speed") != _pixel(by_kind, high, color_by="speed")
    assert _pixel(by_kind, (0.32, 0.06), color_by="speed") != KIND_COLORS[SEDIMENT]
    assert _pixel(by_kind, (0.20, -0.01), color_by="speed") == KIND_COLORS[WALL]
    assert _pixel(by_kind, (0.20, -0.02), color_by="speed") == KIND_COLORS[DUMMY]
    assert _pixel(plain, low) == KIND_COLORS[WATER]


def test_colour_bar_is_drawn_right_of_the_view():
    snap = _scene()
    frame = render_frame(snap, VIEW, size=SIZE, l0=L0, color_by="pressure")
    vp = viewport_for(VIEW, SIZE, "pressure")
    margin = frame[vp.top:vp.top + vp.height, vp.left + vp.width + 2:]
    colourful = np.ptp(margin.astype(int), axis=-1) > 60  # saturated: the colormap, not text
    assert colourful.sum() > vp.height * 5


def test_view_aspect_is_preserved():
    vp = viewport_for(VIEW, (1280, 300))
    (xmin, xmax), (ymin, ymax) = VIEW
    assert vp.width / vp.height == pytest.approx((xmax - xmin) / (ymax - ymin), rel=0.02)
    assert vp.left + vp.width <= 1280 and vp.top + vp.height <= 300


def test_particles_outside_the_view_are_clipped():
    snap = _scene()
    snap["x"] = snap["x"] + np.array([0.4, 0.0])  # push the right-hand part past xmax
    frame = render_frame(snap, VIEW, size=SIZE, l0=L0)
    vp = viewport_for(VIEW, SIZE)
    right_margin = frame[:, vp.left + vp.width + 1:]
    assert np.all(right_margin == BACKGROUND)


def test_time_stamp_and_gauge_marker_are_drawn():
    snap = _scene()
    bare = render_frame(snap, VIEW, size=SIZE, l0=L0)
    marked = render_frame(snap, VIEW, t=0.3, size=SIZE, l0=L0, gauges=(0.25,))
    vp = viewport_for(VIEW, SIZE)
    assert not np.array_equal(bare[:vp.top, :vp.left + 120], marked[:vp.top, :vp.left + 120])
    col = int(np.floor(vp.to_pixel((0.25, 0.0))[0]))
    column = marked[vp.top:vp.top + vp.height, col].astype(int)
    dashed = np.all(column == column[0], axis=1)  # the dash colour, with gaps between
    assert 0.4 < dashed.mean() < 0.9


def test_spacing_estimate_recovers_l0():
    assert estimate_spacing(_scene()["x"]) == pytest.approx(L0, rel=1e-9)


def _frames(n, size=(66, 50)):
    """Distinct frames (a moving bar), so no encoder can merge neighbours as duplicates."""
    w, h = size
    frames = []
    for i in range(n):
        f = np.full((h, w, 3), 230, np.uint8)
        f[:, (3 * i) % w: (3 * i) % w + 4] = (200, 30, 30)
        frames.append(f)
    return frames


def _mp4_info(path):
    reader = imageio.get_reader(path, format="FFMPEG")
    try:
        meta = reader.get_meta_data()
        return reader.count_frames(), meta["size"], meta["fps"], reader.get_data(0).shape
    finally:
        reader.close()


def test_mp4_and_gif_decode_with_expected_frames_size_and_rate(tmp_path):
    n, fps = 9, 30
    with VideoWriter(tmp_path, "clip", fps=fps, gif_max_width=40) as writer:
        for f in _frames(n):
            writer.append(f)
    count, size, rate, shape = _mp4_info(tmp_path / "clip.mp4")
    assert (count, size, rate, shape) == (n, (66, 50), fps, (50, 66, 3))

    gif = imageio.mimread(tmp_path / "clip.gif")
    assert len(gif) == 5  # every other frame at 30 fps
    assert gif[0].shape[:2] == (30, 40)  # downscaled to gif_max_width, aspect kept
    with Image.open(tmp_path / "clip.gif") as im:
        durations = [im.info["duration"] for _ in _seek_all(im)]
    assert sum(durations) == pytest.approx(1000 * 5 * 2 / fps, abs=10)


def test_gif_copy_of_a_rendered_frame_keeps_its_colours():
    """The GIF's palette (Pillow's fast octree) is judged on a rendered frame downscaled as a
    landslide's is, against the downscaled frame itself: the particles' colours survive."""
    frame = render_frame(_scene(), VIEW, t=0.3, size=SIZE, l0=L0)
    width = 2 * SIZE[0] // 3
    scaled = np.asarray(Image.fromarray(frame).resize((width, round(SIZE[1] * width / SIZE[0])),
                                                      Image.Resampling.LANCZOS), dtype=np.int64)
    gif = np.asarray(_gif_frame(frame, width).convert("RGB"), dtype=np.int64)
    error = np.abs(gif - scaled)
    assert gif.shape == scaled.shape
    assert error.mean() < 1.0  # of 255
    assert np.percentile(error.max(axis=2), 99.9) <= 16


def _seek_all(im):
    for i in range(im.n_frames):
        im.seek(i)
        yield i


def test_odd_frame_size_is_padded_to_even_for_mp4(tmp_path):
    with VideoWriter(tmp_path, "odd", fps=10, formats=("mp4",)) as writer:
        for f in _frames(3, size=(65, 49)):
            writer.append(f)
    count, size, _, _ = _mp4_info(tmp_path / "odd.mp4")
    assert (count, size) == (3, (66, 50))
    assert not (tmp_path / "odd.gif").exists()


def test_files_stay_valid_when_the_caller_stops_early(tmp_path):
    with pytest.raises(RuntimeError, match="solver blew up"):
        with VideoWriter(tmp_path, "crash", fps=10) as writer:
            for i, f in enumerate(_frames(6)):
                if i == 4:
                    raise RuntimeError("solver blew up")
                writer.append(f)
    assert _mp4_info(tmp_path / "crash.mp4")[0] == 4
    assert len(imageio.mimread(tmp_path / "crash.gif")) == 4  # 10 fps: every frame kept


def test_frames_of_another_size_are_refused(tmp_path):
    with VideoWriter(tmp_path, "mixed", fps=10, formats=("gif",)) as writer:
        writer.append(_frames(1)[0])
        with pytest.raises(ValueError):
            writer.append(_frames(1, size=(64, 48))[0])


def test_rendered_frames_round_trip_through_mp4(tmp_path):
    snap = _scene()
    with VideoWriter(tmp_path, "render", fps=10, formats=("mp4",)) as writer:
        for t in frame_times(0.2, fps=10, speed=0.5):
            writer.append(render_frame(snap, VIEW, t=t, size=(320, 180), l0=L0))
    assert _mp4_info(tmp_path / "render.mp4")[:2] == (5, (320, 180))


def test_frame_times_sample_simulated_time():
    assert np.allclose(frame_times(1.0, 30), np.arange(31) / 30)
    assert np.allclose(frame_times(0.1, 30, speed=0.5), np.arange(7) / 60)  # slow motion
    assert len(frame_times(0.0, 30)) == 1


def test_gif_delays_keep_playback_speed():
    delays = gif_durations_ms(30, 2 / 30)
    assert all(d % 10 == 0 for d in delays)
    assert sum(delays) == pytest.approx(2000, abs=10)

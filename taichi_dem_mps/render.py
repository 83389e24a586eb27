"""Offscreen frame renderer: particles stamped as discs with numpy, labels drawn with Pillow.

Why not matplotlib for the particles: a 6000-disc scatter through Agg costs about 100 ms a frame,
while stamping a precomputed disc stencil into a pixel array costs a few ms. Text uses Pillow with
the DejaVu Sans font that matplotlib ships, so frames need no display and come out the same on
every machine. Colormaps still come from matplotlib.

World coordinates are metres with y up; frames are (H, W, 3) uint8 with row 0 at the top.
"""

import os
from dataclasses import dataclass
from functools import lru_cache

import matplotlib
import numpy as np
from matplotlib.ticker import MaxNLocator
from PIL import Image, ImageDraw, ImageFont

from .particles import BODY, DUMMY, KIND_NAMES, REMOVED, SEDIMENT, WALL, WATER, moving_mask

BACKGROUND = (250, 250, 247)
TEXT_COLOR = (25, 25, 25)
VIEW_BORDER_COLOR = (205, 205, 205)
GAUGE_COLOR = (190, 30, 30)
KIND_COLORS = {
    WATER: (45, 115, 215),
    SEDIMENT: (244, 164, 96),  # matplotlib "sandybrown"
    WALL: (150, 150, 150),
    DUMMY: (90, 90, 90),  # darker than walls so the wall thickness reads
}
# Warm and cool stone shades, all distinct from the neutral wall greys; neighbouring entries
# contrast so bodies with consecutive ids (usually neighbours in a scene) look different.
STONE_PALETTE = (
    (125, 108, 92),
    (178, 162, 136),
    (100, 110, 122),
    (160, 124, 96),
    (136, 138, 112),
    (192, 178, 160),
    (112, 90, 78),
    (146, 132, 146),
)
# Draw order: later layers cover earlier ones where discs overlap (stones on top of the fluid).
LAYER_ORDER = (DUMMY, WALL, WATER, SEDIMENT, BODY)
# Diameter-l0 discs of a square-lattice clast leave holes at the cell centres, 0.707 l0 from each
# member; discs of 1.5 l0 close them with a margin for pixel sampling, so a clast reads as one
# solid stone rather than a bunch of beads.
BODY_FILL_FACTOR = 1.5
# 0.71 px: a disc covers the pixel that holds its centre, so no particle vanishes in a small frame
MIN_RADIUS_PX = 0.71
OUTLINE_DARKEN = 0.55
OUTLINE_MIN_LEVEL = 70  # mean RGB level below which an outline is lightened instead
COLOR_FIELDS = {
    "speed": ("speed (m/s)", "viridis"),
    "pressure": ("pressure (Pa)", "plasma"),
}
FONT_PATH = os.path.join(matplotlib.get_data_path(), "fonts", "ttf", "DejaVuSans.ttf")
COLORBAR_WIDTH_PX = 14


@dataclass(frozen=True)
class Viewport:
    """Uniform-scale map from world metres to frame pixels (aspect preserved, letterboxed)."""

    xmin: float
    ymax: float
    scale: float  # pixels per metre, same in x and y
    left: int  # the view rectangle inside the frame, in pixels
    top: int
    width: int
    height: int

    def to_pixel(self, xy):
        """Float (col, row) frame coordinates of world points xy (..., 2); pixel c is [c, c+1)."""
        xy = np.asarray(xy, dtype=np.float64)
        col = self.left + (xy[..., 0] - self.xmin) * self.scale
        row = self.top + (self.ymax - xy[..., 1]) * self.scale
        return col, row


@dataclass(frozen=True)
class _Layout:
    viewport: Viewport
    pad: int
    colorbar_left: int  # -1 when there is no colour bar


def viewport_for(view, size=(960, 400), color_by="kind"):
    """The Viewport render_frame uses for this view, frame size and colour mode."""
    return _layout(_as_view(view), tuple(size), color_by).viewport


def render_frame(snap, view, t=None, size=(960, 400), color_by="kind", gauges=(),
                 particle_size=None, l0=None, value_range=None, cmap=None, discs=None):
    """Render one snapshot to an (H, W, 3) uint8 frame of exactly ``size`` = (W, H) pixels.

    snap: dict with x (N, 2) m, v (N, 2) m/s, p (N,) Pa, kind (N,) and body (N,), as from
        Particles.snapshot().
    view: ((xmin, xmax), (ymin, ymax)) in metres; letterboxed into the frame.
    t: simulated time in s for the time stamp (no stamp if None).
    color_by: "kind", "speed" or "pressure"; the last two colour water, sediment and bodies with a
        colormap (``cmap``, default viridis / plasma) and add a colour bar; walls keep their greys.
    gauges: x positions in m, or (x, label) pairs, marked by vertical dashed lines.
    particle_size: disc diameter in pixels; overrides l0.
    l0: particle spacing in m (disc diameter); estimated from nearest neighbours if None.
    value_range: (lo, hi) of the colour scale; fix it for a video so colours mean the same in every
        frame (default: 0 to the 99th percentile of the moving particles).
    discs: what draws the particles' discs: None for numpy (``numpy_discs``, the default), or a
        ``render_ggui.GGUIDiscs`` (GGUI offscreen). Either gets the same colours, disc sizes and
        viewport; the outlines, markers and labels are drawn here on what it returns.
    """
    if color_by != "kind" and color_by not in COLOR_FIELDS:
        raise ValueError(f"color_by must be 'kind', 'speed' or 'pressure', got {color_by!r}")
    layout = _layout(_as_view(view), tuple(size), color_by)
    vp = layout.viewport
    x = np.asarray(snap["x"], dtype=np.float64)
    kind = np.asarray(snap["kind"])
    body = np.asarray(snap["body"])

    if particle_size is None:
        particle_size = (estimate_spacing(x[kind != REMOVED]) if l0 is None else l0) * vp.scale
    colors = particle_colors(kind, body)
    field = None if color_by == "kind" else color_by
    if field is not None:
        lut = _colormap_lut(cmap or COLOR_FIELDS[field][1])
        scalar, value_range = _scalar_field(snap, field, kind, value_range)
        moving = moving_mask(kind)
        colors[moving] = lut[_lut_index(scalar[moving], value_range)]

    frame, body_label = (discs or numpy_discs)(x, kind, body, colors, vp, tuple(size),
                                               float(particle_size))
    _outline_bodies(frame, body_label, float(particle_size) * BODY_FILL_FACTOR)
    _draw_view_border(frame, vp)
    gauges = _gauge_list(gauges, vp)
    for gx, _ in gauges:
        _draw_dashed_vline(frame, int(np.floor(vp.to_pixel((gx, 0.0))[0])), vp)
    if field is not None:
        _draw_colorbar_strip(frame, lut, layout)
    return _draw_text(frame, layout, t, gauges, field, value_range)


def estimate_spacing(x, sample=200):
    """Median nearest-neighbour distance (m) of a deterministic sample of the points x (N, 2).

    A few ms for ~6000 points; pass l0 to render_frame when it is known."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) < 2:
        raise ValueError("need at least two particles to estimate the spacing; pass l0")
    picks = np.arange(0, len(x), max(1, len(x) // sample))
    nearest = np.empty(len(picks))
    chunk = max(1, 4_000_000 // len(x))  # bounds the (chunk, N) distance matrix
    for start in range(0, len(picks), chunk):
        rows = picks[start:start + chunk]
        d2 = (x[rows, 0, None] - x[None, :, 0]) ** 2 + (x[rows, 1, None] - x[None, :, 1]) ** 2
        d2[np.arange(len(rows)), rows] = np.inf  # not the point itself
        nearest[start:start + chunk] = d2.min(axis=1)
    return float(np.sqrt(np.median(nearest)))


def body_color(body_id):
    """The fill colour of rigid body ``body_id`` (fixed by id, so a stone keeps its shade)."""
    return STONE_PALETTE[int(body_id) % len(STONE_PALETTE)]


def _as_view(view):
    (xmin, xmax), (ymin, ymax) = view
    if not (xmax > xmin and ymax > ymin):
        raise ValueError(f"empty view {view!r}")
    return (float(xmin), float(xmax)), (float(ymin), float(ymax))


@lru_cache(maxsize=32)
def _layout(view, size, color_by):
    width, height = size
    font = _font(_font_px(height))
    pad = max(4, height // 80)
    top_band = _line_height(font) + 2 * pad
    right_band = 0
    if color_by in COLOR_FIELDS:
        label_w = _text_width(font, COLOR_FIELDS[color_by][0])
        tick_w = _text_width(font, "-0.000e+00")
        right_band = max(label_w, COLORBAR_WIDTH_PX + pad + tick_w) + 2 * pad
    area_w = width - right_band - 2 * pad
    area_h = height - top_band - pad
    if area_w < 8 or area_h < 8:
        raise ValueError(f"frame size {size} too small for the labels")
    (xmin, xmax), (ymin, ymax) = view
    scale = min(area_w / (xmax - xmin), area_h / (ymax - ymin))
    view_w = int(round((xmax - xmin) * scale))
    view_h = int(round((ymax - ymin) * scale))
    vp = Viewport(xmin=xmin, ymax=ymax, scale=scale,
                  left=pad + (area_w - view_w) // 2, top=top_band + (area_h - view_h) // 2,
                  width=view_w, height=view_h)
    colorbar_left = width - right_band + pad if right_band else -1
    return _Layout(viewport=vp, pad=pad, colorbar_left=colorbar_left)


def particle_colors(kind, body):
    """RGB (N, 3) uint8 of each particle by kind, stones by body id, removed ones the background:
    the one colour table of every view (frames, videos, the sandbox window)."""
    colors = np.empty((len(kind), 3), dtype=np.uint8)
    colors[:] = BACKGROUND
    for k, rgb in KIND_COLORS.items():
        colors[kind == k] = rgb
    is_body = kind == BODY
    palette = np.array(STONE_PALETTE, dtype=np.uint8)
    colors[is_body] = palette[body[is_body] % len(STONE_PALETTE)]
    return colors


def _scalar_field(snap, color_by, kind, value_range):
    if color_by == "speed":
        values = np.linalg.norm(np.asarray(snap["v"], dtype=np.float64), axis=1)
    else:
        values = np.asarray(snap["p"], dtype=np.float64)
    if value_range is None:
        moving = values[moving_mask(kind)]
        hi = float(np.nanpercentile(moving, 99)) if np.isfinite(moving).any() else 0.0
        value_range = (0.0, hi if hi > 0 else 1.0)
    lo, hi = float(value_range[0]), float(value_range[1])
    if not hi > lo:
        raise ValueError(f"value_range must increase, got {value_range!r}")
    return values, (lo, hi)


@lru_cache(maxsize=8)
def _colormap_lut(name):
    lut = matplotlib.colormaps[name](np.linspace(0.0, 1.0, 256))[:, :3]
    return np.round(lut * 255).astype(np.uint8)


def _lut_index(values, value_range):
    lo, hi = value_range
    # a blown-up state (NaN, inf) still renders, at the ends of the scale, to show where it broke
    values = np.nan_to_num(values, nan=hi, posinf=hi, neginf=lo)
    return np.clip(np.round((values - lo) / (hi - lo) * 255), 0, 255).astype(np.intp)


@lru_cache(maxsize=32)
def _stencil(radius_px):
    """(drow, dcol) of every pixel that a disc of this radius centred anywhere in pixel (0, 0)
    can touch."""
    reach = int(np.ceil(radius_px)) + 1
    d = np.arange(-reach, reach + 1)
    drow, dcol = np.meshgrid(d, d, indexing="ij")
    near = drow ** 2 + dcol ** 2 <= (radius_px + 1.5) ** 2
    return drow[near].astype(np.int32), dcol[near].astype(np.int32)


def numpy_discs(x, kind, body, colors, vp, size, diameter_px):
    """The default disc drawing: the (H, W, 3) frame of the particles' discs in ``colors``
    (N, 3) on the background, and the (H, W) id of the body seen at each pixel (-1: none)."""
    owner = _rasterise(x, kind, vp, size, diameter_px)
    # a last row for owner == -1 (no particle): the background, and no body
    frame = _lookup(np.concatenate([colors, np.array([BACKGROUND], dtype=np.uint8)]), owner)
    return frame, _lookup(np.append(body_ids(kind, body), -1), owner)


def draw_order(kind):
    """Particle indices in LAYER_ORDER, for drawing that paints later discs over earlier ones
    (GGUI's); removed particles last."""
    rank = np.full(max(KIND_NAMES) + 1, len(LAYER_ORDER))  # indexed by kind: removed ones last
    rank[list(LAYER_ORDER)] = np.arange(len(LAYER_ORDER))
    return np.argsort(rank[kind], kind="stable")


def body_ids(kind, body):
    """The body id of each particle that is a body member, -1 for the rest."""
    return np.where(kind == BODY, body, -1).astype(np.int64)


def _rasterise(x, kind, vp, size, diameter_px):
    """(H, W) int32 image of the index of the particle covering each pixel, -1 for none; clipped
    to the view rectangle so nothing spills into the margins."""
    width, height = size
    owner = np.full((height, width), -1, dtype=np.int32)
    col, row = vp.to_pixel(x)
    for layer in LAYER_ORDER:
        disc = diameter_px * BODY_FILL_FACTOR if layer == BODY else diameter_px
        _stamp(owner, np.flatnonzero(kind == layer), col, row, disc, vp)
    return owner


def _stamp(owner, ids, col, row, diameter_px, vp):
    """Give each pixel whose centre lies in a particle's disc to that particle. Sub-pixel centres
    (not centres snapped to pixels) keep slow motion smooth and stone fills free of holes."""
    radius = max(diameter_px / 2.0, MIN_RADIUS_PX)
    drow, dcol = _stencil(radius)
    reach = int(np.abs(drow).max())
    right, bottom = vp.left + vp.width, vp.top + vp.height
    ids = ids[(col[ids] >= vp.left - reach) & (col[ids] < right + reach)
              & (row[ids] >= vp.top - reach) & (row[ids] < bottom + reach)]
    fc, fr = col[ids, None], row[ids, None]
    cc = np.floor(fc).astype(np.int32) + dcol[None, :]
    rr = np.floor(fr).astype(np.int32) + drow[None, :]
    keep = ((cc + 0.5 - fc) ** 2 + (rr + 0.5 - fr) ** 2 <= radius ** 2)
    keep &= (cc >= vp.left) & (cc < right) & (rr >= vp.top) & (rr < bottom)
    owner[rr[keep], cc[keep]] = np.broadcast_to(ids[:, None], cc.shape)[keep].astype(np.int32)


def _lookup(table, owner):
    """table[owner] per pixel, owner -1 giving table's last row; np.take is ~3x faster than
    fancy indexing here, and its "wrap" mode is what maps -1 to the last row."""
    return np.take(table, owner, axis=0, mode="wrap")


def _outline_bodies(frame, body_label, disc_px):
    """Shade the pixels of each body that border a pixel not of the same body (``body_label``:
    the body id seen at each pixel, -1 for none)."""
    rows, cols = np.nonzero(body_label >= 0)
    if len(rows) == 0:
        return
    # work on the bounding box of the stones only (plus a ring so the shifts see outside)
    r0, r1 = max(rows.min() - 1, 0), rows.max() + 2
    c0, c1 = max(cols.min() - 1, 0), cols.max() + 2
    lab = np.pad(body_label[r0:r1, c0:c1], 1, constant_values=-1)
    thickness = max(1, int(round(disc_px / 12)))
    edge = np.zeros(lab.shape, dtype=bool)
    centre = lab[1:-1, 1:-1]
    for step in range(1, thickness + 1):
        shifted = np.pad(lab, step, constant_values=-1)
        h, w = lab.shape
        for dr, dc in ((-step, 0), (step, 0), (0, -step), (0, step)):
            neighbour = shifted[step + dr:step + dr + h, step + dc:step + dc + w]
            edge |= neighbour != lab
    edge = edge[1:-1, 1:-1] & (centre >= 0)
    patch = frame[r0:r1, c0:c1]
    patch[edge] = _outline_shade(patch[edge])


def _outline_shade(rgb):
    """Darker version of each colour, or lighter where it is already too dark to darken visibly
    (the low end of viridis, say)."""
    rgb = rgb.astype(np.float64)
    dark = rgb.mean(axis=-1, keepdims=True) < OUTLINE_MIN_LEVEL
    return np.where(dark, rgb + (255.0 - rgb) * 0.45, rgb * OUTLINE_DARKEN).astype(np.uint8)


def _draw_view_border(frame, vp):
    """A thin frame round the view so the domain's extent reads against the letterbox."""
    r0, r1 = vp.top - 1, vp.top + vp.height
    c0, c1 = vp.left - 1, vp.left + vp.width
    height, width = frame.shape[:2]
    rows = slice(max(r0, 0), min(r1 + 1, height))
    cols = slice(max(c0, 0), min(c1 + 1, width))
    for r in (r0, r1):
        if 0 <= r < height:
            frame[r, cols] = VIEW_BORDER_COLOR
    for c in (c0, c1):
        if 0 <= c < width:
            frame[rows, c] = VIEW_BORDER_COLOR


def _gauge_list(gauges, vp):
    """(x, label) pairs of the gauges inside the view."""
    out = []
    for g in gauges:
        gx, label = (g, f"x = {float(g):g} m") if np.isscalar(g) else (g[0], str(g[1]))
        col = vp.to_pixel((float(gx), 0.0))[0]
        if vp.left <= col < vp.left + vp.width:
            out.append((float(gx), label))
    return out


def _draw_dashed_vline(frame, col, vp, dash=6, gap=4):
    rows = np.arange(vp.top, vp.top + vp.height)
    on = rows[(rows - vp.top) % (dash + gap) < dash]
    frame[on, col] = GAUGE_COLOR
    if col + 1 < vp.left + vp.width:  # 2 px wide so it survives the GIF downscale
        frame[on, col + 1] = GAUGE_COLOR


def _colorbar_geometry(layout):
    """(left, top, bottom) of the colour bar: level with the view."""
    top = layout.viewport.top
    return layout.colorbar_left, top, top + layout.viewport.height


def _draw_colorbar_strip(frame, lut, layout):
    left, top, bottom = _colorbar_geometry(layout)
    n = bottom - top
    index = np.round(np.linspace(255, 0, n)).astype(np.intp)  # high values at the top
    frame[top:bottom, left:left + COLORBAR_WIDTH_PX] = lut[index][:, None, :]
    frame[[top - 1, bottom], left - 1:left + COLORBAR_WIDTH_PX + 1] = TEXT_COLOR
    frame[top - 1:bottom + 1, [left - 1, left + COLORBAR_WIDTH_PX]] = TEXT_COLOR


def _draw_text(frame, layout, t, gauges, color_by, value_range):
    height = frame.shape[0]
    font = _font(_font_px(height))
    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    pad, vp = layout.pad, layout.viewport
    if t is not None:
        draw.text((vp.left, pad), f"t = {t:.3f} s", font=font, fill=TEXT_COLOR)
    for gx, label in gauges:
        col = vp.to_pixel((gx, 0.0))[0]
        draw.text((col, vp.top - pad // 2), label, font=font, fill=GAUGE_COLOR, anchor="md")
    if color_by is not None:
        _draw_colorbar_labels(draw, font, layout, color_by, value_range)
    return np.array(image)


def _draw_colorbar_labels(draw, font, layout, color_by, value_range):
    left, top, bottom = _colorbar_geometry(layout)
    lo, hi = value_range
    label = COLOR_FIELDS[color_by][0]
    draw.text((left - 1, top - layout.pad), label, font=font, fill=TEXT_COLOR, anchor="ld")
    slack = 1e-9 * (hi - lo)  # locator ticks at the ends carry round-off
    ticks = [v for v in MaxNLocator(nbins=5).tick_values(lo, hi) if lo - slack <= v <= hi + slack]
    for v in ticks:
        row = bottom - (v - lo) / (hi - lo) * (bottom - top)
        draw.line([(left + COLORBAR_WIDTH_PX, row), (left + COLORBAR_WIDTH_PX + 3, row)],
                  fill=TEXT_COLOR)
        draw.text((left + COLORBAR_WIDTH_PX + layout.pad, row), f"{v:g}", font=font,
                  fill=TEXT_COLOR, anchor="lm")


def _font_px(frame_height):
    return max(10, int(round(frame_height / 28)))


@lru_cache(maxsize=8)
def _font(px):
    return ImageFont.truetype(FONT_PATH, px)


def _line_height(font):
    top, bottom = font.getbbox("Hgy=0.9")[1::2]
    return bottom - top


def _text_width(font, text):
    return int(np.ceil(font.getlength(text)))

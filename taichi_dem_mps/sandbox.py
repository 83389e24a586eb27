"""Interactive sandbox: ``python -m taichi_dem_mps.sandbox [SCENE] [options]``.

A GGUI window runs a scene and lets you poke it: play, pause, single steps, reset, switch scene,
drop a cobble (12 particles, left click) or a gravel clast (4, right click) where the mouse is,
turn the accuracy and physical knobs, and watch a gauge trace of the water surface (the scene
runner's wave gauge, diagnostics.WaveGauges, at an x the user moves).

GGUI draws through Vulkan, and opening its window without a reachable X display kills the
process outright (no exception to catch), so both are checked before GGUI is touched: without
them the sandbox says how to get them and exits with status 4.
"""

import argparse
import contextlib
import importlib.util
import os
import socket
import sys
import textwrap
import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
import taichi as ti

from . import runtime
from .cli import ALL_THREADS, threads_option
from .config import SCENES_DIR, ConfigError, load_scene, tank_bounds
from .diagnostics import WaveGauges
from .failures import SimulationFailure
from .interrupts import exits_cleanly
from .particles import BODY, REMOVED, SEDIMENT, WATER
from .render import BACKGROUND, BODY_FILL_FACTOR, GAUGE_COLOR, draw_order, particle_colors
from .packing import has_packing, packed_layout
from .reserve import DropRefused, Reserve, drop_clast
from .outputs import CACHE_DIR
from .solver import Simulation
from .vulkan import INSTALL_HINT, vulkan_device_count

EXIT_BAD_INPUT = 2
EXIT_NO_WINDOW = 4
COBBLE = 12  # particles in a dropped cobble (the paper's)
GRAVEL = 4  # particles in a dropped gravel clast
WINDOW_SIZE = (1280, 800)
# Top left, so the window fits a 1280 x 1024 screen (xvfb-run's default); GGUI's own default
# position, (100, 100), would put its right edge off such a screen.
WINDOW_POS = (0, 0)
# imgui (inside GGUI) saves its panels' layout to this file in the working directory when the
# window closes, and Taichi 1.7.4 offers no setting to name another file or none.
IMGUI_INI = "imgui.ini"
# Window regions in GGUI coordinates ([0, 1]^2, y up): the tank, the gauge trace below it, and
# on the right the controls, the scene list and the keys, top to bottom (imgui windows take
# (left, top, width, height) measured from the top).
VIEW_REGION = (0.01, 0.30, 0.69, 0.99)
TRACE_REGION = (0.04, 0.03, 0.68, 0.25)
PANEL_LEFT = 0.70
PANEL_HEIGHTS = (0.56, 0.235, 0.2)  # controls, scenes, keys
TRACE_SAMPLES = 600  # frames of gauge history shown
PANEL_TEXT_WIDTH = 50  # characters per line of a message in the panel
TEXT = (0.1, 0.1, 0.1)
TRACE_FRAME = (0.6, 0.6, 0.6)
KEYS = (("Space", "play / pause"), ("S", "one step (while paused)"), ("R", "reset"),
        ("N", "next scene"), ("left click", f"drop a cobble ({COBBLE})"),
        ("right click", f"drop gravel ({GRAVEL})"), ("P", "save sandbox.png"), ("Esc", "quit"))

NO_DISPLAY = """error: the sandbox needs a window, and {reason}.
Run it under a virtual X display:
    xvfb-run -a python -m taichi_dem_mps.sandbox{args}
(Debian: apt-get install xvfb), or from a desktop session (DISPLAY=:0)."""
NO_VULKAN = f"""error: the sandbox draws with Vulkan (GGUI), and no Vulkan device was found.
Install a CPU Vulkan driver and retry:
    {INSTALL_HINT}"""


# ----------------------------------------------------------------------------- can a window open?

def window_problem(env=os.environ, args=""):
    """Why a GGUI window cannot open here, with the fix; None if it can."""
    display = env.get("DISPLAY")
    if not display:
        return NO_DISPLAY.format(reason="DISPLAY is not set", args=args)
    if not x_display_answers(display):
        return NO_DISPLAY.format(reason=f"the X display {display!r} does not answer", args=args)
    if vulkan_device_count() == 0:
        return NO_VULKAN
    return None


def x_display_answers(display, timeout=2.0):
    """Whether an X server accepts connections at ``display`` ('[host]:N[.screen]'): the local
    socket (Linux's abstract one, then the file) or TCP port 6000 + N on a host."""
    host, _, rest = display.rpartition(":")
    number = rest.split(".")[0]
    if not number.isdigit():
        return False
    if host in ("", "unix"):
        addresses = [(socket.AF_UNIX, f"\0/tmp/.X11-unix/X{number}"),
                     (socket.AF_UNIX, f"/tmp/.X11-unix/X{number}")]
    else:
        addresses = [(socket.AF_INET, (host, 6000 + int(number)))]
    for family, address in addresses:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.settimeout(timeout)
            try:
                s.connect(address)
                return True
            except OSError:
                continue
    return False


# ----------------------------------------------------------------------------- knobs

@dataclass(frozen=True)
class Knobs:
    """What the sliders set. All act from the next step on a running simulation, with no rebuild
    (apply_knobs says how each gets there)."""
    courant: float  # 0: the scene's fixed dt
    dem_substeps: int
    pressure_tolerance: float  # relative CG residual
    sediment_viscosity: float  # kinematic, m^2/s; None when the scene has no sediment fluid
    mu_f: float  # Coulomb friction of the DEM contacts

    @classmethod
    def of(cls, sim):
        """The values a simulation was built with."""
        scene = sim.scene
        nu = [sim.layout.materials[k].viscosity for k in sediment_materials(sim.layout)]
        return cls(scene.solver.courant, scene.dem.substeps, scene.solver.pressure_tolerance,
                   nu[0] if nu else None, scene.dem.mu_f)


def apply_knobs(sim, knobs):
    """Courant number and pressure tolerance: the scene's solver settings (read every step) and
    the pressure solver's tolerance (a kernel argument); DEM substeps: read by every DEM stage;
    friction: a Taichi field (DEMContacts.set_friction); sediment viscosity: the particles' mu
    field and the material the viscous step limit reads."""
    scene = sim.scene.with_solver(courant=knobs.courant, pressure_tolerance=knobs.pressure_tolerance)
    sim.scene = replace(scene, dem=replace(scene.dem, substeps=knobs.dem_substeps, mu_f=knobs.mu_f))
    sim.pressure.tolerance = knobs.pressure_tolerance
    sim.dem.substeps = knobs.dem_substeps
    sim.dem.set_friction(knobs.mu_f)
    if knobs.sediment_viscosity is not None:
        set_sediment_viscosity(sim, knobs.sediment_viscosity)


def sediment_materials(layout):
    """Indices of the materials of the sediment-fluid particles (from fluid blocks or fills)."""
    return np.unique(layout.material[layout.kind == SEDIMENT])


def set_sediment_viscosity(sim, nu):
    lay = sim.layout
    fluid = lay.kind == SEDIMENT  # the build's kinds: drops only add bodies and remove fluid
    for k in sediment_materials(lay):
        lay.materials[k] = replace(lay.materials[k], viscosity=nu)
    rho = sim.particles.rho.to_numpy()
    mu = sim.particles.mu.to_numpy()
    mu[fluid] = rho[fluid] * nu
    sim.particles.mu.from_numpy(mu)


# ----------------------------------------------------------------------------- window geometry

@dataclass(frozen=True)
class ViewMap:
    """World metres <-> GGUI window coordinates ([0, 1]^2, y up), one scale in pixels for x
    and y so the tank keeps its shape."""
    x0: float  # world lower-left corner (m)
    y0: float
    u0: float  # its window position
    v0: float
    su: float  # window units per metre
    sv: float
    region: tuple

    @classmethod
    def fit(cls, lower, upper, region, window_px):
        (x0, y0), (x1, y1) = lower, upper
        ru0, rv0, ru1, rv1 = region
        w_px, h_px = window_px
        px_per_m = min((ru1 - ru0) * w_px / (x1 - x0), (rv1 - rv0) * h_px / (y1 - y0))
        su, sv = px_per_m / w_px, px_per_m / h_px
        u0 = ru0 + 0.5 * ((ru1 - ru0) - (x1 - x0) * su)
        v0 = rv0 + 0.5 * ((rv1 - rv0) - (y1 - y0) * sv)
        return cls(x0, y0, u0, v0, su, sv, region)

    def to_window(self, xy):
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([self.u0 + (xy[..., 0] - self.x0) * self.su,
                         self.v0 + (xy[..., 1] - self.y0) * self.sv], axis=-1)

    def to_world(self, uv):
        return ((uv[0] - self.u0) / self.su + self.x0, (uv[1] - self.v0) / self.sv + self.y0)

    def contains(self, uv):
        ru0, rv0, ru1, rv1 = self.region
        return ru0 <= uv[0] <= ru1 and rv0 <= uv[1] <= rv1


def trace_polyline(samples, region):
    """Segment end points (2 (n - 1), 2) in window coordinates of the (t, y) samples scaled into
    region, and the (t, y) ranges shown."""
    ru0, rv0, ru1, rv1 = region
    t = np.array([s[0] for s in samples])
    y = np.array([s[1] for s in samples])
    pad = max(0.1 * np.ptp(y), 0.005)  # a flat surface still gets a readable band
    lo, hi = float(y.min() - pad), float(y.max() + pad)
    span = max(t[-1] - t[0], 1e-9)
    uv = np.stack([ru0 + (t - t[0]) / span * (ru1 - ru0),
                   rv0 + (y - lo) / (hi - lo) * (rv1 - rv0)], axis=-1)
    seg = np.stack([uv[:-1], uv[1:]], axis=1)
    return seg.reshape(-1, 2), (float(t[0]), float(t[-1])), (lo, hi)


def slider(gui, label, value, lo, hi):
    """A float slider's value, or ``value`` itself while the user leaves it alone: imgui holds
    its values in float32, so a value set elsewhere (0.2, a script's) would come back rounded
    and count as a change every frame."""
    new = gui.slider_float(label, value, lo, hi)
    return value if np.float32(new) == np.float32(value) else new


def log_slider(gui, label, value, lo, hi):
    """A slider over log10(value), for knobs that span decades."""
    exponent = float(np.log10(value))
    moved = slider(gui, label, exponent, lo, hi)
    return value if moved == exponent else 10.0 ** moved


def _rgb(color):
    return tuple(c / 255.0 for c in color)


# ----------------------------------------------------------------------------- the sandbox

class Sandbox:
    """The state behind the window; the event loop and a driver script call the same methods."""

    def __init__(self, window, scene_name, precision, steps_per_frame=2, threads=ALL_THREADS):
        """precision: every scene runs at it (a change would restart Taichi and lose the window)."""
        self.window = window
        self.precision = precision
        self.threads = threads
        self.scenes = sorted(p.stem for p in SCENES_DIR.glob("*.toml"))
        self.steps_per_frame = steps_per_frame
        self.playing = True
        self.message = ""
        self.screenshot = None
        self.frame_seconds = 0.0  # wall time of the last frame: the price of the knobs, live
        self.load(scene_name)

    # ---------------------------------------------------------------- actions

    def load(self, scene_name, knobs=None):
        """Build the scene afresh (reset and scene switch both come here): with a reserve for
        drops, the given knobs (default the scene's own), an empty gauge trace. A scene with
        a packing run starts from its settled state, as the scene runner's do (the packing is
        computed once and cached in the same place)."""
        scene = load_scene(scene_name).with_solver(precision=self.precision)
        layout = None
        if has_packing(scene):
            print(f"{scene.name}: settled state from {CACHE_DIR} (computed there if missing)", flush=True)
            layout = packed_layout(scene, CACHE_DIR, threads=self.threads).layout
        self.scene_name = scene_name
        self.sim = Simulation(scene, threads=self.threads, layout=layout, reserve=Reserve())
        self.knobs = Knobs.of(self.sim) if knobs is None else knobs
        apply_knobs(self.sim, self.knobs)
        lower, upper = tank_bounds(scene)
        self.view = ViewMap.fit(lower, upper, VIEW_REGION, self.window.get_window_shape())
        gauges = scene.output.gauges
        self.trace = deque(maxlen=TRACE_SAMPLES)
        self.allocate_drawing(self.sim.particles.n_particles)
        self.place_gauge(gauges.x[0] if gauges is not None else 0.5 * (lower[0] + upper[0]))

    def reset(self):
        self.load(self.scene_name, self.knobs)
        self.message = "reset"

    def switch_scene(self, name):
        self.load(name)
        self.message = f"scene {name}"

    def next_scene(self):
        self.switch_scene(self.scenes[(self.scenes.index(self.scene_name) + 1) % len(self.scenes)]
                          if self.scene_name in self.scenes else self.scenes[0])

    def toggle_play(self):
        self.playing = not self.playing

    def step_once(self):
        if not self.playing:
            self.advance(1)

    def set_knobs(self, knobs):
        apply_knobs(self.sim, knobs)
        self.knobs = knobs

    def click(self, button, uv):
        """A mouse press at window position uv: inside the tank view, drop a cobble (left
        button) or a gravel clast (right button) there."""
        if not self.view.contains(uv):
            return
        n = COBBLE if button == ti.ui.LMB else GRAVEL
        x, y = self.view.to_world(uv)
        try:
            b = drop_clast(self.sim, n, (x, y))
        except DropRefused as err:
            self.message = f"drop refused: {err}"
            return
        self.message = f"dropped body {b} ({n} particles) at x = {x:.3f}, y = {y:.3f} m"

    def request_screenshot(self, path):
        """Save the next drawn frame to path (GGUI can only save a frame before showing it)."""
        self.screenshot = str(path)

    def advance(self, steps):
        try:
            for _ in range(steps):
                self.sim.step()
        except SimulationFailure as err:
            self.playing = False
            self.message = f"run stopped: {err} (R resets)"
        self.sample_gauge()

    def place_gauge(self, x):
        """The gauge at x (m), its trace started afresh (the old one was another place's)."""
        self.gauge = WaveGauges.at(self.sim, x)
        self.gauge_x = x
        self.trace.clear()
        self.sample_gauge()

    def move_gauge(self, x):
        """The slider's move: a place with no wall under it (no bed to measure the depth from)
        keeps the gauge where it was."""
        try:
            self.place_gauge(x)
        except ValueError as err:
            self.message = f"gauge not moved: {err}"

    def sample_gauge(self):
        """Append the gauge's eta now (m above its level) to the trace, once per time."""
        if self.trace and self.trace[-1][0] == self.sim.t:
            return
        p = self.sim.particles
        snap = {"x": p.x.to_numpy(), "kind": p.kind.to_numpy()}  # all WaveGauges reads
        self.trace.append(self.gauge.sample(self.sim.t, snap)[:2])

    # ---------------------------------------------------------------- one frame

    def frame(self):
        start = time.perf_counter()
        self.handle_events()
        if self.playing:
            self.advance(self.steps_per_frame)
        self.draw()
        self.frame_seconds = time.perf_counter() - start

    def handle_events(self):
        ui = ti.ui
        for e in self.window.get_events(ui.PRESS):
            if e.key in (ui.LMB, ui.RMB):
                self.click(e.key, self.window.get_cursor_pos())
            elif e.key == ui.SPACE:
                self.toggle_play()
            elif e.key == "s":
                self.step_once()
            elif e.key == "r":
                self.reset()
            elif e.key == "n":
                self.next_scene()
            elif e.key == "p":
                self.request_screenshot("sandbox.png")
                self.message = "saved sandbox.png"
            elif e.key == ui.ESCAPE:
                self.window.running = False

    def allocate_drawing(self, n):
        self.centres = ti.Vector.field(2, ti.f32, n)
        self.colours = ti.Vector.field(3, ti.f32, n)
        self.radii = ti.field(ti.f32, n)
        self.trace_lines = ti.Vector.field(2, ti.f32, 2 * (TRACE_SAMPLES - 1))
        self.trace_box = ti.Vector.field(2, ti.f32, 10)  # the box and the gauge's mark in the tank
        u0, v0, u1, v1 = TRACE_REGION
        self.trace_box_corners = np.array([[u0, v0], [u1, v0], [u1, v0], [u1, v1], [u1, v1],
                                           [u0, v1], [u0, v1], [u0, v0]])

    def draw(self):
        canvas = self.window.get_canvas()
        canvas.set_background_color(_rgb(BACKGROUND))
        self.draw_particles(canvas)
        self.draw_trace(canvas)
        self.draw_panel(self.window.get_gui())
        if self.screenshot is not None:
            self.window.save_image(self.screenshot)
            self.screenshot = None

    def draw_particles(self, canvas):
        """Discs of diameter l0 in the colours of render.py, stacked in its layer order; stones
        drawn wider so a clast reads as one piece, removed particles not at all."""
        p = self.sim.particles
        kind = p.kind.to_numpy()
        body = p.body.to_numpy()
        order = draw_order(kind)
        kind, body = kind[order], body[order]
        radius = 0.5 * self.sim.scene.solver.l0 * self.view.sv  # window heights, as GGUI wants
        radii = np.where(kind == BODY, BODY_FILL_FACTOR * radius, radius)
        radii[kind == REMOVED] = 0.0
        self.centres.from_numpy(self.view.to_window(p.x.to_numpy()[order]).astype(np.float32))
        self.colours.from_numpy((particle_colors(kind, body) / 255.0).astype(np.float32))
        self.radii.from_numpy(radii.astype(np.float32))
        canvas.circles(self.centres, radius=radius, per_vertex_color=self.colours,
                       per_vertex_radius=self.radii)

    def draw_trace(self, canvas):
        lower, upper = tank_bounds(self.sim.scene)
        mark = self.view.to_window([(self.gauge_x, lower[1]), (self.gauge_x, upper[1])])
        self.trace_box.from_numpy(np.concatenate([self.trace_box_corners, mark]).astype(np.float32))
        canvas.lines(self.trace_box, width=0.002, color=_rgb(GAUGE_COLOR))
        if len(self.trace) < 2:
            return
        seg, _, _ = trace_polyline(self.trace, TRACE_REGION)
        lines = np.repeat(seg[-1:], self.trace_lines.shape[0], axis=0)  # unused: zero length
        lines[:len(seg)] = seg
        self.trace_lines.from_numpy(lines.astype(np.float32))
        canvas.lines(self.trace_lines, width=0.004, color=_rgb(GAUGE_COLOR))

    def draw_panel(self, gui):
        sim = self.sim
        width = 1.0 - PANEL_LEFT - 0.005
        controls, scenes, keys = PANEL_HEIGHTS
        with gui.sub_window("Sandbox", PANEL_LEFT, 0.005, width, controls):
            gui.text(f"scene: {self.scene_name}")
            if gui.button("Pause" if self.playing else "Play"):
                self.toggle_play()
            if gui.button("Step"):
                self.step_once()
            if gui.button("Reset"):
                self.reset()
            gui.text(f"t = {sim.t:.4f} s, {sim.steps} steps, dt = {sim.dt[None]:.2e} s")
            counts = self.counts()
            gui.text(f"water {counts['water']}, sediment {counts['sediment']}")
            gui.text(f"bodies {counts['bodies']} ({counts['spare_bodies']} more can drop)")
            gui.text(f"{1000 * self.frame_seconds:.0f} ms a frame")
            self.steps_per_frame = gui.slider_int("steps / frame", self.steps_per_frame, 1, 20)
            for line in textwrap.wrap(self.message, PANEL_TEXT_WIDTH):
                gui.text(line, color=(0.7, 0.1, 0.1))
            self.draw_knobs(gui)
            self.draw_gauge_controls(gui)
        with gui.sub_window("Scenes", PANEL_LEFT, 0.005 + controls, width, scenes):
            for name in self.scenes:
                if gui.button(name):
                    self.switch_scene(name)
        with gui.sub_window("Keys", PANEL_LEFT, 0.005 + controls + scenes, width, keys):
            for key, what in KEYS:
                gui.text(f"{key}: {what}")

    def draw_knobs(self, gui):
        k = self.knobs
        gui.text("knobs, acting from the next step:")
        courant = slider(gui, "Courant (0: dt)", k.courant, 0.0, 0.5)
        substeps = gui.slider_int("DEM substeps", k.dem_substeps, 1, 200)
        tol = log_slider(gui, "log10 p tol", k.pressure_tolerance, -8.0, -2.0)
        nu = k.sediment_viscosity
        if nu is None:
            gui.text("(no sediment fluid in this scene)")
        else:
            nu = log_slider(gui, "log10 nu m2/s", nu, -6.0, -1.0)
        mu_f = slider(gui, "friction mu_f", k.mu_f, 0.0, 1.0)
        changed = Knobs(courant, substeps, tol, nu, mu_f)
        if changed != k:
            self.set_knobs(changed)

    def draw_gauge_controls(self, gui):
        lower, upper = tank_bounds(self.sim.scene)
        gauge_x = slider(gui, "gauge x (m)", self.gauge_x, lower[0], upper[0])
        if gauge_x != self.gauge_x:
            self.move_gauge(gauge_x)
        gui.text(f"eta at gauge: {self.trace[-1][1]:+.4f} m above y = {self.gauge.level:g} m")
        if len(self.trace) >= 2:
            _, (t0, t1), (lo, hi) = trace_polyline(self.trace, TRACE_REGION)
            gui.text(f"trace box: t {t0:.2f} to {t1:.2f} s,")
            gui.text(f"  eta {lo:.3f} to {hi:.3f} m")

    def counts(self):
        kind = self.sim.particles.kind.to_numpy()
        bodies = self.sim.bodies
        return {"water": int((kind == WATER).sum()), "sediment": int((kind == SEDIMENT).sum()),
                "body_particles": int((kind == BODY).sum()), "removed": int((kind == REMOVED).sum()),
                "bodies": bodies.n_live, "spare_bodies": bodies.n_bodies - bodies.n_live}


# ----------------------------------------------------------------------------- main

def load_script(path):
    """A driver module's ``drive(sandbox)`` generator: it acts through the Sandbox's methods and
    yields once per frame; the window closes when it returns."""
    spec = importlib.util.spec_from_file_location("sandbox_script", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.drive


def run(app, script=None):
    window = app.window
    while window.running:
        if script is not None:
            try:
                next(script)
            except StopIteration:
                break
        app.frame()
        window.show()


@contextlib.contextmanager
def imgui_ini_as_found():
    """Leave the working directory's imgui.ini as it was before the window opened: removed if
    there was none, else its old content put back (the sandbox always sets its panels'
    places itself, so nothing it saves is wanted)."""
    path = os.path.abspath(IMGUI_INI)
    before = None
    if os.path.exists(path):
        with open(path, "rb") as fh:
            before = fh.read()
    try:
        yield
    finally:
        if before is None:
            with contextlib.suppress(FileNotFoundError):
                os.remove(path)
        else:
            with open(path, "wb") as fh:
                fh.write(before)


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m taichi_dem_mps.sandbox",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("scene", nargs="?", default="dam_break",
                    help="a scene name in scenes/ or a path to a .toml file (default dam_break)")
    ap.add_argument("--steps-per-frame", type=int, default=2, help="MPS steps per drawn frame")
    # every core by default: a person's run need not repeat bit for bit, and the window's
    # software Vulkan (lavapipe, where there is no GPU) renders on the cores a pinned run keeps to
    ap.add_argument("--threads", type=threads_option, default=ALL_THREADS,
                    help="CPU threads: a number, or all (the default)")
    ap.add_argument("--script", help="a driver module with drive(sandbox) (tests, screenshots)")
    return ap.parse_args(argv)


@exits_cleanly("the sandbox closed (it keeps nothing)")
def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    problem = window_problem(args=" " + " ".join(argv) if argv else "")
    if problem:
        print(problem, file=sys.stderr)
        return EXIT_NO_WINDOW
    try:
        precision = load_scene(args.scene).solver.precision
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    runtime.init("cpu", precision, args.threads)
    with imgui_ini_as_found():
        # a script runs frames as fast as they come; a person gets the display's pace
        window = ti.ui.Window("taichi-dem-mps sandbox", WINDOW_SIZE, vsync=args.script is None,
                              fps_limit=1000 if args.script else 60, pos=WINDOW_POS)
        try:
            app = Sandbox(window, args.scene, precision, args.steps_per_frame, args.threads)
            run(app, load_script(args.script)(app) if args.script else None)
        finally:
            window.destroy()  # imgui writes its file here, inside imgui_ini_as_found
    return 0


if __name__ == "__main__":
    sys.exit(main())

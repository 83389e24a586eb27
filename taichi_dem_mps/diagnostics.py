"""Time series a scene records while it runs, each sampled at the output interval."""

import numpy as np

from .particles import BODY, SEDIMENT, WALL, WATER


class SurgeFront:
    """Distance from the back wall to the leading edge of the water: the foremost water
    particle's centre plus half a spacing (a particle stands for an l0-wide cell, so the
    initial column gives exactly its width)."""

    name = "front"
    header = ("t", "front")

    def __init__(self, sim, cfg):
        self.origin = cfg.origin
        self.half = 0.5 * sim.scene.solver.l0
        self.water = sim.layout.kind == WATER

    def sample(self, t, snap):
        return (t, float(snap["x"][self.water, 0].max() + self.half - self.origin))


class BottomPressure:
    """Mean pressure of the bottom wall row (centres at y = -l0/2) over an x range. MPS puts
    p = 0 at the surface particles' centres, l0/2 below the water's top, so this row sits a
    full depth h below that level: rho g h is its hydrostatic value."""

    name = "bottom_pressure"
    header = ("t", "p_bottom")

    def __init__(self, sim, cfg):
        lay = sim.layout
        l0 = sim.scene.solver.l0
        y0 = lay.x[lay.kind == WATER, 1].min() - l0
        self.rows = np.flatnonzero((lay.kind == WALL) & (np.abs(lay.x[:, 1] - y0) < 0.25 * l0)
                                   & (lay.x[:, 0] >= cfg.x[0]) & (lay.x[:, 0] <= cfg.x[1]))
        if self.rows.size == 0:
            raise ValueError("output.bottom_pressure.x: no bottom wall particle in that range")

    def sample(self, t, snap):
        return (t, float(snap["p"][self.rows].mean()))


class Energy:
    """Kinetic energy per unit depth of the moving particles (J/m), m = rho l0^2."""

    name = "energy"
    header = ("t", "kinetic_energy")

    def __init__(self, sim):
        self.moving = np.isin(sim.layout.kind, (WATER, SEDIMENT, BODY))
        self.area = sim.scene.solver.l0 ** 2

    def sample(self, t, snap):
        v2 = (snap["v"][self.moving] ** 2).sum(axis=1)
        return (t, float(0.5 * self.area * (snap["rho"][self.moving] * v2).sum()))


class BodyHeight:
    """Height of one body's centre of mass above the height at which it first touches the floor
    (its lowest member's disc on the top wall row: centres one l0 apart)."""

    name = "body_height"
    header = ("t", "height")

    def __init__(self, sim, cfg):
        lay = sim.layout
        l0 = sim.scene.solver.l0
        self.members = np.flatnonzero(lay.body == cfg.body)
        below = (lay.kind == WALL) & (np.abs(lay.x[:, 0] - lay.x[self.members, 0].mean()) < 2 * l0)
        floor = lay.x[below, 1].max()
        lowest = lay.x[self.members, 1].min()
        self.touch = floor + l0 + (lay.x[self.members, 1].mean() - lowest)

    def sample(self, t, snap):
        return (t, float(snap["x"][self.members, 1].mean() - self.touch))


def rebounds(t, height, noise=2e-4):
    """Apex heights of successive bounces (the drop height first) and the restitution of each
    bounce from them, e_k = sqrt(h_k / h_(k-1)). Apexes lower than ``noise`` (m) are rest."""
    h = np.asarray(height)
    peaks = [i for i in range(1, len(h) - 1) if h[i] >= h[i - 1] and h[i] > h[i + 1] and h[i] > noise]
    apex = np.concatenate([[h[0]], h[peaks]])
    times = np.concatenate([[t[0]], np.asarray(t)[peaks]])
    return times, apex, np.sqrt(apex[1:] / apex[:-1])


def recorders_for(sim):
    out = sim.scene.output
    recs = [Energy(sim)]
    if out.front is not None:
        recs.append(SurgeFront(sim, out.front))
    if out.bottom_pressure is not None:
        recs.append(BottomPressure(sim, out.bottom_pressure))
    if out.rebounds is not None:
        recs.append(BodyHeight(sim, out.rebounds))
    return recs

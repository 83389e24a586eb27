"""Fluid kept out of the clasts.

A clast's members stand one l0 apart, and the collision model parts a pair only closer than
0.5 l0, so a fluid particle fits between two members. One squeezed under a cobble landing on
the floor (l0 = 0.005 m) slid between two members of its bottom row, 0.51 l0 from each, into
the clast; there the members around it, 0.6-0.8 l0 off, gave it 1 MPa and shot it out at 99 m/s
(docs/validation.md, robustness). A collision reach of 0.8 l0 for fluid against members did not
stop it.

A member stands for the l0 x l0 cell it tiles (rigid.py), so a clast is the union of its
members' cells, turning with it. After the solid stages of a step this stage finds each water or
sediment-fluid particle whose centre lies in a member's cell (the member's own frame, turned by
the clast's angle), and puts it at the centre of the next cell across the face of that cell
nearest to it, among the faces whose next cell holds no member of any clast and no wall or dummy
particle: where a fluid particle beside the clast sits on the lattice. Its velocity into the
clast, relative to the clast's motion there, is taken away. A particle with no such face (deep
in a clast, or under one in a corner) is left where it is.
"""

import taichi as ti

from .particles import BODY, is_fixed, is_fluid
from .rigid import rotate, spin_velocity

FACES = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))  # a cell's face normals, clast frame


@ti.data_oriented
class ClastGuard:
    def __init__(self, particles, cells, bodies, l0):
        self.pt = particles
        self.cells = cells
        self.bodies = bodies
        self.l0 = float(l0)
        self.pushed = ti.field(ti.i32, ())  # particles put back out so far, for the run's summary
        # the member whose cell holds a fluid particle, -1 for none: scratch between the passes
        self.host = ti.field(ti.i32, particles.n_particles)
        self.host.fill(-1)

    @ti.func
    def in_frame(self, d, b):
        """The world vector d in clast b's frame."""
        return rotate(d, ti.cos(self.bodies.angle[b]), -ti.sin(self.bodies.angle[b]))

    @ti.func
    def occupied(self, i, centre, b):
        """Whether a clast member or a wall or dummy particle in i's neighbour list stands in the
        cell of clast b's frame centred at ``centre``."""
        taken = False
        for k in range(self.cells.nbr_count[i]):
            j = self.cells.nbr[i, k]
            kind = self.pt.kind[j]
            if kind == BODY or is_fixed(kind):
                e = self.in_frame(self.pt.x[j] - centre, b)
                if ti.max(ti.abs(e[0]), ti.abs(e[1])) < 0.5 * self.l0:
                    taken = True
        return taken

    @ti.kernel
    def push_out(self):
        half = 0.5 * self.l0
        # from the members' side: a clast has far fewer members than the fluid has particles
        for j in self.pt.x:
            if self.pt.kind[j] == BODY:
                b = self.pt.body[j]
                for k in range(self.cells.nbr_count[j]):
                    i = self.cells.nbr[j, k]
                    if is_fluid(self.pt.kind[i]):
                        d = self.in_frame(self.pt.x[i] - self.pt.x[j], b)
                        if ti.max(ti.abs(d[0]), ti.abs(d[1])) < half:
                            # integer max: the same host whatever the threads' order
                            ti.atomic_max(self.host[i], j)
        for i in self.pt.x:
            host = self.host[i]
            if host >= 0:
                self.host[i] = -1
                b = self.pt.body[host]
                c, s = ti.cos(self.bodies.angle[b]), ti.sin(self.bodies.angle[b])
                local = self.in_frame(self.pt.x[i] - self.pt.x[host], b)
                shortest = ti.math.inf
                target = self.pt.x[i]
                normal = ti.Vector.zero(self.pt.real, 2)
                for f in ti.static(range(len(FACES))):
                    out = ti.Vector(FACES[f], dt=self.pt.real)
                    beyond = self.pt.x[host] + rotate(self.l0 * out, c, s)
                    way = half - local.dot(out)  # from the particle to this face
                    if way < shortest and not self.occupied(i, beyond, b):
                        shortest = way
                        target = beyond
                        normal = rotate(out, c, s)
                if shortest < ti.math.inf:
                    self.pt.x[i] = target
                    clast_v = self.bodies.vel[b] + spin_velocity(self.bodies.omega[b],
                                                                 target - self.bodies.com[b])
                    into = (self.pt.v[i] - clast_v).dot(normal)
                    if into < 0.0:
                        self.pt.v[i] -= into * normal
                    ti.atomic_add(self.pushed[None], 1)

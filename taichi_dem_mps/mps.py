"""MPS operators (Koshizuka & Oka 1996) and the explicit and correction stages built on them.

Weight w(r) = re/r - 1 for r < re. ``n0`` and ``lambda`` come from a full interior lattice of
spacing l0 (SPEC 3), so a particle with a complete neighbourhood sees exactly n0.
"""

import math
from dataclasses import dataclass

import taichi as ti

from .particles import BODY, DIM, DUMMY, WALL, is_fixed, is_fluid, is_moving, takes_pressure


def lattice_neighbours(re, l0):
    """(x offset, distance) of every site of a square lattice of spacing l0 within re of a site."""
    reach = math.ceil(re / l0) + 1
    for a in range(-reach, reach + 1):
        for b in range(-reach, reach + 1):
            r = l0 * math.hypot(a, b)
            if 0 < r < re:
                yield a * l0, r


def lattice_constants(re, l0):
    """(n0, lambda) of a square lattice of spacing l0 for radius re."""
    w = [(re / r - 1.0, r) for _, r in lattice_neighbours(re, l0)]
    n0 = sum(wi for wi, _ in w)
    return n0, sum(wi * r * r for wi, r in w) / n0


def lattice_derivative_moment(re, l0):
    """sum_j F(r_j) x_j^2 over a square lattice of spacing l0 within re, F = -w'(r)/r = re/r^3."""
    return sum(re / r ** 3 * x * x for x, r in lattice_neighbours(re, l0))


@dataclass(frozen=True)
class MPSConstants:
    l0: float
    re_n: float  # radius for number density and gradient
    re_lap: float  # radius for the Laplacian (viscosity and pressure Poisson equation)
    n0: float
    n0_lap: float
    lam: float
    # Lattice sum of F(r) x^2 with F = -w'(r)/r = re/r^3 over radius re_n: normalises the
    # constraint-force pressure gradient (MPSStages.correct_by_pressure_gradient) so a linear
    # pressure field on a full lattice gives its exact gradient.
    sum_fx2: float
    # The same sum over radius re_lap: normalises the higher-order Laplacian (laplacian = "hl").
    sum_fx2_lap: float

    @property
    def corrective_det_min(self):
        """The determinant below which a corrective matrix sum_j r_ij e_ij^T (e_ij = r_ij w_ij /
        r^2, radius re_n) is too near singular to invert: a hundredth of the full lattice's
        (n0/d)^2 (a choice: a splash particle with a few neighbours on one line)."""
        return 0.01 * (self.n0 / DIM) ** 2

    @classmethod
    def for_spacing(cls, l0, re_n_factor, re_lap_factor):
        re_n = re_n_factor * l0
        re_lap = re_lap_factor * l0
        n0, _ = lattice_constants(re_n, l0)
        n0_lap, lam = lattice_constants(re_lap, l0)
        return cls(l0, re_n, re_lap, n0, n0_lap, lam, lattice_derivative_moment(re_n, l0),
                   lattice_derivative_moment(re_lap, l0))


@ti.func
def weight(r, re):
    w = 0.0
    if r < re and r > 0:
        w = re / r - 1.0
    return w


@ti.func
def weight_of_inverse(inv_r, re):
    """w(r, re) from 1/r (0 for r = 0, which gives w = 0 as weight does)."""
    w = 0.0
    if re * inv_r > 1.0:
        w = re * inv_r - 1.0
    return w


@ti.func
def harmonic_mean(a, b):
    m = 0.0
    if a + b > 0:
        m = 2.0 * a * b / (a + b)
    return m


@ti.func
def pair_viscosity(kind_j, mu_i, mu_j):
    """Dynamic viscosity of a pair: the harmonic mean between fluids (a thin slow layer of a
    viscous phase dominates, as in series resistances); a fixed wall takes the fluid's own."""
    mu = mu_i
    if is_moving(kind_j):
        mu = harmonic_mean(mu_i, mu_j)
    return mu


@ti.data_oriented
class MPSStages:
    """The MPS stages of one step (SPEC 5, steps 1, 3 and 5) on a particle store."""

    def __init__(self, particles, cells, constants, gravity, collision_distance, collision_restitution,
                 box, gradient="minimum", gradient_correction=False, laplacian="standard", rheology=None,
                 max_shift=0.0):
        self.gradient = gradient
        # rheology.Rheology of the non-Newtonian particles, which take their viscous step from it
        # (None: every particle's is explicit)
        self.rheology = rheology
        self.has_rheology = rheology is not None
        self.gradient_correction = bool(gradient_correction)
        self.laplacian = laplacian
        self.pt = particles
        self.cells = cells
        self.c = constants
        self.gravity = ti.Vector([float(gravity[0]), float(gravity[1])])
        self.collision_distance = float(collision_distance)
        self.collision_restitution = float(collision_restitution)
        self.u_max = ti.field(particles.real, ())
        # 1/s: the fastest relative approach of a listed pair with fluid in it, closing speed / r
        self.close_rate = ti.field(particles.real, ())
        self.non_finite = ti.field(ti.i32, ())
        # ``box`` ((x0, y0), (x1, y1)), m, is the neighbour grid: a moving particle beside or below
        # it has left the tank (above it, it is in flight: outside_box).
        self.box_lower = ti.Vector([float(box[0][0]), float(box[0][1])])
        self.box_upper = ti.Vector([float(box[1][0]), float(box[1][1])])
        self.escaped = ti.field(ti.i32, ())
        # m: the farthest a fluid particle's pressure correction may move it in a step (0: no
        # limit; solver.max_correction_shift says why), the square of the farthest one was asked
        # to move in the run, and how many corrections the limit has shortened
        self.max_shift = float(max_shift)
        self.largest_shift2 = ti.field(particles.real, ())
        self.capped = ti.field(ti.i32, ())
        # Geometry of each neighbour-list pair at the positions of the pressure stage (written by
        # compute_number_density, read by the PPE assembly, the dummy pressure and the pressure
        # gradient, which see the same positions): w(r, re_n) and 1/r (0 for r = 0). Each pair's
        # square root and division are then taken once a step instead of four times.
        shape = (particles.n_particles, cells.max_neighbours)
        self.pair_w = ti.field(particles.real, shape)
        self.pair_inv_r = ti.field(particles.real, shape)
        # 1 where every moving particle in i's list has i's viscosity (set with the pair geometry,
        # read by the next step's explicit stage, which uses the same list): the pair viscosity is
        # then mu_i throughout and the neighbours' materials need not be read, about a third of
        # that stage's time where every pair is of one material (sediment_fluid, fast preset).
        # 0, the full pair viscosity, until the first number density and after a list is rebuilt
        # between steps (lists_rebuilt), and wherever the list holds a non-Newtonian particle,
        # whose viscosity changes between the number density and the next explicit stage.
        self.uniform_viscosity = ti.field(ti.i32, particles.n_particles)
        if gradient == "cmps":
            # p^_i, the minimum pressure over i and its neighbours (find_minimum_pressure)
            self.p_hat = ti.field(particles.real, particles.n_particles)

    def lists_rebuilt(self):
        """The neighbour lists changed between steps (a clast added): the next explicit stage
        takes the full pair viscosity, whatever the last number density found."""
        self.uniform_viscosity.fill(0)

    @ti.func
    def viscous_and_gravity_acceleration(self, i):
        coef = 2.0 * DIM / (self.c.lam * self.c.n0_lap)
        lap = ti.Vector.zero(self.pt.real, DIM)
        if self.uniform_viscosity[i]:
            lap = self.pt.mu[i] * self.viscous_sum(i, True)
        else:
            lap = self.viscous_sum(i, False)
        return coef * lap / self.pt.rho[i] + self.gravity

    @ti.func
    def viscous_sum(self, i, uniform: ti.template()):
        """sum_j mu_ij (u_j - u_i) w_ij, without mu_ij where every pair's is mu_i (uniform)."""
        xi = self.pt.x[i]
        vi = self.pt.v[i]
        mui = self.pt.mu[i]
        lap = ti.Vector.zero(self.pt.real, DIM)
        for k in range(self.cells.nbr_count[i]):
            j = self.cells.nbr[i, k]
            term = (self.pt.v[j] - vi) * weight((self.pt.x[j] - xi).norm(), self.c.re_lap)
            if ti.static(not uniform):
                term *= pair_viscosity(self.pt.kind[j], mui, self.pt.mu[j])
            lap += term
        return lap

    @ti.func
    def collision_velocity_change(self, i):
        """Koshizuka's collision model: pairs of moving particles closer than the collision
        distance that still approach exchange the approaching part of their normal velocity
        as an inelastic collision. Keeps particles from clumping where the pressure solve is
        noisy (splashes, impacts). Fluid against a body member counts too (the member's share is
        then averaged into its body by the rigid projection; without it water was squeezed into a
        landing cobble and shot out at 44 m/s); body against body is left to the DEM contacts.
        Fluid against a fixed wall or dummy particle counts as a collision with an immovable
        partner: a clast sliding into the shore pushed a water particle through the one-particle
        wall layer (it left at 936 m/s)."""
        dist = self.collision_distance
        e = self.collision_restitution
        dvi = ti.Vector.zero(self.pt.real, DIM)
        kind_i = self.pt.kind[i]
        xi = self.pt.x[i]
        vi = self.pt.v[i]
        mi = self.pt.rho[i]
        for k in range(self.cells.nbr_count[i]):
            j = self.cells.nbr[i, k]
            d = self.pt.x[j] - xi
            r2 = d.dot(d)
            kind_j = self.pt.kind[j]
            fixed = is_fixed(kind_j)
            partner = is_moving(kind_j) or fixed
            if kind_i == BODY:
                partner = is_fluid(kind_j)  # bodies and walls: DEM contacts
            if r2 < dist * dist and r2 > 0 and partner:
                nrm = d / ti.sqrt(r2)
                vj = ti.Vector.zero(self.pt.real, DIM)
                share = 1.0  # of the approach an immovable partner reflects
                if not fixed:
                    vj = self.pt.v[j]
                    share = self.pt.rho[j] / (mi + self.pt.rho[j])
                approach = (vi - vj).dot(nrm)
                if approach > 0:
                    dvi -= (1.0 + e) * share * approach * nrm
        return dvi

    @ti.kernel
    def predict(self, dt: ti.template()):
        """The explicit stage (SPEC 5.1): u* = u + dt (mu/rho lap u + g), r* = r + dt u*. All
        accelerations are found before any particle moves."""
        for i in self.pt.x:
            acc = ti.Vector.zero(self.pt.real, DIM)
            if is_moving(self.pt.kind[i]) and self.implicit_row(i) < 0:
                acc = self.viscous_and_gravity_acceleration(i)
            self.pt.dv[i] = acc
        for i in self.pt.x:
            if is_moving(self.pt.kind[i]):
                row = self.implicit_row(i)
                if row < 0:
                    self.pt.v[i] += dt[None] * self.pt.dv[i]
                elif ti.static(self.has_rheology):
                    self.pt.v[i] = self.rheology.u[row]
                self.pt.x[i] += dt[None] * self.pt.v[i]

    @ti.func
    def implicit_row(self, i):
        """i's row in the implicit viscous step of the non-Newtonian particles (rheology.py),
        which has given its u* before this stage; -1 for a particle whose step is explicit."""
        row = -1
        if ti.static(self.has_rheology):
            row = self.rheology.slot[i]
        return row

    @ti.kernel
    def collide(self, dt: ti.template()):
        """The collision model on r*, for the particles the neighbour build found with a
        partner closer than the collision distance."""
        for i in self.pt.x:
            dvi = ti.Vector.zero(self.pt.real, DIM)
            kind_i = self.pt.kind[i]
            if self.cells.has_close[i] and is_moving(kind_i):
                dvi = self.collision_velocity_change(i)
            self.pt.dv[i] = dvi
        for i in self.pt.x:
            if self.cells.has_close[i]:
                self.pt.v[i] += self.pt.dv[i]
                self.pt.x[i] += dt[None] * self.pt.dv[i]

    @ti.kernel
    def compute_number_density(self, beta: ti.f64):
        """n*_i and the free-surface flag n*_i < beta n0 (SPEC 5.3), each list pair's geometry
        for the pressure stage (pair_w, pair_inv_r) and uniform_viscosity for the next step."""
        for i in self.pt.x:
            if takes_pressure(self.pt.kind[i]):  # the particles with a neighbour list
                xi = self.pt.x[i]
                mu_i = self.pt.mu[i]
                n = 0.0
                mixed = 0
                for k in range(self.cells.nbr_count[i]):
                    j = self.cells.nbr[i, k]
                    d = self.pt.x[j] - xi
                    r2 = d.dot(d)
                    # a non-Newtonian neighbour's viscosity changes before the next explicit stage
                    mixed |= ti.cast(is_moving(self.pt.kind[j]) and (self.pt.mu[j] != mu_i or self.implicit_row(j) >= 0),
                                     ti.i32)
                    inv_r = 0.0
                    if r2 > 0:
                        inv_r = 1.0 / ti.sqrt(r2)
                    w = weight_of_inverse(inv_r, self.c.re_n)
                    self.pair_w[i, k] = w
                    self.pair_inv_r[i, k] = inv_r
                    n += w
                self.pt.n[i] = n
                self.uniform_viscosity[i] = 1 - mixed
                self.pt.surface[i] = 1 if n < beta * self.c.n0 else 0
            else:
                self.pt.surface[i] = 0

    @ti.func
    def velocity_divergence(self, i):
        """<div u>_i = (d/n0) sum_j (u_j - u_i).r_ij w(r_ij, re_n) / |r_ij|^2 over i's list, from the
        geometry compute_number_density stored; fixed particles enter with their velocity (zero,
        or a gate's), so a wall is felt as one that does not move."""
        xi = self.pt.x[i]
        vi = self.pt.v[i]
        s = ti.cast(0.0, self.pt.real)
        for k in range(self.cells.nbr_count[i]):
            j = self.cells.nbr[i, k]
            inv_r = self.pair_inv_r[i, k]
            s += (self.pt.v[j] - vi).dot(self.pt.x[j] - xi) * self.pair_w[i, k] * inv_r * inv_r
        return s * DIM / self.c.n0

    @ti.func
    def pressure_laplacian_weight(self, i, k):
        """L_ij of list pair k of particle i in the pressure equation's Laplacian,
        <lap p>_i = sum_j L_ij (p_j - p_i), from the geometry compute_number_density stored
        (solver.laplacian):

        - "standard" (Koshizuka & Oka 1996): (2d / (lambda n0)) w(r, re_lap);
        - "hl" (Khayyer & Gotoh 2010): the kernel d2w/dr2 - (1/r) dw/dr = 3 re/r^3 of the
          divergence of the gradient, normalised like lambda normalises the standard one, so a
          quadratic field on a full lattice gives its exact Laplacian: 2 re/r^3 / sum(F x^2)_lattice.
          The paper's 1/n0 in place of that sum reads the Laplacian of a quadratic 1.86x high at
          re = 3.1 l0 and 2.13x at 2.1 (the lattice sums of mps.lattice_derivative_moment), a
          factor the pressure then carries wherever the source is a rate (hs, hs_ecs, mixed)."""
        inv_r = self.pair_inv_r[i, k]
        L = ti.cast(0.0, self.pt.real)
        if ti.static(self.laplacian == "hl"):
            if self.c.re_lap * inv_r > 1.0:
                L = 2.0 * self.c.re_lap * inv_r * inv_r * inv_r / self.c.sum_fx2_lap
        else:
            w = self.pair_w[i, k]
            if ti.static(self.c.re_lap != self.c.re_n):
                w = weight_of_inverse(inv_r, self.c.re_lap)
            L = 2.0 * DIM / (self.c.lam * self.c.n0_lap) * w
        return L

    @ti.func
    def density_rate(self, i):
        """(n_i, (1/n0) dn_i/dt) at the particles' present positions and velocities, over the
        neighbours within re_n: dn/dt = sum_j w'(r_ij) (x_ij . u_ij) / r_ij with w' = -re/r^2,
        x_ij = x_j - x_i, u_ij = u_j - u_i (Khayyer & Gotoh 2009). Fixed particles enter with
        their velocity, as in velocity_divergence."""
        xi = self.pt.x[i]
        vi = self.pt.v[i]
        n = ti.cast(0.0, self.pt.real)
        rate = ti.cast(0.0, self.pt.real)
        for k in range(self.cells.nbr_count[i]):
            j = self.cells.nbr[i, k]
            d = self.pt.x[j] - xi
            r2 = d.dot(d)
            if r2 > 0:
                inv_r = 1.0 / ti.sqrt(r2)
                if self.c.re_n * inv_r > 1.0:
                    n += self.c.re_n * inv_r - 1.0
                    rate -= self.c.re_n * inv_r * inv_r * inv_r * d.dot(self.pt.v[j] - vi)
        return ti.Vector([n, rate / self.c.n0])

    @ti.kernel
    def find_minimum_pressure(self):
        """p^_i of the cmps gradient: the least pressure over i and the pressure-carrying
        particles within re_n of it, at the geometry compute_number_density stored."""
        for i in self.pt.x:
            p_min = self.pt.p[i]
            if takes_pressure(self.pt.kind[i]):
                for k in range(self.cells.nbr_count[i]):
                    j = self.cells.nbr[i, k]
                    if self.pair_w[i, k] > 0 and takes_pressure(self.pt.kind[j]):
                        p_min = ti.min(p_min, self.pt.p[j])
            self.p_hat[i] = p_min

    @ti.func
    def outside_box(self, x):
        # Above the box is flight, not escape: a jet up a wall (the dam break's runs 0.5 m over
        # its 0.8 m walls) comes back down; the cell list clamps it into the top row meanwhile.
        return x[0] < self.box_lower[0] or x[1] < self.box_lower[1] or x[0] > self.box_upper[0]

    @ti.kernel
    def correct_by_pressure_gradient(self, dt: ti.template()):
        """u' = -(dt/rho_i) <grad p>_i; u += u', r += dt u' (SPEC 5.5), with u' left in
        particles.pressure_dv for the rigid projection's torque arm (rigid.py). Two forms of the
        gradient (solver.pressure_gradient):

        - "minimum" (Koshizuka & Oka 1996): (d/n0) sum_j (p_j - p^_i) r_ij w_ij / r^2, p^_i the
          minimum over i and its neighbours; dummy particles carry no pressure and are left out.
        - "constraint": the force a Lagrange multiplier p_k of each constraint n_k = n0 exerts,
          -sum_k p_k dn_k/dx_i (the Hamiltonian MPS of Suzuki, Koshizuka & Oka 2007):
          <grad p>_i = sum_j (p_i + p_j) F_ij r_ij / sum(F x^2)_lattice, F = -w'(r)/r = re/r^3.
          Being the transpose of the number density's Jacobian it moves particles only across
          the constraint surface, so the correction cannot feed particle-scale disorder: on
          still water the total energy only decreases (measured), where the minimum form pumped
          ~6 J/m into it in 1 s. Every neighbour within re_n enters, dummies with their
          extrapolated pressure (extrapolate_dummy_pressure), and p_i + p_j >= 0 keeps every
          pair repulsive.
        - "cmps" (Khayyer & Gotoh 2008): (d/n0) sum_j ((p_i + p_j) - (p^_i + p^_j)) r_ij w_ij / r^2,
          p^ the minimum of find_minimum_pressure. The pair term is symmetric and r_ij is not, so
          the pressure forces of a pair are equal, opposite and along the line between them: a
          body of fluid keeps its linear and angular momentum. On a full lattice a linear field's
          p - p^ is the same everywhere, and the sum gives no gradient: the hydrostatic head is
          carried by the arrangement the pressure compresses the particles into.

        ``gradient_correction`` (Khayyer & Gotoh 2011) turns the minimum form into
        C_i sum_j (p_j - p_i) r_ij w_ij / r^2 with C_i = (sum_j w_ij r_ij r_ij^T / r^2)^-1 over the
        same pairs, which is exact for a linear field on any arrangement, the free surface's
        one-sided neighbourhoods included. A particle whose matrix is near singular (determinant
        below MPSConstants.corrective_det_min: a splash with a few
        neighbours on one line) keeps Koshizuka's form.

        A body member does not take pressure from wall and dummy particles: against a wall the
        DEM contact is the solid's response, and a wall drawn on the lattice as a staircase
        pushed members resting on a slope off it (a slab on a 20 degree slope chattered down it
        at mu_f = 0.8).

        Also leaves, for the next step's time-step choice, the largest speed in u_max and the
        largest closing rate (closing speed / distance, of v*) of a listed pair with a fluid
        particle in it in close_rate; and counts particles whose speed or position is not finite
        (NaN fails every comparison) and those outside the box."""
        coef = DIM / self.c.n0
        coef_c = 1.0 / self.c.sum_fx2
        self.close_rate[None] = 0.0
        for i in self.pt.x:
            grad = ti.Vector.zero(self.pt.real, DIM)
            kind_i = self.pt.kind[i]
            if is_moving(kind_i):
                # sum_j (p_j -/+ p_i) e_j = sum_j p_j e_j -/+ p_i sum_j e_j: one pass finds both
                # sums (and p^, the minimum, for Koshizuka's form).
                xi = self.pt.x[i]
                vi = self.pt.v[i]
                p_min = self.pt.p[i]
                weighted_p = ti.Vector.zero(self.pt.real, DIM)
                weighted = ti.Vector.zero(self.pt.real, DIM)
                moment = ti.Matrix.zero(self.pt.real, DIM, DIM)  # sum e r^T, the corrective matrix's inverse
                rate = ti.cast(0.0, self.pt.real)
                for k in range(self.cells.nbr_count[i]):
                    j = self.cells.nbr[i, k]
                    d = self.pt.x[j] - xi
                    w = self.pair_w[i, k]
                    inv_r = self.pair_inv_r[i, k]
                    if is_fluid(kind_i) or is_fluid(self.pt.kind[j]):  # bodies meet in the DEM
                        rate = ti.max(rate, (vi - self.pt.v[j]).dot(d) * inv_r * inv_r)
                    # a body member takes no pressure from fixed particles: see the docstring
                    near = w > 0 and not (kind_i == BODY and is_fixed(self.pt.kind[j]))
                    if ti.static(self.gradient == "constraint"):
                        if near:
                            e = d * (self.c.re_n * inv_r * inv_r * inv_r)
                            weighted_p += self.pt.p[j] * e
                            weighted += e
                    else:
                        if near and takes_pressure(self.pt.kind[j]):
                            e = d * (w * inv_r * inv_r)
                            p_min = ti.min(p_min, self.pt.p[j])
                            if ti.static(self.gradient == "cmps"):
                                weighted_p += (self.pt.p[j] - self.p_hat[j]) * e
                            else:
                                weighted_p += self.pt.p[j] * e
                            weighted += e
                            if ti.static(self.gradient_correction):
                                moment += e.outer_product(d)
                if ti.static(self.gradient == "constraint"):
                    grad = coef_c * (weighted_p + self.pt.p[i] * weighted)
                elif ti.static(self.gradient == "cmps"):
                    grad = coef * (weighted_p + (self.pt.p[i] - self.p_hat[i]) * weighted)
                else:
                    grad = coef * (weighted_p - p_min * weighted)
                    if ti.static(self.gradient_correction):
                        if moment.determinant() > self.c.corrective_det_min:
                            grad = moment.inverse() @ (weighted_p - self.pt.p[i] * weighted)
                ti.atomic_max(self.close_rate[None], rate)
            self.pt.pressure_dv[i] = -dt[None] / self.pt.rho[i] * grad
        self.u_max[None] = 0.0
        self.non_finite[None] = 0
        self.escaped[None] = 0
        for i in self.pt.x:
            if is_moving(self.pt.kind[i]):
                if is_fluid(self.pt.kind[i]):
                    self.limit_shift(i, dt[None])
                self.pt.v[i] += self.pt.pressure_dv[i]
                self.pt.x[i] += dt[None] * self.pt.pressure_dv[i]
                self.watch_particle(i)

    @ti.func
    def limit_shift(self, i, dt):
        """Shorten fluid particle i's correction u' to move it at most max_shift this step, and
        count it. Only a particle squeezed far past its neighbours' spacing asks for more: over
        18 landslide piles (2.5 s) the largest were 0.04-0.09 l0 at the balanced preset and
        0.12-0.43 l0 at the fast one, where water pressed under a landing clast at l0 = 0.005 m
        asked for 0.27, 0.42 and 1.8 l0 in its last steps before it was shot out at 911 m/s."""
        dv = self.pt.pressure_dv[i]
        shift2 = dv.dot(dv) * dt * dt  # squared: the square root only where the limit acts
        ti.atomic_max(self.largest_shift2[None], shift2)
        if ti.static(self.max_shift > 0):
            if shift2 > self.max_shift * self.max_shift:
                self.pt.pressure_dv[i] = dv * (self.max_shift / ti.sqrt(shift2))
                self.capped[None] += 1

    @ti.func
    def watch_particle(self, i):
        """Count moving particle i into u_max, and into non_finite or escaped where it is so."""
        speed = self.pt.v[i].norm()
        ti.atomic_max(self.u_max[None], speed)
        if not (speed < 1e30 and ti.abs(self.pt.x[i][0]) < 1e30 and ti.abs(self.pt.x[i][1]) < 1e30):
            self.non_finite[None] += 1
        elif self.outside_box(self.pt.x[i]):
            self.escaped[None] += 1

    @ti.kernel
    def watch_motion(self):
        """u_max, non_finite and escaped of the moving particles where they stand, for a step that
        runs no pressure correction (a scene without fluid: Simulation.has_fluid)."""
        self.u_max[None] = 0.0
        self.non_finite[None] = 0
        self.escaped[None] = 0
        for i in self.pt.x:
            if is_moving(self.pt.kind[i]):
                self.watch_particle(i)

    @ti.func
    def fluid_density_near(self, i, rho_ref):
        """w-weighted mean density of the moving particles within re_n of wall particle i (the
        fluid the wall holds back), rho_ref where there are none."""
        sw = 0.0
        srho = 0.0
        for k in range(self.cells.nbr_count[i]):
            j = self.cells.nbr[i, k]
            if is_moving(self.pt.kind[j]):
                w = self.pair_w[i, k]
                sw += w
                srho += w * self.pt.rho[j]
        rho = rho_ref
        if sw > 0:
            rho = srho / sw
        return rho

    @ti.kernel
    def extrapolate_dummy_pressure(self, rho_ref: ti.f64):
        """Pressure of the dummy particles for the "constraint" gradient, which (unlike
        Koshizuka's) needs every neighbour's pressure: the w-weighted mean over the wall
        particles within re_n of p_w + rho g.(x_d - x_w), the hydrostatic extrapolation of
        Adami, Hu & Adams (2012) for a fixed wall, with rho the density of the fluid next to the
        wall particle (with the lightest fluid's, 0.05 m of a fluid ten times heavier than the
        water over it read its bottom pressure 8 % high). Left at p = 0, the dummies pulled the water
        towards the walls and the bottom pressure read 19 % high (re_n = 3.1 l0, measured).
        Dummies have no neighbour list, so each wall particle scatters to those in its own."""
        for i in self.pt.x:
            if self.pt.kind[i] == DUMMY:
                self.pt.dv[i] = ti.Vector.zero(self.pt.real, DIM)
        for i in self.pt.x:
            if self.pt.kind[i] == WALL:
                xi = self.pt.x[i]
                rho = self.fluid_density_near(i, rho_ref)
                for k in range(self.cells.nbr_count[i]):
                    j = self.cells.nbr[i, k]
                    if self.pt.kind[j] == DUMMY:
                        w = self.pair_w[i, k]
                        val = self.pt.p[i] + rho * self.gravity.dot(self.pt.x[j] - xi)
                        ti.atomic_add(self.pt.dv[j], ti.Vector([w * val, w], dt=self.pt.real))
        for i in self.pt.x:
            if self.pt.kind[i] == DUMMY:
                acc = self.pt.dv[i]
                p = 0.0
                if acc[1] > 0:
                    p = ti.max(acc[0] / acc[1], 0.0)
                self.pt.p[i] = p

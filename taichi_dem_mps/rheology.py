"""Non-Newtonian fluids: the effective viscosity of a yield-stress material and its implicit
viscous step.

A material's ``rheology`` (config.Material) sets the dynamic viscosity its particles take each
step from their strain rate gamma_dot = sqrt(2 D':D') (D' the deviatoric part of the strain-rate
tensor, so simple shear u = gamma y gives gamma) and, for mu(I), their pressure p:

- ``bingham``: eta = rho nu + tau_y / gamma_dot (Bingham 1922);
- ``mu_i``: eta = rho nu + mu(I) p / gamma_dot, mu(I) = mu_s + (mu_2 - mu_s) / (1 + I0 / I),
  I = gamma_dot d / sqrt(p / rho), p = max(p, 0) (Jop, Forterre & Pouliquen 2006). The pressure
  is the mixture's, the pore water's included: the fluid is one phase here, and under water the
  law then holds more friction than a law on the effective pressure would (a limit of the model).

Both are regularised by a cap, eta <= rho nu_cap (the bi-viscosity model of O'Donovan & Tanner
1984): where the material does not yield it is a very viscous fluid, which creeps at about its
stress times its depth over rho nu_cap. A cap that holds a layer still is far above what an
explicit step allows (the explicit limit lambda / (4 d nu) is 3.1e-5 s at l0 = 0.01 m and
nu_cap = 1 m^2/s), so these particles take their viscous step implicitly (backward Euler):

    rho_i u*_i - dt sum_j a_ij (u*_j - u*_i) = rho_i (u_i + dt g),   a_ij = (2d / (lambda n0)) eta_ij w_ij,

with u*_j the unknown for a non-Newtonian neighbour and u_j, the start of the step's, for any
other (water, a clast, a wall), which take their own viscous step explicitly as before. The
system is symmetric positive definite (eta_ij = eta_ji, the harmonic mean of mps.pair_viscosity)
and is solved by Jacobi-preconditioned CG, warm-started from u. The explicit limit then binds
only the Newtonian materials: a Newtonian particle's pair viscosity with a non-Newtonian one is the
harmonic mean, at most twice its own.
"""

import numpy as np
import taichi as ti

from .failures import SimulationFailure
from .mps import pair_viscosity, weight
from .particles import DIM

BINGHAM = 0
MU_I = 1
LAWS = {"bingham": BINGHAM, "mu_i": MU_I}

# A choice: the relative residual of each velocity component the CG stops at. The viscous step is a
# velocity update of O(dt g); 1e-9 of it is far below the pressure solve's own tolerance.
TOLERANCE = 1e-9
# A choice: far more than the 5-60 iterations a step the tests' layers take (rheology_iterations in
# summary.json); a step that reaches it is reported, not hidden (ViscousSolveStalled).
MAX_ITERATIONS = 2000


class ViscousSolveStalled(SimulationFailure):
    """The implicit viscous step did not converge."""


def non_newtonian(layout):
    """Indices of the particles whose material is non-Newtonian (fluid particles only: a clast
    member is rigid whatever its material says)."""
    laws = np.array([not m.newtonian for m in layout.materials] + [False])  # [-1]: a wall's
    return np.flatnonzero(laws[layout.material] & (layout.body < 0))


@ti.data_oriented
class Rheology:
    """The effective viscosity and the implicit viscous step of the non-Newtonian particles
    (``ids``, indices into the particle store), each with its material's law."""

    def __init__(self, particles, cells, constants, layout, ids, gravity):
        self.pt = particles
        self.cells = cells
        self.c = constants
        self.gravity = ti.Vector([float(gravity[0]), float(gravity[1])])
        # m^2/s^2: |g| l0 / 2. MPS holds p = 0 at the free-surface particles' centres, half a
        # spacing below the surface their volumes end at, so a particle's p lacks the weight of
        # that half spacing: in a layer on an incline p read rho g cos(theta) l0 / 2 below the
        # hydrostatic head at every depth while the shear stress carries all the weight above,
        # and mu(I) made of p the layer ran at 1.4x Bagnold's speed and rising (10 rows,
        # tests/test_rheology.py). The law takes p + rho |g| l0 / 2.
        self.half_spacing_head = 0.5 * float(np.hypot(*gravity)) * constants.l0
        n = self.n = len(ids)
        real = particles.real
        self.ids = ti.field(ti.i32, n)
        self.slot = ti.field(ti.i32, particles.n_particles)  # i's row, -1 for an explicit particle
        # each row's law and constants (SI): plain fields, a row's material is fixed
        self.law = ti.field(ti.i32, n)
        self.mu_base = ti.field(real, n)  # rho nu, Pa s
        self.mu_cap = ti.field(real, n)  # rho nu_cap, Pa s
        self.tau_y = ti.field(real, n)  # Pa
        self.mu_s = ti.field(real, n)
        self.mu_2 = ti.field(real, n)
        self.i0 = ti.field(real, n)
        self.grain = ti.field(real, n)  # m
        # the system: row s's diagonal, its off-diagonal a_ij towards rows col (-1: none), the
        # right-hand side and the CG's vectors (two components solved side by side)
        shape = (n, cells.max_neighbours)
        self.off = ti.field(real, shape)
        self.col = ti.field(ti.i32, shape)
        self.diag = ti.field(real, n)
        self.b = ti.Vector.field(DIM, real, n)
        self.u = ti.Vector.field(DIM, real, n)
        self.r = ti.Vector.field(DIM, real, n)
        self.d = ti.Vector.field(DIM, real, n)
        self.ad = ti.Vector.field(DIM, real, n)
        self.iterations = ti.field(ti.i32, ())
        self.converged = ti.field(ti.i32, ())
        self.load(layout, ids)

    def load(self, layout, ids):
        mats = [layout.materials[k] for k in layout.material[ids]]
        constants = np.array([[m.density * m.viscosity, m.density * m.viscosity_cap, m.yield_stress or 0.0,
                               m.mu_s, m.mu_2, m.i0, m.grain_diameter] for m in mats],
                             dtype=np.float64 if self.pt.real == ti.f64 else np.float32)
        self.load_rows(np.asarray(ids, dtype=np.int32), np.array([LAWS[m.rheology] for m in mats], dtype=np.int32),
                       constants)

    @ti.kernel
    def load_rows(self, ids: ti.types.ndarray(), law: ti.types.ndarray(), constants: ti.types.ndarray()):
        """Every row's particle, law and constants, and every particle's row, in one kernel, not a
        from_numpy each: a kernel's first launch in a process costs some 15-25 ms even from the
        offline cache (particles.Particles.load)."""
        for i in self.slot:
            self.slot[i] = -1
        for s in range(ids.shape[0]):
            self.ids[s] = ids[s]
            self.slot[ids[s]] = s
            self.law[s] = law[s]
            self.mu_base[s] = constants[s, 0]
            self.mu_cap[s] = constants[s, 1]
            self.tau_y[s] = constants[s, 2]
            self.mu_s[s] = constants[s, 3]
            self.mu_2[s] = constants[s, 4]
            self.i0[s] = constants[s, 5]
            self.grain[s] = constants[s, 6]

    # ------------------------------------------------------------------ the effective viscosity
    @ti.func
    def shear_rate(self, i):
        """gamma_dot_i = sqrt(2 D':D') from <grad u>_i = (sum_j u_ij e_ij^T) M_i^-1,
        e_ij = r_ij w(r_ij, re_n) / r^2 and M_i = sum_j r_ij e_ij^T over i's list, which is exact for
        a linear velocity field on any arrangement: at the free surface and beside a wall too,
        where the plain MPS gradient reads it short. Walls enter with their velocity (no slip).
        A particle whose M is near singular (mps.MPSConstants.corrective_det_min, as in
        mps.correct_by_pressure_gradient) takes the plain gradient."""
        xi = self.pt.x[i]
        vi = self.pt.v[i]
        g = ti.Matrix.zero(self.pt.real, DIM, DIM)
        m = ti.Matrix.zero(self.pt.real, DIM, DIM)
        for k in range(self.cells.nbr_count[i]):
            j = self.cells.nbr[i, k]
            d = self.pt.x[j] - xi
            r2 = d.dot(d)
            if r2 > 0:
                e = d * (weight(ti.sqrt(r2), self.c.re_n) / r2)
                g += (self.pt.v[j] - vi).outer_product(e)
                m += d.outer_product(e)
        grad = g * (DIM / self.c.n0)
        if m.determinant() > self.c.corrective_det_min:
            grad = g @ m.inverse()
        strain = 0.5 * (grad + grad.transpose())
        strain -= 0.5 * strain.trace() * ti.Matrix.identity(self.pt.real, DIM)
        return ti.sqrt(2.0 * (strain * strain).sum())

    @ti.func
    def effective_viscosity(self, s, gamma_dot, p):
        """eta of row s at shear rate gamma_dot and pressure p (the module's docstring): the
        yield part's stress over gamma_dot, or the cap where that is larger (at rest too)."""
        stress = self.tau_y[s]
        if self.law[s] == MU_I:
            rho = self.pt.rho[self.ids[s]]
            p_grain = ti.max(p, 0.0) + rho * self.half_spacing_head
            inertial = gamma_dot * self.grain[s] / ti.sqrt(p_grain / rho)
            stress = (self.mu_s[s] + (self.mu_2[s] - self.mu_s[s]) * inertial / (inertial + self.i0[s])) * p_grain
        eta = self.mu_base[s]
        if stress > 0:
            eta = self.mu_cap[s]
            if stress < (self.mu_cap[s] - self.mu_base[s]) * gamma_dot:
                eta = self.mu_base[s] + stress / gamma_dot
        return eta

    @ti.kernel
    def update_viscosity(self):
        """Each non-Newtonian particle's viscosity from its strain rate and its pressure now (the
        last step's pressure): written into particles.mu, which the pair viscosities read."""
        for s in range(self.n):
            i = self.ids[s]
            self.pt.mu[i] = self.effective_viscosity(s, self.shear_rate(i), self.pt.p[i])

    # ------------------------------------------------------------------ the implicit step
    @ti.func
    def pair_viscosity(self, j, mu_i):
        """eta_ij of a non-Newtonian particle i and its neighbour j: the arithmetic mean with
        another non-Newtonian particle, mps.pair_viscosity (the harmonic mean between phases, i's
        own against a wall) with any other. The arithmetic mean is what a divergence of the
        particles' stresses, (sigma_i + sigma_j) / 2, gives; the harmonic mean would let the free
        surface's particles, which have p = 0 and so no granular viscosity, shear off the layer
        under them: a mu(I) layer's top row ran down an incline at twice Bagnold's speed."""
        mu = 0.5 * (mu_i + self.pt.mu[j])
        if self.slot[j] < 0:
            mu = pair_viscosity(self.pt.kind[j], mu_i, self.pt.mu[j])
        return mu

    @ti.func
    def times(self, s, v: ti.template()):
        """Row s of the system times v (a field over the rows)."""
        out = self.diag[s] * v[s]
        for k in range(self.cells.nbr_count[self.ids[s]]):
            c = self.col[s, k]
            if c >= 0:
                out -= self.off[s, k] * v[c]
        return out

    @ti.kernel
    def solve(self, dt: ti.template()):
        """u* of every non-Newtonian particle (into self.u), the other particles' velocities held
        at the start of the step's. The rows are assembled in parallel; the CG runs serially, as
        the pressure solve's one-kernel driver does on a CPU."""
        coef = 2.0 * DIM / (self.c.lam * self.c.n0_lap) * dt[None]
        for s in range(self.n):
            i = self.ids[s]
            xi = self.pt.x[i]
            mu_i = self.pt.mu[i]
            rho_i = self.pt.rho[i]
            diag = rho_i
            b = rho_i * (self.pt.v[i] + dt[None] * self.gravity)
            for k in range(self.cells.nbr_count[i]):
                j = self.cells.nbr[i, k]
                a = coef * self.pair_viscosity(j, mu_i) * weight((self.pt.x[j] - xi).norm(), self.c.re_lap)
                diag += a
                self.col[s, k] = self.slot[j]
                self.off[s, k] = a
                if self.slot[j] < 0:
                    b += a * self.pt.v[j]
            self.diag[s] = diag
            self.b[s] = b
            self.u[s] = self.pt.v[i]
        ti.loop_config(serialize=True)
        for _ in range(1):
            rz = ti.Vector.zero(self.pt.real, DIM)
            bb = ti.Vector.zero(self.pt.real, DIM)
            for s in range(self.n):
                r = self.b[s] - self.times(s, self.u)
                self.r[s] = r
                self.d[s] = r / self.diag[s]
                rz += r * r / self.diag[s]
                bb += self.b[s] * self.b[s]
            limit = TOLERANCE * TOLERANCE * bb
            it = 0
            done = 0
            while it < MAX_ITERATIONS and not done:
                dad = ti.Vector.zero(self.pt.real, DIM)
                for s in range(self.n):
                    self.ad[s] = self.times(s, self.d)
                    dad += self.d[s] * self.ad[s]
                alpha = ti.Vector.zero(self.pt.real, DIM)
                for c in ti.static(range(DIM)):
                    if dad[c] > 0:
                        alpha[c] = rz[c] / dad[c]
                rr = ti.Vector.zero(self.pt.real, DIM)
                rz_new = ti.Vector.zero(self.pt.real, DIM)
                for s in range(self.n):
                    self.u[s] += alpha * self.d[s]
                    self.r[s] -= alpha * self.ad[s]
                    rr += self.r[s] * self.r[s]
                    rz_new += self.r[s] * self.r[s] / self.diag[s]
                it += 1
                done = 1
                for c in ti.static(range(DIM)):
                    if rr[c] > limit[c]:
                        done = 0
                beta = ti.Vector.zero(self.pt.real, DIM)
                for c in ti.static(range(DIM)):
                    if rz[c] > 0:
                        beta[c] = rz_new[c] / rz[c]
                rz = rz_new
                for s in range(self.n):
                    self.d[s] = self.r[s] / self.diag[s] + beta * self.d[s]
            self.iterations[None] = it
            self.converged[None] = done

    def step(self, dt):
        """The viscosity update and the implicit viscous step of one MPS step; returns the CG's
        iterations. ``dt`` is the solver's 0-d step field."""
        self.update_viscosity()
        self.solve(dt)
        if not self.converged[None]:
            raise ViscousSolveStalled(f"the implicit viscous step of the non-Newtonian materials did not "
                                      f"converge in {MAX_ITERATIONS} iterations")
        return self.iterations[None]

"""Independent reference data shipped with the package, and how results are scored on them.

``data/martin_moyce_1952_surge_front.csv``: Martin & Moyce (1952), Phil. Trans. R. Soc. A 244,
dam-break surge front, digitised values as commonly republished (copied from the project's
shared reference set). Z = x/a from the back wall, T = t sqrt(2 g / a) for n^2 = 2.
"""

import math
from importlib import resources

import numpy as np


def _read(name):
    text = resources.files("taichi_dem_mps").joinpath("data", name).read_text()
    rows = [line.split(",") for line in text.splitlines() if line and not line.startswith("#")]
    return rows


def martin_moyce_front(n2=2):
    """(T, Z) arrays of the surge front for the given n^2."""
    rows = [(float(t), float(z)) for m, t, z in _read("martin_moyce_1952_surge_front.csv")
            if int(m) == n2]
    t, z = np.array(rows).T
    return t, z


def dimensionless_front(t, front, a, g=9.81):
    """T = t sqrt(2 g / a), Z = front / a (n^2 = 2)."""
    return np.asarray(t) * math.sqrt(2 * g / a), np.asarray(front) / a


def front_error(t, front, a, g=9.81, t_min=0.84, z_max=3.9):
    """RMS relative error of the simulated front against Martin & Moyce (n^2 = 2), over the
    experimental points with T >= t_min and Z < z_max (before the far wall), the simulated Z
    interpolated at each experimental T."""
    T_exp, Z_exp = martin_moyce_front(2)
    keep = (T_exp >= t_min) & (Z_exp < z_max)
    T_sim, Z_sim = dimensionless_front(t, front, a, g)
    if T_sim.max() < T_exp[keep].max():
        raise ValueError(f"simulation ends at T = {T_sim.max():.2f}, before the last reference "
                         f"point T = {T_exp[keep].max():.2f}")
    Z_at = np.interp(T_exp[keep], T_sim, Z_sim)
    rel = (Z_at - Z_exp[keep]) / Z_exp[keep]
    return float(np.sqrt(np.mean(rel ** 2)))

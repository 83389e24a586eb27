"""Plots of recorded series against their references (matplotlib, Agg: no display needed)."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .outputs import written_whole  # noqa: E402
from .references import buchner_p1, dimensionless_front, front_error, martin_moyce_front  # noqa: E402


def finish(fig, ax, path, xlabel, ylabel, legend_loc):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(loc=legend_loc)
    fig.tight_layout()
    with written_whole(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def plot_front(path, t, front, a, g):
    T, Z = dimensionless_front(t, front, a, g)
    T_exp, Z_exp = martin_moyce_front(2)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.plot(T, Z, "-", color="tab:blue", label="taichi-dem-mps")
    ax.plot(T_exp, Z_exp, "o", color="k", mfc="none", label="Martin & Moyce (1952), $n^2=2$")
    try:
        ax.set_title(f"dam-break surge front (RMS rel. error {100 * front_error(t, front, a, g):.1f} %)")
    except ValueError:
        ax.set_title("dam-break surge front")
    ax.set_xlim(0, max(3.5, float(np.max(T))))
    ax.set_ylim(1, 4.2)
    finish(fig, ax, path, r"$T = t\,\sqrt{2g/a}$", r"$Z = x/a$", "upper left")


def plot_bottom_pressure(path, t, p, rho, g, h):
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.plot(t, p, "-", color="tab:blue", lw=1, label="bottom wall row, mean")
    ax.axhline(rho * g * h, color="k", ls="--", label=r"$\rho g h$")
    ax.set_title("still water: bottom pressure")
    finish(fig, ax, path, "t (s)", "pressure (Pa)", "lower right")


def plot_rebounds(path, t, height, apex_t, apex_h, target):
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.plot(t, 1000 * np.asarray(height), "-", color="tab:blue", lw=1, label="centre of mass")
    ax.plot(apex_t, 1000 * np.asarray(apex_h), "o", color="tab:red", label="apexes")
    e = np.sqrt(np.asarray(apex_h[1:]) / np.asarray(apex_h[:-1]))
    model = 1000 * apex_h[0] * target ** (2 * np.arange(len(apex_h)))
    ax.plot(apex_t, model, "k--", lw=1, label=f"$h_0 e^{{2k}}$, e = {target}")
    ax.set_title(f"drop test: e = {np.mean(e[:3]):.3f} (mean of first 3 bounces)" if len(e) else "drop test")
    finish(fig, ax, path, "t (s)", "height above first touch (mm)", "upper right")


def plot_gauges(path, lines, title=""):
    """Water-surface elevation against time: ``lines`` of (label, t, eta), one per gauge or per
    scene."""
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for label, t, eta in lines:
        ax.plot(t, 1e3 * np.asarray(eta), "-", lw=1.2, label=label)
    ax.axhline(0.0, color="k", lw=0.6)
    if title:
        ax.set_title(title)
    finish(fig, ax, path, "t (s)", r"$\eta$ (mm)", "upper right")


def plot_impact(path, t_star, P, probe, scores):
    """A wall probe against Buchner's (2002) P1, in his scaling, up to t sqrt(g/H) = 7."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    t_exp, p_exp = buchner_p1()
    ax.plot(t_star, P, "-", color="tab:blue", lw=1, label=f"taichi-dem-mps, probe {probe}")
    ax.plot(t_exp, p_exp, "o", color="k", mfc="none", ms=4, label="Buchner (2002), P1")
    parts = [f"{what} {100 * scores[key]:+.1f} %" for what, key in (("surge arrives", "arrival_relative_error"),
                                                                   (f"{probe} rises", "impact_relative_error"))
             if scores[key] is not None]
    ax.set_title("impact on the far wall" + (f": {', '.join(parts)} from the experiment's time" if parts else ""),
                 fontsize=10)
    ax.set_xlim(0, 7)
    finish(fig, ax, path, r"$t\,\sqrt{g/H}$", r"$p / (\rho g H)$", "upper left")


def plot_series(path, t, columns, ylabel, title="", scale=1.0):
    """Recorded columns against time (``columns``: {label: values}), times ``scale``."""
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for label, values in columns.items():
        ax.plot(t, scale * np.asarray(values), "-", lw=1.0, label=label)
    if title:
        ax.set_title(title)
    finish(fig, ax, path, "t (s)", ylabel, "upper right")


def plot_ensemble_gauges(path, series, title=""):
    """An ensemble's gauge series, scene by scene (``series``: {scene: (t, eta of each member,
    an array members x times)}): each member faint, the mean bold in a band of one sample sd."""
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for k, (name, (t, eta)) in enumerate(series.items()):
        colour = f"C{k}"
        mm = 1e3 * eta
        ax.plot(t, mm.T, "-", color=colour, lw=0.5, alpha=0.25)
        mean = mm.mean(axis=0)
        if len(mm) > 1:
            sd = mm.std(axis=0, ddof=1)
            ax.fill_between(t, mean - sd, mean + sd, color=colour, alpha=0.25, lw=0)
        ax.plot(t, mean, "-", color=colour, lw=1.6, label=f"{name} ({len(mm)} piles)")
    ax.axhline(0.0, color="k", lw=0.6)
    if title:
        ax.set_title(title)
    finish(fig, ax, path, "t (s)", r"$\eta$ (mm): mean $\pm$ 1 sd, members faint", "upper right")

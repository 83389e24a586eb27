"""Statistics over an ensemble's members: each headline figure's mean, spread and 95 %
confidence interval per scene, and the paper's comparison between scenes with its confidence.

A member is one run of a scene from one pile (``packing.seed``): its figures are read from its
summary.json (``member_figures``). The piles of one scene are independent draws, so over n
members a figure's mean has standard error sd / sqrt(n), and its 95 % interval is Student t's,
mean +/- t(0.975, n - 1) * se. Two scenes' piles are drawn independently of each other too (the
same seed settles different materials into a different pile), so the difference of their means
is unpaired: its interval is Welch's, which does not assume equal spreads (cobbles alone spread
less than sediment fluid). How sure a ranking is comes from the bootstrap: the fraction of
resamples (each scene's members drawn again with replacement) in which it holds.
"""

import itertools

import numpy as np

CONFIDENCE = 0.95
# Resamples for the ranking probabilities: their Monte Carlo error is at most
# sqrt(0.25 / 10,000) = 0.5 percentage points, below the two digits the tables print.
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0  # a fixed seed: the same members always give the same probabilities

# (key, label, unit scale for the tables, unit), in the order the tables list them.
FIGURES = (
    ("first_crest_height_m", "first crest", 1e3, "mm"),
    ("first_crest_time_s", "first crest time", 1.0, "s"),
    ("max_elevation_m", "maximum elevation", 1e3, "mm"),
    ("entry_time_s", "entry time", 1.0, "s"),
    ("front_velocity_m_s", "front velocity at entry", 1.0, "m/s"),
    ("thickness_m", "slide thickness at entry", 1e3, "mm"),
    ("deposit_x_min_m", "deposit x min", 1.0, "m"),
    ("deposit_x_max_m", "deposit x max", 1.0, "m"),
    ("deposit_centroid_x_m", "deposit centroid x", 1.0, "m"),
)
HEADLINE = "first_crest_height_m"


def member_figures(summary):
    """The headline figures of one run (None where the run has none: no crest at the gauge, a
    slide that never entered)."""
    gauge = next(iter(summary.get("gauges", {}).values()), {})
    entry = summary.get("entry") or {}
    deposit = summary.get("deposit") or {}
    return {
        "first_crest_height_m": gauge.get("first_crest_height_m"),
        "first_crest_time_s": gauge.get("first_crest_time_s"),
        "max_elevation_m": gauge.get("max_elevation_m"),
        "entry_time_s": entry.get("time_s"),
        "front_velocity_m_s": entry.get("front_velocity_m_s"),
        "thickness_m": entry.get("thickness_m"),
        "deposit_x_min_m": deposit.get("x_min_m"),
        "deposit_x_max_m": deposit.get("x_max_m"),
        "deposit_centroid_x_m": deposit["centroid_m"][0] if "centroid_m" in deposit else None,
    }


def t_quantile(df):
    from scipy.stats import t
    return float(t.ppf(0.5 + CONFIDENCE / 2, df))


def describe(values):
    """n, mean, sample sd, standard error and the Student t 95 % interval of ``values``. One
    value has no spread: sd, se and the interval are None, with a note saying why (JSON has no
    NaN)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        return {"n": 0, "mean": None, "sd": None, "se": None, "ci95": None, "note": "no member has this figure"}
    out = {"n": int(x.size), "mean": float(x.mean()), "sd": None, "se": None, "ci95": None}
    if x.size == 1:
        out["note"] = "one member: no spread, no confidence interval"
        return out
    sd = float(x.std(ddof=1))
    se = sd / np.sqrt(x.size)
    half = t_quantile(x.size - 1) * se
    out.update(sd=sd, se=se, ci95=[out["mean"] - half, out["mean"] + half])
    return out


def scene_statistics(members):
    """Per figure, ``describe`` over the members that finished and have it; ``members``: dicts
    with "status" ("done" or "failed") and, when done, "figures"."""
    done = [m for m in members if m["status"] == "done"]
    failed = [m for m in members if m["status"] != "done"]
    stats = {"members": len(members), "finished": len(done), "failed": len(failed), "figures": {}}
    if failed:
        stats["note"] = (f"{len(failed)} of {len(members)} members failed; the statistics are over the "
                         f"{len(done)} that finished")
    for key, *_ in FIGURES:
        stats["figures"][key] = describe([m["figures"][key] for m in done if m["figures"][key] is not None])
    return stats


def welch_interval(a, b):
    """95 % interval of mean(a) - mean(b) for independent samples of unequal spread (Welch)."""
    from scipy.stats import ttest_ind
    ci = ttest_ind(a, b, equal_var=False).confidence_interval(CONFIDENCE)
    return [float(ci.low), float(ci.high)]


def bootstrap_means(samples, rng):
    """BOOTSTRAP_RESAMPLES resampled means of each sample: an array (resamples, samples)."""
    return np.stack([rng.choice(x, size=(BOOTSTRAP_RESAMPLES, len(x))).mean(axis=1) for x in samples], axis=1)


def crest_samples(by_scene):
    return {name: np.array([m["figures"][HEADLINE] for m in members
                            if m["status"] == "done" and m["figures"][HEADLINE] is not None])
            for name, members in by_scene.items()}


def pairwise(by_scene):
    """For each pair of scenes: the difference of their mean first crests (first minus second)
    with Welch's 95 % interval, and the bootstrap probability that the first's mean is the
    higher. A scene with fewer than two crests gives no interval, and says so."""
    samples = crest_samples(by_scene)
    out = []
    for a, b in itertools.combinations(samples, 2):
        xa, xb = samples[a], samples[b]
        entry = {"scenes": [a, b], "n": [len(xa), len(xb)], "difference_m": None, "ci95_m": None,
                 "p_first_higher": None}
        if len(xa) and len(xb):
            entry["difference_m"] = float(xa.mean() - xb.mean())
        if len(xa) > 1 and len(xb) > 1:
            entry["ci95_m"] = welch_interval(xa, xb)
            means = bootstrap_means([xa, xb], np.random.default_rng(BOOTSTRAP_SEED))
            entry["p_first_higher"] = float(np.mean(means[:, 0] > means[:, 1]))
        else:
            entry["note"] = "a scene with fewer than two first crests: no interval, no probability"
        out.append(entry)
    return out


def ranking(by_scene):
    """The scenes ordered by mean first crest, highest first, and the bootstrap probability that
    the whole order holds at once (None when a scene has fewer than two crests)."""
    samples = {k: v for k, v in crest_samples(by_scene).items() if len(v)}
    order = sorted(samples, key=lambda name: -samples[name].mean())
    out = {"order": order, "probability": None}
    if len(order) > 1 and all(len(samples[name]) > 1 for name in order):
        means = bootstrap_means([samples[name] for name in order], np.random.default_rng(BOOTSTRAP_SEED))
        out["probability"] = float(np.mean(np.all(means[:, :-1] > means[:, 1:], axis=1)))
    missing = [name for name in by_scene if name not in samples]
    if missing:
        out["note"] = f"no first crest from {', '.join(missing)}: left out of the ranking"
    return out


def ensemble_statistics(by_scene):
    """ensemble.json's statistics: per scene, the pairs and the ranking (``by_scene``: {scene:
    [member records]})."""
    return {"confidence": CONFIDENCE,
            "interval": "Student t on the member mean; Welch for a difference of two scenes' means",
            "ranking_probability": f"bootstrap, {BOOTSTRAP_RESAMPLES} resamples of each scene's members, seed {BOOTSTRAP_SEED}",
            "scenes": {name: scene_statistics(members) for name, members in by_scene.items()},
            "pairs": pairwise(by_scene),
            "ranking": ranking(by_scene)}


def cell(stat, scale, digits):
    """'mean [lo, hi]' in the table's unit, or the mean alone when there is no interval."""
    if stat["mean"] is None:
        return "--"
    text = f"{scale * stat['mean']:.{digits}f}"
    if stat["ci95"] is not None:
        lo, hi = (scale * v for v in stat["ci95"])
        text += f" [{lo:.{digits}f}, {hi:.{digits}f}]"
    return text


def markdown_tables(stats):
    """ensemble.md: one table of every figure (mean and 95 % interval), the pairs and the
    ranking."""
    from .tradeoff import markdown_row
    digits = {"mm": 1, "s": 2, "m/s": 2, "m": 2}
    header = ["scene", "members (failed)"] + [f"{label} ({unit})" for _, label, _, unit in FIGURES]
    lines = [f"Mean and {100 * stats['confidence']:.0f} % confidence interval ({stats['interval']}).", "",
             markdown_row(header), markdown_row(["---"] * len(header))]
    for name, s in stats["scenes"].items():
        cells = [f"`{name}`", f"{s['finished']} ({s['failed']})"]
        cells += [cell(s["figures"][key], scale, digits[unit]) for key, _, scale, unit in FIGURES]
        lines.append(markdown_row(cells))
    notes = [f"- `{name}`: {s['note']}" for name, s in stats["scenes"].items() if "note" in s]
    notes += [f"- `{name}`, {label}: {s['figures'][key]['note']}" for name, s in stats["scenes"].items()
              for key, label, *_ in FIGURES if "note" in s["figures"][key] and s["finished"]]
    if notes:
        lines += [""] + notes
    lines += ["", f"First crest, scene against scene ({stats['ranking_probability']}):", "",
              markdown_row(["scenes", "difference of means (mm)", "95 % interval (Welch, mm)", "P(first higher)"]),
              markdown_row(["---"] * 4)]
    for p in stats["pairs"]:
        diff = "--" if p["difference_m"] is None else f"{1e3 * p['difference_m']:+.1f}"
        ci = "--" if p["ci95_m"] is None else f"[{1e3 * p['ci95_m'][0]:+.1f}, {1e3 * p['ci95_m'][1]:+.1f}]"
        prob = "--" if p["p_first_higher"] is None else f"{p['p_first_higher']:.2f}"
        lines.append(markdown_row([f"`{p['scenes'][0]}` - `{p['scenes'][1]}`", diff, ci, prob]))
    lines += ["", ranking_sentence(stats["ranking"])]
    return "\n".join(lines) + "\n"


def ranking_sentence(rank):
    order = " > ".join(f"`{name}`" for name in rank["order"])
    if rank["probability"] is None:
        return f"Ranking by mean first crest: {order} (too few members for its probability)."
    return (f"Ranking by mean first crest: {order}; the whole order holds in "
            f"{100 * rank['probability']:.0f} % of bootstrap resamples.")

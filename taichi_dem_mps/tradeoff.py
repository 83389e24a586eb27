"""The speed/accuracy trade (issue 6): ``python -m taichi_dem_mps.bench tradeoff [--full]``.

Each variant is a scene file laid over a shipped scene (``base``) with some knobs changed, run by
the scene runner itself (so it pays for, and measures, exactly what a user's run does) into a
temporary folder. Errors:

- dam break: the surge front's RMS relative error against Martin & Moyce (references.py);
- landslide (``sediment_fluid_cobbles`` to 2 s): against the finest variant of the sweep, the RMS
  of eta at the gauge over 0-2 s relative to the finest run's first crest, and the first crest
  height's relative error.

Writes ``renders/tradeoff/``: ``tradeoff.csv``, ``tradeoff.md`` (a Markdown table) and
``tradeoff.png`` (wall time against error, Pareto fronts marked). Runs use one thread, so a
variant's result is repeatable; a landslide is chaotic, so any change of knob moves its gauge
series by a few percent whatever the knob: the finest run is a reference, not the truth.
"""

import csv
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from .config import PRESETS, SCENES_DIR
from .outputs import CACHE_DIR

# (label, scene, {table: {key: value}}); the landslide's first variant is its reference.
DAM = [
    ("dam l0=0.02", "dam_break", {"solver": {"l0": 0.02}}),
    ("dam l0=0.01 (default)", "dam_break", {}),
    ("dam l0=0.01 float32", "dam_break", {"solver": {"precision": "float32"}}),
    ("dam l0=0.01 courant 0.2", "dam_break", {"solver": {"courant": 0.2}}),
    ("dam l0=0.01 re_lap 2.1", "dam_break", {"solver": {"re_laplacian": 2.1}}),
    ("dam l0=0.01 tol 1e-3", "dam_break", {"solver": {"pressure_tolerance": 1e-3}}),
]
SLIDE = [
    ("slide dt=0.5 ms (reference)", "sediment_fluid_cobbles", {"solver": {"dt": 5e-4}}),
    ("slide balanced", "sediment_fluid_cobbles", {}),
    ("slide fast", "sediment_fluid_cobbles", {"preset": "fast"}),
    ("slide 30 substeps", "sediment_fluid_cobbles", {"dem": {"substeps": 30}}),
    ("slide tol 1e-3", "sediment_fluid_cobbles", {"solver": {"pressure_tolerance": 1e-3}}),
    ("slide float32", "sediment_fluid_cobbles", {"solver": {"precision": "float32"}}),
]
# The short-step pressure source (config.SolverConfig.pressure_source) at 0.1 ms, with the
# relaxation that held still water there: the dam break converges in dt on it (11.7 % front
# error at 0.1 ms and at 0.05 ms; docs/validation.md).
SHORT_STEP_SOLVER = {"dt": 1e-4, "pressure_source": "mixed", "relaxation": 0.01}
FULL_EXTRA = [
    ("dam l0=0.005", "dam_break", {"solver": {"l0": 0.005}}),
    ("dam l0=0.01 mixed source dt 0.1 ms", "dam_break", {"solver": SHORT_STEP_SOLVER}),
    ("slide paper", "sediment_fluid_cobbles", {"preset": "paper"}),
]
DAM_DURATION = 0.5  # s: the front passes the last Martin & Moyce point (T = 3.2) by 0.37 s
SLIDE_DURATION = 2.0  # s: the first crest reaches the gauge by ~1.4 s


def toml_value(v):
    return json.dumps(v) if isinstance(v, str) else repr(v)


def variant_file(folder, name, base, changes, duration):
    """A scene file, <name>.toml, that lays ``changes`` over scenes/``base``.toml."""
    lines = [f'base = "{(SCENES_DIR / base).as_posix()}"', f"duration = {duration!r}"]
    if "preset" in changes:
        lines.append(f'preset = "{changes["preset"]}"')
    for table, values in changes.items():
        if table == "preset":
            continue
        lines.append(f"[{table}]")
        lines += [f"{k} = {toml_value(v)}" for k, v in values.items()]
    path = folder / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def run_variants(folder, specs, duration, reuse=False, threads=1, workers=1):
    """Runs each variant of ``specs`` (name, label, base, changes) into folder/<name>/, as an
    ensemble's members (ensemble.run_members) on ``workers`` at once, and reads its row:
    {name: row}. With ``reuse``, a finished run of at least ``duration`` on as many
    ``threads`` already there is read instead. One thread (the default) makes a run
    repeatable; None: all cores. One worker (the default) keeps the wall times of one run
    alone on the machine."""
    from .ensemble import Cluster, Member, member_flags, run_members

    def reusable(member):
        done = reuse and finished(member.folder, duration, threads)
        return json.loads((member.folder / "summary.json").read_text()) if done else None

    members = {}
    for name, label, base, changes in specs:
        path = variant_file(folder, name, base, changes, duration)
        members[name] = (Member(str(path), name, changes.get("packing", {}).get("seed", 0), folder / name,
                                member_flags(threads=threads)), label, base)
    with Cluster(workers) as cluster:
        records = run_members([m for m, _, _ in members.values()], cluster, CACHE_DIR, folder / "logs",
                              quiet=True, rerun=not reuse, reusable=reusable)
    return {name: read_run(member.folder, label, base) if record["status"] == "done"
            else {"label": label, "failed": f"exit {record.get('exit_code')}"}
            for (name, (member, label, base)), record in zip(members.items(), records)}


def read_run(out, label, base):
    """A finished run's row: counts, steps, times, and its error or gauge series."""
    summary = json.loads((out / "summary.json").read_text())
    row = {"label": label, "scene": base, "particles": sum(summary["particles"][k] for k in ("water", "sediment", "body")),
           "steps": summary["steps"], "wall_time_s": summary["wall_time_s"], "cpu_time_s": summary["cpu_time_s"],
           "threads": summary.get("threads") or "all"}
    if "front_rms_relative_error" in summary:
        row["error"] = summary["front_rms_relative_error"]
        row["error_kind"] = "front RMS vs Martin & Moyce"
    if (out / "gauges.csv").is_file():
        data = np.loadtxt(out / "gauges.csv", delimiter=",", skiprows=1)
        row["gauge"] = data
        row["first_crest_m"] = summary["gauges"]["eta_1.000"]["first_crest_height_m"]
    return row


def finished(out, duration, threads):
    """Whether out/ holds a run of at least ``duration`` on ``threads`` made by this package's
    source."""
    from .packing import code_digest
    path = out / "summary.json"
    if not path.is_file():
        return False
    summary = json.loads(path.read_text())
    return (summary["simulated_time_s"] >= duration - 1e-9 and summary.get("code_digest") == code_digest()[:16]
            and summary.get("threads") == threads)


def score_slides(rows, ref=None):
    """Gauge errors of each row against ``ref`` (default the first row): the RMS of eta over the
    reference's times relative to its first crest, and the first crest's relative error."""
    ref = rows[0] if ref is None else ref
    for row in rows:
        if "gauge" not in row or "gauge" not in ref:
            continue
        row["error"], row["crest_error"] = gauge_errors(row, ref)
        row["error_kind"] = f"gauge RMS 0-{ref['gauge'][-1, 0]:g} s / reference crest"


def gauge_errors(row, ref):
    """(RMS of eta - eta_ref over the reference's samples, first crest's error), both relative
    to the reference's first crest."""
    t = ref["gauge"][:, 0]
    eta = np.interp(t, row["gauge"][:, 0], row["gauge"][:, 1])
    crest = ref["first_crest_m"]
    return (float(np.sqrt(np.mean((eta - ref["gauge"][:, 1]) ** 2)) / crest),
            (row["first_crest_m"] - crest) / crest)


def pareto(rows):
    """Labels of the rows no other row beats in both wall time and error."""
    ok = [r for r in rows if "error" in r]
    return {r["label"] for r in ok if not any(o["wall_time_s"] <= r["wall_time_s"] and o["error"] <= r["error"]
                                              and (o["wall_time_s"], o["error"]) != (r["wall_time_s"], r["error"])
                                              for o in ok)}


def write_csv(path, rows, fields):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def write_outputs(target, dam, slides):
    from .plots import plt
    target.mkdir(parents=True, exist_ok=True)
    write_csv(target / "tradeoff.csv", dam + slides,
              ("label", "scene", "particles", "steps", "wall_time_s", "error", "error_kind", "crest_error", "failed"))
    header = ["variant", "particles", "steps", "wall time (s)", "error", "first-crest error"]
    lines = [markdown_row(header), markdown_row(["---"] * len(header))]
    for r in dam + slides:
        err = f"{100 * r['error']:.1f} % ({r['error_kind']})" if "error" in r else r.get("failed", "")
        crest = f"{100 * r['crest_error']:+.1f} %" if "crest_error" in r else ""
        lines.append(markdown_row([r["label"], r.get("particles", ""), r.get("steps", ""),
                                   f"{r.get('wall_time_s', float('nan')):.1f}", err, crest]))
    (target / "tradeoff.md").write_text("\n".join(lines) + "\n")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, rows, title in ((axes[0], dam, "dam break (1 thread)"), (axes[1], slides, "landslide, 2 s (1 thread)")):
        front = pareto(rows)
        for r in rows:
            if "error" not in r:
                continue
            ax.plot(r["wall_time_s"], 100 * r["error"], "o", color="tab:red" if r["label"] in front else "tab:blue")
            ax.annotate(r["label"], (r["wall_time_s"], 100 * r["error"]), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
        log_time_axis(ax)
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel(f"error (%): {rows[0].get('error_kind', '')}" if rows else "error (%)")
        ax.set_title(title + " — red: Pareto front")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(target / "tradeoff.png", dpi=110)
    plt.close(fig)
    return "\n".join(lines)


# Mantissas of the wall-time axis's labelled ticks, coarse to fine: the first series that puts at
# least three ticks inside the axis is used (a sweep can span a few tenths of a decade or two).
TICK_SERIES = ((1, 2, 5), (1, 1.5, 2, 3, 5, 7), (1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8),
               tuple(m / 10 for m in range(10, 100)))


def log_ticks(lo, hi):
    """Tick values in [lo, hi] (lo > 0) from the first TICK_SERIES giving three or more, thinned
    to at most eight."""
    decades = range(math.floor(math.log10(lo)), math.floor(math.log10(hi)) + 1)
    for mantissas in TICK_SERIES:
        ticks = [m * 10.0 ** d for d in decades for m in mantissas if lo <= m * 10.0 ** d <= hi]
        if len(ticks) >= 3:
            break
    return ticks[::max(1, math.ceil(len(ticks) / 8))]


def log_time_axis(ax):
    """A log x axis labelled in plain numbers at a few round values: matplotlib's default,
    within about a decade, labelled every minor tick or fell back to linear steps, and the
    labels ran into each other."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(FixedLocator(log_ticks(*ax.get_xlim())))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_locator(NullLocator())


def bench_tradeoff(args):
    dam_variants, slide_variants = list(DAM), list(SLIDE)
    if args.full:
        dam_variants += [v for v in FULL_EXTRA if v[1] == "dam_break"]
        slide_variants += [v for v in FULL_EXTRA if v[1] != "dam_break"]
    with tempfile.TemporaryDirectory(prefix="tdm-tradeoff-") as tmp:
        folder = Path(tmp)
        dam = list(run_variants(folder, [(f"variant_{k}", *v) for k, v in enumerate(dam_variants)],
                                DAM_DURATION, threads=args.threads).values())
        slides = list(run_variants(folder, [(f"variant_{len(dam) + k}", *v) for k, v in enumerate(slide_variants)],
                                   SLIDE_DURATION, threads=args.threads).values())
    score_slides(slides)
    table = write_outputs(args.out, dam, slides)
    print(table)
    print(f"-> {args.out}")


# ----------------------------------------------------------------------------- presets x scenes

# The targets per preset for a 5 s landslide on this machine: wall time (s), and the
# first crest's distance from the paper preset's (None: the paper preset is the reference).
PRESET_TARGETS = {"paper": (900.0, None), "balanced": (90.0, 0.05), "fast": (30.0, 0.10)}
TARGET_DURATION = 5.0  # s: the wall-time targets are for this; a shorter bench leaves them unjudged
# A second reference, for the bench only: the balanced operators at a quarter of its step. The
# paper preset's Koshizuka gradient heats the tank's water (still_water.toml), so its gauge
# carries that noise; this one has the other presets' operators. It is a finer run, not a
# converged one: the relaxation acts per step, and the crest still moves with dt
# (docs/performance.md).
FINE = {"preset": "balanced", "solver": {"dt": 2.5e-4}}
# A third, on request only (--presets ... mixed): the balanced operators on SHORT_STEP_SOLVER,
# from the balanced pile, the reference nearest to converged in dt (balanced's first crest reads
# 2 % above it on the mean of twelve landslide piles; docs/performance.md).
MIXED = {"preset": "balanced", "solver": SHORT_STEP_SOLVER}
REFERENCE_VARIANTS = {"fine": FINE, "mixed": MIXED}
BENCH_VARIANTS = tuple(PRESETS) + ("fine",)  # what bench presets runs by default
BENCH_CHOICES = tuple(PRESETS) + tuple(REFERENCE_VARIANTS)
# Before this time no slide's wave has reached the gauge at x = 1 m (the earliest, sediment fluid
# alone, rises from 0.9 s; renders/landslide_fig5.png): eta there is the tank's own agitation.
CALM_UNTIL = 0.8  # s


def calm_noise(row):
    """RMS of eta at the gauge before any wave arrives (m)."""
    t, eta = row["gauge"][:, 0], row["gauge"][:, 1]
    return float(np.sqrt(np.mean(eta[t <= CALM_UNTIL] ** 2)))


def seed_changes(changes, seed):
    """``changes`` started from the pile of ``seed`` (packing.seed; seed 0, the scene's own pile,
    adds nothing, so its runs keep their names and files)."""
    if seed == 0:
        return changes
    return {**changes, "packing": {**changes.get("packing", {}), "seed": seed}}


def preset_rows(folder, scenes, variants, duration, reuse, threads=1, seeds=(0,), workers=1):
    """One row per (scene, seed, variant), run into folder/<scene>-<variant>[-seed<k>]/; each row
    scored against the paper and fine rows of its scene and pile (when run): crest_error and
    error against paper (the issue's targets), crest_vs_fine and error_vs_fine against fine."""
    plan = [(scene, seed, variant, f"{scene}-{variant}" + (f"-seed{seed}" if seed else ""))
            for scene in scenes for seed in seeds for variant in variants]
    runs = run_variants(folder, [(name, f"{scene} {variant}", scene,
                                  seed_changes(REFERENCE_VARIANTS.get(variant, {"preset": variant}), seed))
                                 for scene, seed, variant, name in plan], duration, reuse, threads, workers)
    rows = []
    for scene in scenes:
        for seed in seeds:
            group = []
            for variant in variants:
                row = runs[f"{scene}-{variant}" + (f"-seed{seed}" if seed else "")]
                row.update(scene=scene, preset=variant, seed=seed)
                if "gauge" in row:
                    row["calm_noise_m"] = calm_noise(row)
                group.append(row)
            for ref_name, keys in (("paper", ("error", "crest_error")), ("fine", ("error_vs_fine", "crest_vs_fine"))):
                ref = next((r for r in group if r["preset"] == ref_name and "gauge" in r), None)
                for row in group:
                    if ref is not None and row is not ref and "gauge" in row:
                        row.update(zip(keys, gauge_errors(row, ref)))
            rows += group
    return rows


def crests_over_seeds(rows, refs=("fine",)):
    """Per (scene, variant): the first crest of every pile, their mean and sample sd, and
    against each of ``refs`` run on the same piles the mean crest's relative difference with its
    standard error (from the paired differences, so what the piles share cancels), under
    ``vs[ref]``. A run's first crest is one sample of a chaotic outcome: a preset is judged on
    its mean over piles."""
    out = []
    for scene in dict.fromkeys(r["scene"] for r in rows):
        group = [r for r in rows if r["scene"] == scene and r.get("first_crest_m")]
        crests = {v: {r["seed"]: r["first_crest_m"] for r in group if r["preset"] == v}
                  for v in dict.fromkeys(r["preset"] for r in group)}
        for variant, crest in crests.items():
            values = np.array(list(crest.values()))
            entry = {"scene": scene, "preset": variant, "crest_by_seed_m": crest, "mean_m": float(values.mean()),
                     "sd_m": float(values.std(ddof=1)) if len(values) > 1 else None, "vs": {}}
            for ref in refs:
                ref_crest = crests.get(ref, {})
                paired = [s for s in crest if s in ref_crest]
                if variant != ref and len(paired) > 1:
                    diff = np.array([crest[s] - ref_crest[s] for s in paired])
                    ref_mean = np.mean([ref_crest[s] for s in paired])
                    entry["vs"][ref] = {"mean": float(diff.mean() / ref_mean),
                                        "se": float(diff.std(ddof=1) / np.sqrt(len(paired)) / ref_mean)}
            out.append(entry)
    return out


def crests_pooled(rows, ref):
    """Per variant, over every (scene, pile) that it and ``ref`` both ran: the mean of its
    first crest's relative differences from ref's, with their standard error. Each pair counts
    as a ratio because the scenes' crests differ in size (cobbles alone, about half the
    others')."""
    ref_crest = {(r["scene"], r["seed"]): r["first_crest_m"] for r in rows
                 if r["preset"] == ref and r.get("first_crest_m")}
    out = []
    for variant in dict.fromkeys(r["preset"] for r in rows if r["preset"] != ref):
        rel = np.array([r["first_crest_m"] / ref_crest[r["scene"], r["seed"]] - 1 for r in rows
                        if r["preset"] == variant and r.get("first_crest_m") and (r["scene"], r["seed"]) in ref_crest])
        if len(rel) > 1:
            out.append({"preset": variant, "pairs": len(rel), "mean": float(rel.mean()),
                        "se": float(rel.std(ddof=1) / np.sqrt(len(rel)))})
    return out


def markdown_row(cells):
    return "| " + " | ".join(map(str, cells)) + " |"


def against(entry):
    return f"{100 * entry['mean']:+.1f} % +/- {100 * entry['se']:.1f} %"


def seeds_table(summary, refs):
    seeds = list(dict.fromkeys(s for e in summary for s in e["crest_by_seed_m"]))
    header = ["scene", "preset", f"first crest (mm), seeds {', '.join(map(str, seeds))}", "mean (sd)"]
    lines = [markdown_row(header + [f"mean vs {ref}, standard error" for ref in refs]),
             markdown_row(["---"] * (len(header) + len(refs)))]
    for e in summary:
        crests = ", ".join(f"{1e3 * e['crest_by_seed_m'][s]:.1f}" if s in e["crest_by_seed_m"] else "-" for s in seeds)
        spread = f"{1e3 * e['mean_m']:.1f}" + (f" ({1e3 * e['sd_m']:.1f})" if e["sd_m"] is not None else "")
        vs = [against(e["vs"][ref]) if ref in e["vs"] else "" for ref in refs]
        lines.append(markdown_row([e["scene"], e["preset"], crests, spread] + vs))
    return "\n".join(lines)


def pooled_table(pooled):
    lines = [markdown_row(["preset", "reference", "pairs (scene, pile)", "mean first crest vs the reference, standard error"]),
             markdown_row(["---"] * 4)]
    lines += [markdown_row([e["preset"], ref, e["pairs"], against(e)]) for ref, entries in pooled.items() for e in entries]
    return "\n".join(lines)


def preset_verdict(row, duration=TARGET_DURATION):
    if "failed" in row:
        return row["failed"]
    if row["preset"] not in PRESET_TARGETS:
        return "reference"
    wall_target, crest_target = PRESET_TARGETS[row["preset"]]
    verdict = []
    if duration == TARGET_DURATION:
        verdict.append(f"wall {'<=' if row['wall_time_s'] <= wall_target else '>'} {wall_target:g} s")
    if crest_target is not None and "crest_error" in row:
        ok = abs(row["crest_error"]) <= crest_target
        verdict.append(f"crest {'within' if ok else 'outside'} {100 * crest_target:g} %")
    return ", ".join(verdict)


def write_preset_outputs(target, rows, duration):
    from .plots import plt
    target.mkdir(parents=True, exist_ok=True)
    write_csv(target / "presets.csv", rows, ("label", "scene", "preset", "seed", "threads", "steps", "wall_time_s", "cpu_time_s",
                                             "calm_noise_m", "first_crest_m", "crest_error", "error",
                                             "crest_vs_fine", "error_vs_fine", "failed"))
    header = ["scene", "seed", "preset", "steps", "wall (CPU) time (s)", "eta RMS before the wave (mm)",
              "first crest (mm)", "crest vs paper", f"gauge RMS 0-{duration:g} s vs paper", "crest vs fine",
              "gauge RMS vs fine", "targets"]
    lines = [markdown_row(header), markdown_row(["---"] * len(header))]
    for r in rows:
        cells = [r["scene"], r.get("seed", 0), r["preset"], r.get("steps", ""),
                 f"{r['wall_time_s']:.1f} ({r['cpu_time_s']:.1f})" if "wall_time_s" in r else "",
                 f"{1e3 * r['calm_noise_m']:.1f}" if "calm_noise_m" in r else "",
                 f"{1e3 * r['first_crest_m']:.1f}" if r.get("first_crest_m") else ""]
        cells += [f"{100 * r[k]:{'+' if k.startswith('crest') else ''}.1f} %" if k in r else ""
                  for k in ("crest_error", "error", "crest_vs_fine", "error_vs_fine")]
        lines.append(markdown_row(cells + [preset_verdict(r, duration)]))
    refs = [v for v in REFERENCE_VARIANTS if any(r["preset"] == v for r in rows)]
    if len({r.get("seed", 0) for r in rows}) > 1:
        summary = {"per_scene": crests_over_seeds(rows, refs),
                   "pooled": {ref: crests_pooled(rows, ref) for ref in refs}}
        (target / "crests_over_seeds.json").write_text(json.dumps(summary, indent=2))
        lines += ["", seeds_table(summary["per_scene"], refs)]
        if any(summary["pooled"].values()):
            lines += ["", pooled_table(summary["pooled"])]
    (target / "presets.md").write_text("\n".join(lines) + "\n")
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    seed = rows[0].get("seed", 0)  # the plot shows one pile's runs
    fig, axes = plt.subplots(len(scenes), 1, figsize=(8, 2.4 * len(scenes)), sharex=True, squeeze=False)
    for ax, scene in zip(axes[:, 0], scenes):
        for r in rows:
            if r["scene"] == scene and r.get("seed", 0) == seed and "gauge" in r:
                ax.plot(r["gauge"][:, 0], 1e3 * r["gauge"][:, 1], lw=1, label=r["preset"])
        ax.set_title(f"{scene} (pile of seed {seed})", fontsize=9)
        ax.set_ylabel("eta (mm)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(target / "presets.png", dpi=110)
    plt.close(fig)
    return "\n".join(lines)


def bench_presets(args):
    """``python -m taichi_dem_mps.bench presets``: each preset on each landslide scene, on
    --threads (1 by default), into args.out/runs/ (kept: a finished run of the same source and
    thread count is reused unless --rerun)."""
    runs = args.out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    rows = preset_rows(runs, args.scenes, args.presets, args.duration, reuse=not args.rerun,
                       threads=args.threads, seeds=args.seeds, workers=args.workers)
    table = write_preset_outputs(args.out, rows, args.duration)
    print(table)
    print(f"-> {args.out}")

"""The paper's comparison of its four landslides: ``python -m taichi_dem_mps.compare``.

Runs (or reuses, from ``renders/NAME/``) the four landslide scenes and draws into
``renders/compare/``: ``fig4_snapshots.png`` (the paper's fig. 4: a grid of snapshots, scene by
time), ``fig5_gauges.png`` (its fig. 5: the four gauge series on one axis), ``compare.json``
(first crest, maximum wave height, deposit and Heller & Hager's estimate of each scene) and
``compare.md`` (those figures as the README's table).
A scene is reused when its folder holds a finished run of at least the asked duration; pass
``--rerun`` to run it again.

A landslide's wave depends on how its pile happened to settle, so ``--seeds 0 1 2`` also runs each
scene from other realisations of its pile (packing.seed; seed k > 0 into ``renders/NAME-seedk/``)
and reports each scene's first crest over them: every seed's, their mean and spread. The figures
are drawn from the first seed's runs. The runs are an ensemble's members (ensemble.py), on
``--workers`` at once; ``python -m taichi_dem_mps.ensemble`` gives every figure its confidence
interval.
"""

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from .cli import positive_int
from .config import ConfigError
from .failures import SimulationFailure
from .interrupts import exits_cleanly
from .outputs import CACHE_DIR, EXIT_FAILED, REPO_RENDERS

SCENES = ("sediment_fluid", "sediment_fluid_cobbles", "sediment_fluid_cobbles_gravel", "cobbles")


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m taichi_dem_mps.compare", description=__doc__.split("\n")[0])
    ap.add_argument("--renders", type=Path, default=REPO_RENDERS, help="folder of the scene runs (default renders/)")
    ap.add_argument("--duration", type=float, help="simulated time of a fresh run (s; default the scenes' 5 s)")
    ap.add_argument("--rerun", action="store_true", help="run every scene again")
    ap.add_argument("--threads", type=positive_int, help="CPU threads of a fresh run (default all)")
    ap.add_argument("--workers", type=positive_int, help="fresh runs at once (default: a core for each of their threads; "
                                                "one at a time without --threads)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], metavar="N",
                    help="pile realisations to run each scene from (packing.seed; default 0)")
    args = ap.parse_args(argv)
    check_seeds(ap, args.seeds)
    return args


def check_seeds(parser, seeds):
    """--seeds must name distinct piles (packing.seed >= 0); else the parser's error, exit 2."""
    if any(seed < 0 for seed in seeds) or len(set(seeds)) < len(seeds):
        parser.error(f"--seeds: distinct whole numbers >= 0, got {seeds}")


def run_folder(renders, name, seed):
    return renders / (name if seed == 0 else f"{name}-seed{seed}")


def finished_run(folder, duration, seed=0):
    path = folder / "summary.json"
    if not path.is_file():
        return None
    summary = json.loads(path.read_text())
    if duration is not None and summary["simulated_time_s"] < duration - 1e-9:
        return None
    if summary.get("packing", {}).get("seed", 0) != seed:
        return None
    return summary


def run_all(args):
    """{seed: {scene: summary}}: each scene from each seed's pile, finished runs reused, the rest
    run as an ensemble's members (ensemble.run_members) on --workers."""
    from .ensemble import Cluster, Member, member_flags, run_members, workers_default
    flags = member_flags(duration=args.duration, threads=args.threads)
    members = [Member(name, name, seed, run_folder(args.renders, name, seed), flags)
               for seed in args.seeds for name in SCENES]
    with Cluster(args.workers or workers_default(args.threads)) as cluster:
        records = run_members(members, cluster, CACHE_DIR, args.renders / "compare" / "logs", rerun=args.rerun,
                              reusable=lambda m: finished_run(m.folder, args.duration, m.seed))
    for r in records:
        if r["reused"]:
            print(f"{r['scene']} (pile {r['seed']}): reusing {r['folder']}")
    failed = [r for r in records if r["status"] != "done"]
    if failed:
        raise SimulationFailure("; ".join(f"{r['scene']} (pile {r['seed']}) failed: {r['message']}" for r in failed))
    return {seed: {name: json.loads((run_folder(args.renders, name, seed) / "summary.json").read_text())
                   for name in SCENES} for seed in args.seeds}


def read_gauges(folder):
    with open(folder / "gauges.csv") as fh:
        rows = list(csv.reader(fh))
    data = np.array(rows[1:], dtype=np.float64)
    return rows[0], data


def draw_fig4(path, folders, summaries):
    import imageio.v3 as iio
    from .plots import plt
    shots = [s.get("snapshots", []) for s in summaries]
    n_cols = max(len(s) for s in shots)
    fig, axes = plt.subplots(len(folders), n_cols, figsize=(5.2 * n_cols, 1.5 * len(folders) + 0.4),
                             squeeze=False)
    for row, (folder, summary, scene_shots) in enumerate(zip(folders, summaries, shots)):
        for col in range(n_cols):
            ax = axes[row][col]
            ax.set_xticks([])
            ax.set_yticks([])
            if col >= len(scene_shots):
                ax.axis("off")
                continue
            shot = scene_shots[col]
            ax.imshow(iio.imread(folder / shot["file"]))
            after = shot.get("t_after_entry_s")
            title = f"t = {shot['t_s']:.2f} s" + (f" ({after:+.2f} s from entry)" if after is not None else "")
            if row == 0 or after is not None:
                ax.set_title(title, fontsize=8)
            if col == 0:
                ax.set_ylabel(summary["scene"].replace("_", "\n"), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def draw_fig5(path, folders, names):
    from .plots import plot_gauges
    lines = []
    for folder, name in zip(folders, names):
        header, data = read_gauges(folder)
        lines.append((name, data[:, 0], data[:, 1]))
    plot_gauges(path, lines, f"wave gauge {header[1]} (the paper's fig. 5)")


def first_gauge(summary):
    """The run's first (here: only) gauge's figures, {} if it has none."""
    return next(iter(summary.get("gauges", {}).values()), {})


def comparison(summaries):
    out = {}
    for s in summaries:
        gauge = first_gauge(s)
        out[s["scene"]] = {
            "first_crest_height_m": gauge.get("first_crest_height_m"),
            "first_crest_time_s": gauge.get("first_crest_time_s"),
            "max_wave_height_m": gauge.get("max_wave_height_m"),
            "entry": s.get("entry"),
            "deposit": s.get("deposit"),
            "heller_hager_2010": next(iter(s.get("heller_hager_2010", {}).values()), None),
            "wall_time_s": s["wall_time_s"],
            "steps": s["steps"],
            "dem_substeps": s.get("dem_substeps", 0),
        }
    return out


def crest_over_seeds(by_seed):
    """Each scene's first crest from every seed's run, with their mean and sample spread."""
    out = {}
    for name in SCENES:
        crests = {seed: first_gauge(runs[name]).get("first_crest_height_m") for seed, runs in by_seed.items()}
        values = np.array([c for c in crests.values() if c is not None], dtype=np.float64)
        out[name] = {"first_crest_by_seed_m": crests,
                     "first_crest_mean_m": float(values.mean()) if values.size else None,
                     "first_crest_sd_m": float(values.std(ddof=1)) if values.size > 1 else None}
    return out


def mm(metres):
    return "   --" if metres is None else f"{1e3 * metres:5.1f}"


def headline_table(table, seeds):
    """compare.md: the README's table of the four landslides, as this command makes it."""
    from .tradeoff import markdown_row
    over = len(seeds) > 1
    header = ["scene", f"first crest, pile {seeds[0]}"]
    header += [f"mean (sd), piles {', '.join(map(str, seeds))}"] if over else []
    header += ["entry", "deposit x range, centroid", "max wave / Heller & Hager"]
    lines = [markdown_row(header), markdown_row(["---"] * len(header))]
    for name, row in table.items():
        crest, entry, dep, hh = row["first_crest_height_m"], row["entry"], row["deposit"], row["heller_hager_2010"]
        cells = [f"`{name}`", "--" if crest is None else f"{1e3 * crest:.1f} mm at {row['first_crest_time_s']:.2f} s"]
        if over:
            cells.append(f"{mm(row['first_crest_mean_m']).strip()} ({mm(row['first_crest_sd_m']).strip()}) mm")
        cells.append("--" if entry is None else f"{entry['time_s']:.2f} s")
        cells.append("--" if dep is None else
                     f"{dep['x_min_m']:.2f} .. {dep['x_max_m']:.2f} m, {dep['centroid_m'][0]:.2f} m")
        cells.append("--" if hh is None else
                     f"{1e3 * hh['simulated_max_wave_height_m']:.0f} / {1e3 * hh['wave_height_m']:.0f} mm")
        lines.append(markdown_row(cells))
    return "\n".join(lines) + "\n"


@exits_cleanly("the finished runs are kept; the same command runs the rest")
def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        by_seed = run_all(args)
    except (ConfigError, SimulationFailure) as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_FAILED if isinstance(err, SimulationFailure) else 2
    first = args.seeds[0]
    summaries = [by_seed[first][name] for name in SCENES]
    folders = [run_folder(args.renders, name, first) for name in SCENES]
    target = args.renders / "compare"
    target.mkdir(parents=True, exist_ok=True)
    draw_fig4(target / "fig4_snapshots.png", folders, summaries)
    draw_fig5(target / "fig5_gauges.png", folders, SCENES)
    table = comparison(summaries)
    if len(args.seeds) > 1:
        for name, spread in crest_over_seeds(by_seed).items():
            table[name].update(spread)
    (target / "compare.json").write_text(json.dumps(table, indent=2))
    (target / "compare.md").write_text(headline_table(table, args.seeds))
    for name, row in table.items():
        crest = row["first_crest_height_m"]
        print(f"{name:32s} first crest {1e3 * crest if crest else float('nan'):6.1f} mm   "
              f"deposit centroid x {row['deposit']['centroid_m'][0] if row['deposit'] else float('nan'):6.3f} m   "
              f"{row['steps']} steps, {row['dem_substeps']} DEM substeps each, {row['wall_time_s']:.0f} s wall")
    if len(args.seeds) > 1:
        print(f"first crest (mm) over the piles of seeds {', '.join(map(str, args.seeds))}:")
        for name, row in table.items():
            crests = "  ".join(map(mm, row["first_crest_by_seed_m"].values()))
            print(f"{name:32s} {crests}   mean {mm(row['first_crest_mean_m'])}  sd {mm(row['first_crest_sd_m'])}")
    print(f"-> {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

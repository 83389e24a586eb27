"""A one-thread run keeps to one core it claims (affinity.py): two runs side by side take two
cores, a run with no core free stays free, children get the cores back, and the results are bit
for bit those of a free run. Each child process claims in its own temporary folder (TMPDIR), so
the claims of the suite's own runs do not enter."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from taichi_dem_mps.scene import main

CORES = os.sched_getaffinity(0)
TWO_CORES = pytest.mark.skipif(len(CORES) < 2, reason="needs two cores to claim")

# pins, says its core and cores, then holds them until its stdin closes
HOLDER = textwrap.dedent("""
    import json, os, sys
    from taichi_dem_mps import affinity
    core = affinity.pin()
    print(json.dumps([core, sorted(os.sched_getaffinity(0))]), flush=True)
    sys.stdin.read()
""")

# pins, then reports its cores and those of its children, started plainly and inside unpinned()
PARENT = textwrap.dedent("""
    import json, os, subprocess, sys
    from taichi_dem_mps import affinity

    def ask(code):
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        return json.loads(done.stdout)

    SAY = "import json, os; print(json.dumps(sorted(os.sched_getaffinity(0))))"
    UNPIN = "from taichi_dem_mps import affinity; affinity.unpin(); " + SAY
    affinity.pin()
    pinned = sorted(os.sched_getaffinity(0))
    with affinity.unpinned():
        started_free = ask(SAY)
    print(json.dumps([pinned, ask(UNPIN), started_free, ask(SAY), sorted(os.sched_getaffinity(0))]))
""")


def environment(tmp_path, **env):
    return {**os.environ, "TMPDIR": str(tmp_path), **env}


def hold(tmp_path, **env):
    """A process that pinned itself, with its claims under ``tmp_path``: (process, core, cores)."""
    proc = subprocess.Popen([sys.executable, "-c", HOLDER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=environment(tmp_path, **env))
    line = proc.stdout.readline()
    assert line, proc.stderr.read()
    core, cores = json.loads(line)
    return proc, core, cores


def release(*procs):
    for proc in procs:
        proc.stdin.close()
        proc.wait(timeout=30)


def test_a_one_thread_run_keeps_to_one_core(tmp_path):
    proc, core, cores = hold(tmp_path)
    release(proc)
    if len(CORES) < 2:
        assert core is None and set(cores) == CORES, "one core: nothing to choose"
    else:
        assert core in CORES and cores == [core]


@TWO_CORES
def test_runs_side_by_side_take_different_cores_and_one_too_many_stays_free(tmp_path):
    held = [hold(tmp_path) for _ in CORES]
    try:
        assert sorted(core for _, core, _ in held) == sorted(CORES), "each run its own core"
        extra, core, cores = hold(tmp_path)
        release(extra)
        assert core is None and set(cores) == CORES, "no core left: the run stays free"
        # a claim goes with its process: the freed core is taken again
        release(held.pop()[0])
        again, core, cores = hold(tmp_path)
        release(again)
        assert core is not None and cores == [core]
    finally:
        release(*(proc for proc, _, _ in held))


@TWO_CORES
def test_children_of_a_pinned_run_get_its_cores_back(tmp_path):
    done = subprocess.run([sys.executable, "-c", PARENT], capture_output=True, text=True, timeout=60,
                          env=environment(tmp_path))
    assert done.returncode == 0, done.stderr
    pinned, multi_thread_child, started_unpinned, plain_child, after = json.loads(done.stdout)
    assert len(pinned) == 1
    assert set(multi_thread_child) == CORES, "a child that runs several threads takes every core back"
    assert set(started_unpinned) == CORES, "ffmpeg, started inside unpinned(), runs free"
    assert plain_child == pinned, "any other child shares the run's one core"
    assert after == pinned, "the run keeps its core after unpinned()"


@pytest.mark.parametrize("flags, threads", [((), 1), (("--threads", "all"), "all"), (("--threads", "2"), 2)])
def test_a_run_takes_one_thread_and_its_core_unless_asked(flags, threads, tmp_path, monkeypatch):
    monkeypatch.delenv("TDM_THREADS", raising=False)  # the suite's own default
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "taichi_dem_mps.scene", "dam_break", "--duration", "0.002",
                           "--out", str(out), "--no-video", "--quiet", *flags],
                          capture_output=True, text=True, timeout=300, env=environment(tmp_path))
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["threads"] == threads
    if threads == 1 and len(CORES) > 1:
        assert summary["pinned_core"] in CORES
    else:
        assert summary["pinned_core"] is None


def test_the_default_threads_are_TDM_THREADS_else_one_and_all_passes_on_to_members(monkeypatch):
    from taichi_dem_mps.cli import default_threads
    from taichi_dem_mps.config import ConfigError
    from taichi_dem_mps.ensemble import member_flags
    monkeypatch.delenv("TDM_THREADS", raising=False)
    assert default_threads() == 1
    for text, threads in (("all", "all"), (" 3 ", 3)):
        monkeypatch.setenv("TDM_THREADS", text)
        assert default_threads() == threads
    monkeypatch.setenv("TDM_THREADS", "0")
    with pytest.raises(ConfigError, match="TDM_THREADS: must be a whole number >= 1 or all"):
        default_threads()
    # bench presets and tradeoff read --threads all and pass it to their members as asked, not as
    # nothing, which the default would turn into one thread
    from taichi_dem_mps.bench import threads_option
    assert member_flags(threads=threads_option("all")) == ("--threads", "all")


def test_TDM_PIN_0_leaves_a_run_free(tmp_path):
    proc, core, cores = hold(tmp_path, TDM_PIN="0")
    release(proc)
    assert core is None and set(cores) == CORES


def test_a_bad_TDM_PIN_is_refused_by_name(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("TDM_PIN", "yes")
    out = tmp_path / "run"
    assert main(["dam_break", "--duration", "0.001", "--out", str(out), "--no-video", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: TDM_PIN must be 0 (leave runs free) or 1 (pin one-thread runs), got 'yes'"]
    assert not out.exists()


def test_a_pinned_run_gives_the_free_run_s_results_bit_for_bit(tmp_path):
    outputs = {}
    for pin in ("0", "1"):
        out = tmp_path / f"pin{pin}"
        done = subprocess.run([sys.executable, "-m", "taichi_dem_mps.scene", "dam_break", "--duration", "0.05",
                               "--threads", "1", "--out", str(out), "--no-video", "--quiet"],
                              capture_output=True, text=True, timeout=300, env=environment(tmp_path, TDM_PIN=pin))
        assert done.returncode == 0, done.stderr
        outputs[pin] = {p.name: p.read_bytes() for p in sorted(out.glob("*.csv"))}
    assert outputs["0"] and outputs["0"] == outputs["1"]

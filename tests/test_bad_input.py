"""A scene the program cannot run stops with one clear message naming the key, exit code 2,
no traceback, and nothing written."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from taichi_dem_mps.config import ConfigError, load_scene

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "taichi_dem_mps.scene", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def write_mutated(tmp_path, scene, old, new):
    path = tmp_path / "scene.toml"
    path.write_text(mutate((SCENES / f"{scene}.toml").read_text(), old, new))
    return path


def assert_refused(proc, needle, out):
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def mutate(text, old, new):
    assert old in text, f"test setup: {old!r} not in the scene"
    return text.replace(old, new, 1)


CASES = {
    "unknown key": (("l0 = 0.01", "l0 = 0.01\nlzero = 0.02"), "solver.lzero"),
    "misspelt key suggests": (("dt = 1e-3", "dtt = 1e-3"), "did you mean 'dt'"),
    "missing value": (("density = 1000.0  # kg/m^3", ""), "materials.water.density"),
    "non-positive l0": (("l0 = 0.01", "l0 = -0.01"), "solver.l0"),
    "zero dt": (("dt = 1e-3", "dt = 0.0"), "solver.dt"),
    "wrong type": (("dt = 1e-3", 'dt = "fast"'), "solver.dt"),
    "block outside the tank": (("box = [[0.0, 0.0], [0.25, 0.5]]", "box = [[0.9, 0.0], [1.5, 0.5]]"),
                               "fluids[0]"),
    "unknown material": (('material = "water"', 'material = "mud"'), "fluids[0].material"),
    "not toml": (("[solver]", "[solver"), "not valid TOML"),
}


# The pressure schemes (config.SolverConfig): a name that is no scheme, and a correction asked of
# a gradient it does not correct.
SCHEME_CASES = {
    "unknown pressure source": (("dt = 1e-3", 'dt = 1e-3\npressure_source = "hs_esc"'),
                                "solver.pressure_source: must be one of density, mixed, hs, hs_ecs; got 'hs_esc'"),
    "unknown pressure gradient": (("dt = 1e-3", 'dt = 1e-3\npressure_gradient = "CMPS"'),
                                  "solver.pressure_gradient: must be one of minimum, constraint, cmps; got 'CMPS'"),
    "unknown laplacian": (("dt = 1e-3", 'dt = 1e-3\nlaplacian = "higher"'), "solver.laplacian: must be one of standard, hl; got 'higher'"),
    "correction of the cmps gradient": (("dt = 1e-3", 'dt = 1e-3\npressure_gradient = "cmps"\ngradient_correction = true'),
                                        'solver.gradient_correction: needs pressure_gradient = "minimum"'),
}
CASES.update(SCHEME_CASES)


# The sediment fluid's rheology (config.Material, rheology.py), mutated in settling.toml's
# [materials.sediment], whose phase line comes first.
SEDIMENT_PHASE = 'phase = "sediment"'
RHEOLOGY_CASES = {
    "unknown rheology": (f'{SEDIMENT_PHASE}\nrheology = "herschel_bulkley"',
                         "materials.sediment.rheology: must be one of newtonian, bingham, mu_i; got 'herschel_bulkley'"),
    "negative yield stress": (f'{SEDIMENT_PHASE}\nrheology = "bingham"\nyield_stress = -10.0',
                              "materials.sediment.yield_stress: must be >= 0"),
    "bingham without its yield stress": (f'{SEDIMENT_PHASE}\nrheology = "bingham"',
                                         "materials.sediment.yield_stress: missing"),
    "mu_2 below mu_s": (f'{SEDIMENT_PHASE}\nrheology = "mu_i"\nmu_s = 0.6\nmu_2 = 0.4',
                        "materials.sediment.mu_2: must be > mu_s (0.6); got 0.4"),
    "a key of another rheology": (f'{SEDIMENT_PHASE}\nrheology = "mu_i"\nyield_stress = 100.0',
                                  "materials.sediment.yield_stress: only for rheology = 'bingham'"),
    "a cap below the viscosity": (f'{SEDIMENT_PHASE}\nrheology = "mu_i"\nviscosity_cap = 1e-5',
                                  "materials.sediment.viscosity_cap: must be > viscosity"),
}


@pytest.mark.parametrize("case", sorted(RHEOLOGY_CASES))
def test_bad_rheology_is_refused_by_the_loader(case, tmp_path):
    new, needle = RHEOLOGY_CASES[case]
    with pytest.raises(ConfigError, match=re.escape(needle)):
        load_scene(write_mutated(tmp_path, "settling", SEDIMENT_PHASE, new))


def test_cli_refuses_a_bad_rheology_with_exit_2(tmp_path):
    new, needle = RHEOLOGY_CASES["mu_2 below mu_s"]
    out = tmp_path / "out"
    assert_refused(run_cli(write_mutated(tmp_path, "settling", SEDIMENT_PHASE, new), "--out", out), needle, out)


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_scene_is_refused_by_the_loader(case, tmp_path):
    (old, new), needle = CASES[case]
    path = write_mutated(tmp_path, "dam_break", old, new)
    with pytest.raises(ConfigError, match=re.escape(needle)):
        load_scene(path)


@pytest.mark.parametrize("case", ["unknown key", "non-positive l0", "block outside the tank", "unknown pressure source"])
def test_cli_exits_2_with_a_message_and_writes_nothing(case, tmp_path):
    (old, new), needle = CASES[case]
    path = write_mutated(tmp_path, "dam_break", old, new)
    out = tmp_path / "out"
    assert_refused(run_cli(path, "--out", out), needle, out)
    assert list(tmp_path.iterdir()) == [path], "nothing but the scene file may be left behind"


@pytest.mark.parametrize("flag", [["--l0", "0"], ["--dt", "-1e-3"], ["--duration", "nan"],
                                  ["--packing-seed", "-1"], ["--set", "solver.l0"], ["--threads", "0"]])
def test_cli_flags_are_checked(flag, tmp_path):
    out = tmp_path / "out"
    assert_refused(run_cli("dam_break", "--out", out, *flag), flag[0], out)


def test_a_bad_TDM_THREADS_is_refused_naming_it(tmp_path, monkeypatch):
    monkeypatch.setenv("TDM_THREADS", "two")
    out = tmp_path / "out"
    assert_refused(run_cli("dam_break", "--out", out), "TDM_THREADS: must be a whole number >= 1 or all", out)


def test_a_set_of_an_unknown_key_is_refused_naming_it(tmp_path):
    out = tmp_path / "out"
    assert_refused(run_cli("dam_break", "--out", out, "--set", "solver.lzero=0.02"), "solver.lzero: unknown key", out)


def test_unknown_scene_name_lists_the_known_ones():
    with pytest.raises(ConfigError, match="known scenes: .*dam_break"):
        load_scene("dam_brake")


BODY_CASES = {
    "one-particle body": (("particles = 12", "particles = 1"), "bodies[0].particles"),
    "body in a wall": (("centre = [0.2, 0.12]", "centre = [0.2, -0.02]"), "bodies[0]: overlaps a wall"),
    "negative stiffness": (("substeps = 100", "substeps = 100\nk_n = -1e6"), "dem.k_n"),
    "negative friction": (("substeps = 100", "substeps = 100\nmu_f = -0.5"), "dem.mu_f"),
    "no substeps": (("substeps = 100", "substeps = 0"), "dem.substeps"),
}


FLOOR = "segment = [[0.15, 0.0], [0.45, 0.0]]"
PROBE_CASES = {
    "probe outside the tank": (("at = [0.3, 0.1]", "at = [0.9, 0.1]"), "output.probes[0].at: [0.9, 0.1] m lies outside the tank"),
    "probe with at and segment": (("at = [0.3, 0.1]", f"at = [0.3, 0.1]\n{FLOOR}"), "output.probes[0]: give at (a point) or segment"),
    "probe name twice": (('name = "floor"', 'name = "mid_depth"'), "output.probes[1].name: 'mid_depth' is already the name of output.probes[0]"),
    "probe name not a column": (('name = "mid_depth"', 'name = "mid depth"'), "output.probes[0].name: 'mid depth' cannot name a CSV column"),
    "force segment of one point": (("[[output.forces]]\nname = \"floor\"\nsegment = [[0.15, 0.0], [0.45, 0.0]]",
                                    "[[output.forces]]\nname = \"floor\"\nsegment = [[0.15, 0.0], [0.15, 0.0]]"),
                                   "output.forces[0].segment: its two ends are the same point"),
}


@pytest.mark.parametrize("case", sorted(PROBE_CASES))
def test_bad_probe_or_force_is_refused_by_the_loader(case, tmp_path):
    (old, new), needle = PROBE_CASES[case]
    path = write_mutated(tmp_path, "still_water", old, new)
    with pytest.raises(ConfigError, match=re.escape(needle)):
        load_scene(path)


def test_a_segment_on_no_wall_is_refused_before_the_first_step(tmp_path):
    """Whether a segment runs along a wall is known once the particles are laid out: the run
    stops there, exit 2, and writes nothing."""
    text = (SCENES / "dam_break.toml").read_text() + "\n[[output.probes]]\nname = \"mid_air\"\nsegment = [[0.4, 0.3], [0.6, 0.3]]\n"
    path = tmp_path / "scene.toml"
    path.write_text(text)
    out = tmp_path / "out"
    proc = run_cli(path, "--out", out, "--duration", "0.01", "--no-video")
    assert_refused(proc, "output.probes[0].segment: no wall particle lies along it", out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.toml"]


@pytest.mark.parametrize("case", sorted(BODY_CASES))
def test_bad_body_or_dem_setting_is_refused(case, tmp_path):
    (old, new), needle = BODY_CASES[case]
    out = tmp_path / "out"
    assert_refused(run_cli(write_mutated(tmp_path, "drop_test", old, new), "--out", out), needle, out)


def test_overlapping_bodies_are_refused(tmp_path):
    text = (SCENES / "drop_test.toml").read_text()
    text += '\n[[bodies]]\nmaterial = "sediment"\nparticles = 4\ncentre = [0.2, 0.12]\n'
    path = tmp_path / "scene.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert_refused(run_cli(path, "--out", out), "bodies[1]: overlaps bodies[0]", out)


def test_an_arch_without_its_device_is_refused_not_replaced_by_the_cpu(tmp_path):
    """Taichi falls back to the CPU by itself when CUDA cannot start; the run must not then go
    on calling itself a CUDA run. CUDA_VISIBLE_DEVICES="" hides any GPU, so this holds on every
    machine."""
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "taichi_dem_mps.scene", "dam_break", "--arch", "cuda",
                           "--duration", "0.01", "--no-video", "--out", str(out)],
                          capture_output=True, text=True, env={**os.environ, "CUDA_VISIBLE_DEVICES": ""})
    assert proc.returncode == 4, proc.stderr
    assert "no CUDA device" in proc.stderr and "--arch cpu" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists() and not list(tmp_path.glob(".*partial"))


def test_out_naming_a_file_is_refused_before_the_run_even_with_force(tmp_path):
    existing = tmp_path / "notes.txt"
    existing.write_text("keep me")
    proc = run_cli("drop_test", "--out", existing, "--force", "--duration", "0.01", "--no-video")
    assert proc.returncode == 2, proc.stderr
    assert "is a file, not a folder" in proc.stderr and "Traceback" not in proc.stderr
    assert existing.read_text() == "keep me"
    assert not list(tmp_path.glob(".*partial"))


def test_out_where_nothing_can_be_written_is_refused_before_the_run(tmp_path):
    """/proc takes no new folders, for root too (a read-only disk answers the same way)."""
    proc = run_cli("drop_test", "--out", "/proc/taichi_dem_mps_test/run", "--duration", "0.01", "--no-video")
    assert proc.returncode == 2, proc.stderr
    assert "--out: cannot write in /proc/taichi_dem_mps_test" in proc.stderr and "Traceback" not in proc.stderr


def lock_of(out, pid):
    import socket
    lock = out.parent / f".{out.name}.lock"
    lock.write_text(f"{pid} {socket.gethostname()}\n")
    return lock


def test_a_second_run_into_a_folder_being_written_is_refused(tmp_path):
    """A live holder (here a sleeping process standing in for a running run) keeps its lock:
    the second run exits 2 naming it, and touches nothing."""
    holder = subprocess.Popen(["sleep", "60"])
    try:
        out = tmp_path / "out"
        lock = lock_of(out, holder.pid)
        proc = run_cli("dam_break", "--out", out, "--duration", "0.01", "--no-video")
        assert_refused(proc, f"--out: another run (pid {holder.pid} on ", out)
        assert lock.read_text().split()[0] == str(holder.pid)
        assert sorted(p.name for p in tmp_path.iterdir()) == [".out.lock"]
    finally:
        holder.kill()
        holder.wait()


def test_a_lock_left_by_a_killed_run_is_taken_over_and_released(tmp_path):
    gone = subprocess.Popen(["true"])
    gone.wait()
    out = tmp_path / "out"
    lock = lock_of(out, gone.pid)
    proc = run_cli("dam_break", "--out", out, "--duration", "0.01", "--no-video", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert f"taking over {lock}: its run (pid {gone.pid}) is no longer running" in proc.stderr
    assert (out / "summary.json").is_file() and not lock.exists()

import csv
import json
import math

import numpy as np
import pytest
from _scenarios import run

import jaxtrack as jt
from jaxtrack.cli import main
from jaxtrack.summary import static_keys


def test_static_command_writes_its_files(tmp_path, capsys):
    out = tmp_path / "static"
    assert main(["static", "--amplitude-mm", "12", "--wavelength-m", "15", "--centre-m", "72.5",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "static.json").read_text())
    assert tuple(summary) == static_keys(jt.Track())
    assert all(isinstance(v, (int, float)) for v in summary.values())
    # the file reports the same solve, converted to mm
    track = jt.Track().centred_on(72.5)
    s = jt.CosineSettlement(0.012, 15.0, 72.5)
    r = jt.solve_static(track, s)
    assert summary["max_gap_mm"] == pytest.approx(1e3 * float(np.max(r.gap)), rel=1e-9)
    assert summary["max_subgrade_force_kN"] == pytest.approx(1e-3 * float(np.max(r.subgrade_force)), rel=1e-9)
    data = np.load(out / "static.npz")
    for key in ("x_rail_m", "z_rail_mm", "z_base_mm", "settlement_mm", "gap_mm",
                "fastener_force_kN", "subgrade_force_kN"):
        assert key in data
    assert (out / "fig10_static_deflections.png").stat().st_size > 10_000
    assert (out / "fig11_static_forces.png").stat().st_size > 10_000
    assert "max_gap_mm" in capsys.readouterr().out


def test_a_track_family_registered_with_one_line_is_every_command_s_track(tmp_path,
                                                                         monkeypatch):
    """``--track NAME`` takes the track from ``TRACKS``: a stiffer-subgrade variant
    registered with one line is the static stage's track (its solve, not the paper's) and
    the track that sweep, fit and scan are given (those three replaced: only their
    arguments are looked at)."""
    import functools
    import importlib

    from jaxtrack.inference import fitting
    from jaxtrack.track import TRACKS

    monkeypatch.setitem(TRACKS, "stiff", functools.partial(jt.Track, subgrade_modulus=5.7e8))
    s = jt.CosineSettlement(0.012, 15.0, 72.5)
    for name in ("crts1", "stiff"):
        out = tmp_path / name
        assert main(["static", "--amplitude-mm", "12", "--wavelength-m", "15", "--centre-m",
                     "72.5", "--track", name, "--out", str(out)]) == 0
        got = json.loads((out / "static.json").read_text())["max_subgrade_force_kN"]
        r = jt.solve_static(TRACKS[name]().centred_on(72.5), s)
        assert got == pytest.approx(1e-3 * float(np.max(r.subgrade_force)), rel=1e-9)
    assert json.loads((tmp_path / "stiff" / "static.json").read_text()) != json.loads(
        (tmp_path / "crts1" / "static.json").read_text())

    class Called(Exception):
        pass

    def spy(*args, **kw):
        raise Called(args, kw)

    record = tmp_path / "measured.csv"
    t = np.arange(1000) / 2000.0
    with record.open("w") as f:
        f.write("time_s,carbody_acc_m_s2,position_m\n")
        for ti in t:
            f.write(f"{ti:.6f},{0.01 * np.sin(60.0 * ti):.6e},{30.0 + 83.3 * ti:.6f}\n")
    monkeypatch.setattr(fitting, "fit", spy)
    monkeypatch.setattr(importlib.import_module("jaxtrack.sweep"), "sweep", spy)
    monkeypatch.setattr(importlib.import_module("jaxtrack.inference.scan"), "scan", spy)
    for argv, track_of in (
            (["sweep"], lambda a, kw: kw["base_track"]),
            (["fit", str(record), "--resolution", "coarse", "--track-slabs", "14"],
             lambda a, kw: a[0].track),
            (["scan", str(record), "--resolution", "coarse"], lambda a, kw: kw["track"])):
        with pytest.raises(Called) as got:
            main([*argv, "--track", "stiff", "--out", str(tmp_path / "out")])
        track = track_of(*got.value.args)
        assert isinstance(track, jt.Track) and track.subgrade_modulus == 5.7e8, argv


def test_smooth_contact_option(tmp_path):
    assert main(["static", "--contact", "smooth", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "static.json").read_text())["max_gap_mm"] == pytest.approx(5.4, rel=0.02)


@pytest.mark.slow
def test_run_command_writes_summary_and_series(tmp_path):
    from jaxtrack.summary import DYNAMIC_KEYS

    out = tmp_path / "run"
    assert main(["run", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"static", "dynamic", "vehicle", "cars"}
    assert summary["vehicle"] == "crh3" and summary["cars"] == 1
    assert tuple(summary["static"]) == static_keys(jt.Track())
    assert set(summary["dynamic"]) == {"contact_failure", "perfect_contact"}
    for case, block in summary["dynamic"].items():
        assert tuple(block) == DYNAMIC_KEYS, case
        assert block["static_wheel_load_kN"] == pytest.approx(66.2, rel=2e-3)
        data = np.load(out / f"dynamic_{case}.npz")
        nt = data["t_s"].size
        assert data["t_s"][-1] >= 1.0 - 2e-4
        assert data["wheel_x_m"].shape == (nt, 4) and data["wheel_force_kN"].shape == (nt, 4)
        assert data["carbody_acc_m_s2"].shape == (nt,)
        assert data["carbody_acc_bogie_m_s2"].shape == (nt, 2)
        assert block["max_wheel_force_kN"] == pytest.approx(data["wheel_force_kN"].max(), rel=1e-12)
        assert block["leading_max_wheel_force_kN"] == pytest.approx(
            data["wheel_force_kN"][:, 0].max(), rel=1e-12)
        assert block["leading_min_wheel_force_kN"] == pytest.approx(
            data["wheel_force_kN"][:, 0].min(), rel=1e-12)
        assert block["max_carbody_acc_bogie_m_s2"] == pytest.approx(
            np.abs(data["carbody_acc_bogie_m_s2"]).max(), rel=1e-12)
        # the leading wheelset reaches the section (x = 65 m) at about 0.39 s
        i = np.argmin(np.abs(data["wheel_x_m"][:, 0] - 65.0))
        assert data["t_s"][i] == pytest.approx(0.39, abs=0.005)
    for name in ("fig10_static_deflections", "fig11_static_forces", "fig12_vehicle_response",
                 "fig13_rail_displacement", "fig14_force_maps"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    # Table 1's dampers as printed: the same keys, the over-damped primary suspension
    # lets less of the settlement through to the car body (docs/validation.md: 0.31 against 0.67 m/s^2)
    other = tmp_path / "table1"
    assert main(["run", "--vehicle", "crh3-table1", "--out", str(other)]) == 0
    printed = json.loads((other / "summary.json").read_text())
    assert printed["vehicle"] == "crh3-table1"
    for case, block in printed["dynamic"].items():
        assert tuple(block) == DYNAMIC_KEYS, case
        default = summary["dynamic"][case]["max_carbody_acc_m_s2"]
        assert block["max_carbody_acc_m_s2"] < 0.75 * default, case


@pytest.mark.slow
def test_sweep_command(tmp_path, capsys):
    import csv

    out = tmp_path / "sweep"
    assert main(["sweep", "--amplitude-mm", "5,10", "--wavelength-m", "10", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert len(rows) == 2
    assert {"speed_kmh", "wavelength_m", "amplitude_mm", "max_wheel_force_kN",
            "max_carbody_acc_m_s2", "max_carbody_acc_bogie_m_s2", "static_max_gap_mm"} <= set(rows[0])
    # the 10 mm / 10 m row is the paper's case: the same numbers as jaxtrack run
    track = jt.Track().centred_on(70.0)
    s = jt.CosineSettlement(0.010, 10.0, 70.0)
    r = run(track, jt.Vehicle(), s)
    assert float(rows[1]["max_wheel_force_kN"]) == pytest.approx(float(np.max(r.wheel_force)) * 1e-3, rel=1e-5)
    for name in ("sweep_limits", "sweep_max_wheel_force", "sweep_static_max_gap"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    data = np.load(out / "sweep.npz")
    assert data["limit_amplitude_m"].shape == (1, 1)
    assert "limit amplitude mm" in capsys.readouterr().out


def test_sweep_command_bad_grid(tmp_path, capsys):
    assert main(["sweep", "--wavelength-m", "5:40", "--out", str(tmp_path)]) == 2
    assert "--wavelength-m must be START:STOP:COUNT" in capsys.readouterr().err
    assert main(["sweep", "--cars", "0", "--out", str(tmp_path)]) == 2
    assert "--cars must lie in [1, inf); got 0" in capsys.readouterr().err


@pytest.mark.slow
def test_synth_then_fit_recovers_a_cosine_started_30_percent_off(tmp_path, capsys):
    """The twin experiment through the CLI: 5 % noise, the start 30 % off in A and s, 0.3 s in c."""
    model = ["--resolution", "coarse", "--track-periods", "14"]
    record = tmp_path / "measured.csv"
    assert main(["synth", "--amplitude-mm", "10", "--wavelength-m", "10", "--centre-m", "40",
                 "--noise", "0.05", "--seed", "3", "--x0-m", "25", *model,
                 "--out", str(record)]) == 0
    out = tmp_path / "fit"
    # no irregularity in this record: its noise is white (the correlated default is
    # exercised in test_noise)
    assert main(["fit", str(record), "--start", "7,13,43", "--noise", "white", *model,
                 "--out", str(out)]) == 0
    summary = json.loads((out / "fit.json").read_text())
    for key in ("amplitude_mm", "wavelength_m", "centre_m", "amplitude_mm_std",
                "wavelength_m_std", "centre_m_std", "loss", "iterations", "converged"):
        assert key in summary
    assert summary["converged"] is True
    assert summary["amplitude_mm"] == pytest.approx(10.0, rel=0.05)
    assert summary["wavelength_m"] == pytest.approx(10.0, rel=0.05)
    assert abs(summary["centre_m"] - 40.0) <= 0.05 * 10.0  # 5 % of the wavelength
    assert all(summary[k + "_std"] > 0 for k in ("amplitude_mm", "wavelength_m", "centre_m"))
    # positions came from the record: its speed and start, not the defaults
    assert summary["speed_kmh"] == pytest.approx(300.0, rel=1e-9)
    assert summary["x0_m"] == pytest.approx(25.0, abs=1e-9)
    assert summary["noise"]["model"] == "white"
    assert summary["layout_joint_m"] == pytest.approx(2.5)
    assert (out / "fit_acceleration.png").stat().st_size > 10_000
    assert (out / "fit_profile.png").stat().st_size > 10_000
    assert summary["method"] == "lm"
    printed = capsys.readouterr().out
    assert " lm " in printed and "converged" in printed
    # the model's own positions are exact: what the centre inherits from them is the floor's
    assert 0.0 < summary["position_std_m"] < 1e-3
    # GNSS-like positions (10 Hz fixes 0.3 m off, interpolated), their error stated: the
    # same settlement, the centre's standard deviation now holding the positions'
    with open(record) as fh:
        table = list(csv.DictReader(fh))
    t = np.array([float(r["time_s"]) for r in table])
    fixes = np.arange(t[0], t[-1] + 0.1, 0.1)
    gnss = np.interp(fixes, t, [float(r["position_m"]) for r in table])
    gnss += np.random.default_rng(5).normal(0.0, 0.3, fixes.size)
    with open(record, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0]))
        w.writeheader()
        for r, p in zip(table, np.interp(t, fixes, gnss)):
            w.writerow({**r, "position_m": repr(float(p))})
    assert main(["fit", str(record), "--start", "7,13,43", "--noise", "white", *model,
                 "--position-error-m", "0.3", "--out", str(out)]) == 0
    noisy = json.loads((out / "fit.json").read_text())
    assert 0.05 < noisy["position_std_m"] < 0.3
    assert noisy["centre_m_std"] >= noisy["position_std_m"]
    assert abs(noisy["centre_m"] - 40.0) < max(0.5, 3.0 * noisy["centre_m_std"])
    assert noisy["amplitude_mm"] == pytest.approx(10.0, rel=0.05)
    # the record as an acquisition chain leaves it: causally high-passed at 0.5 Hz and
    # low-passed at 100 Hz (a delay of ~0.1 m at this speed), then a DC-coupled converter's
    # 1 g, a bias and a drift, in g: the same settlement within its stds once the filters
    # are stated, the bias and drift reported within theirs
    from jaxtrack.acquisition import Filter, apply

    chain = (Filter("highpass", 0.5), Filter("lowpass", 100.0, 4))
    bias, drift, g = 0.03, 0.05, 9.80665
    rows = list(csv.DictReader(record.open()))
    acc = apply(chain, np.array([float(r["carbody_acc_m_s2"]) for r in rows]), 500.0)
    with open(record, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "carbody_acc_g", "position_m"])
        for r, a, ti in zip(rows, acc, t):
            w.writerow([r["time_s"], repr(float((a + bias + drift * (ti - t.mean())) / g + 1.0)),
                        r["position_m"]])
    assert main(["fit", str(record), "--start", "7,13,43", "--noise", "white", *model,
                 "--position-error-m", "0.3", "--units", "g", "--filter", "highpass:0.5",
                 "--filter", "lowpass:100:4", "--out", str(out)]) == 0
    dc = json.loads((out / "fit.json").read_text())
    for key in ("amplitude_mm", "wavelength_m", "centre_m"):
        assert abs(dc[key] - noisy[key]) < 3.0 * math.hypot(dc[key + "_std"],
                                                            noisy[key + "_std"]), key
    assert dc["filters"] == [f.describe() for f in chain]
    b = dc["bias"]
    assert b["model"] == "drift" and b["at_s"] == pytest.approx(t.mean() - t[0])
    assert abs(b["bias_m_s2"] - (g + bias)) < 4 * b["bias_m_s2_std"]
    assert abs(b["drift_m_s3"] - drift) < 4 * b["drift_m_s3_std"]
    assert "sensor bias 9.8" in capsys.readouterr().out


def test_fit_command_passes_basin_starts_for_one_cosine_under_correlated_noise(
        tmp_path, monkeypatch):
    """Which fits get CosineProfile.basin_starts as their GLS starts: one cosine with the
    correlated noise model (the default), not white noise, several cosines or the free form
    (fit replaced: only its arguments are looked at)."""
    from jaxtrack.inference import fitting

    record = tmp_path / "measured.csv"
    t = np.arange(1000) / 2000.0  # 0.5 s: every wheelset crosses ~20 m
    with record.open("w") as f:
        f.write("time_s,carbody_acc_m_s2,position_m\n")
        for ti in t:
            f.write(f"{ti:.6f},{0.01 * np.sin(60.0 * ti):.6e},{30.0 + 83.3 * ti:.6f}\n")

    class Called(Exception):
        pass

    def spy(exp, profile, **kw):
        raise Called(profile, kw.get("gls_starts"))

    monkeypatch.setattr(fitting, "fit", spy)
    for extra, wanted in (([], True), (["--noise", "white"], False),
                          (["--profile", "cosines:2"], False), (["--profile", "free"], False)):
        with pytest.raises(Called) as got:
            main(["fit", str(record), "--resolution", "coarse", "--track-slabs", "14",
                  "--out", str(tmp_path / "fit"), *extra])
        profile, starts = got.value.args
        assert (starts is not None) == wanted, extra
        if wanted:
            assert starts.__func__ is type(profile).basin_starts and starts.__self__ is profile


@pytest.mark.slow
def test_run_command_with_a_train(tmp_path, capsys):
    """--cars 2: the section and track move so the rear car starts on the track; the summary
    has a block per car whose extremes make up the train's."""
    out = tmp_path / "train"
    assert main(["run", "--cars", "2", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cars"] == 2
    block = summary["dynamic"]["contact_failure"]
    assert [c["car"] for c in block["cars"]] == [1, 2]
    assert block["max_wheel_force_kN"] == pytest.approx(max(c["max_wheel_force_kN"]
                                                            for c in block["cars"]))
    data = np.load(out / "dynamic_contact_failure.npz")
    assert data["wheel_force_kN"].shape[1] == 8 and data["carbody_acc_m_s2"].shape[1] == 2
    assert "x 2 cars" in capsys.readouterr().out


@pytest.mark.slow
def test_compilation_cache_is_filled_reused_and_can_be_turned_off(tmp_path):
    """Each CLI process stores its compiled programs in the cache directory; a second process
    with the same model writes the same results (loading, not compiling, is what makes it
    faster: benchmarks/bench_cli.py); JAXTRACK_CACHE_DIR=off leaves no cache."""
    import os
    import subprocess
    import sys

    cache = tmp_path / "cache"

    def static(out, where):
        env = {**os.environ, "JAXTRACK_CACHE_DIR": str(where)}
        subprocess.run([sys.executable, "-m", "jaxtrack.cli", "static", "--out", str(out)],
                       env=env, check=True, capture_output=True, cwd=tmp_path)
        return (out / "static.json").read_bytes()

    first = static(tmp_path / "a", cache)
    for name in ("fig10_static_deflections.png", "fig11_static_forces.png"):  # by the worker
        assert (tmp_path / "a" / name).stat().st_size > 20_000, name
    entries = sorted(p.name for p in cache.iterdir())
    assert entries, "the first call stored nothing"
    assert static(tmp_path / "b", cache) == first
    assert sorted(p.name for p in cache.iterdir()) == entries  # all found: nothing new stored
    static(tmp_path / "c", "off")
    assert not (tmp_path / "off").exists()


def test_a_figure_that_fails_in_the_worker_fails_the_command(tmp_path):
    """A whole process draws its figures in a worker process: what a figure raises there is
    raised by ``close`` (and so by the command), and the worker is gone afterwards."""
    import multiprocessing

    from jaxtrack.cli.figures import Figures

    figures = Figures(background=True)
    figures.draw("no_such_figure", tmp_path / "x.png")
    with pytest.raises(RuntimeError, match="no_such_figure failed .* AttributeError"):
        figures.close()
    assert not multiprocessing.active_children()
    figures.close()  # closing again is harmless


def test_cache_directory_follows_the_environment(monkeypatch, tmp_path):
    from jaxtrack.cli import compilation_cache_dir

    monkeypatch.setenv("JAXTRACK_CACHE_DIR", str(tmp_path / "x"))
    assert compilation_cache_dir() == tmp_path / "x"
    monkeypatch.setenv("JAXTRACK_CACHE_DIR", "off")
    assert compilation_cache_dir() is None
    monkeypatch.delenv("JAXTRACK_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compilation_cache_dir() == tmp_path / "xdg" / "jaxtrack" / "xla"


def test_a_low_map_limit_is_named_with_its_fix(tmp_path, capsys):
    """A host whose vm.max_map_count is below what a long scan needs gets a warning that
    names the limit and the command that raises it; a sufficient or unreadable one, none."""
    from jaxtrack.cli import MIN_MAP_COUNT, check_map_limit

    low, high = tmp_path / "low", tmp_path / "high"
    low.write_text("8192\n")
    high.write_text(f"{4 * MIN_MAP_COUNT}\n")
    check_map_limit(str(low))
    err = capsys.readouterr().err
    assert "vm.max_map_count is 8192" in err and "sysctl -w vm.max_map_count=" in err
    check_map_limit(str(high))
    check_map_limit(str(tmp_path / "missing"))
    assert capsys.readouterr().err == ""


def test_help_and_an_unknown_command_answer_without_importing_jax():
    """`jaxtrack --help` lists the commands and an unknown command is named as an error
    without JAX (its import alone takes ~1 s); the package's public names still load their
    modules on first use, and the functions `scan` and `sweep` keep their names when their
    modules of the same names are imported."""
    import subprocess
    import sys

    code = """
import sys
import jaxtrack as jt
from jaxtrack.cli import main
for argv in (["--help"], ["no-such-command"]):
    try:
        main(argv)
    except SystemExit:
        pass
assert "jax" not in sys.modules, "JAX imported"
import importlib
import jaxtrack.inference.scan, jaxtrack.sweep
assert callable(jt.scan) and callable(jt.sweep) and callable(jt.simulate)
assert importlib.import_module("jaxtrack.sweep").__name__ == "jaxtrack.sweep"
assert set(jt.__all__) <= set(dir(jt))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "static" in out.stdout and "scan" in out.stdout
    assert "invalid choice: 'no-such-command'" in out.stderr

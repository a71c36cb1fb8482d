"""Sweeps: each row is the single run of that case; chunking and sharding change nothing."""

import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from _scenarios import run

import jaxtrack as jt
from jaxtrack.cli import parse_grid
from jaxtrack.sweep import SWEEP_METRICS, SweepResult, settlement_limits, sweep

SHORT = dict(x0=60.0, duration=0.06)  # the leading wheelset runs from 60 m to 65 m at 300 km/h
AMPS, WAVES, SPEEDS = [0.006, 0.012], [8.0, 12.0], [300 / 3.6]


@pytest.fixture(scope="module")
def small():
    return sweep(AMPS, WAVES, SPEEDS, progress=None, **SHORT)


def test_rows_equal_single_runs(small):
    """Tolerance 1e-7 relative: batched and single LAPACK solves round differently, and the
    flexibility solve's round-off is ~1e-8 of the displacements (docs/model.md)."""
    track = jt.Track().centred_on(70.0)
    for row in small.rows():
        s = jt.CosineSettlement(row["amplitude"], row["wavelength"], 70.0)
        r = run(track, jt.Vehicle(), s, speed=row["speed"], **SHORT)
        st = jt.solve_static(track, s)
        x = np.asarray(st.x_base)
        inside = np.abs(x - 70.0) <= 0.5 * row["wavelength"]
        expected = {
            "max_wheel_force": float(jnp.max(r.wheel_force)),
            "min_wheel_force": float(jnp.min(r.wheel_force)),
            "max_unloading_rate": 1.0 - float(jnp.min(r.wheel_force)) / float(r.static_wheel_load),
            "max_carbody_acc": float(jnp.max(jnp.abs(r.carbody_acc))),
            # the floor 1 m inboard of each bogie centre, 17.5 m apart
            "max_carbody_acc_bogie": max(float(jnp.max(jnp.abs(r.carbody_acc + s * 7.75 * r.carbody_pitch_acc)))
                                         for s in (1.0, -1.0)),
            "max_rail_displacement": max(float(jnp.max(r.rail_under_wheel)), float(jnp.max(r.rail_field))),
            "max_subgrade_force": float(jnp.max(r.max_subgrade_force)),
            "static_max_gap": float(jnp.max(st.gap)),
            "static_unsupported_length": 0.3125 * np.sum(np.asarray(st.contact)[inside] == 0),
            "result": max(int(r.result), int(st.result)),
        }
        for name in SWEEP_METRICS:
            assert row[name] == pytest.approx(expected[name], rel=1e-7, abs=1e-12), name


@pytest.mark.slow
def test_chunked_equals_unchunked(small):
    for chunk in (1, 3):  # 3 does not divide 4 cases: the last chunk is padded
        other = sweep(AMPS, WAVES, SPEEDS, chunk_size=chunk, progress=None, **SHORT)
        for name in SWEEP_METRICS:
            np.testing.assert_allclose(other.metrics[name], small.metrics[name], rtol=1e-7)


@pytest.mark.slow
def test_sharded_over_four_host_devices_equals_one(small):
    script = (
        "import jax, json; jax.config.update('jax_enable_x64', True)\n"
        "assert jax.device_count() == 4\n"
        "from jaxtrack.sweep import sweep\n"
        f"r = sweep({AMPS}, {WAVES}, {SPEEDS}, chunk_size=3, progress=None, x0=60.0, duration=0.06)\n"
        "print(json.dumps({k: v.tolist() for k, v in r.metrics.items()}))\n"
    )
    # the suite's own flags (tests/conftest.py) kept: its fast compile and one XLA thread
    env = dict(os.environ, XLA_FLAGS=os.environ.get("XLA_FLAGS", "") +
               " --xla_force_host_platform_device_count=4")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                         check=True).stdout.strip().splitlines()[-1]
    sharded = json.loads(out)
    for name in SWEEP_METRICS:
        np.testing.assert_allclose(np.asarray(sharded[name]), small.metrics[name], rtol=1e-7)


_TWO_PROCESS_WORKER = """
import json, sys
import jax
import jaxtrack  # its XLA flag must go in before the backend starts
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_cpu_collectives_implementation", "gloo")
jax.distributed.initialize(coordinator_address=sys.argv[2], num_processes=2,
                           process_id=int(sys.argv[1]))
assert (jax.process_count(), jax.device_count(), jax.local_device_count()) == (2, 2, 1)
from jaxtrack.sweep import sweep
r = sweep({amps}, {waves}, {speeds}, progress=None, x0=60.0, duration=0.06)
print(json.dumps({{k: v.tolist() for k, v in r.metrics.items()}}))
"""


@pytest.mark.slow
def test_two_processes_sweep_as_one(small):
    """Two JAX processes on this machine (jax.distributed with a local coordinator, CPU, one
    device each, gloo collectives): the sharded sweep's rows, gathered in each process,
    are the single-process rows."""
    import socket

    with socket.socket() as sock:  # a free port for the coordinator
        sock.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{sock.getsockname()[1]}"
    script = _TWO_PROCESS_WORKER.format(amps=AMPS, waves=WAVES, speeds=SPEEDS)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    procs = [subprocess.Popen([sys.executable, "-c", script, str(i), address], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    try:
        outs = [p.communicate(timeout=600) for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-2000:]
        rows = json.loads(out.strip().splitlines()[-1])
        for name in SWEEP_METRICS:
            np.testing.assert_allclose(np.asarray(rows[name]), small.metrics[name], rtol=1e-7)


def test_limits_interpolate_on_the_grid():
    """Metrics linear in amplitude cross their limits at known amplitudes."""
    a = np.array([0.005, 0.010, 0.015, 0.020])
    s = np.array([10.0, 20.0])
    acc = np.stack([1.3 * a / 0.0123, 1.3 * a / 0.030])[None]  # reaches 1.3 at 12.3 mm / never
    rate = np.stack([0.6 * a / 0.017, 0.6 * a / 0.0042])[None]  # 17 mm / below the grid
    res = SweepResult(a, s, np.array([83.3]), {"max_carbody_acc_bogie": acc, "max_unloading_rate": rate},
                      1.0, 0.0)
    amp, status = settlement_limits(res)
    assert amp[0, 0] == pytest.approx(0.0123)
    assert status[0, 0] == 0
    assert status[0, 1] == -1 and amp[0, 1] == a[0]
    amp, status = settlement_limits(res, {"max_carbody_acc_bogie": 1.3})
    assert status[0, 1] == 1 and amp[0, 1] == a[-1]
    with pytest.raises(ValueError, match="unknown metric 'peak'"):
        settlement_limits(res, {"peak": 1.0})


@pytest.mark.parametrize("spec", ["5:30", "5:30:0", "30:5:6", "a,b", "5:30:2.5", "1:1:1:1", "nan"])
def test_bad_grid_spec(spec):
    with pytest.raises(ValueError, match="--amplitude-mm must be"):
        parse_grid(spec, "--amplitude-mm")


def test_grid_spec():
    np.testing.assert_allclose(parse_grid("5:30:6", "x"), [5, 10, 15, 20, 25, 30])
    np.testing.assert_allclose(parse_grid("250,300,350", "x"), [250, 300, 350])


def test_bad_sweep_input():
    with pytest.raises(ValueError, match=r"amplitudes must lie in \[0, inf\) m"):
        sweep([-0.01, 0.01], WAVES, progress=None, **SHORT)
    with pytest.raises(ValueError, match="wavelengths must be strictly increasing"):
        sweep(AMPS, [12.0, 8.0], progress=None, **SHORT)
    with pytest.raises(ValueError, match="settlement section .* must lie on the track"):
        sweep(AMPS, [8.0, 200.0], progress=None, **SHORT)


@pytest.mark.slow
def test_repeated_batches_do_not_hang():
    """Regression: without jaxtrack's XLA flag (see jaxtrack/_xla.py) the second execution
    of a batch-4 sweep hung on CPU in 4 of 4 tries. Fresh process, no XLA_FLAGS preset."""
    script = (
        "import jax; jax.config.update('jax_enable_x64', True)\n"
        "import jaxtrack as jt\n"
        "for _ in range(3):\n"
        "    jt.sweep([0.005, 0.01, 0.015, 0.02], [10.0], duration=0.05, chunk_size=4, progress=None)\n"
        "print('done')\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                         timeout=300, check=True)
    assert out.stdout.strip().endswith("done")


@pytest.mark.slow
def test_a_train_sweeps_on_its_own_layout():
    """A train without a track: the paper's layout moved and lengthened for it (layout_for),
    and each row is the train's single run there."""
    from jaxtrack.scenario import layout_for

    train = jt.Train.of(2)
    res = sweep([0.010], [10.0], SPEEDS, vehicle=train, duration=0.06, progress=None)
    track, x0, centre = layout_for(train, 10.0, 70.0)
    assert centre > 70.0 and track.n_slabs > jt.Track().n_slabs  # moved, lengthened
    r = run(track, train, jt.CosineSettlement(0.010, 10.0, centre), x0=x0, duration=0.06)
    assert res.metrics["max_wheel_force"].item() == pytest.approx(float(jnp.max(r.wheel_force)),
                                                                  rel=1e-7)
    assert res.metrics["max_carbody_acc_bogie"].item() == pytest.approx(
        float(jnp.max(jnp.abs(r.carbody_acc_bogie))), rel=1e-7)


def test_the_default_track_holds_the_fastest_case_of_a_multi_speed_grid():
    """The common duration is the slowest case's; at 350 km/h a 40 m wavelength's run then
    ran 17 m past the paper's layout (sized for one run) and the sweep refused its own
    default. The default track grows by whole slabs at its far end until it holds."""
    from jaxtrack.dynamics import plan_run
    from jaxtrack.scenario import layout_for
    from jaxtrack.sweep import _room_for_the_fastest

    vehicle = jt.Vehicle()
    track, x0, _ = layout_for(vehicle, 40.0)
    duration = 1.5
    plan = plan_run(track, vehicle, x0=x0, speed=350 / 3.6, dt=1e-4, duration=duration,
                    check=False)
    assert plan.end > track.x_end  # the layout alone does not hold it
    longer = _room_for_the_fastest(track, vehicle, x0=x0, speed=350 / 3.6, dt=1e-4,
                                   duration=duration)
    plan_run(longer, vehicle, x0=x0, speed=350 / 3.6, dt=1e-4, duration=duration)  # holds
    assert longer.x_start == track.x_start  # the section keeps its place on the slabs
    assert longer.x_end - track.x_end < (plan.end - track.x_end) + track.slab_period

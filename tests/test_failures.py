"""Failures that survive jit and vmap, result codes, and the shared fixed-point mechanism."""

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _scenarios import run

import jaxtrack as jt
from jaxtrack.cli import NOT_CONVERGED, report_results
from jaxtrack.fixed_point import RESULTS, describe_result, fixed_point

TRACK = jt.Track().centred_on(70.0)
AMPLITUDE_RANGE = r"CosineSettlement.amplitude must lie in \[0, inf\) m"


def _static_gap(a):
    return jt.solve_static(TRACK, jt.CosineSettlement(a, 10.0, 70.0)).gap


def test_invalid_parameter_raises_under_jit_and_vmap():
    with pytest.raises(ValueError, match=AMPLITUDE_RANGE):
        _static_gap(-0.01)  # concrete: at once
    with pytest.raises(Exception, match=AMPLITUDE_RANGE):
        jax.jit(_static_gap)(-0.01)
    with pytest.raises(Exception, match=AMPLITUDE_RANGE):
        jax.vmap(_static_gap)(jnp.array([0.01, -0.01]))
    # a negative subgrade modulus used to return converged=False and nothing else
    with pytest.raises(Exception, match=r"Track.subgrade_modulus must lie in \(0, inf\)"):
        jax.jit(lambda k: jt.solve_static(dataclasses.replace(TRACK, subgrade_modulus=k),
                                          jt.CosineSettlement()).gap)(-1.9e8)
    # valid traced values run as before
    np.testing.assert_allclose(np.asarray(jax.jit(_static_gap)(0.01)),
                               np.asarray(_static_gap(0.01)), atol=1e-10)  # ~1e-8 of 5 mm (docs/model.md)


def test_what_a_user_sees_first_for_an_invalid_parameter():
    """Under ``vmap`` (the library's own compiled pieces run inside its entry point) the
    first line of the error is the parameter's name and range, as in a plain call. Under
    a caller's ``jit`` the program runs after the entry point has returned: the first
    line is JAX's ("... CpuCallback error calling callback ..."), and the parameter's
    message is the error's own line further down."""
    with pytest.raises(ValueError) as plain:
        _static_gap(-0.01)
    with pytest.raises(ValueError) as batched:
        jax.vmap(_static_gap)(jnp.array([0.01, -0.01]))
    for err in (plain, batched):
        assert re.match(AMPLITUDE_RANGE, str(err.value).splitlines()[0])
    with pytest.raises(Exception) as jitted:
        jax.jit(_static_gap)(-0.01)
    lines = str(jitted.value).splitlines()
    assert any(re.search(r"EquinoxRuntimeError: " + AMPLITUDE_RANGE, line) for line in lines)


@pytest.mark.slow
def test_invalid_parameter_raises_in_the_dynamics_under_jit():
    def peak(a):
        return run(TRACK, jt.Vehicle(), jt.CosineSettlement(a, 10.0, 70.0), x0=60.0,
                           duration=0.02).wheel_force.max()

    with pytest.raises(Exception, match=AMPLITUDE_RANGE):
        jax.jit(peak)(-0.01)
    with pytest.raises(Exception, match=r"speed must lie in \(0, inf\) m/s"):
        jax.jit(lambda v: run(TRACK, jt.Vehicle(), jt.CosineSettlement(), speed=v,
                                      x0=60.0, duration=0.02).wheel_force.max())(-80.0)


def test_throw_false_returns_result_codes():
    r = jax.vmap(lambda a: jt.solve_static(TRACK, jt.CosineSettlement(a, 10.0, 70.0),
                                           throw=False))(jnp.array([0.01, -0.01]))
    assert [int(c) for c in r.result] == [RESULTS.successful, RESULTS.invalid_input]
    assert [bool(c) for c in r.converged] == [True, False]
    d = jax.jit(lambda a: run(TRACK, jt.Vehicle(), jt.CosineSettlement(a, 10.0, 70.0),
                                      x0=60.0, duration=0.02, throw=False).result)(-0.01)
    assert int(d) == RESULTS.invalid_input


def test_non_convergence_is_in_the_result():
    r = jt.solve_static(TRACK, jt.CosineSettlement(0.010, 10.0, 70.0), max_iter=2)
    assert int(r.result) == RESULTS.max_iterations and not bool(r.converged)
    assert int(jt.solve_static(TRACK, jt.CosineSettlement()).result) == RESULTS.successful
    dynamic = run(TRACK, jt.Vehicle(), jt.CosineSettlement(), x0=60.0, duration=0.02)
    assert int(dynamic.result) == RESULTS.successful


def test_sweep_with_an_invalid_case_raises_before_running():
    with pytest.raises(ValueError, match=r"amplitudes must lie in \[0, inf\) m"):
        jt.sweep([-0.005, 0.005], [10.0], progress=None)


def test_fixed_point_newton_for_a_square_root():
    """x <- x - (x^2 - a) / 2x: the root sqrt(a), and through the one live step the
    implicit derivative 1 / (2 sqrt(a)), whatever the number of iterations."""
    def step(x, a):
        return x - (x * x - a) / (2 * x), None

    def root(a):
        return fixed_point(step, jnp.asarray(1.0), a, close=lambda u, v: jnp.abs(u - v) < 1e-14,
                           max_iter=50)

    sol = root(2.0)
    assert float(sol.x) == pytest.approx(np.sqrt(2.0), rel=1e-15)
    assert int(sol.result) == RESULTS.successful and 3 < int(sol.iterations) < 10
    assert float(jax.grad(lambda a: root(a).x)(2.0)) == pytest.approx(0.5 / np.sqrt(2.0),
                                                                       rel=1e-12)
    assert float(jax.jit(jax.grad(lambda a: root(a).x))(9.0)) == pytest.approx(1 / 6, rel=1e-12)
    short = fixed_point(step, jnp.asarray(1.0), 2.0, close=lambda u, v: jnp.abs(u - v) < 1e-14,
                        max_iter=2)
    assert int(short.result) == RESULTS.max_iterations


def test_fixed_point_detects_a_two_cycle():
    def flip(x, _):
        return 1.0 - x, None

    sol = fixed_point(flip, jnp.asarray(0.0), None, close=lambda u, v: jnp.abs(u - v) < 1e-12,
                      max_iter=20, detect_cycles=True)
    assert int(sol.result) == RESULTS.cycling and int(sol.iterations) == 3


def test_cli_reports_failed_solves(capsys):
    assert report_results([("static contact iteration", jnp.asarray(0))]) == 0
    code = report_results([("sweep", jnp.array([0, 1, 0]))])
    assert code == NOT_CONVERGED
    err = capsys.readouterr().err
    assert "sweep: " + describe_result(RESULTS.max_iterations) in err

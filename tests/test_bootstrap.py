"""The linearised parametric bootstrap of a correlated-noise fit (inference.bootstrap)."""

import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.inference.bootstrap import bootstrap
from jaxtrack.inference.experiment import Experiment
from jaxtrack.inference.noise import noise_model_for
from jaxtrack.record import Record
from jaxtrack.resolution import model_resolution
from jaxtrack.summary import _bootstrap_summary

TRACK = jt.Track()
COARSE = model_resolution(TRACK, "coarse")[0]
RATE, N = 200.0, 160


def _one_pass():
    rec = Record(time=np.arange(N) / RATE, acc=np.zeros(N))
    return Experiment.from_record(rec, speed=300 / 3.6, x0=30.0, track=TRACK, modes=COARSE,
                                  contact=jt.SmoothContact())


def test_a_bootstrap_without_the_correlated_noise_model_or_of_too_few_rails_is_refused(
        tmp_path, capsys):
    from jaxtrack.cli import main

    exp, profile = _one_pass(), jt.CosineProfile((40.0, 75.0))
    with pytest.raises(ValueError, match="needs the correlated-noise fit's NoiseModel"):
        bootstrap(exp, profile, [0.004, 12.0, 58.0], None)
    with pytest.raises(ValueError, match="draws must be a whole number >= 8"):
        bootstrap(exp, profile, [0.004, 12.0, 58.0], None, draws=4)
    path = tmp_path / "r.csv"
    jt.write_record(path, Record(time=np.arange(N) / RATE, acc=np.zeros(N),
                                 position=30.0 + 80.0 * np.arange(N) / RATE))
    for extra in (["--noise", "white"], ["--profile", "free"]):
        assert main(["fit", str(path), "--bootstrap", "16", *extra,
                     "--out", str(tmp_path / "o")]) == 2
        assert "--bootstrap draws rails at the correlated-noise fit's" in capsys.readouterr().err


@pytest.mark.slow
def test_where_the_model_is_linear_the_bootstrap_is_the_noise_model_s_covariance():
    """One pass over a 4 mm / 12 m settlement, where the track answers the rail as the
    unsettled track does: the standard deviations from 64 fresh rails run by the full model
    (the PSD's coefficients drawn, the sensor noise added) agree with the
    generalised-least-squares ones of the linearised noise model (the transfer function's
    spectrum) within the bootstrap's own sampling error (+-9 % at 64 rails)."""
    exp = _one_pass()
    profile = jt.CosineProfile((40.0, 75.0))
    truth = np.array([0.004, 12.0, 58.0])
    clean = np.asarray(exp.predict(profile.settlement(truth)))
    sensor = 0.05 * float(np.sqrt(np.mean(clean ** 2)))
    noise = noise_model_for(exp).at_levels(1.0, sensor)
    boot = bootstrap(exp, profile, truth, noise, draws=64)
    ratio = boot.std / boot.gls_std
    assert np.all((ratio > 0.75) & (ratio < 1.3)), ratio
    assert boot.steps.shape == (64, 3) and np.all(np.isfinite(boot.cov))
    # fit.json's entry: mm and m, the centre's with the positions' std in quadrature
    entry = _bootstrap_summary(boot, 0.5)
    assert entry["draws"] == 64 and entry["amplitude_mm_std"] == pytest.approx(1e3 * boot.std[0])
    assert entry["centre_m_std"] == pytest.approx(np.hypot(boot.std[2], 0.5))
    assert entry["gls_wavelength_m_std"] == pytest.approx(boot.gls_std[1])

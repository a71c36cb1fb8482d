"""Model resolution presets: the time step and the shortest modal wavelengths kept.

A track family turns a preset's name into its own mode counts and time step
(``AbstractTrack.resolution``); ``RESOLUTIONS`` are the presets' values for families
whose rail and base are sine-mode beams (CRTS I).
"""

from __future__ import annotations

__all__ = ["RESOLUTIONS", "model_resolution"]

# name: (time step s, shortest rail modal wavelength m, shortest base modal wavelength m)
RESOLUTIONS = {
    "paper": (1.0e-4, 1.25, 2.5),
    # twice the step and half the modes: car-body acceleration within ~2 % of
    # "paper" (measured on a 10 mm / 10 m settlement); 2.5x faster since the step is
    # bound by kernel count rather than mode count (0.22 against 0.55 s for the run
    # of the paper's 1 s fit record)
    "coarse": (2.0e-4, 2.5, 5.0),
}


def model_resolution(track, name: str = "paper"):
    """``(modes, dt)`` of the preset ``name`` for ``track`` (its family's own counts)."""
    if name not in RESOLUTIONS:
        raise ValueError(f"resolution must be one of {', '.join(RESOLUTIONS)}; got {name!r}")
    return track.resolution(name)

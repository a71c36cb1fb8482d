"""A run's physical inputs as one pytree: track, vehicle, settlement, speed and the laws.

``simulate(scenario)`` runs it; results carry the scenario they came from, so
read-outs and plots need nothing else. Numerical settings (modes, time step,
duration) are not part of it. Every field is a pytree, so a scenario is
jitted, vmapped and differentiated as it is (``dataclasses.replace`` or
``Scenario.replace`` changes a field).

The paper's comparison case is a transformation, not a flag:
``scenario.perfect_contact()`` is the same run with a bilateral, level
subgrade and the settlement moved into the rail irregularity (Eq. 16).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from ._pytree import pytree_dataclass
from ._types import Profile, RealScalarLike
from .contact import Bilateral, BilateralShare, ContactLaw, ExactContact
from .dynamics import CLEARANCE, DEFAULT_SPEED, DEFAULT_X0
from .irregularity import IrregularitySum
from .settlement import AbstractSettlement, UniformSettlement
from .track import AbstractTrack, Track
from .vehicle import AbstractVehicle, Vehicle
from .wheelrail import Hertz

__all__ = ["Scenario", "layout_for"]

# the rear wheelset starts at least this far onto the track (the paper's car: 10 m)
REAR_MARGIN = 10.0  # m


@pytree_dataclass
class Scenario:
    """What is simulated. SI units: ``speed`` m/s, ``x0`` m (the leading wheelset at t = 0).

    The leading wheelset moves as ``x(t) = x0 + speed t + acceleration t^2 / 2 +
    jerk t^3 / 6`` (m/s^2, m/s^3; both 0 by default: constant speed; negative
    acceleration is braking): a measured record's smoothed positions
    (``Record.motion``). The speed must stay positive over the run.

    ``settlement`` is a profile of ``jaxtrack.settlement`` (level subgrade by
    default); ``contact`` the subgrade law (``ExactContact`` by default, the
    paper's); ``irregularity`` a callable rail profile x -> z (m) or None;
    ``hertz`` the wheel-rail law (default: Zhai's worn tread for the vehicle's
    wheel radius).
    """

    track: AbstractTrack = Track()
    """The track (any AbstractTrack)."""
    vehicle: AbstractVehicle = Vehicle()
    """The vehicle (a ``Vehicle``, a ``Train`` or any AbstractVehicle)."""
    settlement: AbstractSettlement = UniformSettlement(0.0)
    """The subgrade settlement profile Z_0(x) (m, z down); level by default."""
    speed: RealScalarLike = DEFAULT_SPEED
    """m/s of the leading wheelset at t = 0 (default: 300 km/h)."""
    contact: ContactLaw = ExactContact()
    """The track-subgrade contact law (default: ``ExactContact``, the paper's)."""
    irregularity: Profile | None = None
    """A rail profile x -> z (m, z down) the wheels run over, or None (a smooth rail)."""
    hertz: Hertz | None = None
    """The wheel-rail law; None: Zhai's worn tread for the vehicle's wheel radius
    (``Hertz.worn``)."""
    x0: RealScalarLike = DEFAULT_X0
    """m, the leading wheelset at t = 0."""
    acceleration: RealScalarLike = 0.0
    """m/s^2 of the leading wheelset at t = 0 (negative: braking)."""
    jerk: RealScalarLike = 0.0
    """m/s^3, the rate of change of the acceleration (constant over the run)."""

    def __post_init__(self):
        if self.settlement is None:  # None means level subgrade, as everywhere else
            object.__setattr__(self, "settlement", UniformSettlement(0.0))
        if not isinstance(self.vehicle, AbstractVehicle):
            raise ValueError(f"Scenario.vehicle must be a Vehicle, a Train or another "
                             f"AbstractVehicle; got {type(self.vehicle).__name__}")

    @property
    def wheel_rail(self) -> Hertz:
        """The Hertz law in use."""
        return Hertz.worn(self.vehicle.wheel_radius) if self.hertz is None else self.hertz

    @property
    def section(self) -> tuple[RealScalarLike, RealScalarLike] | None:
        """The settled section (lo, hi) m, wherever the settlement acts (subgrade or rail)."""
        section = getattr(self.settlement, "section", None)
        if section is None and isinstance(self.irregularity, IrregularitySum):
            sections = [p.section for p in self.irregularity.parts
                        if getattr(p, "section", None) is not None]
            section = sections[0] if sections else None
        return section

    def replace(self, **changes: Any) -> Scenario:
        return dataclasses.replace(self, **changes)

    def perfect_contact(self) -> Scenario:
        """The paper's comparison: bilateral, level subgrade; the settlement on the rail."""
        parts = (self.settlement,) if self.irregularity is None else (self.irregularity,
                                                                       self.settlement)
        return self.replace(contact=Bilateral(), settlement=UniformSettlement(0.0),
                            irregularity=IrregularitySum(parts))

    def with_perfect_contact(self) -> tuple[Scenario, Scenario]:
        """``(run, comparison)``: this scenario and ``perfect_contact()``, built as one pytree
        structure so that both run in one compiled program (one trace, one compilation, one
        trace of the time-step check): the law with its bilateral share as a leaf (0, 1;
        ``contact.BilateralShare``), and the settlement both on the subgrade and on the rail,
        at zero amplitude where it does not act. Same numbers as the two built plainly.
        Needs a settlement with an ``amplitude`` (``CosineSettlement``)."""
        s = self.settlement
        if not hasattr(s, "amplitude"):
            raise ValueError("with_perfect_contact needs a settlement with an amplitude "
                             f"(CosineSettlement); got {type(s).__name__}")
        flat = dataclasses.replace(s, amplitude=0.0 * s.amplitude)
        parts = () if self.irregularity is None else (self.irregularity,)
        run = self.replace(contact=BilateralShare(self.contact, 0.0),
                           irregularity=IrregularitySum(parts + (flat,)))
        comparison = self.replace(contact=BilateralShare(self.contact, 1.0), settlement=flat,
                                  irregularity=IrregularitySum(parts + (s,)))
        return run, comparison


def layout_for(vehicle: AbstractVehicle, wavelength: float,
               centre: float = 70.0, base: AbstractTrack | None = None,
               ) -> tuple[AbstractTrack, float, float]:
    """``(track, x0, centre)``: the paper's layout (x0 = 32.5 m, section centred at 70 m on a
    150 m track) moved and lengthened for a longer vehicle.

    The leading wheelset starts 37.5 m before the section centre, as in the paper; both
    shift forward until the rear wheelset starts ``REAR_MARGIN`` onto the track, and the
    track grows by whole periods until the whole run (the rear wheelset 20 m past the
    section) fits. ``base``: the track it starts from (default ``Track()``, the paper's).
    """
    base = Track() if base is None else base
    rear = vehicle.wheelset_span
    shift = max(0.0, base.x_start + rear + REAR_MARGIN - DEFAULT_X0)
    centre = float(centre) + shift
    end = centre + 0.5 * float(wavelength) + CLEARANCE + rear + REAR_MARGIN
    n = max(base.n_periods, math.ceil((end - base.x_start) / base.period))
    return (base.with_periods(n).centred_on(centre),
            DEFAULT_X0 + shift, centre)

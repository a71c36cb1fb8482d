"""The CRTS I slab track, half track for one rail (paper Table 2, Fig. 7).

Three layers: a continuous rail on discrete fasteners, free-free slabs that are
not connected to each other, and one continuous concrete base, joined by
fastener and CA-mortar spring-dampers and resting on a tensionless Winkler
subgrade. Values the paper does not give are named defaults; ``ASSUMED``
lists each with its source, and docs/model.md repeats the table.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, NamedTuple, Protocol

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PyTree

from . import _crts1
from ._pytree import check_positive, check_range, pytree_dataclass, static
from ._types import ArrayLike, Profile
from .modal import ModeCounts

if TYPE_CHECKING:
    from .contact import ContactLaw, StaticOperators
    from .static import StaticResult

__all__ = ["AbstractTrack", "Track", "Geometry", "TrackGeometry", "ASSUMED", "TRACKS", "track_preset"]

# Every number below that Table 2 does not give, with where it comes from.
ASSUMED = {
    "slab_half_width": ("1.2 m", "CRTS I slab P4962 is 2.4 m wide; half track for one rail"),
    "slab_thickness": ("0.19 m", "CRTS I slab P4962: 4962 x 2400 x 190 mm"),
    "slab_period": ("5.0 m", "4.95 m slab (Table 2) + 0.05 m joint; 8 fasteners per slab"),
    "mortar_thickness": ("0.05 m", "CRTS I CA mortar layer, nominal 50 mm"),
    "mortar_per_slab": ("15", "mortar springs on the 0.3125 m subgrade grid under each slab"),
    "mortar_damping": ("8.3e4 N s/m per spring", "typical CA mortar damping (83 kN s/m) in slab-track dynamics models, e.g. Shock Vib. 2019:1212069 Table 2"),
    "base_half_width": ("1.5 m", "CRTS I base on subgrade 3.0 m wide; half track"),
    "base_thickness": ("0.30 m", "CRTS I concrete base on subgrade, 300 mm"),
    "grid_spacing": ("0.3125 m", "half the fastener spacing, so fasteners sit on mortar nodes"),
    "n_slabs": ("30 (150 m)", "long enough that the simply supported ends do not reach the section"),
    "x_start": ("2.5 m", "puts a slab centre on the default settlement centre x = 70 m"),
    "g": ("9.81 m/s^2", "standard gravity"),
}


class Geometry(Protocol):
    """What the stages read of any family's layout (numpy, m, absolute): the track ends,
    the rail's nodes (its springs) and the subgrade springs' nodes on the bottom layer."""

    @property
    def x_start(self) -> float: ...

    @property
    def x_end(self) -> float: ...

    @property
    def x_rail(self) -> Float[np.ndarray, " N"]: ...

    @property
    def x_base(self) -> Float[np.ndarray, " M"]: ...


class TrackGeometry(NamedTuple):
    """CRTS I's layout: node coordinates (m, absolute) and how the layers' nodes line up."""

    x_start: float
    x_end: float
    x_rail: Float[np.ndarray, " N"]  # fastener positions = rail nodes
    x_slab: Float[np.ndarray, "n_slabs N2"]  # mortar nodes on each slab
    slab_centre: Float[np.ndarray, " n_slabs"]
    x_base: Float[np.ndarray, " M"]  # subgrade nodes on the base, ends excluded
    fastener_slab_node: Int[np.ndarray, " N"]  # flat index into x_slab under each fastener
    slab_base_node: Int[np.ndarray, " n_slabs*N2"]  # index into x_base under each mortar node


class AbstractTrack(abc.ABC):
    """What the static and dynamic stages need of a track family (SI, z down).

    A family has a rail on top and a bottom layer on the Winkler subgrade (at
    ``geometry.x_base``); both are simply supported at ``x_start``/``x_end``,
    where the settlement's end line (``end_line``) sits. Between them, anything.
    Which of its springs are tensionless is the family's: the contact iteration of
    both stages runs over the springs that ``contact_offsets``,
    ``StaticOperators.stiffness`` and the modal track's ``contact_*`` name (CRTS I: the
    subgrade's; a ballasted track also its sleepers' on the ballast).

    * static stage: ``static_operators`` condenses everything else onto the
      tensionless springs; ``static_fields`` unpacks a solution into the
      ``StaticResult`` layer fields; ``rail_deflection_at``,
      ``base_deflection_at`` read the solution off anywhere;
    * dynamic stage: ``modal(modes)`` is the track in modal coordinates
      (``jaxtrack._crts1.ModalTrack`` is the worked example: state layout,
      spring forces, modal accelerations, rail shapes under the wheels, the state
      handed over to a line run's moved segment), and ``default_modes()`` the mode
      counts used when none are given;
    * its layers by name (``layer_names``, ``spring_names``; the ones between rail and
      base are ``StaticResult.layers``), its sizes (``static_unknowns``,
      ``modal_size``) and its periodic layout (below).

    Layout-only parts are static and cached per layout, so each trace reuses them.
    """

    x_start: float  # m
    g: float

    @property
    @abc.abstractmethod
    def geometry(self) -> Geometry: ...

    @property
    @abc.abstractmethod
    def x_end(self) -> float: ...

    @property
    def length(self) -> float:
        return self.x_end - self.x_start

    @abc.abstractmethod
    def contact_offsets(self, settlement: Profile,
                        line: Callable[[ArrayLike], Array]) -> Float[Array, " Mc"]:
        """(Mc,) m, each tensionless spring's offset relative to ``line``: the compression
        coordinate at which it just touches (CRTS I: the settled subgrade under each base
        node; a spring between two track layers: 0, or a void it was built with)."""

    @abc.abstractmethod
    def static_operators(self, load_x: Float[Array, " P"],
                         load_p: Float[Array, " P"]) -> StaticOperators:
        """``contact.StaticOperators`` for rail point loads ``load_p`` (N) at ``load_x`` (m)."""

    @abc.abstractmethod
    def static_fields(self, contact: ContactLaw, ops: StaticOperators,
                      u: Float[Array, " Mc"], d: Float[Array, " Mc"],
                      line: Callable[[ArrayLike], Array], load_x: Float[Array, " P"],
                      load_p: Float[Array, " P"]) -> dict[str, Array]:
        """``StaticResult`` layer fields from the tensionless springs' solution ``u`` (m,
        relative to ``line``) and their offsets ``d`` (``contact_offsets``)."""

    @abc.abstractmethod
    def rail_deflection_at(self, result: StaticResult,
                           x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]: ...

    @abc.abstractmethod
    def base_deflection_at(self, result: StaticResult,
                           x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]: ...

    @abc.abstractmethod
    def modal(self, modes: ModeCounts) -> _crts1.ModalTrack:
        """The track in modal coordinates with ``modes`` (built inside the caller's trace)."""

    @abc.abstractmethod
    def default_modes(self) -> ModeCounts: ...

    @abc.abstractmethod
    def resolution(self, name: str) -> tuple[ModeCounts, float]:
        """``(modes, dt)`` of the resolution preset ``name`` (``resolution.RESOLUTIONS``'
        names: "paper", "coarse") for this track: its own mode counts (a family may have
        its own counts class, a pytree dataclass of static ints) and time step (s)."""

    # --- its layers, by name, for read-outs, summaries and figures

    @property
    @abc.abstractmethod
    def layer_names(self) -> tuple[str, ...]:
        """The layers top to bottom: the rail first, the layer on the subgrade last; the
        ones between are ``StaticResult.layers``' ``x_<name>`` / ``z_<name>``."""

    @property
    @abc.abstractmethod
    def spring_names(self) -> tuple[str, ...]:
        """The spring layers top to bottom: under the rail first, the subgrade last; the
        ones between are ``StaticResult.layers``' ``<name>_force``."""

    @property
    @abc.abstractmethod
    def static_unknowns(self) -> int:
        """Displacements above the subgrade nodes in the static stage's condensed system
        (its memory, with the nodes themselves)."""

    @abc.abstractmethod
    def modal_size(self, modes: ModeCounts) -> int:
        """Modal coordinates of the dynamic stage's track with ``modes``."""

    # --- the periodic layout: the track is invariant under moves by whole periods, which
    # line runs (the moving segment), sweeps (lengthening) and scans (model coordinates) use

    @property
    @abc.abstractmethod
    def period(self) -> float:
        """m, the layout's period (a slab and its joint, a sleeper bay, ...)."""

    @property
    @abc.abstractmethod
    def n_periods(self) -> int:
        """Whole periods from ``x_start`` to ``x_end``."""

    @abc.abstractmethod
    def hand_over_maps(self, modes: ModeCounts, shifts: Sequence[int]) -> PyTree[np.ndarray]:
        """What carries the modal state onto this segment moved by each of ``shifts`` whole
        periods (a pytree of arrays, each with a leading axis of ``len(shifts)``): at each
        hop a line run hands ``modal(modes).hand_over(rows, moved, maps_k)`` the rows of
        state, velocity and acceleration, ``maps_k`` the pytree's slice for that move."""

    @abc.abstractmethod
    def with_periods(self, n: int) -> AbstractTrack:
        """This track ``n`` periods long, from the same ``x_start``."""

    @abc.abstractmethod
    def with_joint_at(self, x: float) -> AbstractTrack:
        """This track shifted by at most half a period so that a period starts at ``x`` (m):
        the layout laid from a joint surveyed on the measured track."""

    def centred_on(self, x: float) -> AbstractTrack:
        """This track shifted by less than half a period so that a period is centred on ``x``."""
        return self.with_joint_at(x - 0.5 * self.period)

    def end_line(self, settlement: Profile) -> Callable[[ArrayLike], Array]:
        """The straight line through ``settlement`` at the track ends (where the supports sit)."""
        x0, length = self.x_start, self.length
        d_left = settlement(jnp.asarray(x0))
        d_right = settlement(jnp.asarray(self.x_end))
        return lambda x: d_left + (d_right - d_left) * (x - x0) / length


@pytree_dataclass
class Track(AbstractTrack):
    """CRTS I slab track, half track under one rail. SI units, z positive downward.

    Physical values are pytree leaves (differentiable); counts and the
    longitudinal layout are static, since they fix the array shapes.
    """

    # rail (Table 2)
    rail_E: float = 2.059e11
    """Pa, the rail's Young's modulus (Table 2)."""
    rail_I: float = 3.217e-5
    """m^4, the rail's second moment of area (Table 2; CHN60)."""
    rail_mass: float = 60.64
    """kg/m, the rail's mass per metre (Table 2)."""
    fastener_stiffness: float = 3.0e7
    """N/m per fastener, k1 (Table 2)."""
    fastener_damping: float = 2.5e4
    """N s/m per fastener, c1 (Table 2)."""
    # slabs
    slab_E: float = 3.6e10
    """Pa, the slab concrete's Young's modulus (Table 2)."""
    slab_density: float = 2500.0
    """kg/m^3, the slab concrete's density (Table 2)."""
    slab_half_width: float = 1.2
    """m, half the slab's width (one rail's share); assumed: CRTS I slab P4962 is 2.4 m wide."""
    slab_thickness: float = 0.19
    """m; assumed: CRTS I slab P4962 is 4962 x 2400 x 190 mm."""
    # CA mortar
    mortar_E: float = 3.0e8
    """Pa, the CA mortar's Young's modulus (Table 2)."""
    mortar_thickness: float = 0.05
    """m; assumed: the CRTS I CA mortar layer's nominal 50 mm (k2 = E width spacing / thickness)."""
    mortar_damping: float = 8.3e4
    """N s/m per mortar spring, c2; assumed (Table 2 gives none): a typical CA mortar value."""
    # concrete base
    base_E: float = 3.25e10
    """Pa, the concrete base's Young's modulus (Table 2)."""
    base_density: float = 2500.0
    """kg/m^3, the concrete base's density (Table 2)."""
    base_half_width: float = 1.5
    """m, half the base's width (one rail's share); assumed: a 3.0 m CRTS I base."""
    base_thickness: float = 0.30
    """m; assumed: a 300 mm CRTS I concrete base on subgrade."""
    # subgrade
    subgrade_modulus: float = 1.9e8
    """Pa/m, the Winkler subgrade's vertical stiffness per unit area (Table 2)."""
    subgrade_damping: float = 1.0e5
    """N s/m per subgrade spring (c3, Table 2)."""
    g: float = 9.81
    """m/s^2, gravity (the static stage's self-weight)."""
    # layout (static)
    n_slabs: int = static(30)
    """Slabs along the track (Fig. 8: 30)."""
    x_start: float = static(2.5)
    """m, left end of track."""
    slab_period: float = static(5.0)
    """m, slab length plus the joint between slabs."""
    slab_length: float = static(4.95)
    """m, one slab (Table 2)."""
    fasteners_per_slab: int = static(8)
    """Fastener nodes on each slab."""
    fastener_spacing: float = static(0.625)
    """m, between fasteners on a slab (Table 2)."""
    mortar_per_slab: int = static(15)
    """CA mortar springs under each slab."""
    grid_spacing: float = static(0.3125)
    """m, mortar and subgrade springs."""

    def __post_init__(self):
        for name in (
            "rail_E", "rail_I", "rail_mass", "fastener_stiffness", "slab_E",
            "slab_density", "slab_half_width", "slab_thickness", "mortar_E",
            "mortar_thickness", "base_E", "base_density", "base_half_width",
            "base_thickness", "subgrade_modulus", "g",
        ):
            check_positive(f"Track.{name}", getattr(self, name))
        for name in ("fastener_damping", "mortar_damping", "subgrade_damping"):
            check_range(f"Track.{name}", getattr(self, name), 0.0)
        check_range("Track.n_slabs", self.n_slabs, 3)
        for name in ("slab_period", "slab_length", "fastener_spacing", "grid_spacing"):
            check_positive(f"Track.{name}", getattr(self, name), "m")
        check_range("Track.x_start", self.x_start)
        _ = self.geometry  # validates the layout

    # --- derived section properties (per rail, SI) ---
    @property
    def rail_EI(self):
        return self.rail_E * self.rail_I

    @property
    def slab_EI(self):
        return self.slab_E * (2.0 * self.slab_half_width) * self.slab_thickness**3 / 24.0

    @property
    def base_EI(self):
        return self.base_E * (2.0 * self.base_half_width) * self.base_thickness**3 / 24.0

    @property
    def rail_weight(self):
        """N/m."""
        return self.rail_mass * self.g

    @property
    def slab_mass(self):
        """kg/m of slab."""
        return self.slab_density * self.slab_half_width * self.slab_thickness

    @property
    def base_mass(self):
        """kg/m of base."""
        return self.base_density * self.base_half_width * self.base_thickness

    @property
    def mortar_stiffness(self):
        """k2, N/m per mortar spring: E * width * tributary length / thickness."""
        return self.mortar_E * self.slab_half_width * self.grid_spacing / self.mortar_thickness

    @property
    def subgrade_stiffness(self):
        """k3, N/m per subgrade spring: modulus * base width * tributary length."""
        return self.subgrade_modulus * self.base_half_width * self.grid_spacing

    @property
    def length(self) -> float:
        return self.n_slabs * self.slab_period

    @property
    def x_end(self) -> float:
        return self.x_start + self.length

    @property
    def weight_per_length(self):
        """Mean self-weight of rail + slabs + base, N/m of track."""
        slab_fill = self.slab_length / self.slab_period
        return (self.rail_mass + self.slab_mass * slab_fill + self.base_mass) * self.g

    @property
    def geometry(self) -> TrackGeometry:
        return build_geometry(*self._geometry_key)

    @property
    def _geometry_key(self) -> tuple:
        return (self.n_slabs, float(self.x_start), float(self.slab_period),
                float(self.slab_length), self.fasteners_per_slab, float(self.fastener_spacing),
                self.mortar_per_slab, float(self.grid_spacing))

    # --- the family interface (implemented in jaxtrack._crts1)
    def contact_offsets(self, settlement: Profile,
                        line: Callable[[ArrayLike], Array]) -> Float[Array, " M"]:
        """The subgrade springs are the tensionless ones: the settled subgrade under each
        base node."""
        x_base = jnp.asarray(self.geometry.x_base)
        return settlement(x_base) - line(x_base)

    def static_operators(self, load_x: Float[Array, " P"],
                         load_p: Float[Array, " P"]) -> StaticOperators:
        return _crts1.static_operators(self, load_x, load_p)

    def static_fields(self, contact: ContactLaw, ops: StaticOperators,
                      u: Float[Array, " M"], d: Float[Array, " M"],
                      line: Callable[[ArrayLike], Array], load_x: Float[Array, " P"],
                      load_p: Float[Array, " P"]) -> dict[str, Array]:
        return _crts1.static_fields(self, contact, ops, u, d, line, load_x, load_p)

    def rail_deflection_at(self, result: StaticResult,
                           x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return _crts1.rail_deflection_at(self, result, x)

    def base_deflection_at(self, result: StaticResult,
                           x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return _crts1.base_deflection_at(self, result, x)

    def modal(self, modes: ModeCounts) -> _crts1.ModalTrack:
        return _crts1.ModalTrack(self, modes)

    def default_modes(self) -> ModeCounts:
        return ModeCounts.for_track(self)

    def resolution(self, name: str) -> tuple[ModeCounts, float]:
        from .resolution import RESOLUTIONS

        dt, rail_wl, base_wl = RESOLUTIONS[name]
        return ModeCounts.for_track(self, rail_wavelength=rail_wl, base_wavelength=base_wl), dt

    layer_names = ("rail", "slab", "base")
    spring_names = ("fastener", "mortar", "subgrade")

    @property
    def static_unknowns(self) -> int:
        geo = self.geometry
        return geo.x_rail.size + geo.x_slab.size + 2 * self.n_slabs  # and each slab's rigid body

    def modal_size(self, modes: ModeCounts) -> int:
        return modes.rail + self.n_slabs * modes.slab + modes.base

    @property
    def period(self) -> float:
        return float(self.slab_period)

    @property
    def n_periods(self) -> int:
        return self.n_slabs

    def hand_over_maps(self, modes: ModeCounts, shifts: Sequence[int]) -> PyTree[np.ndarray]:
        return _crts1.hand_over_maps(self, modes, tuple(int(k) for k in shifts))

    def with_periods(self, n: int) -> Track:
        return dataclasses.replace(self, n_slabs=int(n))

    def with_joint_at(self, x: float) -> Track:
        """This track shifted by at most half a slab period so that a slab joint lies at ``x``
        (m): the slabs are laid from a joint surveyed on the measured track."""
        check_range("slab joint position", x, unit="m")
        offset = (x - self.x_start) / self.slab_period
        shift = (offset - round(offset)) * self.slab_period
        return dataclasses.replace(self, x_start=float(self.x_start + shift))


@functools.lru_cache(maxsize=64)
def build_geometry(n_slabs, x_start, period, slab_length, n1, fastener_spacing, n2, grid):
    def on_grid(value, what):
        k = round(value / grid)
        if abs(value - k * grid) > 1e-9 * max(1.0, abs(value)):
            raise ValueError(
                f"Track layout: {what} ({value:g} m) must be a whole number of "
                f"grid_spacing ({grid:g} m)"
            )
        return k

    per_period = on_grid(period, "slab_period")
    half = on_grid(0.5 * period, "half the slab_period")
    if n2 % 2 != 1:
        raise ValueError(f"Track.mortar_per_slab must be odd (a node at the slab centre); got {n2}")
    span = (n2 - 1) * grid
    if not (0.0 < span <= slab_length < period):
        raise ValueError(
            "Track layout: need 0 < (mortar_per_slab - 1) * grid_spacing <= slab_length "
            f"< slab_period; got {span:g}, {slab_length:g}, {period:g} m"
        )
    fast_offsets = (np.arange(n1) - 0.5 * (n1 - 1)) * fastener_spacing
    if n1 < 2 or np.max(np.abs(fast_offsets)) > 0.5 * span + 1e-9:
        raise ValueError(
            "Track layout: the fasteners (fasteners_per_slab x fastener_spacing) must lie "
            f"within the slab's mortar nodes (+-{0.5 * span:g} m of its centre)"
        )
    node_of_fastener = np.array(
        [on_grid(o + 0.5 * span, "fastener offset from the first mortar node") for o in fast_offsets]
    )
    centre = x_start + period * (np.arange(n_slabs) + 0.5)
    local = (np.arange(n2) - 0.5 * (n2 - 1)) * grid
    x_slab = centre[:, None] + local[None, :]
    x_rail = (centre[:, None] + fast_offsets[None, :]).ravel()
    fastener_slab_node = (np.arange(n_slabs)[:, None] * n2 + node_of_fastener[None, :]).ravel()
    n_grid = n_slabs * per_period
    x_base = x_start + grid * np.arange(1, n_grid)
    # index of each mortar node in x_base (base node k sits at x_start + (k + 1) * grid)
    k = (np.arange(n_slabs)[:, None] * per_period + half + np.arange(n2)[None, :] - (n2 - 1) // 2)
    slab_base_node = (k - 1).ravel()
    geo = TrackGeometry(
        x_start, x_start + n_slabs * period, x_rail, x_slab, centre, x_base,
        fastener_slab_node, slab_base_node,
    )
    for arr in geo[2:]:
        arr.flags.writeable = False
    return geo


# The track families by name, each a function of no arguments giving its default track
# (the command line's --track). A variant is one more entry.
TRACKS: dict[str, Callable[[], AbstractTrack]] = {"crts1": Track}


def track_preset(name: str) -> AbstractTrack:
    """The default track of the family called ``name`` (``TRACKS``: "crts1", the paper's)."""
    if name not in TRACKS:
        raise ValueError(f"track must be one of {', '.join(TRACKS)}; got {name!r}")
    return TRACKS[name]()

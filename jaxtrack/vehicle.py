"""The CRH3 vehicle, half car on one rail (paper Table 1)."""

from __future__ import annotations

from ._pytree import check_positive, check_range, pytree_dataclass

__all__ = ["Vehicle"]


@pytree_dataclass
class Vehicle:
    """CRH3 EMU, half car on one rail: masses and inertias are half of Table 1.

    Table 1 prints the car-body mass as 3.96e3 kg; that is a misprint for
    3.96e4 kg, which is what J_c = 1.9404e6 kg m^2 and the ~66 kN static
    wheel load both require. One primary spring-damper per wheel and one
    secondary per bogie side, at the table's values.
    """

    car_mass: float = 0.5 * 3.96e4  # kg
    car_pitch_inertia: float = 0.5 * 1.9404e6  # kg m^2
    bogie_mass: float = 0.5 * 3.2e3  # kg
    bogie_pitch_inertia: float = 0.5 * 1.752e3  # kg m^2
    wheelset_mass: float = 0.5 * 2.0e3  # kg
    primary_stiffness: float = 1.176e6  # N/m per wheel
    primary_damping: float = 1.96e5  # N s/m per wheel (as printed)
    secondary_stiffness: float = 6.0e5  # N/m per bogie side
    secondary_damping: float = 1.96e4  # N s/m per bogie side
    bogie_distance: float = 17.5  # m between bogie centres
    wheelbase: float = 2.5  # m
    wheel_radius: float = 0.43  # m
    g: float = 9.81  # m/s^2

    def __post_init__(self):
        for name in (
            "car_mass", "car_pitch_inertia", "bogie_mass", "bogie_pitch_inertia",
            "wheelset_mass", "primary_stiffness", "secondary_stiffness",
            "bogie_distance", "wheelbase", "wheel_radius", "g",
        ):
            check_positive(f"Vehicle.{name}", getattr(self, name))
        for name in ("primary_damping", "secondary_damping"):
            check_range(f"Vehicle.{name}", getattr(self, name), 0.0)

    @property
    def total_mass(self):
        return self.car_mass + 2.0 * self.bogie_mass + 4.0 * self.wheelset_mass

    @property
    def static_wheel_load(self):
        """N per wheel on a level track."""
        return self.total_mass * self.g / 4.0

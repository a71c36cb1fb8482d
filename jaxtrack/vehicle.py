"""The CRH3 vehicle, half car on one rail (paper Table 1)."""

from __future__ import annotations

import jax.numpy as jnp

from ._pytree import check_positive, check_range, pytree_dataclass

__all__ = ["Vehicle", "vehicle_accelerations", "vehicle_static_state", "wheel_offsets"]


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


def wheel_offsets(vehicle):
    """Wheel positions relative to the leading wheelset (m, forward +): 1-2 front bogie, 3-4 rear."""
    b, d = vehicle.wheelbase, vehicle.bogie_distance
    return jnp.stack([0.0 * b, -b, -d, -d - b])


def _suspension_forces(vehicle, z, v):
    """Secondary (2,) and primary (4,) spring-damper forces, compression positive.

    z = (Zc, beta_c, Zt1, beta_t1, Zt2, beta_t2, Zw1..Zw4); a point at offset a
    (forward +) of a body centre moves by Z + a * beta.
    """
    lc, lt = 0.5 * vehicle.bogie_distance, 0.5 * vehicle.wheelbase
    sign = jnp.array([1.0, -1.0])

    def ends(zz):
        car = zz[0] + lc * sign * zz[1]
        bogies = zz[jnp.array([2, 4])]
        bogie_pitch = zz[jnp.array([3, 5])]
        over_wheels = (bogies[:, None] + lt * sign[None, :] * bogie_pitch[:, None]).ravel()
        return car - bogies, over_wheels - zz[6:10]

    ds, dp = ends(z)
    vs, vp = ends(v)
    fs = vehicle.secondary_stiffness * ds + vehicle.secondary_damping * vs
    fp = vehicle.primary_stiffness * dp + vehicle.primary_damping * vp
    return fs, fp


def vehicle_accelerations(vehicle, z, v, wheel_forces):
    """Eq. 9 for the 10-DOF half car: accelerations (10,) given the wheel-rail forces (4,)."""
    lc, lt = 0.5 * vehicle.bogie_distance, 0.5 * vehicle.wheelbase
    g = vehicle.g
    fs, fp = _suspension_forces(vehicle, z, v)
    fp2 = fp.reshape(2, 2)  # (bogie, front/rear wheel)
    car = g - (fs[0] + fs[1]) / vehicle.car_mass
    car_pitch = lc * (fs[1] - fs[0]) / vehicle.car_pitch_inertia
    bogie = g + (fs - fp2.sum(1)) / vehicle.bogie_mass
    bogie_pitch = lt * (fp2[:, 1] - fp2[:, 0]) / vehicle.bogie_pitch_inertia
    wheel = g + (fp - wheel_forces) / vehicle.wheelset_mass
    return jnp.concatenate([jnp.stack([car, car_pitch, bogie[0], bogie_pitch[0], bogie[1],
                                       bogie_pitch[1]]), wheel])


def vehicle_mass_vector(vehicle):
    m = vehicle
    return jnp.stack([m.car_mass, m.car_pitch_inertia, m.bogie_mass, m.bogie_pitch_inertia,
                      m.bogie_mass, m.bogie_pitch_inertia, m.wheelset_mass, m.wheelset_mass,
                      m.wheelset_mass, m.wheelset_mass])


def vehicle_static_state(vehicle, wheel_seats):
    """Static equilibrium (10,) given where each wheel sits: rail + irregularity + Hertz compression."""
    lc, lt = 0.5 * vehicle.bogie_distance, 0.5 * vehicle.wheelbase
    g = vehicle.g
    fs = 0.5 * vehicle.car_mass * g
    fp = 0.25 * (vehicle.car_mass + 2.0 * vehicle.bogie_mass) * g
    zw = wheel_seats
    zt = 0.5 * (zw[0::2] + zw[1::2]) + fp / vehicle.primary_stiffness
    bt = (zw[0::2] - zw[1::2]) / (2.0 * lt)
    zc = 0.5 * (zt[0] + zt[1]) + fs / vehicle.secondary_stiffness
    bc = (zt[0] - zt[1]) / (2.0 * lc)
    return jnp.concatenate([jnp.stack([zc, bc, zt[0], bt[0], zt[1], bt[1]]), zw])

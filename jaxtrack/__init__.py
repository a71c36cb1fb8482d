"""jaxtrack: differentiable vehicle-slab track dynamics over settled subgrade."""

from .contact import ExactContact, SmoothContact
from .settlement import (
    CosineSettlement,
    FreeFormSettlement,
    SettlementSum,
    UniformSettlement,
)
from .static import StaticResult, base_deflection_at, rail_deflection_at, solve_static
from .track import Track
from .vehicle import Vehicle

__all__ = [
    "CosineSettlement",
    "ExactContact",
    "FreeFormSettlement",
    "SettlementSum",
    "SmoothContact",
    "StaticResult",
    "Track",
    "UniformSettlement",
    "Vehicle",
    "base_deflection_at",
    "rail_deflection_at",
    "solve_static",
]

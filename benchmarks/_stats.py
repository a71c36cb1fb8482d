"""Statistics the benchmarks print."""

import math


def wilson(k, n, z=1.96):
    """The Wilson score interval (95 % at z = 1.96) of a share k / n."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half

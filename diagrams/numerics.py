"""Small numerics the studies share: sign changes on a grid, bisection, the first unstable
point of a parameter sweep, the largest whole number that passes a test, the spectral radius,
and a count in words (`count`). It imports no robot.
"""

import math

import numpy as np


def count(number: int, noun: str, plural: str | None = None) -> str:
    """``1 tick``, ``2 ticks``, ``0 runs``: a count with its noun in the right number."""
    return f"{number} {noun if number == 1 else (plural or noun + 's')}"


def spectral_radius(matrix: np.ndarray) -> float:
    """The largest eigenvalue magnitude of a square matrix."""
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


def sign_crossings(f: np.ndarray, values: np.ndarray) -> list[tuple[int, float]]:
    """Where ``values`` changes sign: (index before, interpolated frequency)."""
    found = []
    for i in np.nonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)[0]:
        fraction = values[i] / (values[i] - values[i + 1])
        found.append((int(i), float(f[i] + fraction * (f[i + 1] - f[i]))))
    return found


def bisect(is_past, inside: float, past: float, iterations: int,
           geometric: bool = False) -> tuple[float, float]:
    """Narrows ``(inside, past)`` where ``is_past(past)`` and not ``is_past(inside)``.

    Each step halves the bracket at its midpoint (its geometric mean with ``geometric``, for a
    parameter swept on a log scale).
    """
    for _ in range(iterations):
        middle = math.sqrt(inside * past) if geometric else 0.5 * (inside + past)
        if is_past(middle):
            past = middle
        else:
            inside = middle
    return inside, past


def sign_change(function, a: float, b: float, iterations: int = 60) -> float:
    """A root of a real function between a and b (which bracket it), by bisection."""
    below = function(a) < 0
    inside, past = bisect(lambda x: (function(x) < 0) != below, a, b, iterations)
    return 0.5 * (inside + past)


def first_unstable(rho, low: float, high: float, steps: int, geometric: bool) -> float | None:
    """The first parameter from ``low`` towards ``high`` at which ``rho`` reaches 1, refined.

    The parameter runs over ``steps`` grid points (log-spaced with ``geometric``); the first
    point with ``rho >= 1`` and the one before it are bisected 50 times. None if none is found.
    """
    grid = np.geomspace(low, high, steps) if geometric else np.linspace(low, high, steps)
    previous = grid[0]
    if rho(previous) >= 1.0:
        return float(previous)
    for value in grid[1:]:
        if rho(value) >= 1.0:
            inside, past = bisect(lambda x: not rho(x) < 1.0, previous, value, 50, geometric)
            return float(0.5 * (inside + past))
        previous = value
    return None


def largest_true(predicate, low: int, high: int) -> int | None:
    """The largest whole n in [low, high] with predicate(n), assuming it holds below a limit."""
    if not predicate(low):
        return None
    if predicate(high):
        return high
    while high - low > 1:
        middle = (low + high) // 2
        low, high = (middle, high) if predicate(middle) else (low, middle)
    return low

"""Bridges to third-party multibody engines, for cross-validation of ctjax.

* :mod:`ctjax.bridges.pinocchio_bridge` — the robot as a Pinocchio tree with six 3D
  loop closures: mass matrix, gravity, closed-loop inverse dynamics, constrained
  forward dynamics (needs ``pin``);
* :mod:`ctjax.bridges.mujoco_bridge` — the robot as MuJoCo MJCF, and a stiff-servo
  simulation along a prescribed actuator path (needs ``mujoco``).

The engines are imported only by those modules, so ``import ctjax`` never needs them.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["percent_of_peak", "agreement"]


def percent_of_peak(reference, other) -> np.ndarray:
    """``100 |other − reference| / peak`` (T, k), with ``peak = max_t |reference|`` per column."""
    reference, other = np.asarray(reference, float), np.asarray(other, float)
    peak = np.abs(reference).max(axis=0)
    return 100.0 * np.abs(other - reference) / peak


def agreement(reference, other) -> tuple[np.ndarray, np.ndarray]:
    """Max and RMS (k,) each of :func:`percent_of_peak` over the rows, in %."""
    pe = percent_of_peak(reference, other)
    return pe.max(axis=0), np.sqrt(np.mean(pe**2, axis=0))


def rotation(axis: str, a: float) -> np.ndarray:
    """Elementary rotation (3, 3) about ``"x"``, ``"y"`` or ``"z"`` by ``a`` rad, in NumPy.

    The bridges build their models with NumPy, independently of ctjax's JAX geometry.
    """
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

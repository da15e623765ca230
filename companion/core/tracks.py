"""Tracker trajectories on a uniform time grid: the data every offline driver passes around.

:class:`Tracks` holds the *true* horizontal states of N trackers sampled on one strictly increasing,
uniform time grid: positions in local ENU metres (x east, y north) and velocities in m/s. It is immutable
and validated on construction; measurements (noisy) are kept elsewhere, truth stays here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import ParameterError

FloatArray = NDArray[np.float64]

#: Relative tolerance on the spacing of a "uniform" grid: |diff(t) - step| <= GRID_RTOL * step.
GRID_RTOL = 1e-6


def _readonly(a: FloatArray) -> FloatArray:
    a.setflags(write=False)
    return a


def check_uniform_grid(t_s: FloatArray, name: str = "t_s") -> float:
    """Check ``t_s`` is finite, strictly increasing and uniform (within :data:`GRID_RTOL`); return the step.

    Raises :class:`~companion.errors.ParameterError` naming ``name`` otherwise. A grid of one sample has
    step 0.
    """
    if t_s.ndim != 1 or t_s.size == 0:
        raise ParameterError(name, f"must be a non-empty 1-D array, got shape {t_s.shape}")
    if not np.all(np.isfinite(t_s)):
        raise ParameterError(name, "times must be finite")
    if t_s.size == 1:
        return 0.0
    d = np.diff(t_s)
    if not np.all(d > 0):
        k = int(np.argmax(d <= 0))
        raise ParameterError(name, f"times must be strictly increasing (t[{k + 1}] <= t[{k}])")
    step = float((t_s[-1] - t_s[0]) / (t_s.size - 1))
    bad = np.abs(d - step) > GRID_RTOL * step
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ParameterError(
            name, f"time grid must be uniform: step {d[k]:g} s at index {k} differs from {step:g} s"
        )
    return step


@dataclass(frozen=True)
class Tracks:
    """True horizontal states of ``N`` trackers on a uniform grid of ``T`` times.

    Attributes:
        t_s: (T,) sample times, seconds, strictly increasing and uniform.
        names: N vehicle names (unique strings).
        pos_m: (N, T, 2) ENU positions, metres.
        vel_mps: (N, T, 2) ENU velocities, m/s.

    Arrays are copied to float64 and made read-only.
    """

    t_s: FloatArray
    names: tuple[str, ...]
    pos_m: FloatArray
    vel_mps: FloatArray

    def __post_init__(self) -> None:
        t = np.array(self.t_s, dtype=float)
        pos = np.array(self.pos_m, dtype=float)
        vel = np.array(self.vel_mps, dtype=float)
        names = tuple(str(n) for n in self.names)
        check_uniform_grid(t)
        n, m = len(names), t.size
        if n == 0:
            raise ParameterError("names", "need at least one vehicle")
        if len(set(names)) != n:
            raise ParameterError("names", f"vehicle names must be unique, got {names}")
        for label, a in (("pos_m", pos), ("vel_mps", vel)):
            if a.shape != (n, m, 2):
                raise ParameterError(label, f"expected shape {(n, m, 2)}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ParameterError(label, "values must be finite")
        object.__setattr__(self, "t_s", _readonly(t))
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "pos_m", _readonly(pos))
        object.__setattr__(self, "vel_mps", _readonly(vel))

    # --- sizes ------------------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of vehicles N."""
        return len(self.names)

    @property
    def n_samples(self) -> int:
        """Number of time samples T."""
        return int(self.t_s.size)

    @property
    def step_s(self) -> float:
        """Grid step in seconds (0 for a single sample)."""
        if self.t_s.size < 2:
            return 0.0
        return float((self.t_s[-1] - self.t_s[0]) / (self.t_s.size - 1))

    @property
    def duration_s(self) -> float:
        """``t_s[-1] - t_s[0]``, seconds."""
        return float(self.t_s[-1] - self.t_s[0])

    # --- access -----------------------------------------------------------------------------------------
    def index_of(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            have = ", ".join(self.names)
            raise ParameterError("vehicle", f"no vehicle named {name!r}; have {have}") from None

    def state_at(self, i: int, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Position (2,) m and velocity (2,) m/s of vehicle ``i`` at ``t_s``, linearly interpolated.

        Times outside the grid are clamped to its ends (the first / last sample).
        """
        if not 0 <= i < self.n:
            raise ParameterError("i", f"vehicle index must be in [0, {self.n}), got {i}")
        if not np.isfinite(t_s):
            raise ParameterError("t_s", f"must be finite, got {t_s!r}")
        t = self.t_s
        pos = np.array([np.interp(t_s, t, self.pos_m[i, :, k]) for k in range(2)])
        vel = np.array([np.interp(t_s, t, self.vel_mps[i, :, k]) for k in range(2)])
        return pos, vel

    def subset(self, indices: Sequence[int]) -> Tracks:
        """The vehicles ``indices`` (in that order) as a new :class:`Tracks`."""
        idx = list(indices)
        for i in idx:
            if not 0 <= i < self.n:
                raise ParameterError("indices", f"vehicle index {i} out of range [0, {self.n})")
        return Tracks(self.t_s, tuple(self.names[i] for i in idx), self.pos_m[idx], self.vel_mps[idx])

    def window(self, start: int, stop: int) -> Tracks:
        """Samples ``start:stop`` of every vehicle (a contiguous slice of the grid)."""
        return Tracks(
            self.t_s[start:stop], self.names, self.pos_m[:, start:stop], self.vel_mps[:, start:stop]
        )

    # --- construction -----------------------------------------------------------------------------------
    @classmethod
    def from_positions(cls, t_s: ArrayLike, names: Sequence[str], pos_m: ArrayLike) -> Tracks:
        """Build from positions (N, T, 2) only; velocities by differences along the grid.

        Central differences inside, one-sided at the two ends (``numpy.gradient``, second order inside), so
        a constant-velocity track gets its exact velocity everywhere. Needs T >= 2.
        """
        t = np.asarray(t_s, dtype=float)
        pos = np.asarray(pos_m, dtype=float)
        check_uniform_grid(t)
        if t.size < 2:
            raise ParameterError("t_s", "need at least 2 samples to derive velocities")
        if pos.ndim != 3 or pos.shape[1] != t.size or pos.shape[2] != 2:
            raise ParameterError("pos_m", f"expected shape (N, {t.size}, 2), got {pos.shape}")
        vel = np.gradient(pos, t, axis=1)
        return cls(t, tuple(names), pos, vel)

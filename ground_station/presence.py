"""Human-presence field Pr(Human | r, t) (paper Section IV), dimensionless in [0, 1].

The field is a sum of compactly supported Gaussian bumps, clipped to 1:
    Pr(r, t) = min(1, sum_k w_k * kappa(|r - c_k(t)| / sigma_k)),
    kappa(s) = max(0, (exp(-s^2/2) - exp(-s_c^2/2)) / (1 - exp(-s_c^2/2))),
so each bump peaks at w_k, falls like a Gaussian and is exactly zero beyond s_c sigmas (the
paper's figure has areas where "no human is present"). A bump's centre moves at constant
velocity during [t_start_s, t_end_s] and stands still before and after:
    c_k(t) = c_k0 + v_k * (clip(t, t_start, t_end) - t_start).
A time-invariant mixture (case study 1) has every v_k = 0; the walking person of case study 2
is one moving bump.

The field model is a choice of this project (paper notes 19).
"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit

FloatArray = npt.NDArray[np.float64]

# Column layout of the packed component array used by the compiled kernels.
W, X0, Y0, VX, VY, SIGMA, CUTOFF, T0, T1 = range(9)
N_COLUMNS = 9


@dataclass(frozen=True)
class PresenceBump:
    """One compact Gaussian bump of presence.

    peak: Pr at the centre (0, 1]; centre_xy_m: centre at t_start_s (m, x east, y north);
    velocity_xy_mps: centre velocity during [t_start_s, t_end_s]; sigma_m: Gaussian width;
    cutoff_sigmas: support radius in sigmas (presence is exactly 0 beyond it).
    """

    peak: float
    centre_xy_m: tuple[float, float]
    sigma_m: float
    velocity_xy_mps: tuple[float, float] = (0.0, 0.0)
    cutoff_sigmas: float = 3.0
    t_start_s: float = 0.0
    t_end_s: float = 0.0

    @property
    def moving(self) -> bool:
        return self.velocity_xy_mps != (0.0, 0.0) and self.t_end_s > self.t_start_s

    def centre_at(self, t_s: float) -> tuple[float, float]:
        tau = min(max(t_s, self.t_start_s), self.t_end_s) - self.t_start_s if self.moving else 0.0
        return (
            self.centre_xy_m[0] + self.velocity_xy_mps[0] * tau,
            self.centre_xy_m[1] + self.velocity_xy_mps[1] * tau,
        )


@dataclass(frozen=True)
class PresenceField:
    """A human-presence field: a tuple of bumps (possibly empty: nobody anywhere)."""

    bumps: tuple[PresenceBump, ...]

    @property
    def time_varying(self) -> bool:
        return any(b.moving for b in self.bumps)

    def packed(self) -> FloatArray:
        """The bumps as a (K, 9) float array for the compiled kernels (columns W..T1)."""
        out = np.zeros((len(self.bumps), N_COLUMNS))
        for k, b in enumerate(self.bumps):
            moving = b.moving
            out[k] = (
                b.peak,
                b.centre_xy_m[0],
                b.centre_xy_m[1],
                b.velocity_xy_mps[0] if moving else 0.0,
                b.velocity_xy_mps[1] if moving else 0.0,
                b.sigma_m,
                b.cutoff_sigmas,
                b.t_start_s,
                b.t_end_s if moving else b.t_start_s,
            )
        return out

    def evaluate(self, x_m: FloatArray, y_m: FloatArray, t_s: float = 0.0) -> FloatArray:
        """Pr at arrays of points (any matching shapes) and one time."""
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        flat = presence_many(self.packed(), x.ravel(), y.ravel(), float(t_s))
        return np.asarray(flat.reshape(np.broadcast(x, y).shape), dtype=np.float64)


@njit(cache=True)
def presence_at(bumps: FloatArray, x: float, y: float, t: float) -> float:  # pragma: no cover
    """Pr(Human | (x, y), t) of packed bumps (K, 9)."""
    total = 0.0
    for k in range(bumps.shape[0]):
        tau = min(max(t, bumps[k, T0]), bumps[k, T1]) - bumps[k, T0]
        cx = bumps[k, X0] + bumps[k, VX] * tau
        cy = bumps[k, Y0] + bumps[k, VY] * tau
        sig = bumps[k, SIGMA]
        s2 = ((x - cx) ** 2 + (y - cy) ** 2) / (sig * sig)
        sc2 = bumps[k, CUTOFF] ** 2
        if s2 >= sc2:
            continue
        floor = np.exp(-0.5 * sc2)
        total += bumps[k, W] * (np.exp(-0.5 * s2) - floor) / (1.0 - floor)
    return min(total, 1.0)


@njit(cache=True)
def presence_many(
    bumps: FloatArray, xs: FloatArray, ys: FloatArray, t: float
) -> FloatArray:  # pragma: no cover
    out = np.empty(xs.shape[0])
    for i in range(xs.shape[0]):
        out[i] = presence_at(bumps, xs[i], ys[i], t)
    return out

"""Ch. 7.5.2: runtime assurance of a landing in a time-varying wind (Algorithm 5, Figure 7.3).

The world-frame multirotor (eq. 7.45, :func:`~reachbox.models.world_frame_multirotor`, x = (y, vy,
z, vz, th)) flies from (-4, 0, 8, 0, 0.1) to the landing box eq. 7.46 under the wind g(t, z) of
case_studies.md: on each second [e, e + 1), with tau = t - e,
``g = (1 - tau) f_e(z) + tau (sqrt(1 - eps) f_e(z) + sqrt(eps) h_e(z))``, eps = 0.25; f_0 is the
ch. 6 wind and h_0 the GP mean through the listed values; every second f is refit to g(e + 0.99,
.) at the nodes and h is redrawn N(0, 1.5^2) at the nodes (seed s draws with its own generator).

A time-varying GP (sf = 5, l = 2, sn = 0.01, temporal kernel (1 - 0.25)^(|t - t'| / 2), window of
9) learns g from one noisy observation per recomputation. :class:`~reachbox.rta.TrackingRTA` in
``mode="feedback"`` tubes the LQR closed loop ``u = u_r + K (x - x_r)`` with eq. 7.41 (the GP mean
traced into the model, exact in time; the residual within ``-/+ 3 sigma``, tabulated per 0.1 s piece
at the piece's end) and recomputes when the tube reaches 0.7 from the reference (the thesis's
threshold). Inputs u0 +- 10 (the reference saturates 5 inside them, as the thesis code did).

Same deviations as rta-landing (target the box centre, hover trim, clipped position errors; Q
mapped to this state order). The controller runs at 1 kHz with a zero-order hold, and the tubes
cover the hold's error (``TrackingRTA(hold=0.001)``: inputs widened by ``|K| T_s`` times a bound of
``|x' - x_r'|`` measured on the tube; without it a sampled loop leaves eq. 7.41's tube by about 1e-6
in vz, whose tube has no width of its own). Checked at every 1 ms step: distance from the active reference
(<= 0.7), containment in the active tube at its samples, the true wind within 3 sigma of the GP
the plan used, the applied input within u0 +- 10.
"""

from __future__ import annotations

import math
import pathlib
import time

import numpy as np

from ..gp import GaussianProcess, GPBounds
from ..models import world_frame_multirotor
from ..rta import LQRReference, TrackingRTA
from .rta_landing import (A_G, ERROR_CLIP, GRID, LAND, LS, NODES, OUTSIDE, SF, SIM_DT, SN, TARGET, WIND,
                          _figure, first_kept, hover_trim, node_mean, report, run_landing)

H0 = np.array([2.80494480741922, -1.65967058757266, -2.21529178685802, -2.41828274757721, -0.976879063072681,
               -2.89172701466510, -3.91337304908981, -3.33944976072828])
DECAY = 0.25
WINDOW = 9
THRESHOLD = 0.7
X0 = np.array([-4.0, 0.0, 8.0, 0.0, 0.1])
U0 = np.array([A_G, 0.0])
U_BOUNDS = (U0 - 10.0, U0 + 10.0)
Q = np.diag([1000.0, 20.0, 500.0, 500.0, 1.0])
R = np.diag([20.0, 20.0])
T_MAX = 40.0
# the tube's step and its residual-table pieces (4 steps: 0.1 s, as 10 of 0.01 s were). Session
# 22, 20 landings: reference + tube median 1.41 -> 1.07 ms against 0.01 s steps, 752 -> 769
# recomputations, every landing, 0 steps over eps, 0 tube escapes (0.02 s: 1.12 ms; 0.05 s:
# 0.97 ms but 827 recomputations)
TUBE_DT = 0.025
TV_CHUNK = 4


class TimeVaryingWind:
    """g(t, z) of case_studies.md (see the module docs), epochs built as t advances."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(2000 + seed)
        self.f_nodes, self.h_nodes = [WIND.copy()], [H0.copy() if seed == 0 else self.rng.normal(0, 1.5, NODES.size)]
        self._fits: dict = {}

    def _mean(self, key: tuple, vals: np.ndarray):
        fit = self._fits.get(key)
        if fit is None:
            fit = self._fits[key] = node_mean(vals)
        return fit

    def _epoch(self, e: int) -> tuple:
        while len(self.f_nodes) <= e:
            k = len(self.f_nodes) - 1
            self.f_nodes.append(np.array([self._value(k, 0.99, z) for z in NODES]))
            self.h_nodes.append(self.rng.normal(0.0, 1.5, NODES.size))
        return self._mean(("f", e), self.f_nodes[e]), self._mean(("h", e), self.h_nodes[e])

    def _value(self, e: int, tau: float, z: float) -> float:
        fe, he = self._epoch(e)
        f, h = fe(z), he(z)
        return (1 - tau) * f + tau * (math.sqrt(1 - DECAY) * f + math.sqrt(DECAY) * h)

    def __call__(self, t: float, z: float) -> float:
        e = int(math.floor(t))
        return self._value(e, t - e, z)


def world_rhs(x: np.ndarray, u: np.ndarray, w: float) -> np.ndarray:
    """Eq. 7.45 at one state (the true plant)."""
    y, vy, z, vz, th = x
    return np.array([vy, -u[0] * math.sin(th) + w, vz, u[0] * math.cos(th) - A_G, u[1]])


def make_rta() -> TrackingRTA:
    model = world_frame_multirotor(A_G)
    gp = GaussianProcess([LS], SF, SN ** 2, window=WINDOW, time_decay=DECAY)
    bounds = GPBounds([gp], ["x2"], [GRID], sqrt_beta=3.0, outside=(-OUTSIDE, OUTSIDE), residual=True)
    ref = LQRReference(model, TARGET, U0, Q, R, U_BOUNDS, reserve=0.25, trim=hover_trim, error_clip=ERROR_CLIP)
    return TrackingRTA(model, bounds, ref, THRESHOLD, land=LAND, mode="feedback", hold=SIM_DT, dt=TUBE_DT,
                       tv_chunk=TV_CHUNK)


def fly(seed: int, t_max: float = T_MAX) -> dict:
    """One landing in the time-varying wind of ``seed`` (Algorithm 5)."""
    return run_landing(make_rta(), TimeVaryingWind(seed), world_rhs, X0, seed, t_max, u_bounds=U_BOUNDS)


def rta_tv_landing_study(out: str | pathlib.Path = "out", plot: bool = True, seeds: int = 20,
                         t_max: float = T_MAX) -> dict:
    """Algorithm 5 landings over ``seeds`` time-varying winds; prints seed 0's recomputations and
    the per-seed checks, writes Figure 7.3 (seed 0)."""
    start = time.perf_counter()
    runs = first_kept((fly(s, t_max) for s in range(seeds)), "_rta")
    result = {"time_decay": DECAY, "window": WINDOW, **report(runs, THRESHOLD)}
    result["study_seconds"] = time.perf_counter() - start
    if plot:
        result["figure"] = str(_figure(runs[0], pathlib.Path(out), "rta_tv_landing.png",
                                       TimeVaryingWind(0), "Algorithm 5: references (dashed) and eq. 7.41 tubes"))
    return result

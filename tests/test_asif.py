"""The implicit ASIF (thesis ch. 7.5.3): its certificates checked by Monte Carlo against the
model's trajectories under disturbance signals inside the GP bounds, the filtered landing kept
inside the safety set on the winds where the desired controller alone leaves it, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from reachbox.gp import GaussianProcess, GPBounds
from reachbox.models import world_frame_multirotor
from reachbox.rta import ImplicitASIF, LQRReference, ParabolicSafeSet
from reachbox.studies import asif_landing as A
from reachbox.studies import rta_landing as L

G = 9.81


def learned_asif(zs=(5.5, 5.0, 4.5, 4.0)):
    """The study's filter after noise-free observations of the seed-0 wind at ``zs``."""
    _, wind = L.true_wind(0)
    asif = A.make_asif()
    for z in zs:
        asif.observe(0.0, [0.0, 0.0, z, 0.0, 0.0], [wind(z)])
    return asif, wind


def world_f(x, u, w):
    """eq. 7.45 on arrays (N, 5), (N, 2), (N,)."""
    y, vy, z, vz, th = x.T
    return np.stack([vy, -u[:, 0] * np.sin(th) + w, vz, u[:, 0] * np.cos(th) - G, u[:, 1]], -1)


def test_certificate_contains_every_trajectory_and_keeps_it_in_the_safety_set():
    """2000 trajectories of the learned model (GP mean plus a residual signal inside the band,
    switching every 10 ms, half of them at the extremes) from the certified state, the held input
    over the period then the certificate's backup law at every RK4 stage: every state inside the
    step enclosures of the tubes that certified it, h >= 0 throughout. A drifting start so that
    the backup has work to do."""
    asif, _ = learned_asif()
    x0 = np.array([0.25, 0.6, 5.0, -0.8, 0.1])
    u_des = A.desired(x0)
    # certificates from nearby states first: the one checked starts from their slack hints
    for dy in (0.02, -0.02, 0.01):
        asif._search(0.0, x0 + [dy, 0, 0, 0, 0], u_des)
    assert len(asif._hints) == asif.steps
    cert = asif._search(0.0, x0, u_des)
    assert cert is not None, "the study's filter certifies this state"
    gp = asif.means.parts[0][2]
    rng = np.random.default_rng(7)
    N, h = 2000, 0.005
    extreme = np.arange(N) < N // 2
    x = np.tile(x0, (N, 1))
    t, s = 0.0, None
    worst_h = np.inf
    for k in range(int(round(cert.t_end / h))):
        if k % 2 == 0:  # a new residual level every 10 ms
            s = rng.uniform(-1, 1, N)
            s[extreme] = np.sign(s[extreme])

        def rhs(tt, xx):
            mu, sd = gp.predict(xx[:, 2:3])
            uu = np.tile(cert.u, (N, 1)) if t < asif.period - 1e-12 else cert.backup.control(tt, xx)
            return world_f(xx, uu, mu + A.SQRT_BETA * sd * s)

        k1 = rhs(t, x)
        k2 = rhs(t + h / 2, x + h / 2 * k1)
        k3 = rhs(t + h / 2, x + h / 2 * k2)
        k4 = rhs(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t = (k + 1) * h
        if t < asif.period - 1e-9:  # inside the held period: its one step's enclosure
            lo, hi = cert.first.step_lower[0], cert.first.step_upper[0]
        else:  # the backup tube's box at t (its samples every 0.05 s, its step enclosures between)
            lo, hi = cert.backup.enclosure_at(t)
        assert np.all(x >= lo) and np.all(x <= hi), f"a trajectory left the certificate's tube at t = {t}"
        worst_h = min(worst_h, float(A.SAFE.h(x).min()))
    assert worst_h >= 0
    # the certificate's own margin is a lower bound of what the trajectories reached
    assert cert.margin <= worst_h


def test_enclosure_at_reads_samples_and_step_hulls():
    asif, _ = learned_asif()
    x0 = np.array([0.25, 0.6, 5.0, -0.8, 0.1])
    back = asif._search(0.0, x0, A.desired(x0)).backup
    t = back.times
    for k in (0, 3, len(t) - 1):  # a sample time: its box (also a hair off it)
        for tt in (t[k], t[k] * (1 + 1e-12)):
            lo, hi = back.enclosure_at(tt)
            assert (lo == back.lower[k]).all() and (hi == back.upper[k]).all()
    lo, hi = back.enclosure_at(0.5 * (t[2] + t[3]))  # between: the validated step's enclosure
    assert (lo == back.step_lower[2]).all() and (hi == back.step_upper[2]).all()
    assert (lo <= np.minimum(back.lower[2], back.lower[3])).all()
    # without step enclosures (an rk4 tube): the hull of the two samples
    rk = dataclasses.replace(back, step_lower=None, step_upper=None)
    lo, hi = rk.enclosure_at(0.5 * (t[2] + t[3]))
    assert (lo == np.minimum(back.lower[2], back.lower[3])).all() and (hi == np.maximum(back.upper[2], back.upper[3])).all()
    for bad in (t[0] - 0.01, t[-1] + 0.01):
        with pytest.raises(ValueError, match="outside the tube's times"):
            back.enclosure_at(bad)


def test_filter_modifies_an_input_that_would_leave_the_safety_set():
    """Near the funnel's wall, moving outwards: full tilt outwards is not certified, the filter
    returns a certified input that differs from it; h at a state outside S is negative and no
    input there is certified."""
    asif, wind = learned_asif()
    x = np.array([0.55, 0.8, 4.5, 0.0, 0.3])
    push_out = np.array([A.U0[0] + 5.0, -10.0])
    assert asif.certify(0.0, x, push_out) is None
    info = asif.filter(0.0, x, push_out, lambda t, xx: [wind(float(xx[2]))])
    assert info["certified"] and info["modified"]
    assert np.any(info["u"] != push_out)
    outside = np.array([0.9, 0.0, 4.5, 0.0, 0.0])
    assert A.SAFE.h(outside) < 0
    assert asif.certify(0.0, outside, A.desired(outside)) is None


@pytest.mark.parametrize("seed", [2, 17])
def test_filtered_landing_stays_in_the_safety_set(seed):
    """Seeds on which the desired controller alone leaves S (h < 0 at hundreds of steps): behind
    the filter h >= 0 at every 5 ms step, the state at every control instant inside the tube of
    the certificate in force until then, no certificate outlived, inputs inside their bounds, and
    it lands."""
    base = A.fly(seed, filtered=False)
    assert base["h_violations"] > 0 and base["min_h"] < -0.3
    run = A.fly(seed)
    assert run["h_violations"] == 0 and run["min_h"] >= 0
    assert run["wind_outside_band"] == 0  # (what the certificates assume)
    assert run["tube_escapes"] == 0 and run["worst_escape"] <= 0
    assert run["exhausted"] == 0
    assert run["input_outside_bounds"] == 0
    assert run["landed"]
    assert run["modified"] > 0


def test_rk4_filter_keeps_the_landing_in_the_safety_set():
    """The faster mode (RK4 tubes, S checked on consecutive boxes' hulls) on the wind where the
    desired controller leaves S furthest: h >= 0 at every step, lands, and the state at every
    control instant inside the tube in force (RK4 tubes are not rounded outward: the tilt under a
    held input has zero width and lands an ulp or so from the plant's own RK4 without the
    filter's rounding allowance)."""
    run = A.fly(17, method="rk4")
    assert run["h_violations"] == 0 and run["exhausted"] == 0
    assert run["tube_escapes"] == 0 and run["worst_escape"] <= 0
    assert run["landed"] and run["modified"] > 0


def test_asif_bad_input():
    model = world_frame_multirotor(G)
    gp = GaussianProcess([L.LS], L.SF, L.SN ** 2)
    bounds = GPBounds([gp], ["x2"], [L.GRID], sqrt_beta=3.0, outside=(-L.OUTSIDE, L.OUTSIDE), residual=True)
    plain = GPBounds([gp], ["x2"], [L.GRID], sqrt_beta=3.0, outside=(-L.OUTSIDE, L.OUTSIDE))
    backup = LQRReference(model, A.hold_position(A.X0), A.U0, A.Q, A.R, A.U_BOUNDS, reserve=0.25,
                          trim=L.hover_trim)
    ok = dict(system=model, bounds=bounds, backup=backup, safe=A.SAFE, u_bounds=A.U_BOUNDS)
    ImplicitASIF(**ok)
    with pytest.raises(ValueError, match="a must be positive"):
        ParabolicSafeSet(a=0.0)
    with pytest.raises(ValueError, match="dims"):
        ParabolicSafeSet(dims=(2, 2))
    with pytest.raises(ValueError, match="residual=True"):
        ImplicitASIF(**{**ok, "bounds": plain})
    with pytest.raises(ValueError, match="horizon must be a multiple"):
        ImplicitASIF(**{**ok, "horizon": 0.52})
    with pytest.raises(ValueError, match="period must be a positive"):
        ImplicitASIF(**{**ok, "period": 0.0})
    with pytest.raises(ValueError, match="u_bounds"):
        ImplicitASIF(**{**ok, "u_bounds": (A.U0 + 1, A.U0 - 1)})
    with pytest.raises(ValueError, match="search"):
        ImplicitASIF(**{**ok, "search": -1})
    with pytest.raises(ValueError, match="method"):
        ImplicitASIF(**{**ok, "method": "euler"})
    with pytest.raises(TypeError, match="backup_target"):
        ImplicitASIF(**{**ok, "backup_target": 3.0})
    with pytest.raises(TypeError, match="slack_hints"):
        ImplicitASIF(**{**ok, "slack_hints": "yes"})
    with pytest.raises(TypeError, match="ParabolicSafeSet"):
        ImplicitASIF(**{**ok, "safe": lambda x: x[2]})
    with pytest.raises(ValueError, match="safe.dims"):
        ImplicitASIF(**{**ok, "safe": ParabolicSafeSet(dims=(0, 7))})
    with pytest.raises(ValueError, match="backup_target's result"):
        ImplicitASIF(**{**ok, "backup_target": lambda c: c[:3]}).certify(0.0, A.X0, A.U0)
    asif = ImplicitASIF(**ok)
    with pytest.raises(ValueError, match="x"):
        asif.filter(0.0, np.zeros(4), A.U0)
    with pytest.raises(ValueError, match="u_des"):
        asif.filter(0.0, A.X0, np.zeros(3))
    with pytest.raises(ValueError, match="no certificate"):
        asif.control(0.0, A.X0)
    with pytest.raises(ValueError, match="target"):
        backup.generate(A.X0, t0=0.0, dt=0.05, steps=2, target=np.zeros(3))


def test_without_new_certificates_the_last_backup_keeps_the_state_safe(monkeypatch):
    """No input is certified between t = 2.0 and 2.4 s (6 filter steps, under the 0.5 s horizon):
    the filter takes an observation each time and follows the last certificate's backup law; the
    state stays in that certificate's tube at every control instant, h >= 0, no certificate
    outlived, and certificates resume after the window."""
    orig = ImplicitASIF.certify

    def certify(self, t, x, u):
        return None if 2.0 - 1e-9 <= t <= 2.25 + 1e-9 else orig(self, t, x, u)

    monkeypatch.setattr(ImplicitASIF, "certify", certify)
    run = A.fly(2, t_max=4.0)
    log = run["_asif"].log
    blocked = [e for e in log if 2.0 - 1e-9 <= e["t"] <= 2.25 + 1e-9]
    assert len(blocked) == 6 and all(e["backup"] and e["observed"] and not e["exhausted"] for e in blocked)
    assert run["backup_used"] == 6 and run["exhausted"] == 0
    assert run["h_violations"] == 0 and run["tube_escapes"] == 0
    assert all(e["certified"] for e in log if e["t"] > 2.3)


def test_keep_bounds_the_history_and_log():
    """``ImplicitASIF(keep=3)``: the newest three certificates and log entries, those of the
    unbounded filter; bad values are a ValueError naming keep."""
    import dataclasses

    (full, wind), kept = learned_asif(), dataclasses.replace(learned_asif()[0], keep=3)
    x = A.X0.copy()
    for k in range(6):
        for asif in (full, kept):
            asif.filter(0.05 * k, x, A.desired(x))
        x = x + np.array([0.01, 0.0, -0.05, 0.0, 0.0])
    assert len(full.log) == 6 and len(kept.log) == 3 and len(kept.history) <= 3
    for a, b in zip(full.log[-3:], kept.log):
        assert {k: v for k, v in a.items() if k not in ("seconds", "u")} == {k: v for k, v in b.items() if k not in ("seconds", "u")}
        np.testing.assert_array_equal(a["u"], b["u"])
    assert kept.certificate is kept.history[-1]
    np.testing.assert_array_equal(full.certificate.backup.lower, kept.certificate.backup.lower)
    with pytest.raises(ValueError, match="keep must be None"):
        dataclasses.replace(learned_asif()[0], keep=0)

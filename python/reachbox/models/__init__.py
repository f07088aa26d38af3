"""The thesis's systems as traced :class:`reachbox.System` objects.

Each function documents its state, input and disturbance order; equation numbers refer to
the thesis *Safe Control of Partially Unknown Systems Leveraging Efficient Reachability*.
"""

from __future__ import annotations

from ..system import System
from ..trace import atan, cos, minimum, sin, tan

__all__ = ["boat", "planar_quadrotor", "body_frame_multirotor", "world_frame_multirotor", "bicycle", "equilibrium_example", "traffic_chain"]


def planar_quadrotor(g: float = 9.81) -> System:
    """Planar multirotor, eq. 3.19: x = [y, vy, z, vz, th, om], u = [u1 thrust, u2 roll
    acceleration], w = [g1, g2] the wind accelerations (functions of z in the case studies)."""

    def f(x, u, w, t):
        y, vy, z, vz, th, om = x
        return [vy, -u[0] * sin(th) + w[0], vz, u[0] * cos(th) - g + w[1], om, u[1]]

    return System(f, n=6, m=2, p=2, name="planar_quadrotor")


def body_frame_multirotor(g: float = 9.81) -> System:
    """Planar multirotor in body-frame velocities, eq. 6.17: x = [y, h, z, v, th] (h, v the
    horizontal / vertical velocity in the vehicle's frame), u = [u1 thrust, u2 roll rate], w = [the
    horizontal wind force] (a function of z in the case studies). Each input acts on one state
    (v and th), as controlled-invariant tubes need (Assumption 9)."""

    def f(x, u, w, t):
        y, h, z, v, th = x
        return [h * cos(th) - v * sin(th), -g * sin(th) + w[0] * cos(th), h * sin(th) + v * cos(th),
                u[0] - g * cos(th) - w[0] * sin(th), u[1]]

    return System(f, n=5, m=2, p=1, name="body_frame_multirotor")


def world_frame_multirotor(g: float = 9.81) -> System:
    """Planar multirotor without the roll rate state, eq. 7.45: x = [y, vy, z, vz, th], u = [u1
    thrust, u2 roll rate], w = [the horizontal wind force] (a function of t and z in ch. 7.5)."""

    def f(x, u, w, t):
        y, vy, z, vz, th = x
        return [vy, -u[0] * sin(th) + w[0], vz, u[0] * cos(th) - g, u[1]]

    return System(f, n=5, m=2, p=1, name="world_frame_multirotor")


def bicycle(lr: float = 3.3, lf: float = 2.2, disturbance: str = "additive") -> System:
    """Kinematic bicycle, eqs. 2.72-2.74 / 3.9-3.11: x = [X, Y, psi, v], u = [u1 acceleration,
    u2 steering angle], one disturbance w.

    ``disturbance="additive"``: v' = u1 + w (ch. 2.6.1, w = g(u1)); ``"friction"``:
    v' = (1 - w) u1 (ch. 3.4.1, w = g(X, Y))."""
    if disturbance not in ("additive", "friction"):
        raise ValueError(f"unknown disturbance {disturbance!r}: expected 'additive' or 'friction'")

    def f(x, u, w, t):
        X, Y, psi, v = x
        beta = atan(lr / (lf + lr) * tan(u[1]))
        dv = u[0] + w[0] if disturbance == "additive" else (1.0 - w[0]) * u[0]
        return [v * cos(psi + beta), v * sin(psi + beta), v / lr * sin(beta), dv]

    return System(f, n=4, m=2, p=1, name=f"bicycle_{disturbance}")


def boat(current: float = -6.0) -> System:
    """Boat on a river, ch. 3.4.3: x = [v, psi, x, y] (speed, heading, position across and along
    the river), u = [u1 thrust, u2 rudder], w = [gx, gy] the river's flows (functions of x and y in
    the case study): v' = -v + u1, psi' = 0.15 v u2, x' = v cos psi + gx, y' = -v sin psi +
    current + gy."""

    def f(x, u, w, t):
        v, psi, px, py = x
        return [-v + u[0], 0.15 * v * u[1], v * cos(psi) + w[0], -v * sin(psi) + current + w[1]]

    return System(f, n=4, m=2, p=2, name="boat")


def equilibrium_example() -> System:
    """The academic example of ch. 2.6.2, eq. 2.78: x1' = -x1 - x1^3 - x2 - w,
    x2' = -x2 - x2^3 + x1 + w^3."""

    def f(x, u, w, t):
        x1, x2 = x
        return [-x1 - x1**3 - x2 - w[0], -x2 - x2**3 + x1 + w[0] ** 3]

    return System(f, n=2, m=0, p=1, name="equilibrium_example")


def traffic_chain(n: int, capacity: float = 40.0, free_speed: float = 0.5, wave_speed: float = 0.25,
                  jam: float = 320.0) -> System:
    """A cell transmission model of a road of n cells (the kind of chain in the TIRA toolbox's
    99-link example): x[i] the vehicles in cell i, one disturbance w = the inflow into cell 0.
    The flow from cell i-1 to i is ``min(free_speed x[i-1], wave_speed (jam - x[i]), capacity)``;
    the last cell empties at ``min(free_speed x[n-1], capacity)``."""

    def f(x, u, w, t):
        flows = [w[0]] + [minimum(minimum(free_speed * x[i - 1], wave_speed * (jam - x[i])), capacity)
                          for i in range(1, n)]
        flows.append(minimum(free_speed * x[n - 1], capacity))
        return [flows[i] - flows[i + 1] for i in range(n)]

    return System(f, n=n, p=1, name=f"traffic_chain_{n}")

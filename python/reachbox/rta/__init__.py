"""Runtime assurance (thesis ch. 6-7): controlled-invariant tubes around references, the
assurance law, and Algorithm 4's loop of tubes recomputed as the disturbance is learned.

Sign convention throughout: ``u = u_r + K (x - x_r)``.
"""

from .invariant import Authority, ControlledTube, authority, controlled_tube
from .reference import GPMeans, LQRReference, Reference, lqr_gain
from .tracking import Plan, TrackingRTA

__all__ = ["Authority", "ControlledTube", "authority", "controlled_tube", "GPMeans", "LQRReference", "Reference", "lqr_gain",
           "Plan", "TrackingRTA"]

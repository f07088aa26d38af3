"""Runtime assurance (thesis ch. 6-7): controlled-invariant tubes around references, the
assurance law, and Algorithm 4's loop of tubes recomputed as the disturbance is learned.

Sign convention throughout: ``u = u_r + K (x - x_r)``.
"""

from .asif import Certificate, ImplicitASIF, ParabolicSafeSet
from .feedback import FeedbackTube, feedback_tube, with_means
from .invariant import (Authority, ControlledTube, TubeView, authority, check_authority, controlled_tube, hold_margin,
                        join)
from .reference import GPMeans, LQRReference, Reference, lqr_gain
from .tracking import Plan, TrackingRTA

__all__ = ["Certificate", "ImplicitASIF", "ParabolicSafeSet", "Authority", "ControlledTube", "TubeView", "FeedbackTube", "authority", "check_authority", "controlled_tube",
           "feedback_tube", "hold_margin", "join", "with_means", "GPMeans", "LQRReference", "Reference", "lqr_gain",
           "Plan", "TrackingRTA"]

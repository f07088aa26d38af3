"""Shared fixtures: the thesis's models, traced once per test session (tracing costs more than
most tube calls). Tests must not change their parameters."""

from __future__ import annotations

import pytest

from reachbox.models import bicycle, equilibrium_example, planar_quadrotor


@pytest.fixture(scope="session")
def quadrotor():
    """The planar quadrotor of eq. 3.19, x = [y, vy, z, vz, th, om], u = [thrust, torque], wind w."""
    return planar_quadrotor()


@pytest.fixture(scope="session")
def bike():
    """The kinematic bicycle of thesis 2.6.1 / eq. 3.9, x = [X, Y, psi, v], u = [a, delta]."""
    return bicycle()


@pytest.fixture(scope="session")
def equilibrium_system():
    """The example of eq. 2.78 (ch. 2.6.2)."""
    return equilibrium_example()

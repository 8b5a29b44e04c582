"""Shared pytest configuration: markers and small fixtures."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def kin():
    from robot.kinematics import ScaraKinematics

    return ScaraKinematics()

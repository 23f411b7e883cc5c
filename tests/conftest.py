"""Shared fixtures: a subject, its leg model and seeded random states."""

from __future__ import annotations

import numpy as np
import pytest

from controller.anthropometry import ExoskeletonLinks, Subject, leg_parameters
from controller.dynamics import LegModel


@pytest.fixture
def subject() -> Subject:
    return Subject(mass_kg=85.0, height_m=1.77)


@pytest.fixture
def leg(subject: Subject) -> LegModel:
    return LegModel(leg_parameters(subject, ExoskeletonLinks()))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)

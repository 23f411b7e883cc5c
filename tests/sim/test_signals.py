"""Velocity filter, RK4 and the metrics, against closed-form answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.model.integrators import rk4_integrate
from controller.sim.metrics import average, joint_metrics
from controller.system.filters import VelocityFilter


def test_velocity_filter_follows_a_sinusoid_with_the_predicted_lag() -> None:
    dt, f, fc = 0.005, 1.0, 25.0
    filt = VelocityFilter(cutoff_hz=fc, dt_s=dt)
    t = np.arange(0, 3, dt)
    q = np.sin(2 * np.pi * f * t)[:, None] * np.ones(3)
    filt.reset(q[0], np.full(3, 2 * np.pi * f))
    v = np.array([filt.update(qk) for qk in q[1:]])[:, 0]
    truth = 2 * np.pi * f * np.cos(2 * np.pi * f * t[1:])
    lag = 1 / (2 * np.pi * fc) + dt / 2  # low-pass lag plus the backward difference
    delayed = 2 * np.pi * f * np.cos(2 * np.pi * f * (t[1:] - lag))
    assert np.abs(v - delayed)[100:].max() < 0.02 * 2 * np.pi * f
    assert np.abs(v - truth)[100:].max() > np.abs(v - delayed)[100:].max()


def test_velocity_filter_refuses_a_cutoff_above_nyquist() -> None:
    with pytest.raises(ConfigError, match="velocity_cutoff_hz"):
        VelocityFilter(cutoff_hz=150.0, dt_s=0.005)


def test_rk4_is_fourth_order_on_the_harmonic_oscillator() -> None:
    def f(_t: float, x: np.ndarray) -> np.ndarray:
        return np.array([x[1], -x[0]])

    errors = []
    for steps in (10, 20):  # h = 0.1 and 0.05 over t = 1
        x = rk4_integrate(f, 0.0, np.array([1.0, 0.0]), 1.0 / steps, steps)
        errors.append(np.linalg.norm(x - [math.cos(1.0), -math.sin(1.0)]))
    assert errors[0] / errors[1] == pytest.approx(16.0, rel=0.1)


def test_metrics_against_closed_form() -> None:
    steps, ticks = 12, 200
    phase = np.linspace(0, 2 * np.pi, ticks, endpoint=False)
    q_d = np.zeros((ticks, 3))
    amplitude = np.deg2rad([1.0, 2.0, 4.0])
    q = np.broadcast_to(amplitude * np.sin(phase)[:, None], (steps, ticks, 3)).copy()
    q[:2] += 1.0  # the first two steps are bad, outside the last 10
    tau_user = np.full((steps, ticks, 3), 3.0)
    tau_robot = np.broadcast_to(np.sin(phase)[:, None] * 2.0, (steps, ticks, 3))
    per_joint = joint_metrics(q_d, q, tau_user, tau_robot, last=10)
    assert per_joint["knee"].e_rms_deg == pytest.approx(2.0 / np.sqrt(2))
    assert per_joint["ankle"].tau_user_rms_nm == pytest.approx(3.0)
    assert per_joint["hip"].tau_robot_rms_nm == pytest.approx(2.0 / np.sqrt(2))
    mean = average(per_joint, ["hip", "knee", "ankle"])
    assert mean.e_rms_deg == pytest.approx(7.0 / 3.0 / np.sqrt(2))
    assert joint_metrics(q_d, q, tau_user, tau_robot, last=12)["hip"].e_rms_deg > 10.0
    with pytest.raises(ConfigError):
        joint_metrics(q_d, q, tau_user, tau_robot, last=0)

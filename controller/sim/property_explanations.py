"""Why a property of :mod:`controller.sim.properties` may fail at a grid point without the
controller failing to assist as needed, each reason a criterion checked on the point's own
trials (never a list of places).

Assist-as-needed gives help where it is needed and where it buys tracking. The fixed trials
that run at every point (K = 80 and K = 20, the same damping and damping law) measure both
for each patient, so a failure is *explained* only where they show it:

* **P1 / P3, less help for the patient who needs less**: the patient given less (the passive
  one for P1, the more impaired one for P3) tracks better than the other under *both* fixed
  stiffnesses: whatever the stiffness, it needs less help.
* **P1, enough help already**: the passive patient, given less, tracks at least as well as
  under the stiffest fixed robot (K = 80, within P2's margin), at this seed or on average over
  the seeds the grid ran at the same point: the help it got keeps it on the pattern (a
  stiffness per sub-phase, where it buys tracking, can do so with a lower mean).
* **P3, stiffness buys the more impaired patient no more**: going from K = 20 to K = 80
  lowers its E_RMS by no more than the milder patient's; a cost that trades tracking for
  stiffness then has no reason to give it more.
* **P3, a tie**: the two patients' means differ by less than the controller's own
  step-to-step spread of that mean over the last steps (the larger of the two patients'
  standard deviations): the order is not resolved by the trial.
* **P3, a tie between seeds**: over the seeds the grid ran at the same point (the same speed,
  damping, participation and exoskeleton; other draws of the same presets), the two presets'
  seed-averaged means differ by less than the larger of their seed-to-seed standard
  deviations: the grid does not resolve the order beyond how much one draw of a preset
  differs from another. It needs at least two seeds of each (a single-seed run never has it).
* **P2 below K = 80's E_RMS**: the controller tracks better than the stiff bound with less
  mean stiffness and no more spring torque than it (beyond the two trials' step-to-step
  spread), so K = 80 is no lower bound there (a stiffness per sub-phase beats a constant
  one). Tracking better by assisting more stays a failure.
* **P2 above K = 20's E_RMS**: the controller gives less than K = 20 and its E_RMS is within
  the error tolerance its cost is told to accept (``error_tolerance_deg``).

P4 has none. Each returns the reason in words, or ``""`` where the criterion does not hold
(the failure stays unexplained).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STIFF_NM_PER_RAD = 80.0
SOFT_NM_PER_RAD = 20.0
"""The fixed trials' stiffnesses, the bounds of P2."""


@dataclass(frozen=True, slots=True)
class Trials:
    """One patient's trials at one point, as the criteria read them."""

    stiffness_nm_per_rad: float
    e_rms_deg: float
    spring_torque_nm: float
    fixed80_e_rms_deg: float
    fixed20_e_rms_deg: float
    fixed80_spring_torque_nm: float
    stiffness_step_sd_nm_per_rad: float = 0.0
    spring_torque_step_sd_nm: float = 0.0
    fixed80_spring_torque_step_sd_nm: float = 0.0
    seed_stiffness_nm_per_rad: tuple[float, ...] = ()
    """The controller's mean stiffness at the same point for every seed the grid ran (this
    one included): the seed-to-seed spread of a P3 tie."""
    seed_spring_torque_nm: tuple[float, ...] = ()
    """The same for the spring torque RMS."""
    seed_e_rms_deg: tuple[float, ...] = ()
    """The same for the controller's E_RMS."""
    seed_fixed80_e_rms_deg: tuple[float, ...] = ()
    """The fixed K = 80 trial's E_RMS for the same seeds."""

    @property
    def stiffness_gain_deg(self) -> float:
        """What K = 80 buys over K = 20: the fall in E_RMS (deg)."""
        return self.fixed20_e_rms_deg - self.fixed80_e_rms_deg


def needs_less_help(less: Trials, more: Trials, who: str) -> str:
    """The patient given less (``less``) tracks better under both fixed stiffnesses."""
    if (
        less.fixed20_e_rms_deg < more.fixed20_e_rms_deg
        and less.fixed80_e_rms_deg < more.fixed80_e_rms_deg
    ):
        return (
            f"the {who} patient tracks better under fixed K = 20 ({less.fixed20_e_rms_deg:.2f} "
            f"vs {more.fixed20_e_rms_deg:.2f} deg) and K = 80 ({less.fixed80_e_rms_deg:.2f} vs "
            f"{more.fixed80_e_rms_deg:.2f} deg): it needs less help"
        )
    return ""


def stiffness_buys_no_more(worse: Trials, milder: Trials) -> str:
    """K = 20 -> 80 lowers the more impaired patient's E_RMS by no more than the milder's."""
    if worse.stiffness_gain_deg <= milder.stiffness_gain_deg:
        return (
            f"K = 20 -> 80 buys the more impaired patient {worse.stiffness_gain_deg:.2f} deg, "
            f"the milder one {milder.stiffness_gain_deg:.2f} deg: stiffness is worth no more "
            "to it"
        )
    return ""


def help_enough(less: Trials, who: str, tolerance_deg: float) -> str:
    """The patient given less tracks at least as well as under the stiffest fixed robot
    (K = 80, within P2's margin ``tolerance_deg``): what it got already keeps it on the
    pattern, and more would be help it does not need."""
    own, stiff, over = less.e_rms_deg, less.fixed80_e_rms_deg, ""
    if (
        own > stiff + tolerance_deg
        and min(len(less.seed_e_rms_deg), len(less.seed_fixed80_e_rms_deg)) >= 2
    ):
        own, stiff = (
            float(np.mean(less.seed_e_rms_deg)),
            float(np.mean(less.seed_fixed80_e_rms_deg)),
        )
        over = f" over {len(less.seed_e_rms_deg)} seeds"
    if own <= stiff + tolerance_deg:
        return (
            f"the {who} patient, given {less.stiffness_nm_per_rad:.1f} N m/rad, tracks as well "
            f"as under fixed K = 80{over} ({own:.2f} vs {stiff:.2f} deg): it got the help it "
            "needs"
        )
    return ""


def explain_p1(active: Trials, passive: Trials, tolerance_deg: float = 0.0) -> str:
    """P1 failed (the passive patient got no more stiffness than the active one)."""
    return needs_less_help(passive, active, "passive") or help_enough(
        passive, "passive", tolerance_deg
    )


def within_step_spread(milder: Trials, worse: Trials, metric: str) -> str:
    """The two means differ by less than either's standard deviation from step to step."""
    if metric == "stiffness_mean_nm_per_rad":
        a, b, unit = milder.stiffness_nm_per_rad, worse.stiffness_nm_per_rad, "N m/rad"
        sd = max(milder.stiffness_step_sd_nm_per_rad, worse.stiffness_step_sd_nm_per_rad)
    else:
        a, b, unit = milder.spring_torque_nm, worse.spring_torque_nm, "N m"
        sd = max(milder.spring_torque_step_sd_nm, worse.spring_torque_step_sd_nm)
    if abs(a - b) < sd:
        return (
            f"a tie: {a:.2f} vs {b:.2f} {unit} differ by less than the step-to-step spread {sd:.2f}"
        )
    return ""


def within_seed_spread(milder: Trials, worse: Trials, metric: str) -> str:
    """The two presets' means over the point's seeds differ by less than the larger of their
    seed-to-seed standard deviations (at least two seeds each)."""
    if metric == "stiffness_mean_nm_per_rad":
        a, b, unit = milder.seed_stiffness_nm_per_rad, worse.seed_stiffness_nm_per_rad, "N m/rad"
    else:
        a, b, unit = milder.seed_spring_torque_nm, worse.seed_spring_torque_nm, "N m"
    if min(len(a), len(b)) < 2:
        return ""
    mean_a, mean_b = float(np.mean(a)), float(np.mean(b))
    sd = max(float(np.std(a, ddof=1)), float(np.std(b, ddof=1)))
    if abs(mean_a - mean_b) < sd:
        return (
            f"a tie between seeds: over {min(len(a), len(b))} seeds {mean_a:.2f} vs "
            f"{mean_b:.2f} {unit} differ by less than the seed-to-seed spread {sd:.2f}"
        )
    return ""


def explain_p3(milder: Trials, worse: Trials, metric: str) -> str:
    """P3 failed for ``metric`` (the more impaired patient got less stiffness or spring
    torque, ``stiffness_mean_nm_per_rad`` or ``assistive_torque_rms_nm``)."""
    return (
        needs_less_help(worse, milder, "more impaired")
        or stiffness_buys_no_more(worse, milder)
        or within_step_spread(milder, worse, metric)
        or within_seed_spread(milder, worse, metric)
    )


def explain_p2(own: Trials, tolerance_deg: float, error_tolerance_deg: float) -> str:
    """P2 failed: E_RMS outside [K = 80's - tolerance, K = 20's + tolerance]."""
    if own.e_rms_deg < own.fixed80_e_rms_deg - tolerance_deg:
        spread = max(own.spring_torque_step_sd_nm, own.fixed80_spring_torque_step_sd_nm)
        if (
            own.stiffness_nm_per_rad < STIFF_NM_PER_RAD
            and own.spring_torque_nm < own.fixed80_spring_torque_nm + spread
        ):
            return (
                f"tracks better than K = 80 ({own.e_rms_deg:.2f} vs {own.fixed80_e_rms_deg:.2f} "
                f"deg) with less stiffness ({own.stiffness_nm_per_rad:.1f} N m/rad) and no more "
                f"spring torque ({own.spring_torque_nm:.2f} vs {own.fixed80_spring_torque_nm:.2f} N m)"
            )
        return ""
    if own.stiffness_nm_per_rad < SOFT_NM_PER_RAD and own.e_rms_deg <= error_tolerance_deg:
        return (
            f"gives less than K = 20 ({own.stiffness_nm_per_rad:.1f} N m/rad) and tracks within "
            f"its error tolerance ({own.e_rms_deg:.2f} <= {error_tolerance_deg:g} deg)"
        )
    return ""

"""``exotutor oscillator``, ``exotutor hip-assist`` and ``exotutor phase`` (seed 000).

* ``oscillator``: design (c, d) for a desired amplitude and frequency (eq. 18), simulate the
  plant with the phase forcing (optionally a switch, seeded bounded noise and the Lyapunov
  redesign) and measure what it does.
* ``hip-assist``: the seed's hip study (eqs. 30–36): human hip torque with and without the
  phase-based assistance.
* ``phase``: gait phase, cadence and heel strikes of a recorded trial (CSV, degrees): by
  default the offline analysis of the whole recording (:mod:`controller.phase.tracking`),
  or ``--mode live`` for the causal estimator replayed sample by sample as the controller
  runs it; ``--estimator afo`` for the baseline.

Each takes ``--plot FILE.png`` for the figure a person would rather look at (phase portrait
and time series, like seed 000's Figs. 5–13).
"""

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console

from controller.cli._app import ERR_CONSOLE, fail
from controller.errors import ConfigError, DataError, ExotutorError
from controller.model.gait_sources import HIP_CURVE_DATASETS
from controller.phase.seed_values import SEED_C_A_NM, SEED_D_A_NM, SEED_OMEGA_N_RAD_S, SEED_ZETA

if TYPE_CHECKING:
    from controller.control.hip_assist import HipAssistResult
    from controller.phase.oscillator import (
        OscillatorRun,
    )
    from controller.phase.oscillator_analysis import (
        CycleMeasurement,
    )
    from controller.phase.tracking import PhaseTrack
    from controller.phase.trials import Trial

PLOT_SUFFIXES = (".png", ".svg", ".pdf")
DEFAULT_DURATION_S = 60.0
"""Per setting: from rest the radius settles with time constant 1/(ζ ωn) ≈ 3 s (seed values)."""
NOISE_SEED = 0


def _check_plot_path(plot: Path | None) -> None:
    if plot is not None and plot.suffix.lower() not in PLOT_SUFFIXES:
        raise ConfigError(f"--plot {plot}: the file must end in {', '.join(PLOT_SUFFIXES)}")


def _figure():
    """A matplotlib figure on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# -- exotutor oscillator ----------------------------------------------------------------------


def _steady(run: "OscillatorRun", k: int) -> "tuple[CycleMeasurement, slice]":
    """Measure setting ``k`` over the last (up to 10) whole cycles of its second half."""
    from controller.phase.oscillator_analysis import DEFAULT_CYCLES, measure_cycles

    seg = run.segment(k)
    start = seg.start + (seg.stop - seg.start) // 2
    window = slice(start, seg.stop)
    t, x = run.t_s[window], run.x_rad[window]
    for cycles in range(DEFAULT_CYCLES, 0, -1):
        try:
            return measure_cycles(t, x, cycles), window
        except DataError:
            continue
    raise DataError(
        f"setting {k + 1} ran {run.t_s[seg.stop - 1] - run.t_s[seg.start]:.1f} s: too short "
        "for one whole steady cycle; lengthen --duration or move --switch-at"
    )


def _run_with_progress(**kwargs: Any) -> "OscillatorRun":
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from controller.phase.oscillator import simulate_oscillator

    if not ERR_CONSOLE.is_terminal:
        return simulate_oscillator(**kwargs)
    with Progress(
        TextColumn("simulating"),
        BarColumn(),
        TimeRemainingColumn(),
        console=ERR_CONSOLE,
        transient=True,
    ) as progress:
        task = progress.add_task("oscillator", total=1.0)
        return simulate_oscillator(
            **kwargs, progress=lambda done, total: progress.update(task, completed=done / total)
        )


def _plot_oscillator(run: "OscillatorRun", path: Path, title: str) -> None:
    plt = _figure()
    fig, (ax_p, ax_t) = plt.subplots(
        1, 2, figsize=(11, 4.5), gridspec_kw={"width_ratios": [1, 1.6]}
    )
    colors = ("tab:blue", "tab:orange")
    for k in range(len(run.settings)):
        seg = run.segment(k)
        label = f"setting {k + 1}: c = {run.settings[k].c_cmd:.3g}, d = {run.settings[k].d_cmd:.3g}"
        ax_p.plot(run.x_rad[seg], run.xd_rad_s[seg], lw=0.6, color=colors[k % 2], label=label)
        ax_t.plot(run.t_s[seg], run.x_rad[seg], lw=0.8, color=colors[k % 2])
    for i in run.switch_index:
        ax_t.axvline(run.t_s[i], color="k", ls="--", lw=0.8, label="switch")
    ax_p.set(xlabel="x (rad)", ylabel="x' (rad/s)", title="phase portrait")
    ax_p.grid(alpha=0.3)
    ax_p.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    ax_t.set(xlabel="t (s)", ylabel="x (rad)", title="time series")
    ax_t.grid(alpha=0.3)
    if run.switch_index:
        ax_t.legend(fontsize=7, loc="upper right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _measurement_dict(m: "CycleMeasurement") -> dict[str, float]:
    return {"amplitude_rad": m.amplitude_rad, "omega_rad_s": m.omega_rad_s}


def oscillator(
    amplitude: Annotated[float, typer.Option(help="Desired amplitude A, rad.")],
    omega: Annotated[float, typer.Option(help="Desired frequency ω, rad/s.")],
    zeta: Annotated[float, typer.Option(help="Plant damping ratio ζ.")] = SEED_ZETA,
    omega_n: Annotated[float, typer.Option(help="Plant natural frequency ωn, rad/s.")] = (
        SEED_OMEGA_N_RAD_S
    ),
    gain: Annotated[float, typer.Option(help="Actuation gain G (commands are c/G, d/G).")] = 1.0,
    duration: Annotated[
        float | None, typer.Option(help="Simulated time, s (default 60 s per setting).")
    ] = None,
    then_amplitude: Annotated[
        float | None, typer.Option(help="Amplitude after the switch, rad.")
    ] = None,
    then_omega: Annotated[float | None, typer.Option(help="Frequency after the switch, rad/s.")] = (
        None
    ),
    switch_at: Annotated[
        float | None, typer.Option(help="Time of the switch, s (default 60 s).")
    ] = None,
    noise: Annotated[
        float, typer.Option(help="Perturbation std, rad/s² (Gaussian clipped at 3σ, seeded).")
    ] = 0.0,
    redesign_eta: Annotated[
        float, typer.Option(help="Lyapunov redesign bound η, rad/s² (0: off).")
    ] = 0.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    plot: Annotated[
        Path | None, typer.Option(help="Write the phase portrait and time series to FILE.png.")
    ] = None,
) -> None:
    """Design the phase oscillator for (A, ω), simulate it and measure what it does."""
    from controller.phase.oscillator import (
        BoundedNoise,
        OscillatorSetting,
        Redesign,
        SecondOrderPlant,
        frequency,
    )
    from controller.phase.oscillator_analysis import radial_spread, settling_time

    try:
        _check_plot_path(plot)
        plant = SecondOrderPlant(zeta, omega_n, gain)
        first = OscillatorSetting.designed(amplitude, omega, plant)
        settings = [first]
        desired = [(amplitude, omega)]
        switching = then_amplitude is not None or then_omega is not None or switch_at is not None
        if switching:
            t_switch = DEFAULT_DURATION_S if switch_at is None else switch_at
            desired.append(
                (
                    amplitude if then_amplitude is None else then_amplitude,
                    omega if then_omega is None else then_omega,
                )
            )
            settings.append(OscillatorSetting.designed(*desired[1], plant, t_s=t_switch))
            total = t_switch + DEFAULT_DURATION_S if duration is None else duration
        else:
            total = DEFAULT_DURATION_S if duration is None else duration
        run = _run_with_progress(
            plant=plant,
            settings=settings,
            duration_s=total,
            noise=BoundedNoise(noise, seed=NOISE_SEED) if noise != 0.0 else None,
            redesign=Redesign(redesign_eta) if redesign_eta != 0.0 else None,
        )
        measured, window = _steady(run, 0)
        after = None
        if switching:
            m2, window = _steady(run, 1)
            settle = settling_time(
                run.t_s, run.x_rad, run.t_s[run.switch_index[0]], m2.amplitude_rad
            )
            after = {**_measurement_dict(m2), "settling_s": settle}
        spread = radial_spread(run.x_rad[window], run.xd_rad_s[window], settings[-1].omega_rad_s)
        summary = {
            "c": first.c_cmd,
            "d": first.d_cmd,
            "predicted_omega": frequency(first.c_cmd, first.d_cmd, zeta, omega_n),
            "measured": _measurement_dict(measured),
            "after_switch": after,
            "radial_spread_rad": spread,
        }
        if plot is not None:
            _plot_oscillator(
                run,
                plot,
                f"phase oscillator, ζ = {zeta:g}, ωn = {omega_n:g} rad/s, G = {gain:g}, "
                f"noise σ = {noise:g}, η = {redesign_eta:g}",
            )
    except ExotutorError as err:
        raise fail(err) from None
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
    else:
        _print_oscillator(summary, desired, plot)


def _print_oscillator(
    summary: dict[str, Any], desired: list[tuple[float, float]], plot: Path | None
) -> None:
    from rich.table import Table

    console = Console()
    console.print(
        f"commands c = {summary['c']:.5g}, d = {summary['d']:.5g}; eq. (28) predicts "
        f"ω = {summary['predicted_omega']:.5g} rad/s",
        highlight=False,
    )
    table = Table(title="steady state (last cycles)")
    for col in ("", "amplitude (rad)", "ω (rad/s)", "settling (s)"):
        table.add_column(col, justify="right")
    m = summary["measured"]
    table.add_row("desired", f"{desired[0][0]:.5g}", f"{desired[0][1]:.5g}", "")
    table.add_row("measured", f"{m['amplitude_rad']:.5g}", f"{m['omega_rad_s']:.5g}", "")
    if summary["after_switch"] is not None:
        a = summary["after_switch"]
        table.add_row("desired after", f"{desired[1][0]:.5g}", f"{desired[1][1]:.5g}", "")
        table.add_row(
            "after switch",
            f"{a['amplitude_rad']:.5g}",
            f"{a['omega_rad_s']:.5g}",
            f"{a['settling_s']:.2f}",
        )
    console.print(table)
    console.print(f"radial spread {summary['radial_spread_rad']:.4f} rad", highlight=False)
    if plot is not None:
        console.print(f"plot written to {plot}", highlight=False)


# -- exotutor hip-assist -----------------------------------------------------------------------


def _plot_hip(result: "HipAssistResult", path: Path, c_a: float, d_a: float) -> None:
    import numpy as np

    plt = _figure()
    fig, (ax_p, ax_t) = plt.subplots(
        1, 2, figsize=(11, 4.5), gridspec_kw={"width_ratios": [1, 1.6]}
    )
    about = result.theta_rad - np.mean(result.theta_rad)
    ax_p.plot(about, result.rate_rad_s, color="tab:blue")
    ax_p.set(
        xlabel="θ̃ = θ − mean θ (rad)", ylabel="θ' (rad/s)", title="hip phase portrait (eq. 30)"
    )
    ax_p.grid(alpha=0.3)
    pct = 100.0 * result.t_s
    s = result.summary()
    ax_t.plot(
        pct,
        result.without_nm,
        color="tab:red",
        label=f"human, unassisted (peak {s['without']['peak_nm']:.1f}, "
        f"RMS {s['without']['rms_nm']:.1f} N m)",
    )
    ax_t.plot(
        pct,
        result.with_nm,
        color="tab:green",
        label=f"human, assisted (peak {s['with']['peak_nm']:.1f}, "
        f"RMS {s['with']['rms_nm']:.1f} N m)",
    )
    ax_t.plot(pct, result.assist_nm, color="tab:gray", ls="--", label="assistance τ_a")
    ax_t.set(
        xlabel="gait cycle (%)",
        ylabel="hip torque (N m)",
        title=f"hip torque, c_a = {c_a:g}, d_a = {d_a:g}",
    )
    ax_t.grid(alpha=0.3)
    ax_t.legend(fontsize=7, loc="upper center")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def hip_assist(
    c_a: Annotated[float, typer.Option(help="Sine component c_a, N m.")] = SEED_C_A_NM,
    d_a: Annotated[float, typer.Option(help="Cosine component d_a, N m.")] = SEED_D_A_NM,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    plot: Annotated[
        Path | None, typer.Option(help="Write the hip torque and phase portrait to FILE.png.")
    ] = None,
) -> None:
    """Human hip torque over a normal gait cycle, with and without phase-based assistance."""
    from rich.table import Table

    from controller.control.hip_assist import hip_assistance

    try:
        _check_plot_path(plot)
        result = hip_assistance(c_a, d_a)
        if plot is not None:
            _plot_hip(result, plot, c_a, d_a)
    except ExotutorError as err:
        raise fail(err) from None
    summary = result.summary()
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
        return
    table = Table(title=f"human hip torque (eq. 35 along eq. 30), c_a = {c_a:g}, d_a = {d_a:g}")
    for col in ("", "peak (N m)", "RMS (N m)"):
        table.add_column(col, justify="right")
    for key in ("without", "with"):
        table.add_row(
            f"{key} assistance", f"{summary[key]['peak_nm']:.2f}", f"{summary[key]['rms_nm']:.2f}"
        )
    console = Console()
    console.print(table)
    if plot is not None:
        console.print(f"plot written to {plot}", highlight=False)


# -- exotutor phase ------------------------------------------------------------------------------


def _plot_phase(trial: "Trial", track: "PhaseTrack", path: Path, name: str, title: str) -> None:
    plt = _figure()
    fig, (ax_a, ax_p) = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    ax_a.plot(trial.t_s, trial.angle_deg, color="tab:blue")
    ax_a.set(ylabel=f"{name} (deg)", title=title)
    ax_p.plot(track.t_s, 100.0 * track.phase, color="tab:green")
    ax_p.set(xlabel="t (s)", ylabel="gait phase (%)", ylim=(0, 100))
    for i, start in enumerate(trial.stride_starts_s):
        label = "stride start (file)" if i == 0 else None
        ax_a.axvline(start, color="tab:gray", ls=":", lw=1.0, label=label)
    for i, hs in enumerate(track.heel_strikes_s):
        for ax in (ax_a, ax_p):
            ax.axvline(hs, color="k", ls="--", lw=0.8, label="heel strike" if i == 0 else None)
    for ax in (ax_a, ax_p):
        ax.grid(alpha=0.3)
    if track.heel_strikes_s or trial.stride_starts_s:
        ax_a.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _calibration_subjects(option: str | None) -> tuple[str, ...]:
    """The reference subjects named by ``--calibration`` (all of them when not given)."""
    from controller.phase.calibration import POPULATION

    if option is None:
        return POPULATION
    names = tuple(name.strip() for name in option.split(",") if name.strip())
    unknown = [name for name in names if name not in HIP_CURVE_DATASETS]
    if unknown or not names:
        raise ConfigError(
            f"--calibration {option!r}: allowed values are {', '.join(HIP_CURVE_DATASETS)}, "
            "comma-separated"
        )
    return names


def phase(
    trial: Annotated[Path, typer.Argument(help="CSV of a recorded trial, angles in degrees.")],
    angle_column: Annotated[str, typer.Option(help="Column of the hip flexion angle, degrees.")],
    time_column: Annotated[str, typer.Option(help="Column of the time, s.")] = "time_s",
    sample_rate: Annotated[
        float | None,
        typer.Option(help="Rows are samples at this rate, Hz (the file needs no time column)."),
    ] = None,
    stride_time: Annotated[
        float | None,
        typer.Option(
            help="The file holds time-normalised strides (columns stride, gait_cycle_pct), "
            "each this long, s."
        ),
    ] = None,
    mode: Annotated[
        str,
        typer.Option(help="offline: the whole recording; live: causal, as the controller."),
    ] = "offline",
    estimator: Annotated[
        str, typer.Option(help="portrait: the phase-portrait estimator; afo: the baseline.")
    ] = "portrait",
    calibration: Annotated[
        str | None,
        typer.Option(
            help="Reference subjects to calibrate on, comma-separated, from "
            f"{', '.join(HIP_CURVE_DATASETS)}; default: all of them (their population mean)."
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    plot: Annotated[
        Path | None, typer.Option(help="Write the angle, phase and heel strikes to FILE.png.")
    ] = None,
) -> None:
    """Gait phase, cadence and heel strikes of a recorded trial."""
    from controller.phase.calibration import PhaseCalibration
    from controller.phase.tracking import ESTIMATORS, MODES, track_phase
    from controller.phase.trials import read_trial

    try:
        _check_plot_path(plot)
        if mode not in MODES:
            raise ConfigError(f"--mode {mode}: allowed values are {', '.join(MODES)}")
        if estimator not in ESTIMATORS:
            raise ConfigError(
                f"--estimator {estimator}: allowed values are {', '.join(ESTIMATORS)}"
            )
        subjects = _calibration_subjects(calibration)
        recorded = read_trial(
            trial, angle_column, time_column, sample_rate_hz=sample_rate, stride_time_s=stride_time
        )
        cal = PhaseCalibration.from_reference(subjects)
        track = track_phase(recorded.t_s, recorded.angle_deg, estimator, mode, calibration=cal)
        if plot is not None:
            title = f"{trial.name}: {estimator} estimator, {mode}; detected heel strikes"
            _plot_phase(recorded, track, plot, angle_column, title)
    except ExotutorError as err:
        raise fail(err) from None
    summary: dict[str, Any] = {
        "heel_strikes_s": [round(h, 4) for h in track.heel_strikes_s],
        "cadence_steps_per_min": track.cadence_steps_per_min,
        "phase_pct": [round(100.0 * p, 3) for p in track.phase],
        "calibration": cal.dataset,
    }
    if as_json:
        typer.echo(json.dumps(summary))
        return
    console = Console()
    t = recorded.t_s
    strikes = ", ".join(f"{h:.3f}" for h in track.heel_strikes_s) or "none"
    console.print(f"{trial.name}: {t.size} samples, {t[-1] - t[0]:.2f} s", highlight=False)
    console.print(f"heel strikes (s, {estimator}, {mode}): {strikes}", highlight=False)
    how = "online estimate at the end" if mode == "live" else "mean over the recording"
    console.print(
        f"cadence {summary['cadence_steps_per_min']:.1f} steps/min "
        f"(stride {120.0 / summary['cadence_steps_per_min']:.3f} s, {how})",
        highlight=False,
    )
    if plot is not None:
        console.print(f"plot written to {plot}", highlight=False)


def register(app: typer.Typer) -> None:
    """Add `hip-assist`, `oscillator`, `phase`."""
    app.command()(oscillator)
    app.command("hip-assist")(hip_assist)
    app.command()(phase)

"""Figures of a gait-lab experiment, like seed 002 Figs. 10-13: one figure per variable group
(joint angles; normalised EMG), one panel per variable, the mean of each condition over the
gait cycle with a band of ± one stride-to-stride SD.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from controller.analysis.gaitlab import ANGLES, EMG, GaitLabResult
from controller.analysis.strides import CYCLE_PCT

COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")
ANGLE_LABELS = {
    "hip": "hip flexion (°)",
    "knee": "knee flexion (°)",
    "ankle": "ankle dorsiflexion (°)",
}
MUSCLES = {
    "RF": "rectus femoris",
    "VM": "vastus medialis",
    "TA": "tibialis anterior",
    "BF": "biceps femoris",
    "GL": "lateral gastrocnemius",
}
"""The seed's five muscles (§3.3), by their abbreviations."""
GROUP_TITLES = {ANGLES: "joint angles, sagittal plane", EMG: "normalised EMG"}


def _label(group: str, var: str) -> tuple[str, str]:
    """(panel title, y-axis label) of one variable."""
    if group == ANGLES:
        name = ANGLE_LABELS.get(var, f"{var} (°)")
        return name.split(": ")[-1].rsplit(" (", 1)[0], name
    full = MUSCLES.get(var.upper())
    return (f"{full} ({var})" if full else var), "EMG (normalised)"


def group_variables(result: GaitLabResult, group: str) -> list[str]:
    """The variables of a group over all conditions, in the order they first appear."""
    found: dict[str, None] = {}
    for c in result.conditions.values():
        for var, g in c.groups.items():
            if g == group:
                found.setdefault(var)
    return list(found)


def plot_group(result: GaitLabResult, group: str, path: Path) -> bool:
    """Write the figure of one group (``"angles"`` or ``"emg"``) to ``path``.

    Returns:
        False, and writes nothing, when no condition has a variable of that group.
    """
    variables = group_variables(result, group)
    if not variables:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(len(variables), 3)
    rows = math.ceil(len(variables) / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.3 * cols, 3.3 * rows + 0.8), squeeze=False, sharex=True
    )
    for ax, var in zip(axes.flat, variables, strict=False):
        for k, (name, cond) in enumerate(result.conditions.items()):
            if var not in cond.profiles:
                continue
            p = cond.profiles[var]
            color = COLORS[k % len(COLORS)]
            strides = f"{p.strides} stride{'' if p.strides == 1 else 's'}"
            ax.plot(CYCLE_PCT, p.mean, color=color, lw=1.6, label=f"{name} ({strides})")
            if not np.any(np.isnan(p.sd)):
                ax.fill_between(
                    CYCLE_PCT, p.mean - p.sd, p.mean + p.sd, color=color, alpha=0.2, lw=0
                )
        title, ylabel = _label(group, var)
        ax.set_title(title, fontsize=10)
        ax.set_ylabel(ylabel)
        ax.set_xlim(0.0, 100.0)
        ax.grid(alpha=0.3)
        if group == EMG:
            ax.set_ylim(bottom=0.0)
    spare = list(axes.flat[len(variables) :])
    for ax in spare:
        ax.set_visible(False)
    for i, ax in enumerate(axes.flat[: len(variables)]):
        if i + cols >= len(variables):  # nothing visible below: this panel carries the x axis
            ax.set_xlabel("gait cycle (%)")
            ax.xaxis.set_tick_params(labelbottom=True)
    handles, labels = [], []
    for ax in axes.flat[: len(variables)]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    title = f"{result.experiment.title}: {GROUP_TITLES.get(group, group)}, mean ± SD"
    fig.suptitle(title, fontsize=11)
    if spare:  # the legend in the first empty panel
        spare[0].set_visible(True)
        spare[0].axis("off")
        spare[0].legend(handles, labels, loc="center", frameon=False)
        fig.tight_layout()
    else:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 3), frameon=False)
        fig.tight_layout(rect=(0.0, 0.06 + 0.02 * math.ceil(len(labels) / 3), 1.0, 1.0))
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True

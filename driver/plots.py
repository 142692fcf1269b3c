"""PNG plots of a performance, each answering one question a performer asks: where are
the keys and where did the cursor go (`key_layout`); did each servo go where the
performance sent it (`goal_vs_present`, one panel per servo on its own scale); how far
behind its goal is each servo (`tracking_error`, p95 and max per servo after the start
ramp, and when the worst lag happened). Matplotlib with the Agg backend (no display
needed); everything is read from a recording, so any run can be plotted after the fact.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from spatialkey.performance import Performance, servo_key

if TYPE_CHECKING:
    from driver.profile import Profile

RAMP_S = 1.0  # the bumpless start's ramp is over by then: the steady figures start here


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def key_layout(path: str | os.PathLike, keys, perf: Performance, layer: int = 0,
               title: str = "") -> None:
    """Keys (labelled) and the recorded cursor path, in 3D and two flat views."""
    plt = _pyplot()
    centers = np.stack([k.cursor for k in keys.keys])
    cursor = perf.cursor_path(layer)
    fig = plt.figure(figsize=(15, 5.2))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax3.plot(*cursor.T, color="tab:blue", lw=1.2, label="cursor path")
    ax3.scatter(*centers.T, color="tab:red", s=40, depthshade=False, label="keys")
    for k in keys.keys:
        ax3.text(*k.cursor, f" {k.name}", fontsize=8)
    ax3.set(xlabel="x", ylabel="y", zlabel="z", title="cursor space")
    from matplotlib.ticker import MaxNLocator

    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):  # the default ticks run into each other
        axis.set_major_locator(MaxNLocator(3))
    ax3.legend(loc="upper left", fontsize=8)
    for i, (a, b) in enumerate(((0, 1), (0, 2)), start=2):
        ax = fig.add_subplot(1, 3, i)
        ax.plot(cursor[:, a], cursor[:, b], color="tab:blue", lw=1.2)
        ax.plot(*cursor[0, [a, b]], "o", color="tab:blue", ms=7, mec="white", zorder=4,
                label="start")
        ax.scatter(centers[:, a], centers[:, b], color="tab:red", s=40, zorder=3)
        for k in keys.keys:
            ax.annotate(k.name, k.cursor[[a, b]], xytext=(4, 4), textcoords="offset points",
                        fontsize=8)
        ax.set(xlabel="xyz"[a], ylabel="xyz"[b], aspect="equal",
               title=f"{'xyz'[a]}-{'xyz'[b]} view")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle(title or f"{len(keys.keys)} keys and the cursor path of {perf.path}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ramp(ax, settle_s: float, text: str = "start ramp") -> None:
    """Shade the bumpless start's ramp, which the figures leave out."""
    ax.axvspan(0, settle_s, color="0.85", zorder=-2, lw=0)
    ax.text(settle_s / 2, 0.97, text, transform=ax.get_xaxis_transform(), ha="center",
            va="top", fontsize=7, color="0.35", zorder=5,
            bbox={"facecolor": "0.85", "edgecolor": "none", "pad": 1})


def goal_vs_present(path: str | os.PathLike, profile: Profile,
                    perfs: Sequence[tuple[str, Performance]],
                    title: str = "", settle_s: float = RAMP_S) -> None:
    """Did each servo go where the performance sent it? One panel per servo, on its own
    scale: the goal every tick (line) and the present angle read back (dots) of the first
    recording; each panel's title gives its lag after the start ramp, and how far any
    further recording's (a playback's) goals landed from the first's."""
    from driver.play import goal_difference_deg, tracking_errors_deg

    plt = _pyplot()
    servos = profile.servos
    (label, perf), others = perfs[0], list(perfs[1:])
    fed_s, errors = tracking_errors_deg(profile, perf)
    steady = errors[fed_s > settle_s]
    apart = [(name, goal_difference_deg(profile, perf, other)[other.times_s > settle_s])
             for name, other in others]
    cols = 3
    rows = math.ceil(len(servos) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(15, 2.6 * rows + 0.6), sharex=True,
                             squeeze=False, layout="constrained")
    t = perf.times_s
    for i, spec in enumerate(servos):
        ax = axes[i // cols][i % cols]
        key = servo_key(spec.bus, spec.id)
        goal = np.array([spec.ticks_to_angle(tk.goals[key]) for tk in perf.ticks])
        fed = np.array([(tk.t, spec.ticks_to_angle(tk.present[key])) for tk in perf.ticks
                        if tk.present and key in tk.present]).reshape(-1, 2)
        # The goal over the dots: where the servo follows, the line runs through them.
        ax.plot(fed[:, 0], fed[:, 1], "o", color="tab:orange", ms=3.2, alpha=0.7, zorder=2,
                mew=0)
        ax.plot(t, goal, color="tab:blue", lw=1.1, zorder=3)
        # Scale to the motion, not the limits; a limit in view is drawn as a red line.
        lo, hi = np.nanmin(np.r_[goal, fed[:, 1]]), np.nanmax(np.r_[goal, fed[:, 1]])
        pad = max(2.0, 0.12 * (hi - lo))
        ax.set_ylim(lo - pad, hi + pad)
        for limit in (spec.min_deg, spec.max_deg):
            if lo - pad <= limit <= hi + pad:
                ax.axhline(limit, color="tab:red", lw=1, ls=":")
        _ramp(ax, settle_s, "ramp")
        lag = steady[:, i][np.isfinite(steady[:, i])]
        words = [f"lag p95 {np.percentile(lag, 95):.2f}°" if lag.size else "not read"]
        words += [f"{name} within {d[:, i].max():.2f}°" for name, d in apart if d.size]
        ax.set_title(f"{spec.name}   " + ", ".join(words), fontsize=9, loc="left")
        ax.set_ylabel("deg", fontsize=8)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    for j in range(len(servos), rows * cols):
        axes[j // cols][j % cols].axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    handles = [plt.Line2D([], [], color="tab:blue", lw=1.1, label=f"goal ({label})"),
               plt.Line2D([], [], color="tab:orange", marker="o", ls="", ms=4,
                          label="present, read back"),
               plt.Line2D([], [], color="tab:red", ls=":", label="servo limit")]
    fig.legend(handles=handles, loc="outside upper right", ncol=3, fontsize=9, frameon=False)
    fig.suptitle(title or "Did each servo go where the performance sent it?", x=0.01,
                 ha="left", fontsize=12)
    extra = f"; {others[0][0]} within: its goals' largest difference" if others else ""
    fig.supxlabel(f"lag: p95 of |goal − present| after the {settle_s:g} s start ramp "
                  f"(shaded){extra}", x=0.01, ha="left", fontsize=9, color="0.3")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def tracking_error(path: str | os.PathLike, profile: Profile, perf: Performance, title: str = "",
                   settle_s: float = RAMP_S) -> None:
    """How far behind its goal is each servo? |last goal − present| at each feedback
    read after the start ramp: p95 and max per servo as bars (left), and the worst servo's
    error over time (right), the ramp shaded and left out of the scale and the bars."""
    from driver.play import tracking_errors_deg

    plt = _pyplot()
    t, errors = tracking_errors_deg(profile, perf)
    after = t > settle_s
    steady = errors[after]
    names = [spec.name for spec in profile.servos]
    p95 = np.array([np.nanpercentile(c, 95) if np.isfinite(c).any() else np.nan
                    for c in steady.T]) if steady.size else np.full(len(names), np.nan)
    worst = np.array([np.nanmax(c) if np.isfinite(c).any() else np.nan
                      for c in steady.T]) if steady.size else np.full(len(names), np.nan)
    fig, (bars, line) = plt.subplots(1, 2, figsize=(15, 0.42 * len(names) + 1.9),
                                     gridspec_kw={"width_ratios": (1.2, 1)})
    y = np.arange(len(names))[::-1]  # the profile's first servo on top
    bars.barh(y, np.nan_to_num(worst), color="tab:orange", alpha=0.35, height=0.7, label="max")
    bars.barh(y, np.nan_to_num(p95), color="tab:orange", height=0.7, label="p95")
    top = float(np.nanmax(worst)) if np.isfinite(worst).any() else 1.0
    for yi, a, b in zip(y, p95, worst, strict=True):
        text = (f"p95 {a:.2f}°   max {b:.2f}°" if np.isfinite(b)
                else "not read after the ramp" if after.any() else "no reads after the ramp")
        bars.text(np.nan_to_num(b) + 0.01 * top, yi, text, va="center", fontsize=8)
    bars.set_yticks(y, names, fontsize=9)
    bars.set_xlim(0, top * 1.45 or 1.0)
    bars.set_xlabel("deg behind the goal")
    bars.grid(axis="x", alpha=0.3)
    bars.legend(loc="lower right", fontsize=8, frameon=False)
    bars.set_title(f"per servo, after the {settle_s:g} s start ramp ({int(after.sum())} reads)",
                   fontsize=10, loc="left")
    per_read = np.nanmax(errors, axis=1) if errors.size else np.zeros(0)
    line.fill_between(t, per_read, color="tab:orange", alpha=0.25, lw=0)
    line.plot(t, per_read, color="tab:orange", lw=0.9)
    end_s = float(t[-1]) if t.size else settle_s
    _ramp(line, min(settle_s, end_s), "start ramp\n(not in the bars)")
    shown = per_read[after] if after.any() else per_read
    scale = float(np.nanmax(shown)) if np.isfinite(shown).any() else 1.0
    line.set_ylim(0, max(scale * 1.15, 0.5))
    ramp_peak = per_read[~after]
    if after.any() and np.isfinite(ramp_peak).any() and np.nanmax(ramp_peak) > scale * 1.15:
        line.text(settle_s / 2, 0.84, f"up to {np.nanmax(ramp_peak):.1f}°\n(off scale)",
                  transform=line.get_xaxis_transform(), ha="center", va="top", fontsize=7,
                  color="0.35", zorder=5,
                  bbox={"facecolor": "0.85", "edgecolor": "none", "pad": 1})
    line.set(xlabel="t (s)", ylabel="deg")
    line.set_title("when: the worst servo at each read", fontsize=10, loc="left")
    line.grid(alpha=0.3)
    fig.suptitle(title or "How far behind its goal is each servo?  |goal − present| at each "
                 "feedback read", x=0.01, ha="left", fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

"""Figures of ``tvgf simulate`` (matplotlib, Agg backend, PNG files).

Each function takes recorded arrays (see :mod:`gcs.simulation.timeseries`) and a file path, draws one
figure and closes it. Colours: one per group (red, green, blue for the paper's three
groups, as in its Fig. 3); leaders are black stars, followers circles at the start and
filled dots at the end. Units on every axis: m for uav missions, the paper's abstract
state units for paper-3d (which it draws as a 3-D point).
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["group_colours", "axis_labels", "trajectories", "snapshots", "errors", "distances",
           "compare_distances", "montecarlo_hist"]

_BASE = ["tab:red", "tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink",
         "tab:olive", "tab:cyan", "tab:gray"]


def group_colours(N: int) -> list:
    if N <= len(_BASE):
        return _BASE[:N]
    cmap = plt.get_cmap("hsv")
    return [cmap(k / N) for k in range(N)]


def axis_labels(ms) -> tuple[list[str], str]:
    """Labels of the distance components and the unit word ("m" or "state units")."""
    names = [ms.dyn.state_names[i] for i in ms.dist_index]
    metric = ms.dyn.preset == "uav" and not ms.full_state_distance
    unit = "m" if metric else "state units"
    return [f"{nm} ({unit})" for nm in names], unit


def _proj(ms):
    """Which recorded components to draw: 3-D when >= 3 distance components, else 2-D."""
    di = list(ms.dist_index)
    if ms.dyn.preset == "uav":
        di = list(ms.dyn.position_index)
    return di[:3] if len(di) >= 3 else di[:2]


def _ax(fig, spec, three_d):
    return fig.add_subplot(*spec, projection="3d") if three_d else fig.add_subplot(*spec)


def trajectories(ms, rec: dict, path: Path, title: str = "") -> Path:
    """Fig. 3 / Fig. 9: every agent's trajectory, coloured by group, leaders marked."""
    comp = _proj(ms)
    three = len(comp) == 3
    labels, _ = axis_labels(ms)
    lab = [f"{ms.dyn.state_names[i]} ({'m' if ms.dyn.preset == 'uav' else 'state units'})" for i in comp]
    top = ms.top
    cols = group_colours(top.N)
    fig = plt.figure(figsize=(8, 7))
    ax = _ax(fig, (1, 1, 1), three)
    X, XL = rec["x"], rec["x_leaders"]
    desired = rec.get("h")
    for i in range(top.M):
        c = cols[top.group_of[i]]
        pts = X[:, i, comp]
        ax.plot(*pts.T, color=c, lw=0.9, alpha=0.85)
        if desired is not None:      # x_0k + h_i, drawn over the flown path so it stays visible
            ref = (XL[:, top.group_of[i]] + desired[:, i])[:, comp]
            ax.plot(*ref.T, color="0.15", lw=1.0, ls=(0, (1, 2)), alpha=0.9, zorder=4)
        ax.scatter(*pts[0], color=c, marker="o", facecolors="none", s=30)
        ax.scatter(*pts[-1], color=c, marker="o", s=30)
    for k in range(top.N):
        pts = XL[:, k, comp]
        ax.plot(*pts.T, color="k", lw=1.4, ls="--")
        ax.scatter(*pts[-1], color=cols[k], edgecolors="k", marker="*", s=220, zorder=5,
                   label=f"leader {ms.leader_names[k]} at the end (group {top.group_names[k]})")
    from matplotlib.lines import Line2D           # what every other marker and line is
    proxies = [Line2D([], [], color="0.4", lw=0.9, label="follower path (colour: its group)"),
               Line2D([], [], color="0.4", marker="o", mfc="none", ls="", label="follower at the start"),
               Line2D([], [], color="0.4", marker="o", ls="", label="follower at the end"),
               Line2D([], [], color="k", lw=1.4, ls="--", label="leader path x_0k(t)")]
    if desired is not None:
        proxies.append(Line2D([], [], color="0.15", lw=1.0, ls=(0, (1, 2)), label="desired path x_0k(t) + h_i(t)"))
    ax.set_xlabel(lab[0])
    ax.set_ylabel(lab[1])
    if three:
        ax.set_zlabel(lab[2])
    else:
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    ax.set_title(f"{ms.name}: {title or 'trajectories'}")
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=proxies + handles, loc="upper left", fontsize=7, framealpha=0.85)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def snapshots(ms, rec: dict, path: Path, at=(0.0, 10.0, 20.0, 30.0)) -> Path:
    """Figs. 4-6: each group (rows) at t = 0, 10, 20, 30 s (columns): followers, leader, the
    formation polygon actually flown (solid) and the desired one x_0k + h_i (dashed)."""
    comp = _proj(ms)
    three = len(comp) == 3
    unit = "m" if ms.dyn.preset == "uav" else "state units"
    lab = [f"{ms.dyn.state_names[i]} ({unit})" for i in comp]
    top = ms.top
    t = rec["t"]
    at = [a for a in at if a <= t[-1] + 1e-9] or [t[-1]]
    cols = group_colours(top.N)
    fig = plt.figure(figsize=(3.6 * len(at), 3.3 * top.N))
    for k in range(top.N):
        mem = np.flatnonzero(top.group_of == k)
        for q, ta in enumerate(at):
            s = int(np.argmin(np.abs(t - ta)))
            ax = _ax(fig, (top.N, len(at), k * len(at) + q + 1), three)
            P = rec["x"][s][mem][:, comp]
            R = (rec["x_leaders"][s, k] + rec["h"][s][mem])[:, comp]
            L = rec["x_leaders"][s, k, comp]
            ring = np.vstack([P, P[:1]])
            ringr = np.vstack([R, R[:1]])
            ax.plot(*ringr.T, color="0.5", ls="--", lw=1, label="desired x_0k + h_i")
            ax.plot(*ring.T, color=cols[k], lw=1.5, label="flown")
            ax.scatter(*P.T, color=cols[k], s=25)
            ax.scatter(*L, color=cols[k], edgecolors="k", marker="*", s=160, label="leader")
            ax.set_title(f"group {top.group_names[k]}, t = {t[s]:.0f} s", fontsize=9)
            ax.set_xlabel(lab[0], fontsize=7)
            ax.set_ylabel(lab[1], fontsize=7)
            ax.tick_params(labelsize=6)
            if three:
                ax.set_zlabel(lab[2], fontsize=7)
            else:
                ax.set_aspect("equal", adjustable="datalim")
                ax.grid(alpha=0.3)
            if k == 0 and q == 0:
                ax.legend(fontsize=6, loc="upper left")
    fig.suptitle(f"{ms.name}: formation snapshots", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def errors(ms, rec: dict, path: Path) -> Path:
    """Fig. 7-like: ||e_i(t)|| per follower, one panel per group, log scale."""
    top = ms.top
    unit = "m, m/s" if ms.dyn.preset == "uav" else "state units"
    t = rec["t"]
    en = np.linalg.norm(rec["e"], axis=2)
    fig, axes = plt.subplots(1, top.N, figsize=(4.2 * top.N, 3.6), squeeze=False, sharey=True)
    floor = max(1e-16, float(en[en > 0].min()) if np.any(en > 0) else 1e-16)
    for k in range(top.N):
        ax = axes[0, k]
        for i in np.flatnonzero(top.group_of == k):
            ax.semilogy(t, np.maximum(en[:, i], floor), lw=1, label=f"follower {top.follower_names[i]}")
        ax.set_title(f"group {top.group_names[k]}")
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel(f"||e_i|| = ||x_i - h_i - x_0k|| ({unit})")
    fig.suptitle(f"{ms.name}: tracking error per follower", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def distances(ms, rec: dict, path: Path) -> Path:
    """Figs. 7-8: pairwise distances inside each group with the r_min line (and, with the safety
    filter, a mark at the bottom where it acted on a follower of the group)."""
    top = ms.top
    _, unit = axis_labels(ms)
    t = rec["t"]
    pairs, D = rec["pairs"], rec["dist"]
    names = top.follower_names
    fig, axes = plt.subplots(1, top.N, figsize=(4.2 * top.N, 3.6), squeeze=False, sharey=True)
    for k in range(top.N):
        ax = axes[0, k]
        sel = [p for p in range(len(pairs)) if top.group_of[pairs[p, 0]] == k]
        for p in sel:
            a, b = pairs[p]
            ax.plot(t, D[:, p], lw=1, label=f"{names[a]}-{names[b]} distance")
        ax.axhline(ms.r_min, color="k", ls="--", lw=1.2, label=f"r_min = {ms.r_min:g} (smallest allowed)")
        if "filter_active" in rec:                   # the runtime safety filter acted on a follower of the group
            acted = rec["filter_active"][:, top.group_of == k].any(axis=1)
            if acted.any():
                ax.plot(t[acted], np.zeros(int(acted.sum())), "|", color="m", ms=9, label="safety filter acted")
        ax.set_title(f"group {top.group_names[k]}")
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        ax.set_ylim(bottom=0)
    axes[0, 0].set_ylabel(f"distance ||x_i - x_j|| ({unit})")
    fig.suptitle(f"{ms.name}: distances between followers of a group", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def compare_distances(ms, cases: list[tuple[str, dict]], group: int, path: Path) -> Path:
    """Fig. 8: group ``group``'s pairwise distances in each case (panels), with r_min.

    cases: (title, rec) with rec["t"] (T,), rec["dist"] (T, P), rec["pairs"] (P, 2); the
    time axis is linear up to 0.1 s and logarithmic after, so a transient of a few
    milliseconds and the 30 s behaviour are both visible."""
    top = ms.top
    _, unit = axis_labels(ms)
    fig, axes = plt.subplots(1, len(cases), figsize=(4.6 * len(cases), 3.8), squeeze=False, sharey=True)
    names = top.follower_names
    for c, (title, rec) in enumerate(cases):
        ax = axes[0, c]
        pairs, D, t = rec["pairs"], rec["dist"], rec["t"]
        for p in range(len(pairs)):
            a, b = pairs[p]
            if top.group_of[a] == group:
                ax.plot(t, D[:, p], lw=1.1, label=f"{names[a]}-{names[b]}")
        ax.axhline(ms.r_min, color="k", ls="--", lw=1.2, label=f"r_min = {ms.r_min:g} (smallest allowed)")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("t (s), linear below 0.1 s, log above")
        ax.set_xscale("symlog", linthresh=0.1)
        ax.set_xlim(0, float(t[-1]))
        ax.set_ylim(0, 1.05 * float(np.nanmax(D)) if D.size else 1.0)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel(f"distance ({unit})")
    fig.suptitle(f"group {top.group_names[group]}: (10) met / (10) violated / APF baseline", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def montecarlo_hist(r_min: float, min_dist: np.ndarray, paper_ok: np.ndarray, unit: str, path: Path,
                    title: str = "") -> Path:
    """Histogram of each run's smallest intra-group distance, split by whether (10) held."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    v = np.asarray(min_dist, float)
    v = v[np.isfinite(v)] if np.any(np.isfinite(v)) else np.zeros(1)
    bins = np.linspace(0, max(float(np.max(v)), r_min * 2), 40)
    ax.hist(min_dist[paper_ok & np.isfinite(min_dist)], bins=bins, alpha=0.7, label="(10) holds")
    ax.hist(min_dist[~paper_ok & np.isfinite(min_dist)], bins=bins, alpha=0.7, label="(10) fails")
    ax.axvline(r_min, color="k", ls="--", label=f"r_min = {r_min:g}")
    ax.set_xlabel(f"smallest distance inside a group over the run ({unit})")
    ax.set_ylabel("runs")
    ax.set_title(title or "Monte Carlo: exact nominal prediction")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)

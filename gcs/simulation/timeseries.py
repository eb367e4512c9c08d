"""Time-series files of a simulated run (``tvgf simulate --out DIR``).

Two files with the same content, one per reader:

``timeseries.npz``  numpy, one call: ``d = np.load("timeseries.npz")``; arrays
    ``t`` (T,) s; ``x`` (T, M, n) follower states; ``h`` (T, M, n) formation h_i(t);
    ``e`` (T, M, n) tracking errors e_i = x_i - h_i - x_0k; ``u`` (T, M, m) inputs
    (u[k] is held on [t_k, t_k+1)); ``x_leaders`` (T, N, n); ``dist`` (T, P) distances
    of the intra-group pairs listed in ``pairs`` (P, 2) (follower indices);
    ``dist_inter_min`` (T,) smallest distance between followers of different groups;
    ``follower_names`` (M,), ``leader_names`` (N,), ``group_of`` (M,), ``state_names`` (n,).
``timeseries.csv``  pandas, one call: ``pd.read_csv("timeseries.csv")``; one row per
    sample, comma separated, a header line, no comments. Columns: ``t``, then for each
    follower F and state component c: ``x_F_c``, ``h_F_c``, ``e_F_c``; ``u_F_j`` for
    each input j; ``x_L_c`` for each leader L; ``d_Fa_Fb`` for each intra-group pair;
    ``d_inter_min``. ``np.genfromtxt(path, delimiter=",", names=True)`` also reads it.

Units are those of the mission (m, m/s for uav; the paper's abstract units for paper-3d),
t in s. Recording may be decimated (every ``record_every``-th integration step) to keep
the CSV small; the npz holds the same samples.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gcs.jsonable import json_default

__all__ = ["write_timeseries", "load_timeseries", "write_summary", "csv_header"]


def csv_header(follower_names, leader_names, state_names, m: int, pair_names) -> list[str]:
    cols = ["t"]
    for f in follower_names:
        cols += [f"x_{f}_{c}" for c in state_names]
        cols += [f"h_{f}_{c}" for c in state_names]
        cols += [f"e_{f}_{c}" for c in state_names]
        cols += [f"u_{f}_{j}" for j in range(m)]
    for L in leader_names:
        cols += [f"x_{L}_{c}" for c in state_names]
    cols += [f"d_{a}_{b}" for a, b in pair_names]
    cols.append("d_inter_min")
    return cols


def write_timeseries(folder: Path, data: dict) -> list[Path]:
    """Write ``timeseries.npz`` and ``timeseries.csv`` from ``data`` (keys as in the module doc)."""
    folder = Path(folder)
    np.savez_compressed(folder / "timeseries.npz", **data)
    t, x, h, e, u, xl = (data[k] for k in ("t", "x", "h", "e", "u", "x_leaders"))
    T, M, n = x.shape
    per_f = np.concatenate([x, h, e, u], axis=2).reshape(T, -1)
    names = [str(s) for s in data["follower_names"]]
    pair_names = [(names[a], names[b]) for a, b in data["pairs"]]
    cols = csv_header(names, [str(s) for s in data["leader_names"]], [str(s) for s in data["state_names"]],
                      u.shape[2], pair_names)
    table = np.column_stack([t, per_f, xl.reshape(T, -1), data["dist"], data["dist_inter_min"]])
    assert table.shape[1] == len(cols)
    np.savetxt(folder / "timeseries.csv", table, delimiter=",", header=",".join(cols), comments="", fmt="%.10g")
    return [folder / "timeseries.npz", folder / "timeseries.csv"]


def load_timeseries(folder: Path) -> dict:
    """The arrays of ``timeseries.npz`` as a plain dict."""
    with np.load(Path(folder) / "timeseries.npz") as d:
        return {k: d[k] for k in d.files}


def write_summary(folder: Path, summary: dict) -> Path:
    p = Path(folder) / "summary.json"
    p.write_text(json.dumps(summary, indent=2, default=json_default) + "\n", encoding="utf-8")
    return p


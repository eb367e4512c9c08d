"""Time-varying formation vectors h_i(t), condition (7) and compensation (8).

Every component of h_i is a :class:`gcs.expr.Formula`, so dh_i/dt is exact.
A user may give

* all n state components of h_i (checked against (7) as given);
* only the position components: they are completed through the flat outputs
  y = C x of (A, B) when the positions are flat outputs (for the ``uav`` preset
  this gives h_v = dh_p/dt); otherwise the user is told which combination to give;
* the flat outputs y_i(t) directly: h_i = sum_k M_k y_i^(k) satisfies (7) by
  construction.

Shapes: ``h(t)`` is (M, n) for a scalar t and (T, M, n) for an array of T times.
"""
from __future__ import annotations

from gcs.errors import InputError

from dataclasses import dataclass

import numpy as np

from gcs.core.dynamics import Dynamics, flat_outputs, input_transform
from gcs.core.expr import Formula, _pad, parse_formula

__all__ = [
    "FormationError", "AgentFormation", "Formation", "from_state", "from_positions",
    "from_flat_output", "polygon_positions", "residual_7", "compensation", "FormationTable",
]


class FormationError(InputError):
    """A formation that cannot be built as asked; the message says what to give instead."""


@dataclass(frozen=True)
class AgentFormation:
    """h_i(t): n component formulas, their exact derivatives, and how they were obtained."""

    name: str
    h: tuple[Formula, ...]
    hdot: tuple[Formula, ...]
    source: str  # "state", "positions (completed)", "flat output (completed)"


def _mk(name: str, h: list[Formula], source: str) -> AgentFormation:
    h = tuple(h)
    return AgentFormation(name=name, h=h, hdot=tuple(f.derivative(1) for f in h), source=source)


_FLAT_CACHE: dict[bytes, object] = {}


def _flat(dyn: Dynamics):
    """flat_outputs(A, B), computed once per (A, B)."""
    key = dyn.A.tobytes() + dyn.B.tobytes() + bytes(str(dyn.B.shape), "ascii")
    if key not in _FLAT_CACHE:
        _FLAT_CACHE[key] = flat_outputs(dyn.A, dyn.B)
    return _FLAT_CACHE[key]


def _state_from_flat(fo, dyn: Dynamics, ys: list[Formula]) -> list[Formula]:
    """x = sum_k M_k y^(k), one Formula (exact derivatives) per state component."""
    return [Formula.combine([(float(Mk[r, j]), ys[j], k) for k, Mk in enumerate(fo.M)
                             for j in range(dyn.m) if abs(Mk[r, j]) > 1e-12])
            for r in range(dyn.n)]


def from_state(name: str, texts: list) -> AgentFormation:
    """h_i given component by component (n formulas)."""
    return _mk(name, [parse_formula(s) for s in texts], "state")


def from_flat_output(name: str, dyn: Dynamics, texts: list) -> AgentFormation:
    """h_i = sum_k M_k y^(k) from m flat-output formulas y(t) (satisfies (7) exactly)."""
    fo = _flat(dyn)
    if fo is None:
        raise FormationError("(A, B) is not controllable, so it has no flat outputs")
    if len(texts) != dyn.m:
        raise FormationError(f"expected {dyn.m} flat-output formulas (y = C x, C = {fo.C.tolist()}), got {len(texts)}")
    ys = [parse_formula(s) for s in texts]
    exprs = _state_from_flat(fo, dyn, ys)
    return _mk(name, exprs, "flat output (completed)")


def from_positions(name: str, dyn: Dynamics, texts: list) -> AgentFormation:
    """Complete h_i from its position components so that (7) holds.

    Works when the position components are the flat outputs of (A, B) up to an
    invertible map (true for the ``uav`` preset: h_v = dh_p/dt).
    """
    if len(texts) != len(dyn.position_index):
        raise FormationError(f"expected {len(dyn.position_index)} position formulas, got {len(texts)}")
    fo = _flat(dyn)
    S = np.eye(dyn.n)[list(dyn.position_index)]
    if fo is None:
        raise FormationError(f"(A, B) is not controllable: give all {dyn.n} state components of h")
    # S = F C needed: positions are an invertible map of the flat outputs
    F, *_ = np.linalg.lstsq(fo.C.T, S.T, rcond=None)
    F = F.T
    if (S.shape[0] != dyn.m or np.abs(F @ fo.C - S).max() > 1e-9
            or abs(np.linalg.det(F)) < 1e-12):
        raise FormationError(
            "the position components are not flat outputs of (A, B), so they cannot be completed; "
            f"give all {dyn.n} state components, or `flat_output` formulas for y = C x with C = "
            f"{np.round(fo.C, 6).tolist()}")
    Finv = np.linalg.inv(F)
    ps = [parse_formula(s) for s in texts]
    ys = [Formula.combine([(float(Finv[j, q]), ps[q], 0) for q in range(len(ps)) if abs(Finv[j, q]) > 1e-12])
          for j in range(dyn.m)]
    exprs = _state_from_flat(fo, dyn, ys)
    return _mk(name, exprs, "positions (completed)")


def polygon_positions(dyn: Dynamics, index: int, count: int, radius: float, rate: float, phase: float,
                      plane: tuple[int, int] = (0, 1), center: list[float] | None = None,
                      spin_up: float = 0.0) -> list[str]:
    """Position formulas of vertex ``index`` of a regular ``count``-gon rotating at ``rate`` rad/s.

    Vertex angle theta = rate*s(t) + phase + 2*pi*index/count, measured from the first
    plane axis toward the second; the other position axes are ``center`` (metres).
    s(t) = t, or with ``spin_up`` tau > 0 seconds s(t) = t - tau (1 - exp(-t/tau)), so the
    polygon starts at rest (ds/dt = 0 at t = 0) and reaches ``rate`` smoothly.
    """
    npos = len(dyn.position_index)
    c = list(center) if center is not None else [0.0] * npos
    s_t = f"(t - {spin_up!r}*(1 - exp(-t/{spin_up!r})))" if spin_up > 0 else "t"
    ang = f"({rate!r}*{s_t} + {phase!r} + 2*pi*{index}/{count})"
    out = [repr(float(v)) for v in c]
    out[plane[0]] = f"{c[plane[0]]!r} + {radius!r}*cos{ang}"
    out[plane[1]] = f"{c[plane[1]]!r} + {radius!r}*sin{ang}"
    return out


class Formation:
    """The formation vectors of all M followers, vectorised over time and over agents.

    Terms that share a template and a derivative order are evaluated in one numpy call
    with the parameters of all agents stacked (followers on one polygon share one).
    """

    def __init__(self, agents: list[AgentFormation]):
        self.agents = tuple(agents)
        self.M = len(agents)
        self.n = len(agents[0].h) if agents else 0
        self._plan = {attr: self._build_plan(attr) for attr in ("h", "hdot")}

    @staticmethod
    def _formulas(a: AgentFormation, attr: str):
        if attr == "hddot":
            return tuple(f.derivative(1) for f in a.hdot)
        return getattr(a, attr)

    def _build_plan(self, attr: str):
        groups: dict[tuple, list] = {}
        for i, a in enumerate(self.agents):
            for c, f in enumerate(self._formulas(a, attr)):
                for term in f.terms:
                    key = (id(term.template), term.order, len(term.params))
                    groups.setdefault(key, [term.template, term.order, [], [], [], []])
                    g = groups[key]
                    g[2].append(i)
                    g[3].append(c)
                    g[4].append(term.coef)
                    g[5].append(term.params)
        plan = []
        for tpl, order, ii, cc, coef, params in groups.values():
            P = np.array(params, dtype=float).T if params and params[0] else np.zeros((0, len(ii)))
            ii, cc, coef = np.array(ii), np.array(cc), np.array(coef, dtype=float)
            if len(set(zip(ii.tolist(), cc.tolist()))) != len(ii):
                where = "add.at"                                   # an (agent, component) gets several terms
            elif np.array_equal(ii, np.arange(self.M)) and np.all(cc == cc[0]):
                where = int(cc[0])                                 # every agent, one component: a plain slice
            else:
                where = "fancy"
            plan.append((tpl.fn(order), ii, cc, None if np.all(coef == 1.0) else coef, P, where))
        return plan

    def _eval(self, attr: str, t) -> np.ndarray:
        t_arr = np.asarray(t, dtype=float)
        out = np.zeros(t_arr.shape + (self.M, self.n))
        tt = t_arr[..., None]
        for fn, ii, cc, coef, P, where in self._plan[attr]:
            vals = fn(tt, P)                                       # (..., G), or less if constant
            if coef is not None:
                vals = coef * vals
            if np.shape(vals)[-1:] != (len(ii),):
                vals = vals * np.ones(len(ii))
            if isinstance(where, int):
                out[..., where] += vals
            elif where == "fancy":
                out[..., ii, cc] += vals
            else:
                np.add.at(out, (Ellipsis, ii, cc), vals)
        return out

    def h(self, t) -> np.ndarray:
        """h(t): (M, n) for scalar t, (T, M, n) for an array of times."""
        return self._eval("h", t)

    def hdot(self, t) -> np.ndarray:
        """dh/dt, exact, same shapes as :meth:`h`."""
        return self._eval("hdot", t)

    def hddot(self, t) -> np.ndarray:
        """d^2h/dt^2, exact, same shapes as :meth:`h` (its plan is built on first use)."""
        if "hddot" not in self._plan:
            self._plan["hddot"] = self._build_plan("hddot")
        return self._eval("hddot", t)

    def derivative_bound(self, t0, t1, order: int = 2) -> np.ndarray:
        """Sound bounds on |d^order h_i,c / dt^order| over each window [t0_w, t1_w]: (W, M, n).

        Interval arithmetic on the exact symbolic derivatives (:func:`gcs.core.expr.formula_enclosure`
        per template, vectorised over agents and windows): never below the true supremum, possibly
        above it (inf where a formula has no bound there, e.g. a kink of abs)."""
        t0 = np.asarray(t0, dtype=float)[:, None]
        t1 = np.asarray(t1, dtype=float)[:, None]
        lo = np.zeros((t0.shape[0], self.M, self.n))
        hi = np.zeros_like(lo)
        groups: dict[tuple, list] = {}
        for i, a in enumerate(self.agents):
            for c, f in enumerate(a.h):
                for term in f.terms:
                    key = (id(term.template), term.order, len(term.params))
                    groups.setdefault(key, [term.template, term.order, []])[2].append((i, c, term.coef, term.params))
        for tpl, order0, items in groups.values():
            ii = np.array([it[0] for it in items])
            cc = np.array([it[1] for it in items])
            coef = np.array([it[2] for it in items], dtype=float)
            P = np.array([it[3] for it in items], dtype=float).T if items[0][3] else np.zeros((0, len(items)))
            al, ah = tpl.interval_fn(order0 + order)(t0, t1, P)
            al, ah = np.broadcast_to(al, (t0.shape[0], len(items))), np.broadcast_to(ah, (t0.shape[0], len(items)))
            cl, ch = np.minimum(coef * al, coef * ah), np.maximum(coef * al, coef * ah)
            cl, ch = _pad(cl, ch)
            np.add.at(lo, (slice(None), ii, cc), cl)
            np.add.at(hi, (slice(None), ii, cc), ch)
        lo, hi = _pad(lo, hi)
        return np.maximum(np.abs(lo), np.abs(hi))

    def subset(self, index) -> "Formation":
        return Formation([self.agents[i] for i in index])


class FormationTable:
    """h_i(t) and dh_i/dt of M followers served from a table on the grid t_q = t0_s + q dt_s.

    The one mechanism by which a controller that runs at a fixed rate (``tvgf simulate``,
    ``tvgf fly``) avoids evaluating the formulas of :class:`Formation` agent by agent:

    * on a grid point (within 1e-9 dt): the tabulated exact values;
    * between grid points: cubic Hermite interpolation of h with the exact end slopes dh/dt
      (error <= dt^4 max|h^(4)| / 384) and linear interpolation of dh/dt
      (error <= dt^2 max|h^(3)| / 8);
    * outside [t0_s, t0_s + (T - 1) dt_s]: :meth:`lookup` returns None and the caller
      evaluates the exact formulas.

    H, Hd: (T, M, n) arrays of h and dh/dt on the grid (exact, e.g. from :meth:`Formation.h`);
    times in s, h in the units of the state.
    """

    def __init__(self, t0_s: float, dt_s: float, H: np.ndarray, Hd: np.ndarray):
        H, Hd = np.asarray(H, dtype=float), np.asarray(Hd, dtype=float)
        if H.ndim != 3 or H.shape != Hd.shape or len(H) < 2 or not dt_s > 0:
            raise ValueError("FormationTable needs H, Hd of one shape (T >= 2, M, n) and dt_s > 0")
        self.t0_s, self.dt_s, self.H, self.Hd = float(t0_s), float(dt_s), H, Hd
        # Hermite coefficient rows C[q, i] = [h_q, dt hd_q, h_q+1, dt hd_q+1]: h(t) is one (4,) @ (4, n) product
        self._C = np.stack([H[:-1], dt_s * Hd[:-1], H[1:], dt_s * Hd[1:]], axis=2)    # (T-1, M, 4, n)

    @classmethod
    def of(cls, formation: Formation, t0_s: float, dt_s: float, count: int) -> "FormationTable":
        """Tabulate ``formation`` on ``count`` points t0_s + q dt_s (exact formulas on the grid)."""
        times = t0_s + dt_s * np.arange(count)
        return cls(t0_s, dt_s, formation.h(times), formation.hdot(times))

    @property
    def times(self) -> np.ndarray:
        """The grid (T,) in s."""
        return self.t0_s + self.dt_s * np.arange(len(self.H))

    def lookup(self, i: int, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(h_i(t), dh_i/dt(t)) of follower i, both (n,), or None outside the table."""
        x = (t - self.t0_s) / self.dt_s
        q = int(round(x))
        if abs(x - q) <= 1e-9:
            return (self.H[q, i], self.Hd[q, i]) if 0 <= q < len(self.H) else None
        j = int(np.floor(x))
        if j < 0 or j + 1 >= len(self.H):
            return None
        s = x - j
        s2, s3 = s * s, s * s * s
        w = np.array([2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2])   # h00 h10 h01 h11
        return w @ self._C[j, i], self.Hd[j, i] + s * (self.Hd[j + 1, i] - self.Hd[j, i])


def residual_7(dyn: Dynamics, formation: Formation, times: np.ndarray,
               H: np.ndarray | None = None, Hd: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Condition (7): max over ``times`` of ||Bhat (A h_i - dh_i/dt)|| per follower.

    Returns (residual (M,), time of the maximum (M,)). The residual is zero for
    a feasible formation; units are those of dx/dt. H, Hd: h(times), dh/dt(times)
    (T, M, n) if the caller already has them.
    """
    _, Bhat = input_transform(dyn.B)
    H = formation.h(times) if H is None else H                 # (T, M, n)
    Hd = formation.hdot(times) if Hd is None else Hd
    W = Bhat @ dyn.A                                           # Bhat (A h - dh/dt) = W h - Bhat dh/dt
    v = H @ W.T - Hd @ Bhat.T                                  # (T, M, n - m)
    norms = np.sqrt(np.einsum("tmi,tmi->tm", v, v)) if v.shape[2] else np.zeros(H.shape[:2])
    k = np.argmax(norms, axis=0)
    return norms[k, np.arange(formation.M)], np.asarray(times)[k]


def compensation(dyn: Dynamics, h: np.ndarray, hdot: np.ndarray) -> np.ndarray:
    """r_i(t) = -Bbar (A h_i(t) - dh_i/dt) of eq. (8); h, hdot (..., n) -> (..., m)."""
    Bbar, _ = input_transform(dyn.B)
    return -np.einsum("ij,...j->...i", Bbar, np.einsum("ij,...j->...i", dyn.A, h) - hdot)

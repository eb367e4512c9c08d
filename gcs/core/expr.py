"""Safe formulas in time ``t`` for formation vectors h_i(t).

Mission files are untrusted input, so a formula is never handed to ``eval``,
``exec``, ``sympify`` or ``lambdify``. Instead Python's own parser
(:func:`ast.parse` in ``eval`` *mode*, which only builds a syntax tree) reads
the text, a whitelist walker turns the tree into a SymPy expression, SymPy
differentiates it exactly (symbolic, not finite differences), and a second
walker compiles the SymPy tree into nested numpy closures for fast vectorised
evaluation.

Templates: the numbers of a formula are replaced by parameters c0, c1, ... before
SymPy sees it, so ``15*cos(0.4*t + 2*pi*1/3)`` and ``15*cos(0.4*t + 2*pi*2/3)`` share
one template whose derivatives are computed and compiled once; a :class:`Formula` is
a linear combination of template derivatives with their parameter values. A
thousand followers on one polygon cost one symbolic derivative, not a thousand.

Allowed: numbers, the variable ``t`` (seconds), the constants ``pi`` and
``e``, ``+ - * / **`` (and ``^`` as a power), unary minus, parentheses and the
functions ``sin cos tan asin acos atan exp log sqrt sinh cosh tanh abs sign``.
Anything else (names, attributes, calls of other functions, subscripts,
comprehensions, strings, keyword arguments, ...) is refused with
:class:`FormulaError`.
"""
from __future__ import annotations

from gcs.errors import InputError

import ast
from dataclasses import dataclass
from typing import Callable

import numpy as np
import sympy as sp

__all__ = ["FormulaError", "Formula", "parse_formula", "T", "MAX_FORMULA_CHARS", "MAX_FORMULA_NODES",
           "MAX_DERIVATIVE_NODES", "MAX_MISSION_DERIVATIVE_NODES"]

T = sp.Symbol("t", real=True)

_FUNCS = {
    "sin": sp.sin, "cos": sp.cos, "tan": sp.tan,
    "asin": sp.asin, "acos": sp.acos, "atan": sp.atan,
    "exp": sp.exp, "log": sp.log, "sqrt": sp.sqrt,
    "sinh": sp.sinh, "cosh": sp.cosh, "tanh": sp.tanh,
    "abs": sp.Abs, "sign": sp.sign,
}
_CONSTS = {"pi": sp.pi, "e": sp.E}
#: the cost of a formula is bounded at three levels: its text, its syntax tree, and each exact derivative
#: the checks need (estimated before SymPy builds it: a product of k factors has k products of k factors as
#: its derivative, so sizes can square with each order); a mission bounds the sum over its formulas
MAX_FORMULA_CHARS = 2000
MAX_FORMULA_NODES = 500
MAX_DERIVATIVE_NODES = 5000
MAX_MISSION_DERIVATIVE_NODES = 200_000
_MAX_LEN, _MAX_NODES = MAX_FORMULA_CHARS, MAX_FORMULA_NODES


class FormulaError(InputError):
    """A formula that is not in the allowed grammar; the message says why."""


def _number(value) -> sp.Expr:
    """An exact SymPy number for a Python int or float (0.15 -> 3/20, as written)."""
    if isinstance(value, int):
        return sp.Integer(value)
    return sp.Rational(repr(float(value)))


_PARAMS = [sp.Symbol(f"c{i}", real=True) for i in range(_MAX_NODES + 1)]


def _to_sympy(node: ast.AST, params: list[float] | None = None) -> sp.Expr:
    """Whitelisted AST -> SymPy. With ``params`` a list, numbers become symbols c_i and
    their values are appended to it (template mode); otherwise they stay exact numbers."""
    if isinstance(node, ast.Expression):
        return _to_sympy(node.body, params)
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise FormulaError(f"only numbers are allowed as constants, not {node.value!r}")
        if params is not None:
            params.append(float(node.value))
            return _PARAMS[len(params) - 1]
        return _number(node.value)
    if isinstance(node, ast.Name):
        if node.id == "t":
            return T
        if node.id in _CONSTS:
            return _CONSTS[node.id]
        raise FormulaError(f"unknown name '{node.id}' (allowed: t, pi, e)")
    if isinstance(node, ast.UnaryOp):
        if isinstance(node.op, ast.USub):
            return -_to_sympy(node.operand, params)
        if isinstance(node.op, ast.UAdd):
            return _to_sympy(node.operand, params)
        raise FormulaError("only unary + and - are allowed")
    if isinstance(node, ast.BinOp):
        if _const_exponent(node):
            # a constant exponent stays an exact number in the template (part of its key):
            # d/dt t**c1 = c1 t**c1 / t would be 0/0 at t = 0, d/dt t**2 = 2 t is not
            a, b = _to_sympy(node.left, params), _to_sympy(node.right, None)
        else:
            a, b = _to_sympy(node.left, params), _to_sympy(node.right, params)
        op = node.op
        if isinstance(op, ast.Add):
            return a + b
        if isinstance(op, ast.Sub):
            return a - b
        if isinstance(op, ast.Mult):
            return a * b
        if isinstance(op, ast.Div):
            return a / b
        if isinstance(op, (ast.Pow, ast.BitXor)):
            _check_exponent(node.right)
            return a ** b
        raise FormulaError(f"operator {type(op).__name__} is not allowed")
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in _FUNCS:
            name = getattr(node.func, "id", ast.unparse(node.func))
            raise FormulaError(f"function '{name}' is not allowed (allowed: {', '.join(sorted(_FUNCS))})")
        if node.keywords or len(node.args) != 1:
            raise FormulaError(f"function '{node.func.id}' takes exactly one argument")
        return _FUNCS[node.func.id](_to_sympy(node.args[0], params))
    raise FormulaError(f"'{type(node).__name__}' is not allowed in a formula")


def _const_value(node: ast.AST) -> float | None:
    """Float value of a constant sub-expression (numbers, pi, e, + - * / **), None if it has t or calls."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.Name) and node.id in _CONSTS:
        return float(_CONSTS[node.id])
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _const_value(node.operand)
        return None if v is None else (-v if isinstance(node.op, ast.USub) else v)
    if isinstance(node, ast.BinOp):
        a, b = _const_value(node.left), _const_value(node.right)
        if a is None or b is None:
            return None
        try:
            if isinstance(node.op, ast.Add):
                return a + b
            if isinstance(node.op, ast.Sub):
                return a - b
            if isinstance(node.op, ast.Mult):
                return a * b
            if isinstance(node.op, ast.Div):
                return a / b if b != 0 else float("inf")
            if isinstance(node.op, (ast.Pow, ast.BitXor)):
                if abs(b) > 100:
                    return float("inf")
                v = a ** b
                return v if isinstance(v, float) else float("nan")
        except (OverflowError, ZeroDivisionError):
            return float("inf")
    return None


def _const_exponent(node: ast.AST) -> bool:
    """True for a power ``base ** exponent`` whose exponent is a constant sub-expression."""
    return (isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Pow, ast.BitXor))
            and _const_value(node.right) is not None)


def _check_exponent(node: ast.AST) -> None:
    """Refuse exponents of magnitude > 100 (also negative ones, ``t**(10*100)`` and towers ``9**9**9``)."""
    v = _const_value(node)
    if v is not None and not abs(v) <= 100:
        raise FormulaError("exponent larger than 100 is not allowed")


# --- compile a SymPy tree into numpy closures (no exec) -----------------------------
_NP_FUNCS: dict[type, Callable] = {
    sp.sin: np.sin, sp.cos: np.cos, sp.tan: np.tan,
    sp.asin: np.arcsin, sp.acos: np.arccos, sp.atan: np.arctan,
    sp.exp: np.exp, sp.log: np.log,
    sp.sinh: np.sinh, sp.cosh: np.cosh, sp.tanh: np.tanh,
    sp.Abs: np.abs, sp.sign: np.sign,
}


def _compile(expr: sp.Expr) -> Callable[[np.ndarray, tuple], np.ndarray]:
    """SymPy tree -> nested numpy closures f(t, c) (c: the template's parameter values)."""
    if expr == T:
        return lambda t, c: t
    if isinstance(expr, sp.Symbol) and expr.name.startswith("c"):
        i = int(expr.name[1:])
        return lambda t, c: c[i]
    if expr.is_number:
        v = float(expr)
        return lambda t, c: v
    if isinstance(expr, (sp.Add, sp.Mul)):
        # t-free arguments first: they combine at the size of the parameters, not of t
        args = sorted(expr.args, key=lambda a: T in a.free_symbols)
        expr = expr.func(*args, evaluate=False)
    if isinstance(expr, sp.Add):
        parts = [_compile(a) for a in expr.args]
        def f_add(t, c, parts=parts):
            out = parts[0](t, c)
            for p in parts[1:]:
                out = out + p(t, c)
            return out
        return f_add
    if isinstance(expr, sp.Mul):
        parts = [_compile(a) for a in expr.args]
        def f_mul(t, c, parts=parts):
            out = parts[0](t, c)
            for p in parts[1:]:
                out = out * p(t, c)
            return out
        return f_mul
    if isinstance(expr, sp.Pow):
        base, ex = _compile(expr.args[0]), expr.args[1]
        if ex.is_number:
            k = float(ex)
            if k == 0.5:
                return lambda t, c: np.sqrt(base(t, c))
            if k == -1.0:
                return lambda t, c: 1.0 / base(t, c)
            if k == 2.0:
                return lambda t, c: base(t, c) ** 2
            return lambda t, c: np.power(base(t, c), k)
        exf = _compile(ex)
        return lambda t, c: np.power(base(t, c), exf(t, c))
    for cls, fn in _NP_FUNCS.items():
        if isinstance(expr, cls):
            arg = _compile(expr.args[0])
            return lambda t, c, fn=fn, arg=arg: fn(arg(t, c))
    if isinstance(expr, (sp.DiracDelta, sp.Heaviside)) or expr.has(sp.DiracDelta):
        # derivatives of sign/abs at isolated points: zero almost everywhere
        return lambda t, c: 0.0
    raise FormulaError(f"cannot evaluate '{expr}'")


class Template:
    """A formula shape: a SymPy expression in t and parameters c0..c(k-1), with its
    derivatives (computed and compiled once, on demand)."""

    _registry: dict[str, "Template"] = {}

    def __init__(self, key: str, expr: sp.Expr):
        self.key, self.expr = key, expr
        self._deriv: dict[int, sp.Expr] = {0: expr}
        self._fn: dict[int, Callable] = {}

    @classmethod
    def get(cls, key: str, build: Callable[[], sp.Expr]) -> "Template":
        tpl = cls._registry.get(key)
        if tpl is None:
            tpl = cls._registry[key] = Template(key, build())
        return tpl

    def derivative_expr(self, k: int) -> sp.Expr:
        """The exact k-th derivative; refused (:class:`FormulaError`) when its estimated size exceeds
        MAX_DERIVATIVE_NODES, before SymPy spends the time to build it."""
        if k not in self._deriv:
            prev = self.derivative_expr(k - 1)
            est = derivative_size_estimate(prev)
            if est > MAX_DERIVATIVE_NODES:
                raise FormulaError(f"formula too costly: its derivative of order {k} (the checks need it) would have "
                                   f"about {est:,} terms, above the limit of {MAX_DERIVATIVE_NODES:,}; simplify it")
            self._deriv[k] = sp.diff(prev, T)
        return self._deriv[k]

    def derivative_size(self, k: int) -> int:
        """Nodes of the k-th derivative's SymPy tree (computing it if needed)."""
        sizes = self.__dict__.setdefault("_sizes", {})
        if k not in sizes:
            sizes[k] = expr_size(self.derivative_expr(k))
        return sizes[k]

    def fn(self, k: int) -> Callable:
        f = self._fn.get(k)
        if f is None:
            f = self._fn[k] = _compile(self.derivative_expr(k))
        return f


def expr_size(e: sp.Expr) -> int:
    """Nodes of a SymPy tree (shared sub-trees counted every time they occur, as they are evaluated)."""
    return sum(1 for _ in sp.preorder_traversal(e))


def derivative_size_estimate(e: sp.Expr) -> int:
    """An estimate (from above, up to SymPy's own simplifications) of the nodes of d e / dt, in one pass
    over e: sums differentiate term by term, a product of k factors gives k products (Leibniz), a
    function f(a) gives f'(a) da, a power b**x gives x b**(x-1) db (plus the log term if x depends on t)."""
    size: dict = {}
    dsize: dict = {}

    def sz(x) -> int:
        v = size.get(x)
        if v is None:
            v = size[x] = 1 + sum(sz(a) for a in x.args)
        return v

    def dz(x) -> int:
        v = dsize.get(x)
        if v is not None:
            return v
        if x == T:
            v = 1
        elif not x.has(T):
            v = 0
        elif isinstance(x, sp.Add):
            v = 1 + sum(dz(a) for a in x.args)
        elif isinstance(x, sp.Mul):
            tot = sum(sz(a) for a in x.args)
            v = 1 + sum(dz(a) + 1 + tot - sz(a) for a in x.args if a.has(T))
        elif isinstance(x, sp.Pow):
            b, ex = x.args
            v = 4 + sz(b) + sz(ex) + dz(b)
            if ex.has(T):
                v += 4 + sz(x) + dz(ex) + sz(b)
        else:                                  # f(a): f'(a) has a few nodes more than a (tan: 1 + tan(a)**2)
            v = 1 + sum(2 * sz(a) + 6 + dz(a) for a in x.args)
        dsize[x] = v
        return v

    return dz(e)


@dataclass(frozen=True)
class Term:
    """coef * (d^order/dt^order) template(t; params)."""

    coef: float
    template: Template
    order: int
    params: tuple[float, ...]


@dataclass(frozen=True)
class Formula:
    """A scalar function of time f(t) (t in s) with exact derivatives.

    Internally a sum of :class:`Term`. ``value(t)`` accepts a float or an array of
    times and returns the same shape; ``derivative(k)`` is the exact k-th derivative;
    ``expr`` is the SymPy expression (built on demand, for display and tests).
    """

    terms: tuple[Term, ...]
    text: str = ""

    def value(self, t):
        t_arr = np.asarray(t, dtype=float)
        out = np.zeros(t_arr.shape)
        for term in self.terms:
            out = out + term.coef * term.template.fn(term.order)(t_arr, term.params)
        return out

    def derivative(self, k: int = 1) -> "Formula":
        return Formula(tuple(Term(x.coef, x.template, x.order + k, x.params) for x in self.terms))

    @staticmethod
    def combine(parts) -> "Formula":
        """sum of coef * d^k/dt^k formula over ``parts`` = [(coef, Formula, k), ...]."""
        terms = []
        for coef, f, k in parts:
            if coef == 0:
                continue
            terms += [Term(coef * x.coef, x.template, x.order + k, x.params) for x in f.terms]
        return Formula(tuple(terms))

    @property
    def expr(self) -> sp.Expr:
        out = sp.Integer(0)
        for x in self.terms:
            sub = {_PARAMS[i]: _number(v) for i, v in enumerate(x.params)}
            out += _number(x.coef) * x.template.derivative_expr(x.order).xreplace(sub)
        return out

    @property
    def is_constant(self) -> bool:
        return all(T not in x.template.derivative_expr(x.order).free_symbols for x in self.terms)

    def __str__(self) -> str:
        return self.text or str(self.expr)


def parse_formula(text) -> Formula:
    """Parse a formula in ``t`` (a string, int or float) into a :class:`Formula`.

    Raises :class:`FormulaError` with a one-line reason when the text is not
    in the allowed grammar.
    """
    if isinstance(text, bool):
        raise FormulaError("expected a number or a formula in t, not a boolean")
    if isinstance(text, (int, float)):
        if not np.isfinite(text):
            raise FormulaError("number is not finite")
        text = repr(float(text))
    if not isinstance(text, str):
        raise FormulaError(f"expected a number or a formula string, got {type(text).__name__}")
    if len(text) > MAX_FORMULA_CHARS:
        raise FormulaError(f"formula longer than the limit of {MAX_FORMULA_CHARS} characters")
    # ``^`` is a power with the precedence of ``**`` (Python's ``^`` is XOR and binds looser than
    # ``+``: ``3*t^2 - 1`` would parse as ``(3*t) ^ (2 - 1)``); formulas hold no strings, so a
    # textual replacement is exact
    try:
        tree = ast.parse(text.strip().replace("^", "**"), mode="eval")
    except SyntaxError as exc:
        raise FormulaError(f"syntax error in formula {text!r}: {exc.msg}") from None
    # an expression has at most 2 syntax nodes per character plus the root ('t' is Expression,
    # Name, Load); with a 2x margin only texts longer than _MAX_NODES / 4 are walked and counted
    if 4 * len(text) + 1 > _MAX_NODES and sum(1 for _ in ast.walk(tree)) > _MAX_NODES:
        raise FormulaError(f"formula has more than the limit of {MAX_FORMULA_NODES} syntax nodes")
    params: list[float] = []
    key = _shape_key(tree)
    tpl = Template._registry.get(key)
    if tpl is None:
        tpl = Template.get(key, lambda: _to_sympy(tree, params))
    values = _constants(tree)
    if params and params != values:
        raise FormulaError("internal: parameter order mismatch")
    return Formula((Term(1.0, tpl, 0, tuple(values)),), text=text)


def _constants(node: ast.AST) -> list[float]:
    """The numbers of a whitelisted tree in the order _to_sympy meets them (depth first)."""
    if isinstance(node, ast.Expression):
        return _constants(node.body)
    if isinstance(node, ast.Constant):
        return [float(node.value)]
    if isinstance(node, ast.UnaryOp):
        return _constants(node.operand)
    if isinstance(node, ast.BinOp):
        if isinstance(node.op, (ast.Pow, ast.BitXor)):
            _check_exponent(node.right)
            if _const_exponent(node):
                return _constants(node.left)
        return _constants(node.left) + _constants(node.right)
    if isinstance(node, ast.Call):
        return _constants(node.args[0])
    return []


def _shape_key(node: ast.AST) -> str:
    """The template key of a whitelisted tree: its structure with every number written as 0,
    except inside constant exponents (those stay part of the template, see :func:`_to_sympy`).
    One recursive pass, no copy; two formulas share a template exactly when their keys agree."""
    if isinstance(node, ast.Expression):
        return _shape_key(node.body)
    if isinstance(node, ast.Constant):
        if isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
            return "0"
        return "?" + repr(node.value)
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.UnaryOp):
        return f"({type(node.op).__name__} {_shape_key(node.operand)})"
    if isinstance(node, ast.BinOp):
        right = ("=" + ast.dump(node.right)) if _const_exponent(node) else _shape_key(node.right)
        return f"({type(node.op).__name__} {_shape_key(node.left)} {right})"
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and not node.keywords:
        return f"({node.func.id} " + " ".join(_shape_key(a) for a in node.args) + ")"
    return "?" + ast.dump(node)       # not in the grammar: _to_sympy refuses it with the reason


# --- interval arithmetic (sound enclosures over time windows) ----------------------------
#
# The certified minima (gcs.core.separation) need sup |f''(t)| of formation formulas over a time
# window [t0, t1]. A second compiler turns the SymPy tree into closures g(lo, hi, c) -> (lo, hi)
# that evaluate the natural interval extension, vectorised over windows: every elementary
# operation maps an enclosure of its arguments to an enclosure of its result, widened outward
# by a few ulps (_pad) to cover rounding of numpy's functions (which are accurate to ~1 ulp).
# An enclosure may be loose (the dependency problem); it is never too small.

_EPS = 8.0 * np.finfo(float).eps
_TINY = 1e-300


def _pad(lo, hi):
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    return lo - _EPS * np.abs(lo) - _TINY, hi + _EPS * np.abs(hi) + _TINY


def _imul(a, b):
    (al, ah), (bl, bh) = a, b
    with np.errstate(invalid="ignore"):
        c = np.stack(np.broadcast_arrays(al * bl, al * bh, ah * bl, ah * bh))
        nan = np.isnan(c).any(axis=0)                # 0 * inf: unbounded
    return _pad(np.where(nan, -np.inf, c.min(axis=0)), np.where(nan, np.inf, c.max(axis=0)))


def _irecip(a):
    lo, hi = a
    zero = (lo <= 0) & (hi >= 0)
    with np.errstate(divide="ignore"):
        rl, rh = 1.0 / hi, 1.0 / lo
    return _pad(np.where(zero, -np.inf, rl), np.where(zero, np.inf, rh))


def _ipow_int(a, k: int):
    lo, hi = a
    if k == 0:
        return np.ones_like(lo), np.ones_like(hi)
    if k < 0:
        return _irecip(_ipow_int(a, -k))
    pl, ph = lo ** k, hi ** k
    if k % 2:
        return _pad(pl, ph)
    mx = np.maximum(pl, ph)
    mn = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(pl, ph))
    return _pad(mn, mx)


def _imono(fn, a, domain=(-np.inf, np.inf)):
    """Enclosure of a non-decreasing function on its domain (arguments clipped into it; an argument
    interval reaching outside the domain is a caller's error that we make unbounded)."""
    lo, hi = a
    bad = (lo < domain[0]) | (hi > domain[1])
    with np.errstate(all="ignore"):
        rl, rh = fn(np.clip(lo, *domain)), fn(np.clip(hi, *domain))
    return _pad(np.where(bad, -np.inf, rl), np.where(bad, np.inf, rh))


def _isin(a, shift=0.0):
    """sin over [lo, hi] + shift: endpoint values, and +-1 if a maximum (pi/2 + 2k pi) or a minimum
    (-pi/2 + 2k pi) lies inside."""
    lo, hi = a[0] + shift, a[1] + shift
    wide = ~(hi - lo < 2 * np.pi)
    with np.errstate(invalid="ignore"):
        sl, sh = np.sin(lo), np.sin(hi)
        kmax = np.floor((hi - np.pi / 2) / (2 * np.pi))
        kmin = np.floor((hi + np.pi / 2) / (2 * np.pi))
    has_max = np.pi / 2 + 2 * np.pi * kmax >= lo
    has_min = -np.pi / 2 + 2 * np.pi * kmin >= lo
    rl = np.where(has_min | wide, -1.0, np.minimum(sl, sh))
    rh = np.where(has_max | wide, 1.0, np.maximum(sl, sh))
    rl, rh = _pad(rl, rh)
    return np.maximum(rl, -1.0), np.minimum(rh, 1.0)


def _itan(a):
    lo, hi = a
    k = np.floor((lo + np.pi / 2) / np.pi)
    pole = (np.pi / 2 + k * np.pi <= hi) | ~(hi - lo < np.pi)
    rl, rh = _imono(np.tan, (lo, hi))
    return np.where(pole, -np.inf, rl), np.where(pole, np.inf, rh)


def _icosh(a):
    lo, hi = a
    cl, ch = np.cosh(lo), np.cosh(hi)
    mn = np.where((lo <= 0) & (hi >= 0), 1.0, np.minimum(cl, ch))
    return _pad(mn, np.maximum(cl, ch))


def _iabs(a):
    lo, hi = a
    mn = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(np.abs(lo), np.abs(hi)))
    return mn, np.maximum(np.abs(lo), np.abs(hi))


_I_FUNCS: dict[type, Callable] = {
    sp.sin: _isin, sp.cos: lambda a: _isin(a, np.pi / 2), sp.tan: _itan,
    sp.asin: lambda a: _imono(np.arcsin, a, (-1.0, 1.0)),
    sp.acos: lambda a: (lambda r: (-r[1] + np.pi / 2, -r[0] + np.pi / 2))(_imono(np.arcsin, a, (-1.0, 1.0))),
    sp.atan: lambda a: _imono(np.arctan, a),
    sp.exp: lambda a: _imono(np.exp, a), sp.log: lambda a: _imono(np.log, a, (0.0, np.inf)),
    sp.sinh: lambda a: _imono(np.sinh, a), sp.cosh: _icosh, sp.tanh: lambda a: _imono(np.tanh, a),
    sp.Abs: _iabs, sp.sign: lambda a: _imono(np.sign, a),
}


def _compile_interval(expr: sp.Expr) -> Callable:
    """SymPy tree -> g(lo, hi, c) -> (lo, hi), an enclosure of the expression for t in [lo, hi]."""
    if expr == T:
        return lambda lo, hi, c: (lo, hi)
    if isinstance(expr, sp.Symbol) and expr.name.startswith("c"):
        i = int(expr.name[1:])
        return lambda lo, hi, c: (c[i], c[i])
    if expr.is_number:
        v = float(expr)
        return lambda lo, hi, c: _pad(v, v)
    if isinstance(expr, sp.Add):
        parts = [_compile_interval(a) for a in expr.args]

        def g_add(lo, hi, c, parts=parts):
            rl, rh = parts[0](lo, hi, c)
            for p in parts[1:]:
                al, ah = p(lo, hi, c)
                rl, rh = _pad(rl + al, rh + ah)
            return rl, rh
        return g_add
    if isinstance(expr, sp.Mul):
        parts = [_compile_interval(a) for a in expr.args]

        def g_mul(lo, hi, c, parts=parts):
            r = parts[0](lo, hi, c)
            for p in parts[1:]:
                r = _imul(r, p(lo, hi, c))
            return r
        return g_mul
    if isinstance(expr, sp.Pow):
        base, ex = _compile_interval(expr.args[0]), expr.args[1]
        if ex.is_number and float(ex) == int(float(ex)):
            k = int(float(ex))
            return lambda lo, hi, c: _ipow_int(base(lo, hi, c), k)
        if ex.is_number:
            k = float(ex)
            # x**k for non-integer k needs x >= 0 (x > 0 for k < 0): exp(k log x)
            def g_pow(lo, hi, c):
                bl, bh = base(lo, hi, c)
                r = _imono(lambda x: np.power(x, abs(k)), (bl, bh), (0.0, np.inf))
                return _irecip(r) if k < 0 else r
            return g_pow
        exf = _compile_interval(ex)
        return lambda lo, hi, c: _I_FUNCS[sp.exp](_imul(exf(lo, hi, c), _I_FUNCS[sp.log](base(lo, hi, c))))
    for cls, fn in _I_FUNCS.items():
        if isinstance(expr, cls):
            arg = _compile_interval(expr.args[0])
            return lambda lo, hi, c, fn=fn, arg=arg: fn(arg(lo, hi, c))
    if isinstance(expr, (sp.DiracDelta, sp.Heaviside)) or expr.has(sp.DiracDelta):
        # derivatives of sign/abs: a jump, no finite bound over a window that may contain it
        return lambda lo, hi, c: (np.full(np.shape(lo), -np.inf), np.full(np.shape(lo), np.inf))
    raise FormulaError(f"cannot bound '{expr}'")


def _template_interval(self: Template, k: int) -> Callable:
    """The interval enclosure of the template's k-th derivative, compiled once."""
    cache = self.__dict__.setdefault("_ifn", {})
    f = cache.get(k)
    if f is None:
        f = cache[k] = _compile_interval(self.derivative_expr(k))
    return f


Template.interval_fn = _template_interval


def formula_enclosure(f: Formula, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """An enclosure [a, b] of f(t) for every t in [lo, hi] (arrays of window ends); sound, maybe loose."""
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    rl, rh = np.zeros(lo.shape), np.zeros(lo.shape)
    for term in f.terms:
        al, ah = term.template.interval_fn(term.order)(lo, hi, term.params)
        al, ah = _imul((np.broadcast_to(al, lo.shape), np.broadcast_to(ah, lo.shape)), (term.coef, term.coef))
        rl, rh = _pad(rl + al, rh + ah)
    return rl, rh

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

__all__ = ["FormulaError", "Formula", "parse_formula", "T"]

T = sp.Symbol("t", real=True)

_FUNCS = {
    "sin": sp.sin, "cos": sp.cos, "tan": sp.tan,
    "asin": sp.asin, "acos": sp.acos, "atan": sp.atan,
    "exp": sp.exp, "log": sp.log, "sqrt": sp.sqrt,
    "sinh": sp.sinh, "cosh": sp.cosh, "tanh": sp.tanh,
    "abs": sp.Abs, "sign": sp.sign,
}
_CONSTS = {"pi": sp.pi, "e": sp.E}
_MAX_LEN = 2000
_MAX_NODES = 500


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
        if k not in self._deriv:
            self._deriv[k] = sp.diff(self.derivative_expr(k - 1), T)
        return self._deriv[k]

    def fn(self, k: int) -> Callable:
        f = self._fn.get(k)
        if f is None:
            f = self._fn[k] = _compile(self.derivative_expr(k))
        return f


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
    if len(text) > _MAX_LEN:
        raise FormulaError(f"formula longer than {_MAX_LEN} characters")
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
        raise FormulaError(f"formula has more than {_MAX_NODES} syntax nodes")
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

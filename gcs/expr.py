"""Safe formulas in time ``t`` for formation vectors h_i(t).

Mission files are untrusted input, so a formula is never handed to ``eval``,
``exec``, ``sympify`` or ``lambdify``. Instead Python's own parser
(:func:`ast.parse` in ``eval`` *mode*, which only builds a syntax tree) reads
the text, a whitelist walker turns the tree into a SymPy expression, SymPy
differentiates it exactly (symbolic, not finite differences), and a second
walker compiles the SymPy tree into nested numpy closures for fast vectorised
evaluation.

Allowed: numbers, the variable ``t`` (seconds), the constants ``pi`` and
``e``, ``+ - * / **`` (and ``^`` as a power), unary minus, parentheses and the
functions ``sin cos tan asin acos atan exp log sqrt sinh cosh tanh abs sign``.
Anything else (names, attributes, calls of other functions, subscripts,
comprehensions, strings, keyword arguments, ...) is refused with
:class:`FormulaError`.
"""
from __future__ import annotations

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


class FormulaError(ValueError):
    """A formula that is not in the allowed grammar; the message says why."""


def _number(value) -> sp.Expr:
    """An exact SymPy number for a Python int or float (0.15 -> 3/20, as written)."""
    if isinstance(value, int):
        return sp.Integer(value)
    return sp.Rational(repr(float(value)))


def _to_sympy(node: ast.AST) -> sp.Expr:
    if isinstance(node, ast.Expression):
        return _to_sympy(node.body)
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise FormulaError(f"only numbers are allowed as constants, not {node.value!r}")
        return _number(node.value)
    if isinstance(node, ast.Name):
        if node.id == "t":
            return T
        if node.id in _CONSTS:
            return _CONSTS[node.id]
        raise FormulaError(f"unknown name '{node.id}' (allowed: t, pi, e)")
    if isinstance(node, ast.UnaryOp):
        if isinstance(node.op, ast.USub):
            return -_to_sympy(node.operand)
        if isinstance(node.op, ast.UAdd):
            return _to_sympy(node.operand)
        raise FormulaError("only unary + and - are allowed")
    if isinstance(node, ast.BinOp):
        a, b = _to_sympy(node.left), _to_sympy(node.right)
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
            if b.is_number and abs(float(b)) > 100:
                raise FormulaError("exponent larger than 100 is not allowed")
            return a ** b
        raise FormulaError(f"operator {type(op).__name__} is not allowed")
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in _FUNCS:
            name = getattr(node.func, "id", ast.unparse(node.func))
            raise FormulaError(f"function '{name}' is not allowed (allowed: {', '.join(sorted(_FUNCS))})")
        if node.keywords or len(node.args) != 1:
            raise FormulaError(f"function '{node.func.id}' takes exactly one argument")
        return _FUNCS[node.func.id](_to_sympy(node.args[0]))
    raise FormulaError(f"'{type(node).__name__}' is not allowed in a formula")


# --- compile a SymPy tree into numpy closures (no exec) -----------------------------
_NP_FUNCS: dict[type, Callable] = {
    sp.sin: np.sin, sp.cos: np.cos, sp.tan: np.tan,
    sp.asin: np.arcsin, sp.acos: np.arccos, sp.atan: np.arctan,
    sp.exp: np.exp, sp.log: np.log,
    sp.sinh: np.sinh, sp.cosh: np.cosh, sp.tanh: np.tanh,
    sp.Abs: np.abs, sp.sign: np.sign,
}


def _compile(expr: sp.Expr) -> Callable[[np.ndarray], np.ndarray]:
    if expr == T:
        return lambda t: t
    if expr.is_number:
        c = float(expr)
        return lambda t: np.full(np.shape(t), c)
    if isinstance(expr, sp.Add):
        parts = [_compile(a) for a in expr.args]
        def f_add(t, parts=parts):
            out = parts[0](t)
            for p in parts[1:]:
                out = out + p(t)
            return out
        return f_add
    if isinstance(expr, sp.Mul):
        parts = [_compile(a) for a in expr.args]
        def f_mul(t, parts=parts):
            out = parts[0](t)
            for p in parts[1:]:
                out = out * p(t)
            return out
        return f_mul
    if isinstance(expr, sp.Pow):
        base, ex = _compile(expr.args[0]), expr.args[1]
        if ex.is_number:
            k = float(ex)
            if k == 0.5:
                return lambda t: np.sqrt(base(t))
            return lambda t: np.power(base(t), k)
        exf = _compile(ex)
        return lambda t: np.power(base(t), exf(t))
    if isinstance(expr, sp.Heaviside):
        arg = _compile(expr.args[0])
        return lambda t: np.heaviside(arg(t), 0.5)
    for cls, fn in _NP_FUNCS.items():
        if isinstance(expr, cls):
            arg = _compile(expr.args[0])
            return lambda t, fn=fn, arg=arg: fn(arg(t))
    if isinstance(expr, sp.DiracDelta):
        # derivative of sign/abs at an isolated point: zero almost everywhere
        return lambda t: np.zeros(np.shape(t))
    raise FormulaError(f"cannot evaluate '{expr}'")


@dataclass(frozen=True)
class Formula:
    """A scalar function of time f(t) and its exact derivatives.

    ``value(t)`` accepts a float or an array of times (seconds) and returns the
    same shape. ``derivative(k)`` is the exact k-th derivative as a new Formula.
    """

    text: str
    expr: sp.Expr

    @property
    def _fn(self) -> Callable[[np.ndarray], np.ndarray]:
        fn = _COMPILED.get(self.expr)
        if fn is None:
            fn = _compile(self.expr)
            _COMPILED[self.expr] = fn
        return fn

    def value(self, t):
        t_arr = np.asarray(t, dtype=float)
        return self._fn(t_arr)

    def derivative(self, k: int = 1) -> "Formula":
        d = sp.diff(self.expr, T, k) if k else self.expr
        return Formula(text=f"d^{k}/dt^{k}({self.text})", expr=d)

    @property
    def is_constant(self) -> bool:
        return T not in self.expr.free_symbols


_COMPILED: dict[sp.Expr, Callable] = {}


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
        return Formula(text=repr(text), expr=_number(text))
    if not isinstance(text, str):
        raise FormulaError(f"expected a number or a formula string, got {type(text).__name__}")
    if len(text) > _MAX_LEN:
        raise FormulaError(f"formula longer than {_MAX_LEN} characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise FormulaError(f"syntax error in formula {text!r}: {exc.msg}") from None
    if sum(1 for _ in ast.walk(tree)) > _MAX_NODES:
        raise FormulaError(f"formula has more than {_MAX_NODES} syntax nodes")
    expr = _to_sympy(tree)
    return Formula(text=text, expr=expr)

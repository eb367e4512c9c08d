"""gcs.core.expr: safe formulas, exact derivatives, templates, refusals."""
import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings, strategies as st

from gcs.core.expr import T, Formula, FormulaError, parse_formula

TS = np.linspace(-3.0, 7.0, 41)


@pytest.mark.parametrize("text, f, df, d2f", [
    ("15*sin(t)", lambda t: 15 * np.sin(t), lambda t: 15 * np.cos(t), lambda t: -15 * np.sin(t)),
    ("3*t^2 - 2*t + 1", lambda t: 3 * t**2 - 2 * t + 1, lambda t: 6 * t - 2, lambda t: 6 + 0 * t),
    ("exp(-0.5*t)*cos(2*t)", lambda t: np.exp(-0.5 * t) * np.cos(2 * t),
     lambda t: np.exp(-0.5 * t) * (-0.5 * np.cos(2 * t) - 2 * np.sin(2 * t)),
     lambda t: np.exp(-0.5 * t) * (0.25 * np.cos(2 * t) + 2 * np.sin(2 * t) - 4 * np.cos(2 * t))),
    ("t - 4*(1 - exp(-t/4))", lambda t: t - 4 * (1 - np.exp(-t / 4)), lambda t: 1 - np.exp(-t / 4),
     lambda t: np.exp(-t / 4) / 4),
    ("tanh(t) + atan(t)", lambda t: np.tanh(t) + np.arctan(t), lambda t: 1 - np.tanh(t)**2 + 1 / (1 + t**2),
     lambda t: -2 * np.tanh(t) * (1 - np.tanh(t)**2) - 2 * t / (1 + t**2)**2),
    ("sqrt(1 + t^2)", lambda t: np.sqrt(1 + t**2), lambda t: t / np.sqrt(1 + t**2),
     lambda t: (1 + t**2) ** -1.5),
    ("2*pi + e", lambda t: 2 * np.pi + np.e + 0 * t, lambda t: 0 * t, lambda t: 0 * t),
    ("-15*sin(t + 2*pi/3)", lambda t: -15 * np.sin(t + 2 * np.pi / 3), lambda t: -15 * np.cos(t + 2 * np.pi / 3),
     lambda t: 15 * np.sin(t + 2 * np.pi / 3)),
])
def test_values_and_exact_derivatives(text, f, df, d2f):
    F = parse_formula(text)
    np.testing.assert_allclose(F.value(TS), f(TS), rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(F.derivative(1).value(TS), df(TS), rtol=1e-12, atol=1e-11)
    np.testing.assert_allclose(F.derivative(2).value(TS), d2f(TS), rtol=1e-12, atol=1e-11)
    # derivative(2) is the derivative of the derivative
    np.testing.assert_allclose(F.derivative(1).derivative(1).value(TS), F.derivative(2).value(TS), rtol=0, atol=0)


def test_derivative_is_symbolic_exact():
    F = parse_formula("t^3*sin(2*t)")
    expected = sp.diff(T**3 * sp.sin(2 * T), T)
    assert sp.simplify(F.derivative(1).expr - expected) == 0
    # numbers stay exact rationals (0.15 -> 3/20)
    assert sp.simplify(parse_formula("0.15*t").expr - sp.Rational(3, 20) * T) == 0


def test_scalar_and_array_shapes_and_numbers():
    F = parse_formula("2*t")
    assert np.shape(F.value(1.0)) == ()
    assert F.value(np.zeros((2, 3))).shape == (2, 3)
    assert float(parse_formula(4).value(9.0)) == 4.0
    assert float(parse_formula(-2.5).value(0.0)) == -2.5
    assert parse_formula(3).is_constant and not parse_formula("t").is_constant
    assert float(parse_formula(3).derivative(1).value(2.0)) == 0.0


def test_templates_shared_across_constants_values_correct():
    texts = [f"15*cos(0.4*t + 2*pi*{i}/3)" for i in range(3)]
    Fs = [parse_formula(s) for s in texts]
    tpl = {id(F.terms[0].template) for F in Fs}
    assert len(tpl) == 1, "same shape, different numbers: one template"
    for i, F in enumerate(Fs):
        np.testing.assert_allclose(F.value(TS), 15 * np.cos(0.4 * TS + 2 * np.pi * i / 3), rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(F.derivative(1).value(TS), -6 * np.sin(0.4 * TS + 2 * np.pi * i / 3),
                                   rtol=1e-12, atol=1e-12)
    # a different shape is a different template
    G = parse_formula("15*sin(0.4*t + 2*pi*1/3)")
    assert id(G.terms[0].template) not in tpl
    # the first-parsed template does not leak its constants into later formulas
    H = parse_formula("7*cos(0.1*t + 2*pi*5/3)")
    assert id(H.terms[0].template) in tpl
    np.testing.assert_allclose(H.value(TS), 7 * np.cos(0.1 * TS + 2 * np.pi * 5 / 3), rtol=1e-13, atol=1e-12)


def test_combine_is_linear_combination_of_derivatives():
    a, b = parse_formula("sin(3*t)"), parse_formula("t^2")
    C = Formula.combine([(2.0, a, 0), (-1.5, b, 1), (0.0, a, 2), (0.5, a, 1)])
    np.testing.assert_allclose(C.value(TS), 2 * np.sin(3 * TS) - 3 * TS + 1.5 * np.cos(3 * TS), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("text", [
    "__import__('os')",
    "os.system('x')",
    "t.real",
    "sin.__call__(t)",
    "().__class__",
    "().__class__.__bases__[0].__subclasses__()",
    "t[0]",
    "(lambda: 1)()",
    "lambda t: t",
    "[x for x in (1, 2)]",
    "{t: 1}",
    "'abc'",
    "b'x'",
    "x",
    "foo(t)",
    "eval('1')",
    "exec('1')",
    "open('/etc/passwd')",
    "sin(x=t)",
    "sin(t, t)",
    "sin()",
    "t**1000",
    "2**1000",
    "t**-1000",
    "t**(10*100)",
    "9**9**9",
    "t ^ 101",
    "t" + "+t" * 1000,
    "1+" * 300 + "1",
    "t if t else 1",
    "t < 1",
    "t // 2",
    "t % 2",
    "not t",
    "True",
    "None",
    "1 +",
    "",
    "t; import os",
    "(t := 3)",
    "f'{t}'",
    "...",
])
def test_refused(text):
    with pytest.raises(FormulaError):
        parse_formula(text)


def test_refused_non_strings():
    for v in (True, None, [1, 2], {"a": 1}, float("nan"), float("inf")):
        with pytest.raises(FormulaError):
            parse_formula(v)


def test_length_limit_message():
    with pytest.raises(FormulaError, match="longer than"):
        parse_formula("t" + " " * 2001)


# --------------------------------------------------------------------- property test
_FUN = {"sin": (np.sin, np.cos), "cos": (np.cos, lambda x: -np.sin(x)), "exp": (np.exp, np.exp)}
coef = st.floats(-5, 5, allow_nan=False).map(lambda v: round(v, 3))
term = st.tuples(coef, st.integers(0, 3), st.sampled_from(sorted(_FUN)),
                 st.floats(-2, 2).map(lambda v: round(v, 3)), st.floats(-3, 3).map(lambda v: round(v, 3)))


@settings(max_examples=50, deadline=None)
@given(st.lists(term, min_size=1, max_size=4), st.lists(st.floats(-2, 2), min_size=1, max_size=5))
def test_random_combos_vs_numpy(terms, tlist):
    """sum c t^k f(a t + b): value vs numpy, exact derivative vs the closed form and vs a
    central difference. With |t| <= 2, |a| <= 2 the third derivative of each term is at most
    ~ 5 * (3*2^2*... ) e^4 < 1e4, so the O(h^2 f''') error of a central difference with
    h = 1e-5 is < 1e-6, and rounding adds ~ eps |f| / h < 1e-8: tolerance 1e-5 (abs+rel)."""
    text = " + ".join(f"({c})*t^{k}*{fn}(({a})*t + ({b}))" for c, k, fn, a, b in terms)
    F = parse_formula(text)
    t = np.array(tlist)

    def direct(t):
        return sum(c * t**k * _FUN[fn][0](a * t + b) for c, k, fn, a, b in terms)

    def ddirect(t):
        return sum(c * (k * t**(k - 1) if k else 0 * t) * _FUN[fn][0](a * t + b)
                   + c * t**k * a * _FUN[fn][1](a * t + b) for c, k, fn, a, b in terms)

    np.testing.assert_allclose(F.value(t), direct(t), rtol=1e-12, atol=1e-11)
    dF = F.derivative(1).value(t)
    np.testing.assert_allclose(dF, ddirect(t), rtol=1e-11, atol=1e-10)
    h = 1e-5
    cd = (F.value(t + h) - F.value(t - h)) / (2 * h)
    np.testing.assert_allclose(dF, cd, rtol=1e-5, atol=1e-5)


def test_caret_is_power_with_power_precedence():
    """``^`` is documented as a power: it must bind like ``**`` (Python's ``^`` is XOR, looser than +)."""
    t = np.array([-2.0, 0.5, 3.0])
    np.testing.assert_allclose(parse_formula("3*t^2 - 2*t + 1").value(t), 3 * t**2 - 2 * t + 1, rtol=1e-14)
    np.testing.assert_allclose(parse_formula("-t^2").value(t), -t**2, rtol=1e-14)
    assert float(parse_formula("2^3^2").value(0.0)) == 512.0


def test_integer_powers_have_finite_derivatives_at_zero():
    """t = 0 is the mission start: d/dt t^2 must be 0 there, not 0/0."""
    assert float(parse_formula("t^2").derivative(1).value(0.0)) == 0.0
    assert float(parse_formula("0.5*t**3").derivative(2).value(0.0)) == 0.0
    assert float(parse_formula("0.5*t**3").derivative(3).value(0.0)) == 3.0
    # numbers in exponents are part of the template: t^2 and t^3 do not share one
    assert parse_formula("4*t^2").terms[0].template is not parse_formula("4*t^3").terms[0].template
    np.testing.assert_allclose(parse_formula("4*t^3").value(2.0), 32.0)


# ----------------------------------------------------------------------------- interval enclosures
from gcs.core.expr import formula_enclosure  # noqa: E402

_ENCLOSE = ["15*sin(t + 2*pi/3) - 1.5*cos(t)", "4*cos(0.4*(t - 4*(1 - exp(-t/4))) + 2*pi*1/3)",
            "t**2*exp(-t) + sqrt(t + 1)", "tanh(t)*(t - 3)**3 + log(t + 2)", "1/(t + 1) - atan(t)",
            "t**1.5 + cosh(0.3*t) - sinh(0.2*t)", "acos(1/(t + 2)) + asin(0.5*sin(t))", "tan(0.1*t) * abs(t - 3)"]


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(_ENCLOSE), st.integers(0, 3), st.floats(0.0, 10.0), st.floats(1e-6, 2.0))
def test_interval_enclosure_contains_every_value(text, k, lo, width):
    """formula_enclosure(f^(k), [lo, hi]) contains f^(k)(t) for every t of a dense sample of [lo, hi]."""
    f = parse_formula(text).derivative(k)
    hi = lo + width
    a, b = formula_enclosure(f, np.array([lo]), np.array([hi]))
    v = f.value(np.linspace(lo, hi, 2001))
    v = v[np.isfinite(v)]
    assert np.all(v >= a[0]) and np.all(v <= b[0])
    assert a[0] <= b[0]

"""The limits of a mission file: what the checks can afford, stated once (docs/limits.md lists them).

A mission file is untrusted input, and every check on it must end in bounded time and memory. The
limits bound each kind of cost: the file (bytes, YAML nodes, nesting), the numbers (finite, bounded
magnitude), the model (states, agents), the time (the horizon) and the formulas (their size, the size
of their exact derivatives, which grows with the order the checks need). A file beyond a limit is
refused (exit 2) with one line naming the field, the value and the limit.

The values are chosen from measurements on a 2-core machine (docs/limits.md): every shipped mission
and the 1,000-follower benchmark (benchmarks/bench_check.py) are well inside them.
"""
from __future__ import annotations

from gcs.core.expr import MAX_DERIVATIVE_NODES, MAX_FORMULA_CHARS, MAX_FORMULA_NODES, MAX_MISSION_DERIVATIVE_NODES

__all__ = ["MAX_FILE_BYTES", "MAX_YAML_NODES", "MAX_YAML_DEPTH", "MAX_ABS", "MAX_MATRIX_ENTRY", "MIN_WEIGHT",
           "MAX_WEIGHT", "MIN_DESIGN_EIG", "MAX_DESIGN_ENTRY", "MAX_STATES", "MAX_FOLLOWERS", "MAX_GROUP_SIZE",
           "MAX_GROUPS", "MAX_HORIZON_S", "MAX_TRAJECTORY", "MAX_NAME_CHARS", "MAX_FORMULA_CHARS",
           "MAX_FORMULA_NODES", "MAX_DERIVATIVE_NODES", "MAX_MISSION_DERIVATIVE_NODES", "HORIZON_WINDOWS",
           "table"]

MAX_FILE_BYTES = 1024 * 1024         # a regular file of at most 1 MiB (the 1,000-follower benchmark is 0.15 MiB)
MAX_YAML_NODES = 500_000             # YAML nodes after aliases are expanded (a billion-laughs file is refused)
MAX_YAML_DEPTH = 64                  # nesting of mappings and sequences
MAX_ABS = 1e6                        # |x| of any number in the file (m, s, rad, m/s, ...) unless stated otherwise
MAX_MATRIX_ENTRY = 1e3               # |a|, |b| of explicit A, B and |beta1|, |beta2| (1/s, 1/s^2)
MIN_WEIGHT, MAX_WEIGHT = 1e-6, 1e6   # |w| of an edge or a pin
MIN_DESIGN_EIG, MAX_DESIGN_ENTRY = 1e-6, 1e6   # Q, R of (9): eigenvalues >= 1e-6, entries <= 1e6
MAX_STATES = 12                      # n, the state dimension (the checks need derivatives of h up to order n/m + 3)
MAX_FOLLOWERS = 1000                 # M
MAX_GROUP_SIZE = 200                 # followers in one group (pairs inside a group cost g^2 per knot)
MAX_GROUPS = 200                     # N
MAX_HORIZON_S = 3600.0               # s, the horizon of the time-dependent checks (and tvgf check --horizon)
MAX_TRAJECTORY = 1e9                 # |h_i(t)|, |dh_i/dt|, |x_0k(t)| on the horizon (numbers beyond lose all digits)
MAX_NAME_CHARS = 64                  # a group, leader or follower name: letters, digits and _ . + -
HORIZON_WINDOWS = 2000               # windows over [0, horizon] on which every formula is bounded (interval arithmetic)


def table() -> list[tuple[str, str, str]]:
    """(what, limit, why) rows, for docs/limits.md and the tests that keep the two equal."""
    return [
        ("file size", f"{MAX_FILE_BYTES // (1024 * 1024)} MiB, a regular file", "a device or a FIFO is never read"),
        ("YAML nodes (aliases expanded)", f"{MAX_YAML_NODES:,}", "alias bombs"),
        ("YAML nesting", f"{MAX_YAML_DEPTH}", "recursion"),
        ("duplicate YAML keys", "refused", "YAML keeps the last silently"),
        ("any number", f"finite, |x| <= {MAX_ABS:g}", "NaN, inf, overflow"),
        ("A, B entries, beta1, beta2", f"|x| <= {MAX_MATRIX_ENTRY:g}", "matrix exponentials overflow"),
        ("edge and pin weights", f"{MIN_WEIGHT:g} <= |w| <= {MAX_WEIGHT:g}", "L1 ill-conditioned"),
        ("Q, R", f"symmetric, eigenvalues >= {MIN_DESIGN_EIG:g}, entries <= {MAX_DESIGN_ENTRY:g}", "Riccati (9)"),
        ("states n", f"{MAX_STATES}", "derivatives of h up to order n/m + 3"),
        ("followers M", f"{MAX_FOLLOWERS}", "the 1,000-follower benchmark"),
        ("followers in one group", f"{MAX_GROUP_SIZE}", "pairs per knot"),
        ("groups N", f"{MAX_GROUPS}", "pairs per knot"),
        ("horizon", f"{MAX_HORIZON_S:g} s", "samples of the sampled loop"),
        ("|h_i|, |dh_i/dt|, |x_0k| on the horizon", f"{MAX_TRAJECTORY:g}", "no digits left"),
        ("formula text", f"{MAX_FORMULA_CHARS} characters, {MAX_FORMULA_NODES} syntax nodes, exponents <= 100",
         "parse cost"),
        ("one derivative of a formula", f"{MAX_DERIVATIVE_NODES:,} nodes", "symbolic cost"),
        ("all derivatives of a mission", f"{MAX_MISSION_DERIVATIVE_NODES:,} nodes", "symbolic cost"),
        ("names", f"{MAX_NAME_CHARS} characters of letters, digits, _ . + -", "one-line messages, CSV columns"),
    ]

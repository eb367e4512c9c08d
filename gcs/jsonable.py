"""numpy values as JSON: ``json.dumps(obj, default=json_default)`` (check, simulate and flight records)."""
from __future__ import annotations
import numpy as np


def json_default(o):
    """json.dumps default= for numpy scalars and arrays."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)

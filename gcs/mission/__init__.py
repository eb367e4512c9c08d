"""Mission files, validated at the boundary (untrusted input).

* :mod:`.source`     a bounded regular file, strict YAML;
* :mod:`.schema`     the strict schema (pydantic);
* :mod:`.loader`     YAML to ``Mission`` (one function per section, one-line errors);
* :mod:`.horizon`    formulas and leaders finite and bounded over the horizon;
* :mod:`.structure`  A3-A6 needed before a design;
* :mod:`.limits`     every limit, stated once (docs/limits.md);
* :mod:`.model`      the validated ``Mission`` and its vehicles.
"""

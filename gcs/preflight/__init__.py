"""The preflight certificate behind ``tvgf check`` and ``tvgf fly``'s preflights.

* :mod:`.check`  ``run_check``: Assumptions 1-6, Algorithm 1, the certificates, the loop that flies;
* :mod:`.text`   the human-readable report (verdict first).
"""

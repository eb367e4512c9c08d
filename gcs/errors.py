"""One error root for the whole tool, carrying the exit-status contract.

Every command ends with one of these exit statuses (README, "Exit status"):

====  =====================================================================
0     success (a check passed, a run completed, a flight reached its formation
      and every vehicle is confirmed landed and disarmed, or held)
1     a check or a flight's success criterion failed (:class:`CheckFailed`,
      :class:`FlightError`)
2     unusable input: one line on stderr naming the file, the field or the vehicle
      and what was expected, no traceback (:class:`InputError`, :class:`MissionError`)
130   interrupted (SIGINT or SIGTERM)
====  =====================================================================

``gcs.cli.main`` catches :class:`TvgfError` alone and exits with its ``exit_code``; no
other module decides an exit status. The model is python-control's ``exception.py`` (one
module, a small hierarchy) and skybrush-server's ``errors.py``.
"""
from __future__ import annotations

__all__ = ["EXIT_OK", "EXIT_FAIL", "EXIT_INPUT", "EXIT_INTERRUPTED", "TvgfError", "InputError",
           "MissionError", "CheckFailed", "FlightError", "PreflightFailed"]

EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class TvgfError(Exception):
    """Root of every error the tool reports to its user. ``str(exc)`` is one line."""

    exit_code = EXIT_FAIL


class InputError(TvgfError, ValueError):
    """Unusable input outside a mission file: an option, a URL, a key file, a run folder,
    a fault file. The message names it and says what was expected."""

    exit_code = EXIT_INPUT


class MissionError(InputError):
    """A mission file that cannot be used; the message is ``PATH: FIELD: what was expected``."""

    def __init__(self, path: str, field_path: str, message: str):
        self.path, self.field_path, self.message = str(path), field_path, message
        where = f"{self.path}: {field_path}: " if field_path else f"{self.path}: "
        super().__init__(where + message)


class CheckFailed(TvgfError):
    """A check whose verdict is 'no' (the report has been printed)."""

    exit_code = EXIT_FAIL


class FlightError(TvgfError):
    """The flight cannot go on (a missing vehicle, a refused arm, a lost link): exit 1."""

    exit_code = EXIT_FAIL


class PreflightFailed(FlightError):
    """The preflight on measured states failed and ``--force`` was not given: nothing armed."""

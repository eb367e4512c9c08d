"""The command line (the top layer): ``tvgf check | simulate | fleet | fly | demo | report``.

* :mod:`.main`      the parser and the one error handler (exit statuses of :mod:`gcs.errors`);
* :mod:`.interrupts`  SIGINT/SIGTERM in each stretch of a run (start-up, command, flight);
* :mod:`.check`     ``tvgf check``: the preflight report or JSON;
* :mod:`.simulate`  ``tvgf simulate``: one run, ``--compare``, ``--runs`` (Monte Carlo);
* :mod:`.fleet`     ``tvgf fleet``: the built-in simulated fleet from options or a mission;
* :mod:`.fly`       ``tvgf fly``: options -> :class:`gcs.bridge.options.FlyOptions`, the flight;
* :mod:`.demo`      ``tvgf demo``: a fleet (or a SITL build) plus ``tvgf fly``;
* :mod:`.report`    ``tvgf report``: figures of a run folder;
* :mod:`.fleet_process`  the fleet as a child process with OS-chosen ports and a readiness line;
* :mod:`.sitl`      the launcher of N real PX4 SIH / ArduCopter SITL instances of a user's build.

Nothing outside this package imports it.
"""
from gcs.cli.main import main

__all__ = ["main"]

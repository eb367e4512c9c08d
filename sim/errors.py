"""Errors raised for bad user input to the simulated fleet."""


class FleetInputError(ValueError):
    """Bad input (option, fault file, key file...).  The message is one line
    naming the file/field and what was expected; ``sim.fleet.run`` prints it
    and exits with status 2."""

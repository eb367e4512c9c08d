"""Enumerations for the choices that missions and commands hold as words.

A :class:`Choice` is a ``str`` (it compares equal to its word, serialises to JSON as the word and
prints as the word), so files and messages keep their text while code names the options.
"""
from __future__ import annotations

from enum import Enum

__all__ = ["Choice", "DistanceNorm", "Controller", "SimPath", "DrawMode"]


class Choice(str, Enum):
    """A word-valued enum that prints as its word (``f"{x}"`` gives ``x.value``)."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


class DistanceNorm(Choice):
    """Which state components a distance uses (mission field ``distance``)."""

    POSITIONS = "positions"        # the position components (metres)
    FULL_STATE = "full_state"      # the whole state vector, as the paper's (3), (5), (10)


class Controller(Choice):
    """What ``tvgf simulate`` runs: protocol (6) alone, or with the APF baseline added."""

    TVGF = "tvgf"
    APF = "apf"


class SimPath(Choice):
    """How the simulated loop computes the inputs: per-agent controllers or the fleet reference."""

    AGENTS = "agents"
    VECTORISED = "vectorised"


class DrawMode(Choice):
    """Monte Carlo draw of initial states: Section 4.1's absolute draw, or around the slots."""

    PAPER = "paper"
    SLOTS = "slots"

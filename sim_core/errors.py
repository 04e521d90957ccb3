"""Error types of the simulation core.

Bad input (a wrong shape, a negative weight, an unknown scenario) raises a subclass of
:class:`ValueError`; a numerical failure (no stabilizing Riccati solution) raises its own
type so that callers can tell "you asked for something invalid" from "the mathematics
failed for these valid inputs". Neither is ever swallowed silently: the simulator turns a
numerical failure into a diverged result that carries the reason.
"""

from __future__ import annotations


class ModelInputError(ValueError):
    """An input to the simulation core is invalid (shape, value, name or file)."""


class GainsError(ModelInputError):
    """A set of Q/R weights, or a gains file, is invalid."""


class ScenarioError(ModelInputError):
    """A scenario name or a scenario override is invalid."""


class ParameterFileError(ModelInputError):
    """A vehicle parameter file is missing or malformed."""


class RiccatiInputError(ModelInputError):
    """The matrices handed to the Riccati solver are invalid (shape, symmetry, sign)."""


class EulerSingularityError(ModelInputError):
    """The attitude is too close to the Euler-angle singularity (pitch = +-90 deg)."""


class RiccatiError(ArithmeticError):
    """The algebraic Riccati equation has no stabilizing solution for valid inputs."""

"""Simulation core of sdre-tune: the Proteo HROV under SDRE control (COB-2021-0395).

Knows numpy and SciPy (and PyYAML for the shared gains-file format); nothing of Optuna,
HTTP or databases.
"""

from sim_core.catalog import PAPER_GAINS, get_scenario, scenario_names
from sim_core.controller import SDREController, SDREGains, saturate, tracking_gains
from sim_core.errors import (
    EulerSingularityError,
    GainsError,
    ModelInputError,
    ParameterFileError,
    RiccatiError,
    RiccatiInputError,
    ScenarioError,
)
from sim_core.gains import Gains, dump_gains, load_gains
from sim_core.metrics import Metrics, compute_metrics
from sim_core.result import SimulationResult
from sim_core.riccati import care_residual, solve_care
from sim_core.scenarios import Scenario
from sim_core.simulate import simulate
from sim_core.vehicle import Vehicle, VehicleParams, load_params

__all__ = [
    "PAPER_GAINS",
    "EulerSingularityError",
    "Gains",
    "GainsError",
    "Metrics",
    "ModelInputError",
    "ParameterFileError",
    "RiccatiError",
    "RiccatiInputError",
    "SDREController",
    "SDREGains",
    "Scenario",
    "ScenarioError",
    "SimulationResult",
    "Vehicle",
    "VehicleParams",
    "care_residual",
    "compute_metrics",
    "dump_gains",
    "get_scenario",
    "load_gains",
    "load_params",
    "saturate",
    "scenario_names",
    "simulate",
    "solve_care",
    "tracking_gains",
]

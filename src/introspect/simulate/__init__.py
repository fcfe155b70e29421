"""The built-in navigation simulator: example data with ground truth, like the paper's.

A holonomic robot (the paper's XR4000: ~0.4 m/s, a 180° laser) crosses about 10 m of a
cluttered, dynamic lab floor, driven by a reactive gap-based navigator in the spirit of
the Nearness Diagram. The navigator's internal mode is the ground truth; a simulated
observer labels part of each run. Runs are recorded at 5 Hz with the 16 raw variables of
:data:`RAW_COLUMNS`.

Modules: :mod:`.world` (layouts, people, ray casting), :mod:`.robot` (base, laser,
odometry), :mod:`.controller` (the navigator and its modes), :mod:`.observer` (the
labelling human), :mod:`.faults` (opt-in injected faults), :mod:`.runner` (runs, sets,
summaries), :mod:`.plot` (figures).

Examples
--------
>>> from introspect.simulate import simulate, summarise
>>> runs = simulate(n_runs=2, seed=3)
>>> runs.columns[:3]
('x', 'y', 'theta')
"""

from __future__ import annotations

from .controller import MODES, ControllerConfig
from .faults import FAULT_KINDS, FaultConfig
from .observer import ObserverConfig
from .robot import RobotConfig
from .runner import (
    BEHAVIOURS,
    COMMAND_COLUMNS,
    GROUND_COLUMNS,
    GROUND_VELOCITY_COLUMNS,
    NO_RETURN_COLUMNS,
    RAW_COLUMNS,
    SimConfig,
    SimRun,
    SimSummary,
    generate_run,
    ring_columns,
    simulate,
    summarise,
)
from .world import WorldConfig

__all__ = [
    "BEHAVIOURS",
    "COMMAND_COLUMNS",
    "FAULT_KINDS",
    "GROUND_COLUMNS",
    "GROUND_VELOCITY_COLUMNS",
    "MODES",
    "NO_RETURN_COLUMNS",
    "RAW_COLUMNS",
    "ControllerConfig",
    "FaultConfig",
    "ObserverConfig",
    "RobotConfig",
    "SimConfig",
    "SimRun",
    "SimSummary",
    "WorldConfig",
    "generate_run",
    "ring_columns",
    "simulate",
    "summarise",
]

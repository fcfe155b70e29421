"""introspect: learn behaviour HMMs from raw robot logs, then explain and monitor runs.

The method is Fox, Ghallab, Infantes and Long, *Robot introspection through learned
hidden Markov models*, Artificial Intelligence 170(2), 2006. The public names below
follow the data flow: logs → features → Kohonen map → code book → states → HMM →
explanations and evaluation.
"""

from __future__ import annotations

from ._version import __version__
from .codebook import StateSpace, build_state_space
from .config import Config, load_config
from .errors import (
    ConfigError,
    ConvergenceWarning,
    DataWarning,
    InputError,
    IntrospectError,
    IntrospectWarning,
    ModelError,
    ModelFileError,
    NotFittedError,
)
from .evaluate import EvaluationResult, evaluate
from .features import FeatureExtractor, FeatureField, FeatureSpec, Ladders, navigation_spec
from .hazard import (
    FailureHazard,
    HazardField,
    HazardSpec,
    LabelCount,
    StallTimer,
    load_hazard,
    model_digest,
    navigation_hazard_spec,
    save_hazard,
)
from .hmm import HMMParams, baum_welch, decode, posteriors, score
from .labels import NAVIGATION_LABELS, NOMARK, LabelSet
from .logs import load_logs, trajectories_from_frame, write_logs
from .model import BehaviourModel, Explanation
from .modelfile import load_model, save_model
from .monitor import (
    Belief,
    FleetBeliefs,
    FleetMonitor,
    Monitor,
    NoveltyReference,
    novelty_reference,
)
from .rosbag import BagTopics, is_bag, read_bag
from .scan import SCAN_VARIABLES, summarise_scan
from .som import EvidenceMap, KohonenMap, select_peaks
from .trajectories import Trajectories, Trajectory

__all__ = [
    "NAVIGATION_LABELS",
    "NOMARK",
    "SCAN_VARIABLES",
    "BagTopics",
    "BehaviourModel",
    "Belief",
    "Config",
    "ConfigError",
    "ConvergenceWarning",
    "DataWarning",
    "EvaluationResult",
    "EvidenceMap",
    "Explanation",
    "FailureHazard",
    "FeatureExtractor",
    "FeatureField",
    "FeatureSpec",
    "FleetBeliefs",
    "FleetMonitor",
    "HMMParams",
    "HazardField",
    "HazardSpec",
    "InputError",
    "IntrospectError",
    "IntrospectWarning",
    "KohonenMap",
    "LabelCount",
    "LabelSet",
    "Ladders",
    "ModelError",
    "ModelFileError",
    "Monitor",
    "NotFittedError",
    "NoveltyReference",
    "StallTimer",
    "StateSpace",
    "Trajectories",
    "Trajectory",
    "__version__",
    "baum_welch",
    "build_state_space",
    "decode",
    "evaluate",
    "is_bag",
    "load_config",
    "load_hazard",
    "load_logs",
    "load_model",
    "model_digest",
    "navigation_hazard_spec",
    "navigation_spec",
    "novelty_reference",
    "posteriors",
    "read_bag",
    "save_hazard",
    "save_model",
    "score",
    "select_peaks",
    "summarise_scan",
    "trajectories_from_frame",
    "write_logs",
]

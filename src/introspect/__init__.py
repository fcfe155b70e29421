"""introspect: learn behaviour HMMs from raw robot logs, then explain and monitor runs.

The method is Fox, Ghallab, Infantes and Long, *Robot introspection through learned
hidden Markov models*, Artificial Intelligence 170(2), 2006.
"""

from __future__ import annotations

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
from .labels import NAVIGATION_LABELS, NOMARK, LabelSet

__version__ = "0.1.0"

__all__ = [
    "NAVIGATION_LABELS",
    "NOMARK",
    "ConfigError",
    "ConvergenceWarning",
    "DataWarning",
    "InputError",
    "IntrospectError",
    "IntrospectWarning",
    "LabelSet",
    "ModelError",
    "ModelFileError",
    "NotFittedError",
    "__version__",
]

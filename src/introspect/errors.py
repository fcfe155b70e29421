"""The exception and warning tree of introspect.

Everything the library raises on purpose derives from :class:`IntrospectError`, so the
CLI can catch one type, print its message on one line and exit non-zero::

    IntrospectError
    ├── InputError          bad logs: names the file, trajectory, row and column
    ├── ConfigError         a bad configuration file or parameter value
    ├── ModelFileError      a model file that is missing, corrupt, tampered or not ours
    ├── NotFittedError      a model used before ``fit``
    └── ModelError          learning cannot go on (e.g. a history of zero probability)

    IntrospectWarning (UserWarning)
    ├── DataWarning         input accepted with a change (skipped run, resampling)
    └── ConvergenceWarning  EM stopped at ``max_iter`` before reaching its tolerance

Messages say what was expected, what came, and how to fix it. Foreign errors are
translated at the boundary with ``raise InputError(...) from err``.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "ConvergenceWarning",
    "DataWarning",
    "InputError",
    "IntrospectError",
    "IntrospectWarning",
    "ModelError",
    "ModelFileError",
    "NotFittedError",
]


class IntrospectError(Exception):
    """Base class of every error introspect raises on purpose."""


class InputError(IntrospectError, ValueError):
    """Bad input logs; the message names the file, trajectory, row and column."""


class ConfigError(IntrospectError, ValueError):
    """A configuration file or parameter value that cannot be used."""


class ModelFileError(IntrospectError):
    """A model file that is missing, truncated, tampered with, or not an introspect model."""


class NotFittedError(IntrospectError, AttributeError):
    """An estimator used before ``fit``."""


class ModelError(IntrospectError):
    """Learning or inference cannot go on (e.g. a history the model gives zero probability)."""


class IntrospectWarning(UserWarning):
    """Base class of the warnings introspect issues."""


class DataWarning(IntrospectWarning):
    """Input was accepted with a change the user should know about."""


class ConvergenceWarning(IntrospectWarning):
    """An iterative fit stopped at its iteration limit before reaching its tolerance."""

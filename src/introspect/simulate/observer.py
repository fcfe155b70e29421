"""The simulated human observer who labels part of each run, as in the paper.

What lives here: the :class:`ObserverConfig` value and :func:`observe`, a pure function
from a run's ground truth (the controller's modes) and a generator to the observer's
partial labels, ``"nomark"`` where the observer marked nothing.

The model: the observer watches the run with a reaction delay δ (drawn per episode,
``delay`` seconds) and so perceives a behaviour episode — a maximal run of samples with
the same truth — as lasting from ``start + δ`` to ``end + δ``. Within that perceived
span she marks a few consecutive samples (``marks``), and marks again every
``remark_period`` seconds while the episode lasts. She misses whole episodes (visible
labels rarely, subjective ones more often), and sometimes calls hesitation "search" or
search "hesitation". A failure at the end of a run is always marked, on its last
samples if the delay would push the marks past the end.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError
from ..labels import NOMARK

__all__ = ["ObserverConfig", "episodes", "observe"]

VISIBLE = ("starting", "finishing")
FAILURES = ("collision", "stuck")


@dataclass(frozen=True)
class ObserverConfig:
    """Settings of the simulated observer.

    Parameters
    ----------
    delay : (float, float)
        Range of the reaction delay in seconds (uniform, drawn per episode).
    marks : (int, int)
        Range of the number of consecutive samples marked at a time (inclusive).
    remark_period : float
        While an episode lasts, the observer marks again every this many seconds.
    miss_visible : float
        Probability of missing an episode of a visible label (starting, finishing).
    miss_subjective : float
        Probability of missing an episode of a subjective label.
    confuse_hesitation : float
        Probability of labelling a hesitation episode "search".
    confuse_search : float
        Probability of labelling a search episode "hesitation".
    """

    delay: tuple[float, float] = (0.4, 1.2)
    marks: tuple[int, int] = (2, 4)
    remark_period: float = 4.0
    miss_visible: float = 0.05
    miss_subjective: float = 0.25
    confuse_hesitation: float = 0.2
    confuse_search: float = 0.15

    def __post_init__(self) -> None:
        lo, hi = self.delay
        if not 0 <= lo <= hi:
            raise ConfigError(
                f"observer.delay must be (low, high), 0 <= low <= high; got {self.delay}"
            )
        m_lo, m_hi = self.marks
        if not 1 <= m_lo <= m_hi:
            raise ConfigError(
                f"observer.marks must be (low, high), 1 <= low <= high; got {self.marks}"
            )
        if not self.remark_period > 0:
            raise ConfigError(f"observer.remark_period must be positive; got {self.remark_period}")
        for name in ("miss_visible", "miss_subjective", "confuse_hesitation", "confuse_search"):
            p = getattr(self, name)
            if not 0 <= p <= 1:
                raise ConfigError(f"observer.{name} must be a probability in [0, 1]; got {p}")


def episodes(truth: npt.NDArray[np.str_]) -> list[tuple[int, int, str]]:
    """Maximal runs of equal truth: ``(start, stop, label)`` with ``stop`` exclusive."""
    n = truth.shape[0]
    if n == 0:
        return []
    change = np.flatnonzero(truth[1:] != truth[:-1]) + 1
    bounds = np.concatenate(([0], change, [n]))
    return [(int(a), int(b), str(truth[a])) for a, b in itertools.pairwise(bounds)]


def observe(
    truth: npt.ArrayLike,
    rng: np.random.Generator,
    config: ObserverConfig,
    rate_hz: float,
) -> npt.NDArray[np.str_]:
    """The observer's labels for one run.

    Parameters
    ----------
    truth : array_like of shape (n,) of str
        Ground-truth behaviour per sample.
    rng : numpy.random.Generator
        The run's observer generator; the labels depend on nothing else.
    config : ObserverConfig
    rate_hz : float
        Sampling rate, to turn seconds into samples.

    Returns
    -------
    array of shape (n,) of str
        A label for the marked samples, ``"nomark"`` elsewhere.
    """
    truth = np.asarray(truth, dtype=np.str_)
    n = truth.shape[0]
    labels = np.full(n, NOMARK, dtype="<U18")
    period = max(1, round(config.remark_period * rate_hz))
    for start, stop, label in episodes(truth):
        delay = round(float(rng.uniform(*config.delay)) * rate_hz)
        burst = int(rng.integers(config.marks[0], config.marks[1] + 1))
        miss = config.miss_visible if label in VISIBLE else config.miss_subjective
        if label in FAILURES:
            miss = 0.0
        u_miss, u_confuse = rng.random(2)
        if u_miss < miss:
            continue
        said = label
        if label == "hesitation" and u_confuse < config.confuse_hesitation:
            said = "search"
        elif label == "search" and u_confuse < config.confuse_search:
            said = "hesitation"
        first = start + delay
        last = min(stop + delay, n)  # exclusive end of the perceived episode
        if label in FAILURES:
            first = min(first, n - 1)
            last = n
        for mark in range(first, last, period):
            labels[mark : min(mark + burst, last)] = said
    return labels

"""The time base the canonical streams share (int64 ns) and what makes a stream sparse on the 20 Hz grid.

One home for the two facts the resampler (``pipeline.prep.resample``) and the label stage's chamber thinning
(``pipeline.labels.frame``) both need, so that the labels do not import the resampler (and, through it, the
clock alignment) for a constant."""
from __future__ import annotations

import numpy as np

NS_PER_S = 1_000_000_000
#: The prepared grid's rate when params.yaml ``align.rate_hz`` is omitted (a test's minimal params): the fallback
#: of ``resample.ResampleParams.rate_hz`` and of the label stage; params.yaml is the home of the rate itself.
DEFAULT_GRID_RATE_HZ = 20.0

#: a stream whose median interval exceeds this many grid periods is sparse (slower than 4 Hz at 20 Hz):
#: a tick takes the sample at it rather than an interpolation, and a sparse grid stream is not inflated.
SPARSE_PERIODS = 5.0


def is_sparse(t_ns: np.ndarray, period_ns: float) -> bool:
    """True when the samples at ``t_ns`` (any order) are further apart, in the median, than
    :data:`SPARSE_PERIODS` grid periods of ``period_ns``; a stream of fewer than two samples is not sparse."""
    t = np.sort(np.asarray(t_ns, dtype=np.int64))
    return len(t) > 1 and float(np.median(np.diff(t))) > SPARSE_PERIODS * period_ns

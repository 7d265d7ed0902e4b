"""The streams' time base (pipeline/prep/timebase.py): one definition of a sparse stream, shared by the resampler and
the label stage's chamber thinning (which no longer imports the resampler for it)."""
import numpy as np
import pandas as pd

from pipeline.ledger import Ledger
from pipeline.labels.frame import thin_ticks
from pipeline.prep.resample import sparse_ticks
from pipeline.prep.timebase import NS_PER_S, SPARSE_PERIODS, is_sparse

PERIOD_NS = NS_PER_S // 20


def test_sparse_is_a_median_interval_of_more_than_five_ticks_in_any_order():
    assert SPARSE_PERIODS == 5.0
    step = np.arange(0, 10 * NS_PER_S, 2 * NS_PER_S, dtype=np.int64)      # 0.5 Hz: 40 ticks apart
    assert is_sparse(step, PERIOD_NS) and is_sparse(step[::-1], PERIOD_NS)
    dense = np.arange(0, NS_PER_S, PERIOD_NS * 5, dtype=np.int64)          # exactly 5 ticks: not sparse
    assert not is_sparse(dense, PERIOD_NS)
    assert not is_sparse(np.array([0], np.int64), PERIOD_NS) and not is_sparse(np.array([], np.int64), PERIOD_NS)
    assert sparse_ticks(dense, 0, NS_PER_S, PERIOD_NS) is None
    np.testing.assert_array_equal(sparse_ticks(step, 0, 10 * NS_PER_S, PERIOD_NS), step)


def test_thinning_keeps_every_tick_of_a_sparse_session():
    dense_t = np.arange(30, dtype=np.int64) * PERIOD_NS
    sparse_t = np.arange(6, dtype=np.int64) * 2 * NS_PER_S
    df = pd.DataFrame({"session": ["dense"] * 30 + ["step"] * 6, "t_ns": np.concatenate([dense_t, sparse_t])})
    led = Ledger("c", "label").start(len(df))
    out = thin_ticks(df, 10, led, PERIOD_NS)
    assert out.groupby("session").size().to_dict() == {"dense": 3, "step": 6}
    assert led.removed["thinned"] == 27
    led.finish(len(out))


def test_thinning_reads_the_grid_period_it_is_given():
    """The sparse test is against the prepare stage's grid (align.rate_hz), not a fixed 20 Hz: ticks 0.5 s apart
    are sparse on a 20 Hz grid (kept whole) but dense on a 2 Hz grid (thinned)."""
    t = np.arange(30, dtype=np.int64) * (NS_PER_S // 2)
    df = pd.DataFrame({"session": ["s"] * 30, "t_ns": t})
    assert len(thin_ticks(df, 10, Ledger("c", "label").start(30), NS_PER_S / 20.0)) == 30
    assert len(thin_ticks(df, 10, Ledger("c", "label").start(30), NS_PER_S / 2.0)) == 3

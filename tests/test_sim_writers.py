"""The batched MCAP framing of ``pipeline.sim.writers`` writes the same bytes as the mcap library's own
``Writer.add_message`` loop (issue 15: simulate faster without changing any raw file)."""
from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader

from pipeline.sim import writers
from pipeline.sim.writers import Channel, mcap_bytes


def _channels(rng: np.random.Generator, n_msgs=(3000, 700, 1, 0, 1500)) -> list[Channel]:
    out = []
    t_end = 600 * 10**9
    for i, n in enumerate(n_msgs):
        log = np.sort(rng.integers(0, t_end, n))
        if n > 10:
            log[5:9] = log[5]                      # equal stamps within a channel
        pub = log - rng.integers(0, 5 * 10**6, n)
        fields = {"value": (rng.normal(0, 10 ** rng.integers(0, 6), n), "m", 4),
                  "count": (rng.integers(-5, 10**9, n), "1", None)}
        out.append(Channel(topic=f"/t{i}", schema_name="haarn/T" if i % 2 else f"haarn/S{i}", fields=fields,
                           log_time_ns=log, publish_time_ns=pub, description="test"))
    out[1] = Channel(topic="/shared", schema_name="haarn/T", fields=out[1].fields,
                     log_time_ns=out[0].log_time_ns[:700].copy(), publish_time_ns=out[1].publish_time_ns)
    return out


@pytest.mark.parametrize("chunk_bytes", [writers.MCAP_CHUNK_BYTES, 4096, 200, 1])
def test_batched_mcap_is_byte_identical_to_the_library_loop(monkeypatch, chunk_bytes):
    monkeypatch.setattr(writers, "MCAP_CHUNK_BYTES", chunk_bytes)
    chans = _channels(np.random.default_rng(chunk_bytes))
    meta = {"campaign": "c", "session": "s"}
    ref = mcap_bytes(chans, meta, batched=False)
    fast = mcap_bytes(chans, meta, batched=True)
    assert writers._batched_writer_supported(writers.Writer(io.BytesIO())), "the fast path did not run"
    assert fast == ref
    summary = make_reader(io.BytesIO(fast)).get_summary()
    assert summary.statistics.message_count == sum(c.n for c in chans)
    if chunk_bytes < 1000:
        assert summary.statistics.chunk_count > 10


def test_batched_mcap_with_no_messages_matches():
    chans = _channels(np.random.default_rng(1), n_msgs=(0, 0))
    assert mcap_bytes(chans, None, batched=True) == mcap_bytes(chans, None, batched=False)


def test_the_comparison_can_fail():
    chans = _channels(np.random.default_rng(2))
    ref = mcap_bytes(chans, None, batched=False)
    chans[0].log_time_ns[-1] += 1
    assert mcap_bytes(chans, None, batched=True) != ref


def test_payloads_are_orjson_of_each_row_dict():
    import orjson
    rng = np.random.default_rng(3)
    n = 2000
    vals = rng.normal(0, 1, n) * 10.0 ** rng.integers(-8, 17, n)
    vals[:6] = [0.0, -0.0, 1e16, 123456789012.5, -1e-7, 5e-324]
    fields = {"x_m": (vals, "m", 4), "k": (rng.integers(-2**62, 2**62, n), "1", None),
              "y": (rng.normal(0, 1e3, n), "m", 1), "é\"q": (rng.normal(0, 1, n), "m", 12)}
    ch = Channel(topic="/t", schema_name="s", fields=fields, log_time_ns=np.arange(n), publish_time_ns=np.arange(n))
    names = list(fields)
    cols = [np.asarray(a).astype(np.int64).tolist() if d is None else np.round(np.asarray(a, float), d).tolist()
            for a, _u, d in fields.values()]
    assert ch.payloads() == [orjson.dumps(dict(zip(names, row))) for row in zip(*cols)]
    one = Channel(topic="/t", schema_name="s", fields={"v": (np.array([2.5]), "m", 3)},
                  log_time_ns=np.arange(1), publish_time_ns=np.arange(1))
    assert one.payloads() == [b'{"v":2.5}']
    empty = Channel(topic="/t", schema_name="s", fields={"v": (np.array([]), "m", 3)},
                    log_time_ns=np.arange(0), publish_time_ns=np.arange(0))
    assert empty.payloads() == []


def test_first_order_lag_is_scipy_lfilter_to_the_bit():
    from scipy.signal import lfilter

    from pipeline.sim.sensors import first_order_lag
    rng = np.random.default_rng(4)
    cases = [rng.normal(20.0, 5.0, 20000), np.cumsum(rng.normal(0, 1, 5000)), np.zeros(50), -np.zeros(50),
             np.array([-0.0, 0.0, -1e-300, 5e-324, -5e-324]), rng.normal(0, 1e-310, 100), np.array([3.0])]
    for x in cases:
        for dt, tau in ((0.01, 2.0), (0.05, 0.3), (1.0, 1e-3), (0.01, 1e6)):
            a = np.exp(-dt / tau)
            ref, _ = lfilter([1.0 - a], [1.0, -a], x, zi=[a * x[0]])
            got = first_order_lag(x, dt, tau)
            assert got.tobytes() == ref.tobytes()
    assert first_order_lag(np.array([1.0, 2.0]), 0.01, 0.0).tolist() == [1.0, 2.0]
    assert first_order_lag(np.array([]), 0.01, 1.0).shape == (0,)

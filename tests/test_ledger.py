"""The ledger's identity (rows in = rows out + removed) is enforced, not just recorded."""
import json

import pytest

from pipeline.ledger import Ledger, LedgerError


def test_unbalanced_ledger_raises_and_names_campaign_stage_and_counts():
    led = Ledger("c1", "prepare").start(100)
    led.remove("soc_window", 30)
    led.remove("gap", 5)
    with pytest.raises(LedgerError) as exc:
        led.finish(66)  # one row too many came out
    msg = str(exc.value)
    assert "c1/prepare" in msg and "rows in 100" in msg and "rows out 66" in msg and "removed 35" in msg
    with pytest.raises(LedgerError):
        Ledger("c1", "prepare").start(100).finish(99)  # one row lost uncounted


def test_balanced_ledger_finishes_and_totals_by_reason():
    led = Ledger("c1", "prepare").start(60).start(40)  # two streams add up
    assert led.rows_in == 100
    led.remove("soc_window", 30)
    led.remove("soc_window", 0)  # a zero count is kept (it shows the check ran)
    led.remove("gap", 5)
    led.remove("gap", 2)
    assert led.finish(63) is led
    assert led.rows_out == 63 and led.removed == {"soc_window": 30, "gap": 7} and led.removed_total == 37
    d = led.to_dict()
    assert d == {"campaign": "c1", "stage": "prepare", "rows_in": 100, "rows_out": 63,
                 "removed": {"gap": 7, "soc_window": 30}, "removed_total": 37, "notes": [], "skipped": None}
    assert list(d["removed"]) == ["gap", "soc_window"]  # sorted: stable JSON


def test_negative_count_rejected_and_zero_kept():
    led = Ledger("c1", "fuse").start(10)
    with pytest.raises(LedgerError, match=r"c1/fuse: negative count -1 for 'x'"):
        led.remove("x", -1)
    led.remove("x", 0)
    assert led.removed == {"x": 0}
    assert led.finish(10).to_dict()["removed"] == {"x": 0}


def test_unfinished_ledger_cannot_be_serialised():
    led = Ledger("c2", "ingest").start(3)
    with pytest.raises(LedgerError, match="c2/ingest: ledger not finished"):
        led.to_dict()


def test_round_trip_and_tampered_file_rejected(tmp_path):
    led = Ledger("c3", "align").start(20)
    led.remove("dup", 4)
    led.note("clock offset 3 ms")
    led.skip("no esc stream")
    led.finish(16)
    path = led.write(tmp_path)
    assert path == tmp_path / "align.json"
    d = json.loads(path.read_text())
    back = Ledger.from_dict(d)
    assert back == led and back.notes == ["clock offset 3 ms"] and back.skipped == "no esc stream"
    d_old = dict(d)
    d_old.pop("notes"); d_old.pop("skipped")
    old = Ledger.from_dict(d_old)
    assert old.notes == [] and old.skipped is None
    d["rows_out"] = 17  # a hand-edited ledger that no longer balances
    with pytest.raises(LedgerError, match="rows in 20 != rows out 17"):
        Ledger.from_dict(d)


def test_start_coerces_counts_to_int():
    import numpy as np

    led = Ledger("c", "s").start(np.int64(5))
    led.remove("r", np.int64(2))
    led.finish(np.int64(3))
    assert type(led.rows_in) is int and type(led.removed["r"]) is int and type(led.rows_out) is int
    json.dumps(led.to_dict())

"""The capacity rule's memo shared by the processes of a worker pool (capacity.shared_memo, issue 15): a point
computed in one forked process is read, not recomputed, in another, and it is the same bits as the point computed
without the shared memo; the directory is gone afterwards."""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import tempfile

import numpy as np

from pipeline.control import capacity
from pipeline.control.capacity import CapacityRule, shared_memo

from .test_control_haarn import P

AIRS = [(0.819, -12.3, 31.0, 44.2), (1.101, 14.6, 52.0, 43.8), (0.905, 3.2, 88.0, 40.4)]


def _points_in_child(q):
    """In a forked process: the points of AIRS, and how many of them the search computed."""
    calls = []
    orig = capacity.quasistatic.max_thrust_point
    capacity.quasistatic.max_thrust_point = lambda *a, **k: calls.append(1) or orig(*a, **k)
    capacity._MEMO.clear()
    rule = CapacityRule(P, 80.0)
    q.put(([rule.point(*a) for a in AIRS], len(calls)))


def _in_child():
    q = mp.get_context("fork").Queue()
    p = mp.get_context("fork").Process(target=_points_in_child, args=(q,))
    p.start()
    out = q.get(timeout=120)
    p.join(60)
    return out


def test_a_point_is_computed_once_per_pool_and_read_exactly():
    capacity._MEMO.clear()
    alone = [CapacityRule(P, 80.0).point(*a) for a in AIRS]       # no shared memo
    capacity._MEMO.clear()
    with shared_memo() as d:
        first, n_first = _in_child()
        assert len(os.listdir(d)) == len(AIRS)
        second, n_second = _in_child()
    assert not os.path.exists(d)
    assert n_first == len(AIRS) and n_second == 0, (n_first, n_second)
    for a, b, c in zip(alone, first, second):
        assert np.array_equal(np.array(a), np.array(b), equal_nan=True)
        assert np.array_equal(np.array(a), np.array(c), equal_nan=True)
        assert all(type(x) is float for x in c)


def test_an_infeasible_point_and_a_damaged_file():
    """NaNs (no feasible point) go through the file as NaNs; an unreadable file is recomputed, not trusted."""
    capacity._MEMO.clear()
    rule = CapacityRule(P, 80.0)
    with shared_memo() as d:
        air = (0.05, -50.0, -50.0, 44.0)                           # air too thin for any thrust
        alone = rule.point(*air)
        capacity._MEMO.clear()
        again = rule.point(*air)
        assert np.array_equal(np.array(alone), np.array(again), equal_nan=True)
        for name in os.listdir(d):
            with open(os.path.join(d, name), "w") as f:
                f.write("1.0 garbage")
        capacity._MEMO.clear()
        assert np.array_equal(np.array(rule.point(*air)), np.array(alone), equal_nan=True)
    capacity._MEMO.clear()


def test_a_directory_left_by_a_killed_process_is_removed():
    ctx = mp.get_context("fork")
    p = ctx.Process(target=_open_and_die)
    p.start()
    p.join(60)
    base = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else tempfile.gettempdir()
    left = [n for n in os.listdir(base) if n.startswith(f"haarn_capacity_{p.pid}_")]
    assert left                                                    # the killed process could not clean up
    with shared_memo() as d:
        assert os.path.isdir(d)
        assert not [n for n in os.listdir(base) if n.startswith(f"haarn_capacity_{p.pid}_")]


def _open_and_die():
    with shared_memo():
        os.kill(os.getpid(), signal.SIGKILL)

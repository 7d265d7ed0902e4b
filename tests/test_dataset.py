"""The dataset splits by session (never by rows), to the configured proportions, and documents itself."""
import io
import json

import numpy as np
import pandas as pd

from pipeline.learn import dataset


def _labeled(campaign, n_sessions, rows, seed, infeasible_every=0, with_alt=True):
    rng = np.random.default_rng(seed)
    frames = []
    for s in range(n_sessions):
        n = int(rows * rng.uniform(0.5, 1.5))
        df = pd.DataFrame({
            "session": f"{campaign}_s{s}", "t_ns": np.arange(n, dtype=np.int64) * 50_000_000,
            "alt_fused_m": rng.uniform(0, 4500, n), "amb_temp_c": rng.uniform(-10, 20, n),
            "pressure_pa": rng.uniform(55e3, 100e3, n), "rh_pct": rng.uniform(10, 90, n),
            "esc_input_current_a": rng.uniform(10, 60, n), "omega_rpm": rng.uniform(1500, 3500, n),
            "motor_temp_c": rng.uniform(10, 80, n), "omega_opt_rpm": rng.uniform(1500, 3500, n),
            "pitch_opt_deg": rng.uniform(5, 15, n), "current_limit_a": rng.uniform(20, 80, n),
            "current_safe_a": rng.uniform(20, 80, n), "thrust_req_n": rng.uniform(30, 120, n),
            "label_feasible": True})
        if infeasible_every:
            df.loc[df.index[::infeasible_every], "label_feasible"] = False
        if not with_alt:
            df = df.drop(columns=["alt_fused_m"])
        frames.append(df)
    return pd.concat(frames, ignore_index=True)


FRAMES = {"flight_a": _labeled("flight_a", 12, 900, 1, infeasible_every=50),
          "chamber_b": _labeled("chamber_b", 90, 150, 2, with_alt=False)}


def test_no_session_spans_two_splits_and_proportions_hold():
    splits, notes = dataset.build_dataset(FRAMES, dataset.DatasetConfig(), seed=5)
    owner = {}
    for name, df in splits.items():
        for key in set(zip(df["campaign"], df["session"])):
            assert key not in owner, f"{key} in {owner.get(key)} and {name}"
            owner[key] = name
    total = sum(len(v) for v in splits.values())
    assert total == sum(len(f) for f in FRAMES.values())
    frac = {k: len(v) / total for k, v in splits.items()}
    assert abs(frac["train"] - 10 / 12) < 0.03 and abs(frac["val"] - 1 / 12) < 0.03 and abs(frac["test"] - 1 / 12) < 0.03
    assert any("pressure altitude" in n for n in notes)
    assert splits["train"]["alt_fused_m"].notna().all()
    for col in dataset.INPUTS + dataset.TARGETS + ["current_safe_a", "campaign", "session", "t_ns"]:
        assert col in splits["train"].columns


def test_small_campaigns_are_pooled_by_kind_and_each_large_campaign_is_split():
    frames = dict(FRAMES)
    for k in range(4):                                   # four sites with three flights each
        frames[f"flight_{k}"] = _labeled(f"flight_{k}", 3, 900, 10 + k)
    kinds = {c: "chamber" if c.startswith("chamber") else "flight" for c in frames}
    splits, _ = dataset.build_dataset(frames, dataset.DatasetConfig(), seed=5, kinds=kinds)
    ch = {s: int((v["campaign"] == "chamber_b").sum()) for s, v in splits.items()}
    assert all(ch[s] > 0 for s in dataset.SPLITS)       # the 90-session campaign lies in every split
    small = {s: int(v["campaign"].isin([f"flight_{k}" for k in range(4)] + ["flight_a"]).sum())
             for s, v in splits.items()}
    assert small["train"] > 0 and small["val"] + small["test"] > 0


def test_split_is_deterministic_and_seeded():
    a, _ = dataset.build_dataset(FRAMES, dataset.DatasetConfig(), seed=5)
    b, _ = dataset.build_dataset({k: FRAMES[k] for k in reversed(list(FRAMES))}, dataset.DatasetConfig(), seed=5)
    c, _ = dataset.build_dataset(FRAMES, dataset.DatasetConfig(), seed=6)
    sess = lambda d: sorted(set(d["test"]["session"]))
    assert sess(a) == sess(b) and sess(a) != sess(c)
    pd.testing.assert_frame_equal(a["train"], b["train"])


def test_non_finite_rows_are_counted_and_infeasible_optionally_dropped():
    f = {k: v.copy() for k, v in FRAMES.items()}
    f["flight_a"].loc[[0, 1, 2], "motor_temp_c"] = np.nan
    led = dataset.Ledger("all", "dataset")
    splits, _ = dataset.build_dataset(f, dataset.DatasetConfig(drop_infeasible=True), seed=5, ledger=led)
    assert led.removed["non_finite_input_or_target"] == 3
    # row 0 is both non-finite and infeasible: counted once, under the first filter
    assert led.removed["infeasible_label"] == int((~f["flight_a"]["label_feasible"]).sum()) - 1
    assert all(v["label_feasible"].all() for v in splits.values())


def test_stage_writes_splits_card_and_metrics(tmp_path):
    root = tmp_path
    (root / "dvc.yaml").write_text("stages: {}\n")
    (root / "params.yaml").write_text("seed: 3\ncampaigns:\n  flight_a: {kind: flight}\n  chamber_b: {kind: chamber}\n"
                                      "  empty_c: {kind: flight}\n")
    metrics = {"flight_a": {"samples": 100, "infeasible": 2, "seconds": 0.02, "grid_ddelta_deg": 0.1,
                            "grid_domega_rpm": 0.01, "optimality_gap_max_pct": 0.0001, "optimality_checked": 20,
                            "labels_per_s": 5000.0, "skipped": None},
               "chamber_b": {"samples": 50, "infeasible": 0, "seconds": 0.01, "grid_ddelta_deg": 0.1,
                             "grid_domega_rpm": 0.02, "optimality_gap_max_pct": -0.001, "optimality_checked": 20,
                             "labels_per_s": 5000.0, "skipped": None},
               "empty_c": {"samples": 0, "infeasible": 0, "seconds": 0.0, "skipped": "no mass"}}
    for cid in metrics:
        folder = root / "data" / "labeled" / cid
        folder.mkdir(parents=True)
        frame = FRAMES.get(cid, FRAMES["flight_a"].iloc[:0])
        frame.to_parquet(folder / "labeled.parquet")
        (folder / "label_metrics.json").write_text(json.dumps(metrics[cid]))
    m = dataset.run_stage(root)
    assert sum(m["rows"].values()) == sum(len(f) for f in FRAMES.values())
    lab = json.loads((root / "reports" / "metrics" / "labels.json").read_text())
    assert lab["samples"] == 150 and lab["infeasible"] == 2 and lab["optimality_gap_max_pct"] == 0.0001
    assert abs(lab["labels_per_s"] - 5000.0) < 1e-6 and lab["skipped"] == {"empty_c": "no mass"}
    card = (root / "reports" / "dataset.md").read_text()
    assert "altitude band" in card and "chamber_b" in card and "skipped empty_c" in card
    for s in dataset.SPLITS:
        assert (root / "data" / "processed" / "dataset" / f"{s}.parquet").is_file()


def _pool_frames():
    frames = {"chamber_b": FRAMES["chamber_b"]}
    for k in range(4):                                   # four sites with three flights each: one pooled stratum
        frames[f"flight_{k}"] = _labeled(f"flight_{k}", 3, 900, 10 + k)
    return frames


def test_appending_a_campaign_moves_no_existing_session():
    """Stable membership (issue 15): a campaign appended to the order is assigned after the existing ones, so
    every existing session keeps its split; the new campaign's rows are all in some split (none dropped)."""
    frames = _pool_frames()
    kinds = {c: "chamber" if c.startswith("chamber") else "flight" for c in list(frames) + ["flight_new"]}
    order = list(frames)
    before, _ = dataset.build_dataset(frames, dataset.DatasetConfig(), seed=5, kinds=kinds, campaign_order=order)
    grown = dict(frames, flight_new=_labeled("flight_new", 3, 900, 99))
    after, _ = dataset.build_dataset(grown, dataset.DatasetConfig(), seed=5, kinds=kinds,
                                     campaign_order=order + ["flight_new"])

    def owner(splits):
        return {k: s for s, df in splits.items() for k in set(zip(df["campaign"], df["session"]))}

    old, new = owner(before), owner(after)
    assert {k: new[k] for k in old} == old
    assert sum(len(v) for v in after.values()) == sum(len(v) for v in before.values()) + len(grown["flight_new"])
    # The same campaign put first in the order is assigned before the others: then existing sessions move (the
    # rule is what keeps them, not luck of the fixture).
    first, _ = dataset.build_dataset(grown, dataset.DatasetConfig(), seed=5, kinds=kinds,
                                     campaign_order=["flight_new"] + order)
    moved = {k for k, s in owner(first).items() if k in old and old[k] != s}
    assert moved, "putting the new campaign first moved no session: the fixture does not exercise the order"


def _write_labeled(root, frames) -> dict:
    """The label stage's outputs of ``frames`` under ``root`` (and an empty dvc.yaml); returns each campaign's
    params.yaml entry text."""
    (root / "dvc.yaml").write_text("stages: {}\n")
    for cid, frame in frames.items():
        folder = root / "data" / "labeled" / cid
        folder.mkdir(parents=True)
        frame.to_parquet(folder / "labeled.parquet")
        (folder / "label_metrics.json").write_text(json.dumps({"samples": len(frame), "infeasible": 0, "grid_ddelta_deg": 0.1}))
    return {c: "{kind: %s}" % ("chamber" if c.startswith("chamber") else "flight") for c in frames}


def test_stage_split_without_new_sessions_is_byte_identical(tmp_path):
    """Through the stage: params.yaml order is the campaign order; after `campaign add` appends a flight, the
    split files that received none of its sessions are byte-identical (DVC sees them unchanged)."""
    frames = _pool_frames()
    frames["flight_new"] = _labeled("flight_new", 3, 900, 99)
    entries = _write_labeled(tmp_path, frames)

    def run(cids):
        (tmp_path / "params.yaml").write_text("seed: 5\ncampaigns:\n" + "".join(f"  {c}: {entries[c]}\n" for c in cids))
        dataset.run_stage(tmp_path)
        folder = tmp_path / "data" / "processed" / "dataset"
        return {s: (folder / f"{s}.parquet").read_bytes() for s in dataset.SPLITS}, \
            {s: set(pd.read_parquet(folder / f"{s}.parquet")["campaign"]) for s in dataset.SPLITS}

    old = [c for c in frames if c != "flight_new"]
    b0, _ = run(old)
    b1, campaigns1 = run(old + ["flight_new"])
    received = {s for s in dataset.SPLITS if "flight_new" in campaigns1[s]}
    unchanged = set(dataset.SPLITS) - received
    assert received and unchanged, (received, unchanged)
    for s in unchanged:
        assert b1[s] == b0[s], f"split {s} got no new session but its file changed"
    for s in received:
        assert b1[s] != b0[s]


def test_held_out_campaign_leaves_the_splits_byte_identical_and_goes_whole_to_holdout(tmp_path):
    """Issue 15 item 4: with dataset.train_campaigns a list, an added campaign it does not name changes no split
    file (so DVC skips train, quantize and evaluate); all its rows are in holdout.parquet, none lost (ledger)."""
    frames = _pool_frames()
    frames["flight_new"] = _labeled("flight_new", 3, 900, 99)
    entries = _write_labeled(tmp_path, frames)
    old = [c for c in frames if c != "flight_new"]
    folder = tmp_path / "data" / "processed" / "dataset"

    def run(cids, trained):
        (tmp_path / "params.yaml").write_text(
            "seed: 5\ncampaigns:\n" + "".join(f"  {c}: {entries[c]}\n" for c in cids)
            + f"dataset:\n  train_campaigns: [{', '.join(trained)}]\n")
        m = dataset.run_stage(tmp_path)
        return m, {s: (folder / f"{s}.parquet").read_bytes() for s in (*dataset.SPLITS, dataset.HOLDOUT)}

    _, b0 = run(old, old)
    m1, b1 = run(old + ["flight_new"], old)
    for s in dataset.SPLITS:
        assert b1[s] == b0[s], f"split {s} changed although the new campaign is held out"
    held = pd.read_parquet(folder / "holdout.parquet")
    assert set(held["campaign"]) == {"flight_new"} and len(held) == len(frames["flight_new"])
    assert m1["holdout"] == {"rows": len(frames["flight_new"]), "campaigns": ["flight_new"]}
    ledger = json.loads((folder / "ledger.json").read_text())     # the ledger's out is what the four files hold
    assert ledger["rows_out"] == sum(len(pd.read_parquet(folder / f"{s}.parquet")) for s in (*dataset.SPLITS, "holdout"))
    assert "flight_new: held out" in (tmp_path / "reports" / "dataset.md").read_text()
    # Training on it (appended to the list): it now enters the splits, and no existing session moves.
    _, b2 = run(old + ["flight_new"], old + ["flight_new"])
    assert len(pd.read_parquet(folder / "holdout.parquet")) == 0
    new_owner = {k: s for s in dataset.SPLITS
                 for k in set(zip(*(pd.read_parquet(folder / f"{s}.parquet")[c] for c in ("campaign", "session"))))}
    assert {k[0] for k in new_owner} == set(frames)
    assert any(b2[s] != b0[s] for s in dataset.SPLITS)
    for s in dataset.SPLITS:
        before = pd.read_parquet(io.BytesIO(b0[s]))
        for key in set(zip(before["campaign"], before["session"])):
            assert new_owner[key] == s, f"{key} moved from {s} to {new_owner[key]}"


def test_train_campaigns_none_trains_on_every_campaign_and_bad_values_are_refused():
    splits, _ = dataset.build_dataset(FRAMES, dataset.DatasetConfig(train_campaigns=None), seed=5)
    assert len(splits[dataset.HOLDOUT]) == 0 and sum(len(splits[s]) for s in dataset.SPLITS) == sum(map(len, FRAMES.values()))
    splits, notes = dataset.build_dataset(FRAMES, dataset.DatasetConfig(train_campaigns=("flight_a", "gone")), seed=5)
    assert set(splits[dataset.HOLDOUT]["campaign"]) == {"chamber_b"} and len(splits[dataset.HOLDOUT]) == len(FRAMES["chamber_b"])
    assert any("gone: no such labeled campaign" in n for n in notes)
    for bad, needle in (("flight_a", "a list of campaign ids"), (["a", "a"], "listed more than once")):
        try:
            dataset.DatasetConfig.from_params({"train_campaigns": bad})
        except ValueError as exc:
            assert needle in str(exc)
        else:
            raise AssertionError(f"train_campaigns={bad!r} accepted")


def test_promotion_order_is_the_training_list_s_not_params_order():
    """Two held-out flights promoted in the other order than they were registered: each keeps its sessions where
    they went when it was promoted, because the split follows dataset.train_campaigns' order (not params.yaml's)."""
    frames = _pool_frames()
    frames["flight_new1"] = _labeled("flight_new1", 3, 900, 98)
    frames["flight_new2"] = _labeled("flight_new2", 3, 900, 99)
    kinds = {c: "chamber" if c.startswith("chamber") else "flight" for c in frames}
    params_order = list(frames)                       # registered: ..., flight_new1, flight_new2
    old = params_order[:-2]

    def owner(trained):
        cfg = dataset.DatasetConfig(train_campaigns=tuple(trained))
        out, _ = dataset.build_dataset(frames, cfg, seed=5, kinds=kinds, campaign_order=params_order)
        return {k: s for s in dataset.SPLITS for k in set(zip(out[s]["campaign"], out[s]["session"]))}

    first = owner(old + ["flight_new2"])              # flight_new2 promoted first ...
    second = owner(old + ["flight_new2", "flight_new1"])   # ... then flight_new1
    assert {k: second[k] for k in first} == first
    # In params.yaml order flight_new1 would be assigned before flight_new2 and move some of its sessions: the
    # fixture exercises the order (the list's order is what keeps them).
    by_params = owner(old + ["flight_new1", "flight_new2"])
    assert any(by_params[k] != s for k, s in first.items()), "the fixture does not exercise the promotion order"


def test_stage_refuses_a_training_list_that_names_no_campaign(tmp_path):
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    folder = tmp_path / "data" / "labeled" / "flight_a"
    folder.mkdir(parents=True)
    FRAMES["flight_a"].to_parquet(folder / "labeled.parquet")
    (folder / "label_metrics.json").write_text(json.dumps({"samples": 1, "infeasible": 0, "grid_ddelta_deg": 0.1}))
    for value, needle in (("[flight_a, flihgt_b]", "dataset.train_campaigns: flihgt_b not a campaign of params.yaml "
                                                   "campaigns (registered: flight_a)"),
                          ("flight_a", "dataset.train_campaigns: a list of campaign ids"),
                          ("[flight_a, flight_a]", "flight_a listed more than once")):
        (tmp_path / "params.yaml").write_text(f"seed: 3\ncampaigns:\n  flight_a: {{kind: flight}}\n"
                                              f"dataset:\n  train_campaigns: {value}\n")
        try:
            dataset.run_stage(tmp_path)
        except dataset.DatasetError as exc:
            assert needle in str(exc), str(exc)
        else:
            raise AssertionError(f"train_campaigns: {value} accepted")

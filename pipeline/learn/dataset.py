"""Dataset stage: all labeled campaigns -> train / val / test splits by session, and the dataset card.

Inputs X (paper §3.2, 7 dimensions): H_fusion ``alt_fused_m``, T_env ``amb_temp_c``, P_abs ``pressure_pa``,
RH ``rh_pct``, I_motor ``esc_input_current_a`` (the ESC input current: flight ESC telemetry, the stand's supply
current; not the motor phase current), omega_motor ``omega_rpm``, T_surface ``motor_temp_c``. Targets Y:
``omega_opt_rpm``, ``pitch_opt_deg``, ``current_limit_a``; plus ``current_safe_a`` (I_safe of the loss),
``campaign``, ``session``, ``t_ns``. Chamber frames have no EKF altitude; where ``alt_fused_m`` is absent
H_fusion is the ISA pressure altitude of the chamber pressure (what the barometric channel of the fusion
would give), stated in the card.

Split rule (never by random rows: 20 Hz neighbours are nearly identical and would leak): the unit is a
session (one flight or one chamber run). Sessions are split within strata so that every campaign (or, for
campaigns with fewer than ``min_sessions_per_stratum`` sessions, every pool of such campaigns of one kind)
is represented in the splits in the target proportions. Within a stratum, sessions are taken campaign by
campaign in the order of ``params.yaml: campaigns`` (the order ``haarn campaign add`` appends to; campaigns
not listed there follow, by name), and within a campaign in md5(seed, campaign, session) order (stable,
independent of file order); each in turn goes to the split whose row count is furthest below its target
share (train : val : test = 10000 : 1000 : 1000 by default, the paper's 10,000 : 2,000 with val and test
each half of the rest), measured as target_share * rows_so_far_plus_this - rows_in_split. Every session
therefore lies in exactly one split; the proportions are met to within one session's rows.

Stable membership (issue 15): because a stratum is filled campaign by campaign, a campaign appended to
``params.yaml`` is assigned after every existing one and **no existing session changes split**; the new
campaign's sessions go, one by one, to the split then furthest below its share. A split that receives none
of them is written byte-identical (rows sorted by campaign, session, t_ns), so DVC sees it unchanged.
(The whole-pool md5 order used before interleaved a new campaign's sessions with the old ones and moved
the later ones to other splits.) What this buys downstream is stated in docs/scaling.md ("What reruns when
a campaign is added"): ``train`` reads all three splits (val for early stopping, test for its metrics), so
it reruns whenever the new campaign contributes rows to any split.

Trained and held-out campaigns (issue 15 item 4): with ``dataset.train_campaigns`` a list, only the campaigns
it names are split into train / val / test, in the list's order (``haarn campaign train <id>`` appends to it,
so promoting a campaign never moves an existing session either); every other campaign of a vehicle in
``dataset.vehicles`` is **held out**: all its rows go to ``holdout.parquet``, which ``train`` and ``quantize``
do not read and the ``holdout`` stage scores the current models on. Adding a campaign therefore leaves the
three split files byte-identical and the model as it is until the campaign is named there: the data engineer
sees how the deployed model does on the new flights before deciding to train on them. ``null`` trains on
every campaign (each added campaign then reruns training).
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .. import atomicio
from ..config import Paths, load_params, reject_unknown_keys
from ..labels.bus import bus_voltage_column
from ..ledger import Ledger
from ..physics import atmosphere
from ..vehicles import campaign_vehicle

INPUTS = ["alt_fused_m", "amb_temp_c", "pressure_pa", "rh_pct", "esc_input_current_a", "omega_rpm", "motor_temp_c"]
TARGETS = ["omega_opt_rpm", "pitch_opt_deg", "current_limit_a"]
EXTRA = ["current_safe_a", "campaign", "session", "t_ns", "label_feasible", "thrust_req_n", "vehicle", "bus_voltage_v"]
SPLITS = ("train", "val", "test")
HOLDOUT = "holdout"       # campaigns not in dataset.train_campaigns: scored by the `holdout` stage, never trained on
ALT_BANDS_M = [-1000, 1000, 2000, 3000, 4000, 5000, 6000]


class DatasetError(ValueError):
    pass


@dataclass(frozen=True)
class DatasetConfig:
    proportions: tuple = (10000, 1000, 1000)
    min_sessions_per_stratum: int = 12   # smaller campaigns are pooled by kind before splitting
    drop_infeasible: bool = False     # infeasible labels carry the max-thrust pair: kept by default
    vehicles: tuple = ("haarn-hex-50kg",)   # labels of these vehicles only; more than one mixes vehicles (issue 12)
    train_campaigns: tuple | None = None    # None: every campaign; else only these are split, the rest held out

    @classmethod
    def from_params(cls, section: dict | None) -> "DatasetConfig":
        section = dict(section or {})
        reject_unknown_keys(section, cls, "params.yaml dataset", error=DatasetError)
        if "proportions" in section:
            section["proportions"] = tuple(float(v) for v in section["proportions"])
        if "vehicles" in section:
            v = section["vehicles"]
            if isinstance(v, str) or not v:
                raise DatasetError("params.yaml dataset.vehicles: a non-empty list of vehicle names, e.g. [haarn-hex-50kg]")
            section["vehicles"] = tuple(str(x) for x in v)
        if section.get("train_campaigns") is not None:
            v = section["train_campaigns"]
            if isinstance(v, str) or not isinstance(v, (list, tuple)):
                raise DatasetError("params.yaml dataset.train_campaigns: a list of campaign ids (or null: every "
                                   f"campaign), got {v!r}")
            names = [str(x) for x in v]
            dup = sorted({x for x in names if names.count(x) > 1})
            if dup:
                raise DatasetError(f"params.yaml dataset.train_campaigns: {', '.join(dup)} listed more than once")
            section["train_campaigns"] = tuple(names)
        return cls(**section)

    def trains_on(self, campaign: str) -> bool:
        return self.train_campaigns is None or campaign in self.train_campaigns


def _session_key(seed: int, campaign: str, session: str) -> str:
    return hashlib.md5(f"{seed}:{campaign}/{session}".encode()).hexdigest()


def assign_splits(sizes: pd.DataFrame, proportions, seed: int, campaign_order=None) -> dict:
    """sizes: rows per (campaign, session) in column ``rows``. Returns {(campaign, session): split}.

    Sessions are taken campaign by campaign in ``campaign_order`` (campaigns not in it follow, by name), and
    within a campaign in seeded md5 order: appending a campaign to the order never moves an existing session."""
    share = np.asarray(proportions, float) / float(np.sum(proportions))
    rank = {c: i for i, c in enumerate(campaign_order or [])}

    def campaign_key(c):
        return (rank[c], "") if c in rank else (len(rank), c)

    order = sorted(((campaign_key(c), _session_key(seed, c, s), c, s, int(n)) for (c, s), n in sizes["rows"].items()))
    counts = np.zeros(len(SPLITS))
    out = {}
    for _, _, c, s, n in order:
        deficit = share * (counts.sum() + n) - counts
        k = int(np.argmax(deficit))
        out[(c, s)] = SPLITS[k]
        counts[k] += n
    return out


def strata_of(sizes: pd.DataFrame, kinds: dict, min_sessions: int) -> np.ndarray:
    """Stratum per (campaign, session): the campaign when it has >= ``min_sessions`` sessions, else the pool
    of the small campaigns of its kind (e.g. the flights: three sorties per site cannot be cut 10:1:1)."""
    per_campaign = sizes.groupby(level="campaign").size()
    camp = sizes.index.get_level_values("campaign")
    return np.array([c if per_campaign[c] >= min_sessions else f"pool:{kinds.get(c, 'unknown')}" for c in camp])


def build_dataset(frames: dict, config: DatasetConfig, seed: int, ledger: Ledger | None = None,
                  kinds: dict | None = None, vehicles: dict | None = None, campaign_order=None,
                  buses: dict | None = None):
    """frames: campaign -> labeled frame; kinds: campaign -> flight|chamber; vehicles: campaign -> vehicle name
    (default: the paper's vehicle); campaign_order: the order of ``params.yaml: campaigns`` (stable membership,
    module docstring; default: by name; ``config.train_campaigns``, when a list, takes its place). Campaigns of a
    vehicle not in ``config.vehicles`` are left out (counted as ``other_vehicle``); campaigns not in
    ``config.train_campaigns`` go whole to ``HOLDOUT``; buses: campaign -> the column its labels took V from
    (``labels.bus.bus_voltage_column`` with the label stage's kind; default: that rule with ``kinds``), copied
    as ``bus_voltage_v``.
    Returns ({split: frame, HOLDOUT: frame}, notes)."""
    ledger = ledger or Ledger("dataset", "dataset")
    parts, notes = [], []
    for cid in sorted(frames):
        df = frames[cid]
        ledger.start(len(df))
        vehicle = (vehicles or {}).get(cid, "haarn-hex-50kg")
        if vehicle not in config.vehicles:
            ledger.remove("other_vehicle", len(df))
            if len(df):
                notes.append(f"{cid}: vehicle {vehicle} left out (dataset.vehicles: {', '.join(config.vehicles)})")
            continue
        if len(df) == 0:
            continue
        df = df.copy()
        df["campaign"] = cid
        df["vehicle"] = vehicle
        df["session"] = df["session"].astype(str)
        bus = (buses or {}).get(cid) or bus_voltage_column(df.columns, (kinds or {}).get(cid, "flight"))
        if bus in df.columns:    # the V the labels were made at (train.augment relabels copies with it)
            df["bus_voltage_v"] = df[bus].astype(float)
        if "alt_fused_m" not in df.columns or df["alt_fused_m"].isna().all():
            df["alt_fused_m"] = atmosphere.pressure_altitude(df["pressure_pa"].to_numpy(float))
            notes.append(f"{cid}: H_fusion = ISA pressure altitude of pressure_pa (no EKF altitude)")
        missing = [c for c in INPUTS + TARGETS + ["session", "t_ns"] if c not in df.columns]
        if missing:
            raise DatasetError(f"labeled frame of {cid}: column(s) {missing} missing")
        bad = ~np.isfinite(df[INPUTS + TARGETS].to_numpy(float)).all(axis=1)
        ledger.remove("non_finite_input_or_target", int(bad.sum()))
        df = df[~bad]
        if config.drop_infeasible:
            inf = ~df["label_feasible"].astype(bool)
            ledger.remove("infeasible_label", int(inf.sum()))
            df = df[~inf]
        parts.append(df)
    cols = INPUTS + TARGETS + EXTRA
    if config.train_campaigns is not None:
        campaign_order = list(config.train_campaigns)
        absent = [c for c in config.train_campaigns if c not in frames]
        if absent:
            notes.append(f"dataset.train_campaigns names {', '.join(absent)}: no such labeled campaign (ignored)")
    trained = [p for p in parts if config.trains_on(str(p["campaign"].iloc[0]))]
    held = [p for p in parts if not config.trains_on(str(p["campaign"].iloc[0]))]
    empty = pd.DataFrame({c: pd.Series(dtype=float) for c in cols})
    out = {s: empty.copy() for s in SPLITS}
    if trained:
        allrows = pd.concat(trained, ignore_index=True)
        sizes = allrows.groupby(["campaign", "session"]).size().to_frame("rows")
        which = {}
        for _, group in sizes.groupby(strata_of(sizes, kinds or {}, config.min_sessions_per_stratum)):
            which.update(assign_splits(group, config.proportions, seed, campaign_order))
        keys = list(zip(allrows["campaign"], allrows["session"]))
        split_col = np.array([which[k] for k in keys])
        for s in SPLITS:
            out[s] = _sorted(allrows.loc[split_col == s, [c for c in cols if c in allrows.columns]])
    held_rows = pd.concat(held, ignore_index=True) if held else empty
    out[HOLDOUT] = _sorted(held_rows[[c for c in cols if c in held_rows.columns]])
    for cid in sorted({str(p["campaign"].iloc[0]) for p in held}):
        notes.append(f"{cid}: held out (not in dataset.train_campaigns): scored by the `holdout` stage, not trained on")
    ledger.finish(sum(len(v) for v in out.values()))
    return out, notes


def _sorted(frame: pd.DataFrame) -> pd.DataFrame:
    return frame.sort_values(["campaign", "session", "t_ns"], kind="stable").reset_index(drop=True)


# ----------------------------------------------------------------------------------------- card
def _band(alt):
    return pd.cut(alt, ALT_BANDS_M, right=False).astype(str)


def dataset_card(splits: dict, notes: list, label_metrics: dict, config: DatasetConfig, seed: int) -> str:
    allrows = pd.concat([v.assign(split=k) for k, v in splits.items()], ignore_index=True)
    order = "dataset.train_campaigns order" if config.train_campaigns is not None else "params.yaml order"
    lines = ["# Dataset card", "",
             f"Splits by session (campaigns in {order}, sessions in seeded md5 order, seed {seed}, "
             f"greedy to proportions "
             f"{':'.join(str(int(p)) for p in config.proportions)} within each stratum: a campaign with >= "
             f"{config.min_sessions_per_stratum} sessions, else the pool of such campaigns of its kind); "
             f"no session spans two splits.", ""]
    n = {k: len(v) for k, v in splits.items()}
    shown = SPLITS + ((HOLDOUT,) if HOLDOUT in splits else ())
    lines += ["| split | rows | sessions |", "|---|---|---|"]
    for k in shown:
        lines.append(f"| {k} | {n[k]} | {splits[k].groupby(['campaign', 'session']).ngroups if n[k] else 0} |")
    if config.train_campaigns is not None:
        lines += ["", f"Trained on: the campaigns of `dataset.train_campaigns` ({len(config.train_campaigns)}). Every "
                  "other campaign of the data set's vehicles is held out: its rows are in `holdout.parquet`, scored "
                  "by the `holdout` stage (reports/metrics/holdout.json), never trained on; `haarn campaign train "
                  "<id>` adds one to the training (the next `dvc repro` retrains)."]
    if len(allrows):
        lines += ["", "## Rows by campaign and split", "", "| campaign | " + " | ".join(shown) + " | infeasible |",
                  "|---|" + "---|" * (len(shown) + 1)]
        for cid, g in allrows.groupby("campaign"):
            cnt = g["split"].value_counts()
            lines.append(f"| {cid} | " + " | ".join(str(int(cnt.get(s, 0))) for s in shown)
                         + f" | {int((~g['label_feasible'].astype(bool)).sum())} |")
        lines += ["", "## Rows by altitude band (H_fusion) and load (thrust required per rotor)", ""]
        load = pd.cut(allrows["thrust_req_n"], [0, 40, 60, 80, 100, 1e9], right=False,
                      labels=["<40 N", "40-60 N", "60-80 N", "80-100 N", ">=100 N"]).astype(str)
        tab = pd.crosstab(_band(allrows["alt_fused_m"]), load)
        lines += ["| altitude band [m] | " + " | ".join(tab.columns) + " |", "|---|" + "---|" * len(tab.columns)]
        for band, row in tab.iterrows():
            lines.append(f"| {band} | " + " | ".join(str(int(v)) for v in row) + " |")
        lines += ["", "## Feature and target ranges", "", "| column | split | min | median | max |",
                  "|---|---|---|---|---|"]
        for c in INPUTS + TARGETS + ["current_safe_a"]:
            for s in SPLITS:
                v = splits[s][c]
                if len(v):
                    lines.append(f"| {c} | {s} | {v.min():.4g} | {v.median():.4g} | {v.max():.4g} |")
    lines += ["", "## Labels", "",
              f"- samples labeled: {label_metrics.get('samples', 0)}, infeasible (flagged, max-thrust pair as "
              f"target): {label_metrics.get('infeasible', 0)}",
              f"- grid: delta step {label_metrics.get('grid_ddelta_deg')} deg, speed resolution reached "
              f"{label_metrics.get('grid_domega_rpm')} rpm; optimality gap max "
              f"{label_metrics.get('optimality_gap_max_pct')} % on {label_metrics.get('optimality_checked', 0)} "
              f"audited labels"]
    for cid, reason in (label_metrics.get("skipped") or {}).items():
        lines.append(f"- skipped {cid}: {reason}")
    for note in notes:
        lines.append(f"- {note}")
    return "\n".join(lines) + "\n"


def combine_label_metrics(per_campaign: dict) -> dict:
    """Sum / max the per-campaign label metrics into reports/metrics/labels.json."""
    samples = sum(m.get("samples", 0) for m in per_campaign.values())
    seconds = sum(m.get("label_seconds", m.get("seconds", 0.0)) for m in per_campaign.values() if m.get("samples", 0))
    gaps = [m["optimality_gap_max_pct"] for m in per_campaign.values() if m.get("optimality_gap_max_pct") is not None]
    ddelta = [m["grid_ddelta_deg"] for m in per_campaign.values() if m.get("samples")]
    return {
        "samples": samples,
        "infeasible": sum(m.get("infeasible", 0) for m in per_campaign.values()),
        "thermal_bound": sum(m.get("thermal_bound", 0) for m in per_campaign.values()),
        "thermal_conflict": sum(m.get("thermal_conflict", 0) for m in per_campaign.values()),
        "grid_domega_rpm": max([m.get("grid_domega_rpm", 0.0) for m in per_campaign.values()] or [0.0]),
        "grid_ddelta_deg": max(ddelta) if ddelta else None,
        "labels_per_s": samples / seconds if seconds > 0 else 0.0,
        "optimality_gap_max_pct": max(gaps) if gaps else None,
        "optimality_checked": sum(m.get("optimality_checked", 0) for m in per_campaign.values()),
        "per_campaign": {c: {k: m.get(k) for k in ("samples", "infeasible", "labels_per_s", "skipped")}
                         for c, m in sorted(per_campaign.items())},
        "skipped": {c: m["skipped"] for c, m in sorted(per_campaign.items()) if m.get("skipped")},
    }


def run_stage(root: Path | None = None) -> dict:
    paths = Paths(root)
    params = load_params(paths.root / "params.yaml")
    seed = int(params.get("seed", 0))
    config = DatasetConfig.from_params(params.get("dataset"))
    frames, per_metrics = {}, {}
    for cid in sorted(params.get("campaigns") or {}):
        folder = paths.labeled(cid)
        path = folder / "labeled.parquet"
        if not path.is_file():
            raise DatasetError(f"{path}: missing; run `dvc repro label@{cid}`")
        frames[cid] = pd.read_parquet(path)
        per_metrics[cid] = json.loads((folder / "label_metrics.json").read_text(encoding="utf-8"))
    ledger = Ledger("all", "dataset")
    kinds = {c: (e or {}).get("kind", "unknown") for c, e in (params.get("campaigns") or {}).items()}

    unknown = [c for c in (config.train_campaigns or ()) if c not in (params.get("campaigns") or {})]
    if unknown:
        raise DatasetError(f"params.yaml dataset.train_campaigns: {', '.join(unknown)} not a campaign of "
                           f"params.yaml campaigns (registered: {', '.join(params.get('campaigns') or {}) or 'none'})")
    vehicles = {c: campaign_vehicle(params, c) for c in frames}
    splits, notes = build_dataset(frames, config, seed, ledger, kinds, vehicles,
                                 campaign_order=list(params.get("campaigns") or {}),
                                 buses={c: bus_voltage_column(f.columns, ((params.get("campaigns") or {}).get(c) or {})
                                                              .get("kind", "flight")) for c, f in frames.items()})
    for s in (*SPLITS, HOLDOUT):
        atomicio.write_parquet(paths.dataset / f"{s}.parquet", splits[s])
    label_metrics = combine_label_metrics(per_metrics)
    atomicio.write_json(paths.metrics("labels"), label_metrics)
    ds_metrics = {"rows": {s: len(splits[s]) for s in SPLITS},
                  "sessions": {s: int(splits[s].groupby(["campaign", "session"]).ngroups) if len(splits[s]) else 0
                               for s in SPLITS},
                  "holdout": {"rows": len(splits[HOLDOUT]),
                              "campaigns": sorted(splits[HOLDOUT]["campaign"].astype(str).unique().tolist())},
                  "train_campaigns": (list(config.train_campaigns) if config.train_campaigns is not None else None),
                  "removed": ledger.to_dict()["removed"], "proportions": list(config.proportions),
                  "vehicles": list(config.vehicles), "mixes_vehicles": len(config.vehicles) > 1}
    atomicio.write_json(paths.metrics("dataset"), ds_metrics)
    atomicio.write_json(paths.dataset / "ledger.json", ledger.to_dict())
    atomicio.write_text(paths.reports / "dataset.md", dataset_card(splits, notes, label_metrics, config, seed))
    return ds_metrics

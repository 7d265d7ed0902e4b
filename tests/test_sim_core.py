"""The simulator: reproducible by seed, MCAP channels with schemas, CSV units, SOC window, clocks, truth apart."""
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from mcap.reader import make_reader

from pipeline import truth as truth_store
from pipeline.physics.params import PlantParams
from pipeline.sim import clocks as C
from pipeline.sim import sensors as S
from pipeline.sim.campaigns import SimConfigError, parse_sim_config
from pipeline.sim.manifests import FLIGHT_STREAMS
from pipeline.sim.run import simulate_all
from pipeline.sim.writers import STAND_COLUMNS

# A small battery makes a 30-s flight cross the whole SOC window (the default pack needs ~80 s).
SMALL_PACK = PlantParams().replace(battery={"capacity_ah": 3.0})


def tiny_params(seed=7):
    return {"seed": seed, "simulation": {
        "scale": 1.0, "sim_rate_hz": 100, "truth_rate_hz": 50,
        "campaigns": {
            "chamber_tiny": {"kind": "chamber", "protocol": "sweep", "temps_c": [0], "pressures_kpa": [60],
                             "thrust_n": [50], "pitch_deg": [10, 14], "hold_s": 1, "repeats": 3, "idle_s": 2,
                             "n_steps": 2, "step_s": 1},
            "thermal_tiny": {"kind": "chamber", "protocol": "thermal", "conditions": [[10, 80]], "heat_s": 10,
                             "cool_s": 5, "repeats": 1, "idle_s": 2},
            "flight_tiny": {"kind": "flight", "site": {"name": "T-4000", "alt_m": 4000.0}, "mass_kg": 42.0,
                            "flights": 1, "max_duration_s": 40.0, "soc_start": [0.78, 0.79],
                            "soc_stop": 0.635, "segment_s": 6.0, "climb_m": 10.0},
        }}}


def run_sim(root: Path, seed=7):
    cfg = parse_sim_config(tiny_params(seed))
    return simulate_all(cfg, root, plant=SMALL_PACK, workers=1, progress=False)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim_a")
    return root, run_sim(root)


def all_files(root: Path):
    return sorted(p.relative_to(root) for p in (root / "data").rglob("*") if p.is_file())


def test_same_seed_gives_byte_identical_files(sim, tmp_path):
    root_a, _ = sim
    root_b = tmp_path / "b"
    run_sim(root_b)
    files_a, files_b = all_files(root_a), all_files(root_b)
    assert files_a == files_b and len(files_a) >= 8
    for rel in files_a:
        assert (root_a / rel).read_bytes() == (root_b / rel).read_bytes(), f"{rel} differs between two runs"
    root_c = tmp_path / "c"
    run_sim(root_c, seed=8)
    mcap = Path("data/raw/sim/flight_tiny/flight_000.mcap")
    csv = Path("data/raw/sim/chamber_tiny/runs/run_000.csv")
    assert (root_a / mcap).read_bytes() != (root_c / mcap).read_bytes()
    assert (root_a / csv).read_bytes() != (root_c / csv).read_bytes()


def expected_topics(n_rotors=6):
    out = []
    for _stream, (topic, _cols) in FLIGHT_STREAMS.items():
        out += [topic.format(motor=j) for j in range(n_rotors)] if "{motor}" in topic else [topic]
    return out


def test_mcap_lists_every_channel_with_its_schema(sim):
    root, _ = sim
    path = root / "data/raw/sim/flight_tiny/flight_000.mcap"
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        header = reader.get_header()
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert sorted(topics) == sorted(expected_topics())
        for ch in topics.values():
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema" and ch.message_encoding == "json"
            props = json.loads(schema.data)["properties"]
            assert props and all("description" in v for v in props.values())       # units
            assert summary.statistics.channel_message_counts[ch.id] > 0, ch.topic
        assert header.library == "haarn-sim"
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        last, n = -1, 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert message.log_time >= last, "log_time must be non-decreasing as a recorder writes it"
            last = message.log_time
            payload = json.loads(message.data)
            assert set(payload) == set(json.loads(schema.data)["properties"]), channel.topic
            n += 1
        assert n == sum(summary.statistics.channel_message_counts.values())


def test_manifest_matches_contract_and_files(sim):
    root, _ = sim
    man = yaml.safe_load((root / "data/raw/sim/flight_tiny/campaign.yaml").read_text(encoding="utf-8"))
    assert man["schema_version"] == 1 and man["id"] == "flight_tiny" and man["kind"] == "flight"
    assert man["vehicle"] == {"mass_kg": 42.0, "n_rotors": 6}
    assert man["files"] == [{"path": "flight_*.mcap", "format": "mcap"}]
    assert set(man["streams"]) == {"baro", "gps", "esc", "battery", "ambient", "motor_temp", "pitch", "command"}
    assert man["streams"]["battery"]["fields"]["soc_pct"] == {"field": "remaining", "unit": "frac"}
    cman = yaml.safe_load((root / "data/raw/sim/chamber_tiny/campaign.yaml").read_text(encoding="utf-8"))
    assert cman["kind"] == "chamber" and cman["files"][0]["format"] == "stand_csv"
    assert sorted(p.name for p in (root / "data/raw/sim/chamber_tiny").glob(cman["files"][0]["path"])) == \
        ["run_000.csv", "run_001.csv", "run_002.csv"]
    header = (root / "data/raw/sim/chamber_tiny/runs/run_000.csv").read_text(encoding="utf-8").splitlines()[0]
    names = {h.rsplit(" (", 1)[0] for h in header.split(",")}
    for stream in cman["streams"].values():
        for spec in stream["fields"].values():
            assert "value" in spec or spec["field"] in names


def test_csv_headers_carry_units(sim):
    root, _ = sim
    for path in sorted((root / "data/raw/sim").glob("*/runs/*.csv")):
        raw = path.read_bytes()
        text = raw.decode("utf-8")                      # strict UTF-8, no BOM
        assert not raw.startswith(b"\xef\xbb\xbf")
        header = text.splitlines()[0].split(",")
        assert header == [h for h, _k, _d in STAND_COLUMNS]
        for h in header:
            assert re.fullmatch(r"[^()]+ \([^()]+\)", h), f"{path.name}: header {h!r} has no unit"
        assert not any("SOC" in h or "Battery" in h for h in header)
        df = pd.read_csv(path)
        assert len(df) > 20 and df.notna().all().all()
        assert (df["Thrust (N)"].max() > 20) and df["Time (s)"].is_monotonic_increasing
    assert "Torque (N·m)" in header and "Chamber Temperature (°C)" in header and "ESC signal (µs)" in header


def test_soc_moves_through_and_out_of_window(sim):
    root, _ = sim
    _meta, truth = truth_store.load_truth("flight_tiny", root)
    soc = truth["soc_frac"]
    assert soc.max() > 0.75 and soc.min() < 0.65 and soc.is_monotonic_decreasing
    with open(root / "data/raw/sim/flight_tiny/flight_000.mcap", "rb") as fh:
        rem = [json.loads(m.data)["remaining"] for _s, _c, m in make_reader(fh).iter_messages(topics=["/battery"])]
    assert max(rem) > 0.75 and min(rem) < 0.65
    inside = np.mean([(0.65 <= r <= 0.75) for r in rem])
    assert 0.3 < inside < 0.95


def test_publish_minus_log_time_matches_true_clocks(sim):
    root, _ = sim
    meta, _ = truth_store.load_truth("flight_tiny", root)
    clocks = meta["sessions"]["flight_000"]["clocks"]
    topics = {"baro": "/sensors/baro", "gps": "/sensors/gps", "esc": "/esc/0", "battery": "/battery",
              "ambient": "/sensors/ambient", "motor_temp": "/motor_temp/3", "pitch": "/pitch/5", "command": "/cmd/1"}
    with open(root / "data/raw/sim/flight_tiny/flight_000.mcap", "rb") as fh:
        reader = make_reader(fh)
        for stream, topic in topics.items():
            c = clocks[stream]
            d, t = [], []
            for _s, _ch, m in reader.iter_messages(topics=[topic]):
                d.append(m.publish_time - m.log_time)
                t.append(m.log_time - c["t_ref_ns"])
            d, t = np.array(d, float), np.array(t, float)
            # publish - log = offset + drift*t - latency; latency = L0 + Exp(Lj): its median is L0 + ln2 Lj
            expect = c["offset_ns"] + c["drift_ppm"] * 1e-6 * t - (c["latency_ns"] + np.log(2) * c["latency_jitter_ns"])
            err = np.median(d - expect)
            assert abs(err) < 0.6e6, f"{stream}: median residual {err / 1e6:.3f} ms"
            if stream != "command":
                assert 10e6 <= abs(c["offset_ns"]) <= 50e6     # tens of ms, as configured
                assert np.all(d - expect < 5e6)


def test_truth_is_written_apart_and_complete(sim):
    root, metrics = sim
    raw = root / "data/raw"
    assert not any("truth" in p.name for p in raw.rglob("*"))
    for cid in ("chamber_tiny", "thermal_tiny", "flight_tiny"):
        meta, frame = truth_store.load_truth(cid, root)
        assert PlantParams.from_dict(meta["plant"]).to_dict() == meta["plant"]
        for col in ("t_ns", "session", "alt_m", "thrust_n", "motor_temp_c", "omega_rpm", "pitch_deg", "density_kgm3"):
            assert col in frame.columns, f"{cid}: {col}"
        assert frame["t_ns"].dtype == np.int64
        for session, info in meta["sessions"].items():
            assert {"offset_ns", "drift_ppm", "latency_ns", "t_ref_ns"} <= set(next(iter(info["clocks"].values())))
    meta, _ = truth_store.load_truth("flight_tiny", root)
    assert meta["plant"]["vehicle"]["mass_kg"] == 42.0
    assert truth_store.campaigns_with_truth(root) == ["chamber_tiny", "flight_tiny", "thermal_tiny"]
    for key in ("campaigns", "files", "messages", "samples_20hz"):
        assert metrics[key] > 0
    assert metrics["campaigns"] == 3 and metrics["files"] == 3 + 1 + 1   # 3 sweep runs, 1 thermal run, 1 flight


def test_sample_instants_follow_the_clock_model():
    rng = np.random.default_rng(1)
    clock = C.ClockModel(offset_ns=-25_000_000, drift_ppm=35.0, jitter_ns=0.0, latency_ns=2_000_000,
                         latency_jitter_ns=1e6, spike_prob=0.01, spike_ns=30_000_000)
    st = C.sample_instants(10**18, 10**18 + 60 * 10**9, 50.0, clock, rng)
    assert 2990 <= len(st.t_true_ns) <= 3010
    resid = st.publish_time_ns - st.t_true_ns - (clock.offset_ns + 35e-6 * (st.t_true_ns - 10**18))
    assert np.abs(resid).max() <= 1
    assert np.all(np.diff(st.log_time_ns) >= 0) and np.all(st.log_time_ns > st.t_true_ns)
    # the sensor's own period is exact: the FC sees it stretched by the drift
    period = np.median(np.diff(st.publish_time_ns))
    assert abs(period - 20_000_000) <= 1


def test_gauss_markov_has_its_variance_and_gps_exceeds_the_gate_sometimes():
    rng = np.random.default_rng(2)
    t = np.arange(200_000) * 0.1
    x = S.gauss_markov(t, 3.0, 5.0, rng)
    assert abs(x.std() - 3.0) < 0.15
    g = S.measure_gps(t[:36_000], np.full(36_000, 4000.0), np.zeros(36_000), np.zeros(36_000), 34.0, 108.0,
                      S.GpsSpec(), rng)
    frac_bad = np.mean(g["hdop"] > 2.0)
    assert 0.01 < frac_bad < 0.3
    assert 0.0 < np.mean(~g["keep"]) < 0.1 and np.any(g["fix_type"] < 3)
    err = g["alt"][g["fix_type"] == 3] - 4000.0
    assert 0.5 < np.std(err) < 6.0


def test_bad_config_names_the_key():
    p = tiny_params()
    p["simulation"]["campaigns"]["chamber_tiny"]["repeats"] = 2
    with pytest.raises(SimConfigError, match="chamber_tiny.*repeats"):
        parse_sim_config(p)
    p = tiny_params()
    p["simulation"]["campaigns"]["flight_tiny"]["altitude"] = 1
    with pytest.raises(SimConfigError, match="flight_tiny.*altitude"):
        parse_sim_config(p)


def test_result_does_not_depend_on_worker_count(sim, tmp_path):
    root_a, metrics_a = sim
    cfg = parse_sim_config(tiny_params())
    metrics_b = simulate_all(cfg, tmp_path, plant=SMALL_PACK, workers=2, progress=False)
    assert metrics_a == metrics_b
    for rel in all_files(root_a):
        assert (root_a / rel).read_bytes() == (tmp_path / rel).read_bytes(), rel


def test_scale_multiplies_flights_and_hold_times():
    from pipeline.sim.run import n_flights

    cfg = parse_sim_config({"seed": 1, "simulation": {"scale": 2.5, "campaigns": {
        "f": {"kind": "flight", "site": {"name": "x", "alt_m": 2000.0}, "flights": 4}}}})
    assert n_flights(cfg.campaigns["f"], cfg.scale) == 10
    assert n_flights(cfg.campaigns["f"], 0.01) == 1


def test_default_params_define_the_paper_campaigns():
    from pipeline.config import load_params, repo_root
    from pipeline.sim.campaigns import check_registered

    params = load_params(repo_root(Path(__file__).parent) / "params.yaml")
    cfg = parse_sim_config(params)
    assert check_registered(params, cfg) == []
    flights = {c.site["alt_m"] for c in cfg.campaigns.values() if c.kind == "flight"}
    # the paper's four plateau sites, plus 0, 1000 and 5500 m so that the evaluation's 0-5500 m sweep flies
    # inside the training data (issue 11)
    assert {2000.0, 3000.0, 4000.0, 4500.0} <= flights and min(flights) <= 0.0 and max(flights) >= 5500.0
    masses = [c.mass_kg for c in cfg.campaigns.values() if c.kind == "flight"]
    assert 20.0 <= min(masses) and max(masses) <= 50.0
    sweep = [c for c in cfg.campaigns.values() if c.kind == "chamber" and c.protocol == "sweep"]
    assert sweep and set(sweep[0].temps_c) == {-25, -10, 0, 10, 20}   # down to the 5500 m ISA air (-20.8 C)
    assert max(sweep[0].pressures_kpa) == 100 and min(sweep[0].pressures_kpa) == 50 and sweep[0].repeats >= 3

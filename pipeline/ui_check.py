"""Browser check of the MLflow UI (``make ui-check``): what a user sees, not what the API returns.

Starts ``mlflow server`` on the project's store (``tracking.tracking_uri``; ``HAARN_MLFLOW_URI`` overrides)
on a free port, then loads with a headless Chromium (Debian's ``chromium`` package; ``--install`` installs
it with apt-get when missing and running as root):

1. the artifact page of the champion's (else the latest) training run's ``evaluation/by_altitude.json`` —
   asserts the by-altitude table is rendered (its ``controller`` and ``alt_m`` columns and a controller);
2. the metric page of ``by_alt.ete_g_per_w`` against step (= altitude in m) for the two latest trainings
   made by ``dvc exp run`` (else the two latest trainings) — asserts the chart is drawn with both runs.

Screenshots go to ``reports/figures/ui/``. Exit 0 when the checks pass, 1 when one fails, and 0 with
``SKIPPED: <reason>`` when no browser can be installed or the store has no evaluated training run.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

from . import tracking
from .config import Paths, repo_root

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--hide-scrollbars"]
METRIC = "by_alt.ete_g_per_w"


class Skip(Exception):
    pass


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def find_browser(install: bool) -> str:
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    if not install:
        raise Skip("no Chromium found (run `make ui-check`, which installs Debian's chromium as root)")
    if not shutil.which("apt-get"):
        raise Skip("no Chromium found and no apt-get to install Debian's chromium package")
    if os.geteuid() != 0:
        raise Skip("no Chromium found; installing Debian's chromium needs root (sudo apt-get install chromium)")
    print("ui-check: installing Debian's chromium (apt-get) ...", flush=True)
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    for cmd in (["apt-get", "install", "-y", "--no-install-recommends", "chromium"],
                ["apt-get", "update"], ["apt-get", "install", "-y", "--no-install-recommends", "chromium"]):
        if subprocess.run(cmd, env=env, capture_output=True, text=True).returncode == 0 and shutil.which("chromium"):
            return str(shutil.which("chromium"))
    raise Skip("apt-get could not install Debian's chromium package (offline or no package list)")


def pick_runs(uri: str) -> tuple[object, list[object]]:
    """(run whose table is shown, [two runs compared by altitude])."""
    from mlflow import MlflowClient  # lazy: mlflow costs ~3 s to import; only the logging paths need it

    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(tracking.EXPERIMENT)
    if exp is None:
        raise Skip(f"the store {uri} has no '{tracking.EXPERIMENT}' experiment (run `make repro`)")
    evaluated = client.search_runs([exp.experiment_id], order_by=["attributes.start_time DESC"],
                                   filter_string="tags.`haarn.kind` = 'fp32' and tags.`evaluation.digest` != ''")
    evaluated = [r for r in evaluated if r.data.tags.get("evaluation.digest")]
    if not evaluated:
        raise Skip(f"the store {uri} has no training run with its evaluation logged (run `make repro`)")
    try:
        champ = client.get_model_version_by_alias(tracking.REGISTERED_MODEL, tracking.ALIAS).run_id
        shown = next((r for r in evaluated if r.info.run_id == champ), evaluated[0])
    except Exception:  # noqa: BLE001 - no champion
        shown = evaluated[0]
    exps = [r for r in evaluated if r.data.tags.get("dvc.exp_name", "workspace") != "workspace"]
    compared = (exps if len(exps) >= 2 else evaluated)[:2]
    return shown, compared


def wait_http(url: str, timeout_s: float = 90.0) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        try:
            with urllib.request.urlopen(url, timeout=3) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise RuntimeError(f"the MLflow UI did not answer {url} within {timeout_s:.0f} s")


def browse(browser: str, url: str, screenshot: Path | None, budget_ms: int = 25000) -> str:
    """Load ``url`` headless in a fresh profile; return the rendered DOM (and save a screenshot)."""
    with tempfile.TemporaryDirectory(prefix="haarn_ui_") as profile:
        base = [browser, *FLAGS, f"--user-data-dir={profile}", "--window-size=1500,1100",
                f"--virtual-time-budget={budget_ms}"]
        dom = subprocess.run([*base, "--dump-dom", url], capture_output=True, text=True, timeout=180).stdout
        if screenshot is not None:
            screenshot.parent.mkdir(parents=True, exist_ok=True)
            subprocess.run([*base, f"--screenshot={screenshot}", url], capture_output=True, text=True, timeout=180)
            if screenshot.exists():
                os.chmod(screenshot, 0o644)
    return dom


def browse_until(browser: str, url: str, ok, screenshot: Path, tries: int = 3) -> tuple[str, bool]:
    """``browse`` until ``ok(dom)`` (the single-page UI fetches its data after the first paint)."""
    dom = ""
    for i in range(tries):
        dom = browse(browser, url, None, budget_ms=25000 + 20000 * i)
        if ok(dom):
            break
    browse(browser, url, screenshot, budget_ms=25000 + 20000 * i)
    return dom, ok(dom)


def stop(server: subprocess.Popen) -> None:
    """Stop the server this check started (its own process group): SIGTERM, then SIGKILL after 20 s."""
    for sig, wait_s in ((signal.SIGTERM, 20), (signal.SIGKILL, 10)):
        try:
            os.killpg(server.pid, sig)
        except ProcessLookupError:
            return
        try:
            server.wait(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def check(uri: str, out_dir: Path, install: bool = True) -> list[str]:
    """Run the checks; return the failures (empty: passed). Raises Skip."""
    shown, compared = pick_runs(uri)
    browser = find_browser(install)
    port = free_port()
    exe = Path(sys.executable).with_name("mlflow")
    cmd = [str(exe) if exe.exists() else "mlflow", "server", "--backend-store-uri", uri, "--host", "127.0.0.1",
           "--port", str(port), "--workers", "1"]
    server = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env={**os.environ, "MLFLOW_DISABLE_TELEMETRY": "true",
                                   "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}, start_new_session=True)
    failures: list[str] = []
    try:
        base = f"http://127.0.0.1:{port}"
        wait_http(f"{base}/health")
        exp_id = shown.info.experiment_id
        q = urllib.parse.quote
        table_url = f"{base}/#/experiments/{exp_id}/runs/{shown.info.run_id}/artifacts/evaluation/by_altitude.json"
        def table_ok(d: str) -> bool:
            return "alt_m" in d and "controller" in d and any(c in d for c in ("haarn_fp32", "pid", "oracle"))

        dom, ok = browse_until(browser, table_url, table_ok, out_dir / "run_by_altitude_table.png")
        if not ok:
            failures.append(f"run page {table_url}: the by-altitude table (columns controller, alt_m) is not shown")
        ids = [r.info.run_id for r in compared]
        metric_url = (f"{base}/#/metric?runs={q(json.dumps(ids))}&metric={q(json.dumps(METRIC))}"
                      f"&experiments={q(json.dumps([exp_id]))}&plot_metric_keys={q(json.dumps([METRIC]))}"
                      f"&plot_layout={{}}&x_axis=step&y_axis_scale=linear&line_smoothness=1&show_point=true"
                      f"&deselected_curves=[]&last_linear_y_axis_range=[]")
        names = [r.info.run_name for r in compared]

        def chart_ok(d: str) -> bool:
            return ("js-plotly-plot" in d or "main-svg" in d) and all(n in d for n in names)

        dom, _ = browse_until(browser, metric_url, chart_ok, out_dir / "compare_by_altitude_chart.png")
        if "js-plotly-plot" not in dom and "main-svg" not in dom:
            failures.append(f"metric page {metric_url}: no chart of {METRIC} against altitude (step) was drawn")
        if not all(n in dom for n in names):
            failures.append(f"metric page: the compared runs {names} are not both in the chart's legend")
        (out_dir / "README.md").write_text(
            "# MLflow UI screenshots (made by `make ui-check`)\n\n"
            f"- `run_by_altitude_table.png`: run `{shown.info.run_name}` ({shown.info.run_id}), artifact "
            "`evaluation/by_altitude.json`, the by-altitude table logged with `mlflow.log_table`.\n"
            f"- `compare_by_altitude_chart.png`: `{METRIC}` against step = altitude (m) for "
            + ", ".join(f"`{r.info.run_name}` (dvc exp `{r.data.tags.get('dvc.exp_name')}`)" for r in compared)
            + ".\n")
        for p in out_dir.glob("*"):
            os.chmod(p, 0o644)
    finally:
        stop(server)
    return failures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-install", action="store_true", help="skip instead of installing chromium")
    ap.add_argument("--out", default=None, help="screenshot folder (default reports/figures/ui)")
    args = ap.parse_args(argv)
    root = repo_root()
    uri = tracking.tracking_uri(root)
    out = Path(args.out) if args.out else Paths(root).figures / "ui"
    try:
        failures = check(uri, out, install=not args.no_install)
    except Skip as exc:
        print(f"ui-check: SKIPPED: {exc}")
        return 0
    for f in failures:
        print(f"ui-check: FAIL: {f}", file=sys.stderr)
    if not failures:
        print(f"ui-check: passed (store {uri}); screenshots in {out}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())

"""``qfsitl campaign`` flown: on a real loopback Dask cluster (``dask scheduler`` and two
``dask worker`` processes) and on the local cluster, run by run equal; the physics of a mass
sweep; the tables, summary and plots; a killed worker and an interrupted campaign lose no run.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pandas as pd
import psutil
import pytest

from qfsitl.campaign.store import PARTS_DIR, RUNS_FILE, SUMMARY_FILE, TRAJECTORIES_FILE
from qfsitl.campaign.summary import PERCENTILES
from qfsitl.campaign.table import METRIC_COLUMNS, TRAJECTORY_PERIOD_S
from qfsitl.cli import main
from qfsitl.compose.campaign_dask import dask_client
from qfsitl.control.gains import PoleSpec, position_gains
from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.mission import load_mission
from sim_vehicle.params import load_params
from tests.dask_cluster import Cluster, cluster
from tests.sitl import process, qfsitl

#: tier (see pyproject.toml): Dask clusters of worker processes
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SHORT = ROOT / "tests" / "missions" / "campaign_short.yaml"
MASS = "controller.estimates.mass_scale"
RUNS = 8
LOW, HIGH = 0.85, 1.15
CAMPAIGN = ["campaign", "--mission", str(SHORT), "--runs", str(RUNS), "--seed", "5",
            "--vary", f"{MASS}=uniform({LOW}, {HIGH})", "--quiet"]
WAIT_S = 300.0
# The kill and interrupt tests fly more runs, one per batch, so that the campaign is still
# under way when they act; run i is the same in any campaign of the same seed and fields, so
# their first RUNS rows equal the module's campaign.
LONG_RUNS = 24


def long_campaign(out: Path, scheduler: str) -> list[str]:
    args = [*CAMPAIGN, "--runs", str(LONG_RUNS)]
    return [*args, "--out", str(out), "--scheduler", scheduler, "--batch-size", "1"]


def assert_same_first_runs(out: Path, reference: Path) -> None:
    """All LONG_RUNS runs there, each once; the first RUNS equal the reference's."""
    runs = runs_of(out)
    assert list(runs["run"]) == list(range(LONG_RUNS))
    pd.testing.assert_frame_equal(runs.iloc[:RUNS], runs_of(reference), check_exact=True)


def runs_of(out: Path) -> pd.DataFrame:
    """runs.parquet without the wall time (the one column that differs between machines)."""
    return pd.read_parquet(out / RUNS_FILE).drop(columns=["wall_time_s"])


def parts_of(out: Path) -> dict[str, int]:
    """The finished batches' runs parts and their modification times (ns)."""
    return {p.name: p.stat().st_mtime_ns for p in (out / PARTS_DIR).glob("runs-*.parquet")}


def wait_for_parts(out: Path, n: int, proc: subprocess.Popen) -> int:
    """Wait until ``n`` runs parts are written (fail if ``proc`` ends first)."""
    limit = time.monotonic() + WAIT_S
    while time.monotonic() < limit:
        if (out / PARTS_DIR).exists() and len(parts_of(out)) >= n:
            return len(parts_of(out))
        assert proc.poll() is None, f"campaign ended ({proc.returncode}) before {n} batches"
        time.sleep(0.05)
    raise AssertionError(f"fewer than {n} batches after {WAIT_S} s")


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory: pytest.TempPathFactory):
    with cluster(tmp_path_factory.mktemp("cluster")) as c:
        yield c


@pytest.fixture(scope="module")
def through_cluster(dask_cluster: Cluster, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The campaign flown through ``--scheduler`` on the loopback cluster."""
    out = tmp_path_factory.mktemp("campaign") / "cluster"
    assert main([*CAMPAIGN, "--out", str(out), "--scheduler", dask_cluster.address,
                 "--batch-size", "2"]) == 0
    return out


def test_the_cluster_equals_the_local_cluster_run_by_run(through_cluster: Path,
                                                         tmp_path: Path) -> None:
    local = tmp_path / "local"
    assert main([*CAMPAIGN, "--out", str(local), "--workers", "2"]) == 0
    pd.testing.assert_frame_equal(runs_of(local), runs_of(through_cluster), check_exact=True)
    pd.testing.assert_frame_equal(pd.read_parquet(local / TRAJECTORIES_FILE),
                                  pd.read_parquet(through_cluster / TRAJECTORIES_FILE),
                                  check_exact=True)


def test_a_mass_sweep_settles_where_the_pd_theory_says(through_cluster: Path) -> None:
    """With m_hat = s m, eq. 9's thrust m_hat (g + v3) holds m g only when v3 = g (1/s - 1),
    which the PD gives at z error e = g (1/s - 1) / kp, kp = omega_n^2. The metric averages
    the last 2 s, where the transient has decayed to exp(-zeta omega_n t) / sqrt(1 - zeta^2)
    of its size at most; the 2 mm sensor noise on the position averages out below 1 mm."""
    mission = load_mission(SHORT)
    loop = mission.controller.position
    kp = position_gains(PoleSpec(loop.natural_frequency_hz, loop.damping), False).kp
    g = load_params().gravity_m_s2
    t_tail = mission.duration_s - 2.0
    zeta, wn = loop.damping, loop.natural_frequency_rad_s
    decayed = math.exp(-zeta * wn * t_tail) / math.sqrt(1 - zeta**2)
    runs = runs_of(through_cluster)
    assert len(runs) == RUNS and runs["ok"].all()
    scale = runs[MASS].to_numpy()
    assert scale.min() >= LOW and scale.max() <= HIGH and np.ptp(scale) > 0.05
    theory = g * (1.0 / scale - 1.0) / kp
    np.testing.assert_allclose(runs["z.steady_state_error_m"], theory,
                               rtol=decayed, atol=1e-3)


def test_the_tables_summary_and_plots(through_cluster: Path) -> None:
    runs = pd.read_parquet(through_cluster / RUNS_FILE)
    assert list(runs["run"]) == list(range(RUNS))
    assert {MASS, "seed", "ok", "failed", *METRIC_COLUMNS} <= set(runs.columns)
    assert runs["seed"].nunique() == RUNS
    traj = pd.read_parquet(through_cluster / TRAJECTORIES_FILE)
    duration = load_mission(SHORT).duration_s
    per_run = traj.groupby("run").size()
    assert list(per_run.index) == list(range(RUNS))
    assert (per_run == round(duration / TRAJECTORY_PERIOD_S)).all()
    summary = json.loads((through_cluster / SUMMARY_FILE).read_text())
    assert summary["runs"] == RUNS
    assert summary["failed"] == int(runs["failed"].sum())
    assert summary["failure_rate"] == pytest.approx(summary["failed"] / RUNS)
    column = runs["z.steady_state_error_m"].to_numpy()
    for p in PERCENTILES:
        assert summary["metrics"]["z.steady_state_error_m"][f"p{p}"] == pytest.approx(
            np.percentile(column, p))
    for png in ("bands.png", "sensitivity.png"):
        assert (through_cluster / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.sitl
def test_a_killed_worker_loses_no_run(through_cluster: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    with cluster(tmp_path) as c, process(qfsitl(*long_campaign(out, c.address)),
                                         tmp_path / "campaign.log") as proc:
        done_at_kill = wait_for_parts(out, 1, proc)
        os.kill(c.workers[0].pid, signal.SIGKILL)
        c.workers[0].wait(30)
        rc = proc.wait(WAIT_S)
    log = (tmp_path / "campaign.log").read_text()
    assert rc == 0, log
    assert done_at_kill < LONG_RUNS  # the worker died mid-campaign
    assert "Remove worker" in (tmp_path / "scheduler.log").read_text()
    assert_same_first_runs(out, through_cluster)


@pytest.mark.sitl
def test_a_failed_cluster_ends_the_campaign_with_exit_5_and_keeps_its_runs(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """docs/cli.md, exit statuses: 5 when the campaign's Dask cluster failed, the finished runs
    kept. The cluster's scheduler here tolerates no worker death (``allowed-failures`` 0):
    killing a worker while it flies a batch makes that batch fail (KilledWorker)."""
    monkeypatch.setenv("DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES", "0")
    out = tmp_path / "failed"
    with cluster(tmp_path) as c, process(qfsitl(*long_campaign(out, c.address)),
                                         tmp_path / "campaign.log") as proc:
        wait_for_parts(out, 1, proc)
        os.kill(c.workers[0].pid, signal.SIGKILL)
        c.workers[0].wait(30)
        rc = proc.wait(WAIT_S)
    log = (tmp_path / "campaign.log").read_text()
    assert rc == 5, log
    assert "error: the cluster failed: KilledWorker" in log
    assert "the same command resumes" in log
    assert 1 <= len(parts_of(out)) < LONG_RUNS  # what was finished is kept, not the rest


@pytest.mark.sitl
def test_an_interrupted_campaign_resumes_without_redoing_runs(
        dask_cluster: Cluster, through_cluster: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "resumed"
    args = long_campaign(out, dask_cluster.address)
    with process(qfsitl(*args), tmp_path / "campaign.log") as proc:
        wait_for_parts(out, 2, proc)
        os.kill(proc.pid, signal.SIGTERM)  # as Ctrl-C: the app turns it into one
        rc = proc.wait(WAIT_S)
    log = (tmp_path / "campaign.log").read_text()
    assert rc == 130, log
    before = parts_of(out)
    assert 2 <= len(before) < LONG_RUNS, log
    assert "the same command resumes" in log
    assert main(args) == 0
    said = capsys.readouterr().out
    assert f"{len(before)} already in {out}, {LONG_RUNS - len(before)} to fly" in said
    after = parts_of(out)
    assert {name: after[name] for name in before} == before  # not one finished run redone
    assert len(after) == LONG_RUNS
    assert_same_first_runs(out, through_cluster)


def test_another_campaign_in_the_same_directory_is_refused(through_cluster: Path,
                                                           tmp_path: Path, capsys) -> None:
    out = tmp_path / "copy"
    shutil.copytree(through_cluster, out)
    rc = main([*CAMPAIGN, "--seed", "6", "--out", str(out)])
    assert rc == 2
    assert "holds another campaign" in capsys.readouterr().out


def listening(pids: list[int]) -> set[str]:
    """The addresses the processes ``pids`` listen on (TCP)."""
    return {c.laddr.ip for pid in pids for c in psutil.Process(pid).net_connections("tcp")
            if c.status == psutil.CONN_LISTEN}


def test_the_loopback_cluster_listens_on_loopback_only(dask_cluster: Cluster) -> None:
    pids = [dask_cluster.scheduler.pid, *(w.pid for w in dask_cluster.workers)]
    assert listening(pids) == {LOOPBACK}


def test_the_local_cluster_listens_on_loopback_only() -> None:
    with dask_client(None, 1) as client:
        assert client.scheduler.address.startswith(f"tcp://{LOOPBACK}:")
        me = psutil.Process()
        pids = [me.pid, *(p.pid for p in me.children(recursive=True))]
        assert len(pids) >= 3  # this process (the scheduler), a nanny, its worker
        assert listening(pids) == {LOOPBACK}

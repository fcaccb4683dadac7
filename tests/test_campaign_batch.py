"""A campaign's batch, flown a few runs to a compiled call (``qfsitl.compose.batch``), equals
its runs flown one by one through ``simulate`` (``compose.campaign.fly``), run by run and bit
for bit: rows, metrics and sampled trajectories, in a batch whose runs differ in the varied
parameters, in their number of periods and physics steps, and in the path they take."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from qfsitl.campaign.plan import plan_runs
from qfsitl.campaign.table import RUN, trajectory_table
from qfsitl.compose import batch
from qfsitl.compose.campaign import base_mission, campaign_spec, fly, run_batch, run_mission
from qfsitl.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
SHORT = ROOT / "tests" / "missions" / "campaign_short.yaml"
# mass and inertia estimates, wind (random per run); the control rate (its periods and the
# physics steps per period differ) and the attitude feedforward (simulate's Python path)
# as grid axes, 2 runs per point: 8 runs of 4 kinds
VARY = ("controller.estimates.mass_scale=uniform(0.8, 1.2)",
        "controller.estimates.inertia_scale=uniform(0.8, 1.2)",
        "wind.velocity_m_s[0]=normal(0, 1)",
        "controller.rate_hz=grid(125, 250)",
        "controller.attitude_feedforward=grid(false, true)")


@pytest.fixture(scope="module")
def plans_and_base():
    base = base_mission(load_mission(SHORT))
    return base, plan_runs(campaign_spec(base, VARY, runs=2, seed=11))


def same(a: object, b: object) -> bool:
    """Equal, NaN equal to NaN."""
    return a == b or (isinstance(a, float) and isinstance(b, float)
                      and math.isnan(a) and math.isnan(b))


def test_a_batch_equals_its_runs_flown_one_by_one(plans_and_base) -> None:
    base, plans = plans_and_base
    out = run_batch(base, plans)
    alone = [fly(base, p) for p in plans]
    assert [r[RUN] for r in out["rows"]] == [p.index for p in plans]
    for row, (ref, _) in zip(out["rows"], alone, strict=True):
        assert row.keys() == ref.keys()
        assert row["ok"], row["error"]
        differ = {k: (row[k], ref[k]) for k in row
                  if k != "wall_time_s" and not same(row[k], ref[k])}
        assert not differ, f"run {row[RUN]}: {differ}"
    expected = trajectory_table([traj for _, traj in alone])
    assert out["trajectories"].keys() == expected.keys()
    for name, column in expected.items():
        assert column.dtype == out["trajectories"][name].dtype, name
        np.testing.assert_array_equal(out["trajectories"][name], column, err_msg=name)


def test_the_batch_flies_the_compiled_runs_together_and_the_rest_alone(plans_and_base) -> None:
    """The runs without the feedforward go through the compiled batch (of both periods
    counts), the feedforward's through simulate: both paths are in the comparison above."""
    base, plans = plans_and_base
    flights = {p.index: batch.prepare(run_mission(base, p)) for p in plans}
    compiled = [p for p in plans if flights[p.index] is not None]
    assert {p.values["controller.attitude_feedforward"] for p in compiled} == {False}
    assert len(compiled) == len(plans) // 2
    assert {flights[p.index].n_steps for p in compiled} == {
        round(base.duration_s * rate) for rate in (125, 250)}


def test_a_run_longer_than_a_batch_takes_is_flown_by_simulate(
        plans_and_base, monkeypatch: pytest.MonkeyPatch) -> None:
    base, plans = plans_and_base
    short = [p for p in plans if p.values["controller.rate_hz"] == 125
             and not p.values["controller.attitude_feedforward"]]
    mission = run_mission(base, short[0])
    limit = round(mission.duration_s * mission.controller.rate_hz) - 1
    monkeypatch.setattr(batch, "MAX_BATCH_PERIODS", limit)
    assert batch.prepare(mission) is None
    row, _ = fly(base, short[0])
    assert same(run_batch(base, short[:1])["rows"][0]["x.rms_m"], row["x.rms_m"])

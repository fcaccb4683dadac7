"""A campaign's runs: the spec from the mission and ``--vary``, every run's mission checked
before any flies, and the batch of runs one worker flies (``run_batch``, what Dask ships:
the batch a few runs to a compiled call, ``qfsitl.compose.batch``). The flight's modules
(numba and the kernels) are imported by the functions that fly, so that the campaign's
client, which only plans, checks and gathers, does not load them."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from qfsitl.analysis.metrics import check_tolerances, compute_metrics
from qfsitl.campaign.distributions import Vary, VaryError, parse_distribution, parse_vary
from qfsitl.campaign.plan import CampaignSpec, RunPlan
from qfsitl.campaign.table import run_row, sample_trajectory, trajectory_table
from qfsitl.mission import FieldPathError, Mission, parse_path, with_fields

if TYPE_CHECKING:
    from qfsitl.compose.batch import Flight

DEFAULT_RUNS = 100  # without --runs nor a campaign section (Campaign's own default)
MAX_RUNS = 1_000_000  # every run is planned and checked up front: beyond this, refused


class CampaignError(ValueError):
    """A campaign that cannot start: ``str(error)`` names the field and what is wrong."""


def base_mission(mission: Mission) -> Mission:
    """The mission every run starts from: without its ``campaign`` section."""
    base = mission.model_copy(update={"campaign": None})
    base.source_path = mission.source_path
    return base


def campaign_spec(mission: Mission, vary: Sequence[str] = (), runs: int | None = None,
                  seed: int | None = None) -> CampaignSpec:
    """The spec: the mission's ``campaign`` section, then ``--vary``/``--runs``/``--seed``.

    A ``--vary`` of a field the section also varies replaces it. Raises CampaignError for a
    malformed ``--vary``, an unknown distribution or a path the schema does not have.
    """
    section = mission.campaign
    varies: dict[str, Vary] = {}
    try:
        if section is not None:
            for path, text in section.vary.items():
                try:
                    varies[path] = Vary(path, parse_distribution(text))
                except VaryError as exc:
                    raise VaryError(f"campaign.vary.{path}: {exc}") from None
        for text in vary:
            item = parse_vary(text)
            varies[item.path] = item
        for item in varies.values():
            parse_path(item.path)
    except (VaryError, FieldPathError) as exc:
        raise CampaignError(str(exc)) from None
    n = runs if runs is not None else (section.runs if section is not None else DEFAULT_RUNS)
    if n < 1:
        raise CampaignError(f"--runs must be at least 1, got {n}")
    s = seed if seed is not None else (section.seed if section is not None else 0)
    if s < 0:
        raise CampaignError(f"--seed must be >= 0, got {s}")
    out = CampaignSpec(n, s, tuple(varies.values()))
    if out.total_runs > MAX_RUNS:
        raise CampaignError(f"{out.total_runs} runs ({n} x {out.grid_points} grid points) is "
                            f"more than the {MAX_RUNS} a campaign plans up front: split it")
    return out


def run_mission(base: Mission, plan: RunPlan) -> Mission:
    """The mission of one run: ``base`` with the run's values (FieldPathError if refused)."""
    return with_fields(base, plan.values)


def check_plans(base: Mission, plans: Sequence[RunPlan]) -> None:
    """Build every run's mission now, so that a value the schema refuses stops the campaign
    before anything flies; CampaignError names the run, the field and the value."""
    for plan in plans:
        try:
            run_mission(base, plan)
        except FieldPathError as exc:
            value = plan.values.get(exc.field, "?")
            raise CampaignError(f"run {plan.index} draws {exc.field} = {value!r}: {exc.detail}"
                                ) from None


def _failed(plan: RunPlan, exc: Exception) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The row of a run that raised (``ok`` false, the error) and its empty trajectory."""
    row = run_row(plan.index, plan.values, None, f"{type(exc).__name__}: {exc}", ())
    return row, sample_trajectory(plan.index, {"t": np.zeros(0)})


def _flown(plan: RunPlan, mission: Mission, columns: Mapping[str, np.ndarray],
           metrics: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The row and sampled trajectory of a run flown to its log ``columns`` and ``metrics``."""
    c = mission.check
    failures = check_tolerances(metrics, c.axes, c.rms_fraction, c.max_fraction)
    return (run_row(plan.index, plan.values, metrics, "", failures),
            sample_trajectory(plan.index, columns))


def fly(base: Mission, plan: RunPlan) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Fly one run through ``simulate``: its ``runs.parquet`` row and its sampled trajectory.

    Nothing it meets ends the campaign: a run that raises is a row with ``ok`` false and the
    error, and no trajectory.
    """
    from qfsitl.compose.closed_loop import simulate  # the flight's modules: workers only

    try:
        mission = run_mission(base, plan)
        result = simulate(mission, progress=False)
        return _flown(plan, mission, result.columns, result.metrics)
    except Exception as exc:  # a lost run is data, not the end of the campaign
        return _failed(plan, exc)


def run_batch(base: Mission, plans: Sequence[RunPlan]) -> dict[str, Any]:
    """Fly a batch of runs (one Dask task): ``{"rows": [...], "trajectories": {...}}``, a
    ``runs.parquet`` row per run and the batch's ``trajectories.parquet`` columns.

    The runs ``batch.prepare`` takes fly a few to a compiled call (``batch.fly_batch``; each
    run's ``wall_time_s`` is its share of its call), the others one by one through
    ``simulate`` (``fly``): the same rows either way. A run that raises is a row with ``ok``
    false and its error, as in ``fly``.
    """
    from qfsitl.compose.batch import fly_batch, prepare  # the flight's modules: workers only

    out: dict[int, tuple[dict[str, Any], dict[str, np.ndarray]]] = {}
    batched: list[tuple[RunPlan, Flight]] = []
    for plan in plans:
        try:
            flight = prepare(run_mission(base, plan))
        except Exception as exc:  # a lost run is data, not the end of the campaign
            out[plan.index] = _failed(plan, exc)
            continue
        if flight is None:
            out[plan.index] = fly(base, plan)
        else:
            batched.append((plan, flight))
    for i, cols, wall in fly_batch([f for _, f in batched]):
        plan, flight = batched[i]
        try:
            metrics = compute_metrics(cols, wall_time_s=wall)
            out[plan.index] = _flown(plan, flight.mission, cols, metrics)
        except Exception as exc:  # a lost run is data, not the end of the campaign
            out[plan.index] = _failed(plan, exc)
    done = [out[plan.index] for plan in plans]
    return {"rows": [row for row, _ in done],
            "trajectories": trajectory_table([traj for _, traj in done])}

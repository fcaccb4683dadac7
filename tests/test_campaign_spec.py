"""Campaign specs without flying: the ``--vary`` forms, mission fields by dotted path, the plan
deterministic by (seed, run index), and the refusals that come before anything runs."""

from __future__ import annotations

import math
import signal
from pathlib import Path

import numpy as np
import pytest

from qfsitl.apps.campaign import _stop_on_signals
from qfsitl.campaign.distributions import VaryError, parse_distribution, parse_vary
from qfsitl.campaign.plan import CampaignSpec, plan_run, plan_runs
from qfsitl.campaign.store import CampaignDirError, CampaignStore
from qfsitl.cli import main
from qfsitl.compose.campaign import CampaignError, base_mission, campaign_spec, check_plans
from qfsitl.mission import FieldPathError, load_mission, parse_path, with_fields

ROOT = Path(__file__).resolve().parents[1]
SHORT = ROOT / "tests" / "missions" / "campaign_short.yaml"
MASS = "controller.estimates.mass_scale"


def spec(*vary: str, runs: int = 10, seed: int = 0) -> CampaignSpec:
    return campaign_spec(load_mission(SHORT), vary, runs, seed)


# --------------------------------------------------------------------------- distributions


@pytest.mark.parametrize(("text", "kind", "args"), [
    ("uniform(0.8, 1.2)", "uniform", (0.8, 1.2)),
    ("normal(0,1)", "normal", (0, 1)),
    ("lognormal(0, 0.1)", "lognormal", (0, 0.1)),
    ("randint(1, 6)", "randint", (1, 6)),
    ("choice(true, false)", "choice", (True, False)),
    ("grid(100, 250)", "grid", (100, 250)),
    ("linspace(-1, 1, 5)", "linspace", (-1, 1, 5)),
])
def test_every_form_parses(text: str, kind: str, args: tuple) -> None:
    d = parse_distribution(text)
    assert (d.kind, d.args) == (kind, args)


@pytest.mark.parametrize(("text", "said"), [
    ("gauss(0, 1)", "unknown distribution 'gauss'"),
    ("uniform(1)", "takes 2 numbers"),
    ("uniform(2, 1)", "must not exceed"),
    ("normal(0, -1)", "spread -1 must be >= 0"),
    ("uniform(a, b)", "arguments must be numbers"),
    ("__import__('os').system('true')", "is not a distribution"),
    ("linspace(0, 1, 2.5)", "integer >= 1"),
    ("randint(0.5, 2)", "2 integers"),
    ("grid()", "at least one value"),
    ("1.0", "is not a distribution"),
])
def test_a_bad_distribution_says_what_is_wrong(text: str, said: str) -> None:
    with pytest.raises(VaryError) as info:
        parse_distribution(text)
    assert said in str(info.value)


def test_a_vary_without_path_or_equals_is_refused() -> None:
    for text in ("uniform(0, 1)", "=uniform(0, 1)"):
        with pytest.raises(VaryError, match="expected PATH=DISTRIBUTION"):
            parse_vary(text)


def test_draws_have_the_moments_of_their_distribution() -> None:
    """Over n runs, each sample mean lies within 4 standard errors of the theory's mean and
    the sample variance within 4 of its own standard errors (normal: 2 sigma^4 / (n - 1))."""
    n = 4000
    plans = plan_runs(spec(f"{MASS}=uniform(0.8, 1.2)", "wind.velocity_m_s[0]=normal(0.5, 2)",
                           runs=n))
    u = np.array([p.values[MASS] for p in plans])
    w = np.array([p.values["wind.velocity_m_s[0]"] for p in plans])
    assert u.min() >= 0.8 and u.max() <= 1.2
    var_u = 0.4**2 / 12
    assert abs(u.mean() - 1.0) < 4 * math.sqrt(var_u / n)
    assert abs(w.mean() - 0.5) < 4 * 2 / math.sqrt(n)
    assert abs(w.var(ddof=1) - 4.0) < 4 * math.sqrt(2 * 2**4 / (n - 1))
    assert abs(np.corrcoef(u, w)[0, 1]) < 4 / math.sqrt(n)  # independent draws


# --------------------------------------------------------------------------- the plan


def test_a_run_is_determined_by_the_seed_and_its_index() -> None:
    short, long = spec(f"{MASS}=uniform(0.8, 1.2)", runs=10), spec(
        f"{MASS}=uniform(0.8, 1.2)", runs=50)
    assert plan_runs(short) == plan_runs(long)[:10]
    assert plan_run(long, 7) == plan_runs(long)[7]
    other = spec(f"{MASS}=uniform(0.8, 1.2)", runs=10, seed=1)
    assert all(a.values != b.values for a, b in zip(plan_runs(short), plan_runs(other),
                                                    strict=True))
    seeds = {p.values["seed"] for p in plan_runs(long)}
    assert len(seeds) == 50  # every run its own sensor noise


def test_grid_axes_are_a_cartesian_product_with_runs_per_point() -> None:
    s = spec("controller.rate_hz=grid(125, 250)", "vehicle.start.z=linspace(1, 2, 3)",
             f"{MASS}=uniform(0.9, 1.1)", runs=2)
    assert s.total_runs == 2 * 2 * 3
    points = [(p.values["controller.rate_hz"], p.values["vehicle.start.z"])
              for p in plan_runs(s)]
    assert sorted(set(points)) == [(r, z) for r in (125, 250) for z in (1.0, 1.5, 2.0)]
    assert all(points.count(pt) == 2 for pt in points)
    masses = [p.values[MASS] for p in plan_runs(s)]
    assert len(set(masses)) == len(masses)  # the random field still varies run by run


# --------------------------------------------------------------------------- mission fields


def test_a_path_sets_that_field_and_creates_a_section_left_out() -> None:
    mission = load_mission(SHORT)
    assert mission.wind is None
    out = with_fields(mission, {MASS: 0.9, "wind.velocity_m_s[1]": 2.0,
                                "vehicle.overrides.mass_kg": 0.6})
    assert out.controller.estimates.mass_scale == 0.9
    assert out.wind is not None and out.wind.velocity_m_s == [0.0, 2.0, 0.0]
    assert out.vehicle.overrides == {"mass_kg": 0.6}
    assert out.source_path == mission.source_path
    assert mission.controller.estimates.mass_scale == 1.0  # the base is untouched


@pytest.mark.parametrize(("path", "said"), [
    ("controller.estimates.mas_scale", "did you mean 'mass_scale'"),
    ("controller.estimates", "is a section, not a value"),
    ("wind.velocity_m_s.x", "is a list"),
    ("controller..rate_hz", "not a field path"),
    ("nosuch", "unknown field"),
])
def test_a_path_the_schema_lacks_is_refused_by_name(path: str, said: str) -> None:
    with pytest.raises(FieldPathError) as info:
        parse_path(path)
    assert said in str(info.value)


@pytest.mark.parametrize(("values", "field", "said"), [
    ({MASS: -0.5}, MASS, "greater than 0"),
    ({"seed": 1.5}, "seed", "valid integer"),
    ({"wind.velocity_m_s[3]": 1.0}, "wind.velocity_m_s[3]", "past the end"),
    ({"vehicle.overrides.mass": 1.0}, "vehicle.overrides.mass", "did you mean 'mass_kg'"),
    ({"controller.rate_hz": 300.0}, "vehicle.physics_rate_hz", "integer multiple"),
])
def test_a_value_the_schema_refuses_names_the_field(values: dict, field: str, said: str) -> None:
    with pytest.raises(FieldPathError) as info:
        with_fields(load_mission(SHORT), values)
    assert info.value.field == field
    assert said in info.value.detail


@pytest.mark.parametrize(("vary", "runs"), [
    ((), 10**9),
    (("controller.rate_hz=linspace(100, 250, 1000000000)",), 1),
    (("vehicle.start.z=linspace(1, 2, 2000)", "vehicle.start.x=linspace(0, 1, 1000)"), 1),
])
def test_a_campaign_too_large_to_plan_is_refused(vary: tuple, runs: int) -> None:
    with pytest.raises(CampaignError, match="more than the 1000000 a campaign plans"):
        spec(*vary, runs=runs)


def test_a_refused_draw_names_the_run_before_any_flies() -> None:
    s = spec(f"{MASS}=normal(1, 1)", runs=50)
    with pytest.raises(CampaignError, match=rf"run \d+ draws {MASS} = -.*greater than 0"):
        check_plans(base_mission(load_mission(SHORT)), plan_runs(s))


# --------------------------------------------------------------------------- the command


@pytest.mark.parametrize(("vary", "said"), [
    (f"{MASS}=gauss(1, 0.1)", "unknown distribution 'gauss'"),
    ("controller.estimates.mas=uniform(0.8, 1.2)", "mas: unknown field; expected one of: mass"),
    (f"{MASS}=uniform(-1, 0.5)", "greater than 0"),
    ("wind.mean_m_s=normal(0, 1)", "expected one of: velocity_m_s"),
    ("seed=randint(0, 100000000000000000000000)", "cannot draw from"),
])
def test_a_bad_vary_stops_the_command_before_anything_runs(tmp_path: Path, capsys, vary: str,
                                                           said: str) -> None:
    out = tmp_path / "out"
    rc = main(["campaign", "--mission", str(SHORT), "--runs", "5", "--vary", vary,
               "--out", str(out), "--quiet"])
    text = capsys.readouterr().out
    assert rc == 2
    assert text.startswith("error: ") and said in text and text.count("\n") == 1
    assert not out.exists()


CAMPAIGN_SECTION = """
campaign:
  runs: 7
  seed: 3
  vary:
    controller.estimates.mass_scale: uniform(0.9, 1.1)
    wind.velocity_m_s[0]: normal(0, 1)
"""


def test_the_missions_campaign_section_is_the_default_spec(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(SHORT.read_text() + CAMPAIGN_SECTION)
    mission = load_mission(path)
    s = campaign_spec(mission)
    assert (s.runs, s.seed) == (7, 3)
    assert [v.path for v in s.varies] == [MASS, "wind.velocity_m_s[0]"]
    override = campaign_spec(mission, [f"{MASS}=grid(0.8, 1.2)"], runs=2)
    assert override.total_runs == 4
    assert [v.distribution.kind for v in override.varies] == ["grid", "normal"]
    assert base_mission(mission).campaign is None  # the runs fly the mission without it


def test_a_bad_distribution_in_the_section_names_it(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(SHORT.read_text() + CAMPAIGN_SECTION.replace("normal(0, 1)", "normal(0)"))
    with pytest.raises(CampaignError, match=r"campaign\.vary\.wind\.velocity_m_s\[0\]: .*takes 2"):
        campaign_spec(load_mission(path))


def test_a_directory_holds_one_campaign(tmp_path: Path) -> None:
    CampaignStore(tmp_path).open("aaaa", {})
    CampaignStore(tmp_path).open("aaaa", {})  # the same one again: resumes
    with pytest.raises(CampaignDirError, match="holds another campaign"):
        CampaignStore(tmp_path).open("bbbb", {})


# --------------------------------------------------------------------------- the plots


@pytest.mark.parametrize("q", [5, 25, 75, 95, None])
def test_the_bands_are_numpys_nan_percentiles_with_or_without_a_nan(q: float | None) -> None:
    """plots._percentile takes numpy's fast path without NaN: the same numbers as
    nanpercentile / nanmedian (None) over the runs, per time, either way."""
    from qfsitl.campaign.plots import _percentile
    m = np.random.default_rng(1).normal(size=(301, 40))
    for matrix in (m, np.where(np.arange(m.size).reshape(m.shape) % 97 == 0, np.nan, m)):
        want = (np.nanmedian(matrix, axis=0) if q is None
                else np.nanpercentile(matrix, q, axis=0))
        np.testing.assert_array_equal(_percentile(matrix, q), want)


def test_a_campaigns_first_signal_asks_it_to_stop_the_second_interrupts() -> None:
    """``qfsitl campaign``'s SIGINT/SIGTERM while it flies: the first only sets the flag
    ``fly_runs`` looks at between batches (an exception raised inside Dask's client hung an
    interrupted campaign once), a second raises KeyboardInterrupt at once; the handlers
    before are back afterwards."""
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in (signal.SIGINT, signal.SIGTERM):
        with _stop_on_signals() as stopping:
            assert not stopping()
            signal.raise_signal(sig)
            assert stopping()
            with pytest.raises(KeyboardInterrupt):
                signal.raise_signal(sig)
    assert {sig: signal.getsignal(sig) for sig in before} == before

"""The plan of a campaign: which values each run takes, deterministic by (seed, run index).

Run ``i`` draws its random values from ``numpy.random.default_rng(SeedSequence([seed, i]))``
in the order the fields were given, and its mission seed (sensor noise) from the same
sequence, so run ``i`` is the same whatever else runs, in whatever order, on whichever
machine. With grid axes the runs are ``runs`` per grid point: run ``i`` is at point
``i // runs`` of the cartesian product (the last axis varying fastest).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from qfsitl.campaign.distributions import Value, Vary

MISSION_SEED_FIELD = "seed"  # the mission field each run's own seed goes to


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign flies: ``runs`` (per grid point), ``seed`` and the varied fields."""

    runs: int
    seed: int
    varies: tuple[Vary, ...] = field(default_factory=tuple)

    @property
    def grid(self) -> tuple[Vary, ...]:
        """The grid axes, in the order given."""
        return tuple(v for v in self.varies if v.distribution.is_grid)

    @property
    def grid_points(self) -> int:
        """Points of the cartesian product of the grid axes (1 without any)."""
        return math.prod(v.distribution.size for v in self.grid)

    @property
    def total_runs(self) -> int:
        """All runs of the campaign."""
        return self.runs * self.grid_points

    def fingerprint(self, mission_json: str) -> str:
        """A digest of the spec and the base mission: equal digests, equal campaigns."""
        text = json.dumps({"runs": self.runs, "seed": self.seed, "mission": mission_json,
                           "vary": [[v.path, v.distribution.text] for v in self.varies]},
                          sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class RunPlan:
    """One run: its ``index`` and the ``values`` at their field paths (its seed included)."""

    index: int
    values: dict[str, Value]


def plan_run(spec: CampaignSpec, index: int) -> RunPlan:
    """The values of run ``index`` (0 <= index < spec.total_runs)."""
    seq = np.random.SeedSequence([spec.seed, index])
    run_seed = int(seq.generate_state(1)[0])
    rng = np.random.default_rng(seq)
    grid_axes = [v.distribution.grid_values() for v in spec.grid]
    point = next(itertools.islice(itertools.product(*grid_axes), index // spec.runs, None))
    grid_values = dict(zip((v.path for v in spec.grid), point, strict=True))
    values: dict[str, Value] = {}
    for vary in spec.varies:
        if vary.distribution.is_grid:
            values[vary.path] = grid_values[vary.path]
        else:
            values[vary.path] = vary.distribution.sample(rng)
    values.setdefault(MISSION_SEED_FIELD, run_seed)
    return RunPlan(index, values)


def plan_runs(spec: CampaignSpec, indices: Sequence[int] | None = None) -> list[RunPlan]:
    """The plans of ``indices`` (default every run), in that order."""
    todo = range(spec.total_runs) if indices is None else indices
    return [plan_run(spec, i) for i in todo]


BATCH_SIM_S = 2000.0  # simulated seconds per task: ~2-4 s of a worker at 500-1000x real time
BATCHES_PER_WORKER = 4  # at least this many batches per worker, for balance at the end


def batches(items: Sequence[RunPlan], size: int) -> list[list[RunPlan]]:
    """``items`` cut into consecutive batches of ``size`` (the last may be shorter)."""
    return [list(items[i:i + size]) for i in range(0, len(items), max(1, size))]

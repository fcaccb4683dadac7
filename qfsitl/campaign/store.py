"""A campaign's output directory, written as the runs finish so that a campaign resumes.

Layout of ``DIR``:

- ``campaign.json``: the spec, the base mission and their fingerprint (a directory holds one
  campaign: another spec in the same directory is refused rather than mixed in);
- ``parts/runs-<first run>.parquet`` and ``parts/traj-<first run>.parquet``: one pair per
  finished batch, each written to a temporary name and renamed (the trajectories first, so a
  runs part is the mark that its batch is complete);
- at the end ``runs.parquet`` and ``trajectories.parquet``: the parts joined, sorted by run.

A campaign started again on the same directory reads the runs parts and flies only the runs
they lack; at most the batches in flight when it stopped are flown again.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from qfsitl.campaign.table import RUN, T

SPEC_FILE = "campaign.json"
PARTS_DIR = "parts"
RUNS_FILE = "runs.parquet"
TRAJECTORIES_FILE = "trajectories.parquet"
SUMMARY_FILE = "summary.json"


class CampaignDirError(ValueError):
    """The output directory holds another campaign."""


def _write_parquet(frame: pd.DataFrame | pa.Table, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    if isinstance(frame, pa.Table):
        pq.write_table(frame, tmp)
    else:
        frame.to_parquet(tmp, index=False)
    os.replace(tmp, path)


class CampaignStore:
    """The output directory ``out`` of the campaign with ``fingerprint``."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self.parts = self.out / PARTS_DIR

    def open(self, fingerprint: str, spec: Mapping[str, Any]) -> None:
        """Create the directory, or check that it holds this very campaign."""
        path = self.out / SPEC_FILE
        if path.exists():
            try:
                held = json.loads(path.read_text()).get("fingerprint")
            except (OSError, ValueError):
                held = None
            if held != fingerprint:
                raise CampaignDirError(
                    f"{self.out} holds another campaign (fingerprint {held}, this one is "
                    f"{fingerprint}): give another --out, or remove it to start over")
        self.parts.mkdir(parents=True, exist_ok=True)
        text = json.dumps({"fingerprint": fingerprint, **spec}, indent=2, sort_keys=True)
        path.write_text(text + "\n")

    def done_runs(self) -> set[int]:
        """The indices of the runs already finished."""
        done: set[int] = set()
        for part in sorted(self.parts.glob("runs-*.parquet")):
            done.update(int(i) for i in pd.read_parquet(part, columns=[RUN])[RUN])
        return done

    def write_batch(self, rows: Sequence[Mapping[str, Any]],
                    trajectories: Mapping[str, np.ndarray]) -> None:
        """Record one finished batch: its runs (``table.run_row``'s rows) and their
        trajectories (``table.trajectory_table``'s columns), one Parquet file each, written
        from the columns as they are (no DataFrame)."""
        first = min(int(r[RUN]) for r in rows)
        if len(trajectories[RUN]):
            _write_parquet(pa.table(dict(trajectories)), self.parts / f"traj-{first:07d}.parquet")
        _write_parquet(pa.Table.from_pylist(list(rows)), self.parts / f"runs-{first:07d}.parquet")

    def finalize(self) -> tuple[pd.DataFrame, pd.DataFrame]:
        """Join the parts into ``runs.parquet`` and ``trajectories.parquet``; returns both."""
        runs, traj = [], []
        for part in sorted(self.parts.glob("runs-*.parquet")):
            runs.append(pd.read_parquet(part))
            twin = part.with_name(part.name.replace("runs-", "traj-", 1))
            if twin.exists():
                traj.append(pd.read_parquet(twin))
        frame = pd.concat(runs, ignore_index=True).sort_values(RUN, kind="stable")
        frame = frame.drop_duplicates(RUN, keep="last").reset_index(drop=True)
        trajectories = (pd.concat(traj, ignore_index=True) if traj
                        else pd.DataFrame({RUN: [], T: []}))
        trajectories = trajectories.drop_duplicates([RUN, T], keep="last")
        trajectories = trajectories.sort_values([RUN, T], kind="stable").reset_index(drop=True)
        _write_parquet(frame, self.out / RUNS_FILE)
        _write_parquet(trajectories, self.out / TRAJECTORIES_FILE)
        return frame, trajectories

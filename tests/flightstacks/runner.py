"""Start ``tests.flightstacks.scenario`` inside a loopback-only network namespace and read its
result (shared by ``tests/flightstacks/test_bridge_stacks.py`` and ``bench/bridge.py``).

The scenario is started in its own session (``tests.sitl.spawn``); on a timeout it gets
SIGTERM (it then stops the stack and the bridge it started and still prints its result),
SIGKILL 20 s later (its children die with it: PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

from qfsitl.mavlink.ports import PX4_SEPARATE_API_INSTANCES
from qfsitl.runtime import flightstacks as fs
from tests.flightstacks.scenario import RESULT_PREFIX
from tests.sitl import spawn

ROOT = Path(__file__).resolve().parents[2]


def skip_reason(stack: str) -> str | None:
    """Why ``stack`` cannot be flown here (no build, no namespace), or None."""
    reason = fs.missing(stack)
    if reason:
        return reason
    if fs.netns_prefix() is None:
        return ("cannot create a loopback-only network namespace (needs root or unprivileged "
                "user namespaces, 'unshare' and 'ip'); the stacks bind every interface")
    return None


def px4_instance_free(n: int, lock_dir: Path = Path("/tmp")) -> bool:
    """True if no PX4 holds ``/tmp/px4_lock-N`` (not namespaced: shared by every run).

    PX4 takes a POSIX record lock on it (``fcntl(F_SETLK, F_WRLCK)``, main.cpp
    ``set_server_running``) and a new PX4 of that instance refuses to start while it is held
    ("PX4 server already running"). A BSD ``flock`` does not see that lock on Linux (it would
    call every instance free): ``lockf`` takes the same kind of lock, and drops it at once."""
    path = lock_dir / f"px4_lock-{n}"
    if not path.exists():
        return True
    try:
        with open(path, "a") as fh:
            fcntl.lockf(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.lockf(fh, fcntl.LOCK_UN)
    except OSError:
        return False
    return True


def free_instance(stack: str, first: int = 7, count: int = 1) -> int:
    """The first of ``count`` consecutive instance numbers for ``stack``: PX4's lock files
    must be free, and a companion flies PX4 instances below PX4_SEPARATE_API_INSTANCES only;
    ArduPilot's ports are private to the namespace, so any works (its files are in the work
    directory)."""
    if stack != "px4":
        return first
    for n in range(first, PX4_SEPARATE_API_INSTANCES - count + 1):
        if all(px4_instance_free(n + i) for i in range(count)):
            return n
    return first


def run_scenario(stack: str, workdir: Path, *, instance: int | None = None, speedup: float = 1.0,
                 timeout_s: float = 240.0, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    """Fly the scenario; its result dictionary (``ok``, ``phase``, ``error``, numbers)."""
    prefix = fs.netns_prefix()
    if prefix is None:
        raise RuntimeError("no network namespace")
    n = free_instance(stack) if instance is None else instance
    workdir.mkdir(parents=True, exist_ok=True)
    argv = [*prefix, sys.executable, "-m", "tests.flightstacks.scenario", "--stack", stack,
            "--instance", str(n), "--workdir", str(workdir), "--speedup", f"{speedup:g}",
            "--timeout", f"{timeout_s:g}", *extra]
    log = workdir / "scenario.log"
    proc = spawn(argv, log, stdout_pipe=True)
    try:
        out, _ = proc.communicate(timeout=timeout_s + 30)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGTERM)
        try:
            out, _ = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
    for line in reversed(out.decode(errors="replace").splitlines()):
        if line.startswith(RESULT_PREFIX):
            return json.loads(line[len(RESULT_PREFIX):])
    return {"stack": stack, "ok": False, "phase": "no result", "returncode": proc.returncode,
            "error": "the scenario printed no result: "
                     + "\n".join(log.read_text(errors="replace").splitlines()[-30:])}


def summary(r: dict[str, Any]) -> str:
    """A few lines for an assertion message."""
    keys = ("stack", "ok", "phase", "error", "t_ready_s", "t_arm_ack_s", "t_reached_s", "hold",
            "t_disarm_s", "sim_s", "wall_s", "rtf", "firsts_s", "bridge_counters", "logs")
    lines = [json.dumps({k: r.get(k) for k in keys if k in r}, indent=1)]
    lines += ["status texts:"] + [f"  {t}" for t in r.get("texts", [])[-40:]]
    for k in ("px4_check_at_failure", "stack_log_tail", "bridge_log_tail"):
        if r.get(k):
            v = r[k]
            lines += [f"{k}:"] + ([f"  {x}" for x in v] if isinstance(v, list) else [v])
    return "\n".join(lines)

"""Start-up imports only what the chosen subcommand uses (issue 17): ``qfsitl --help`` no app
at all, the ``qfsitl run`` launcher nothing heavy; the parser still knows every subcommand.

Checked on ``sys.modules`` of a fresh interpreter, never on a time."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from qfsitl import cli

#: tier (see pyproject.toml): fresh interpreters (subprocesses) to see what each command imports
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
#: what only the apps that fly, plot or distribute need
HEAVY = ("dask", "distributed", "pandas", "matplotlib", "scipy", "numba", "pyarrow")
#: and what no parser needs: the telemetry transport, the apps' own modules
NOT_FOR_HELP = (*HEAVY, "zenoh", "numpy", "pydantic", "qfsitl.apps")

_PROBE = """
import json, sys
from qfsitl import cli
argv = {argv!r}
try:
    cli.main(argv) if {call_main} else cli.build_parser(cli._commands(argv)).parse_args(argv)
except SystemExit:
    pass
print(json.dumps(sorted(sys.modules)))
"""


def loaded_after(argv: list[str], *, call_main: bool) -> set[str]:
    """The modules loaded in a fresh interpreter after parsing ``argv`` (``call_main``: after
    ``cli.main(argv)``, which for --help ends in the parser)."""
    code = _PROBE.format(argv=argv, call_main=call_main)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=True).stdout
    return set(json.loads(out.strip().splitlines()[-1]))


def _matching(modules: set[str], prefixes: tuple[str, ...]) -> list[str]:
    return sorted(m for m in modules if any(m == p or m.startswith(p + ".") for p in prefixes))


def test_help_imports_no_app() -> None:
    loaded = loaded_after(["--help"], call_main=True)
    assert "argparse" in loaded and "qfsitl.cli" in loaded  # the probe did run the parser
    assert _matching(loaded, NOT_FOR_HELP) == []


def test_run_launcher_imports_nothing_heavy() -> None:
    """Nor the telemetry transport (zenoh: ≈ 40 MB of the launcher's RSS) nor numpy: the
    launcher parses the telemetry options and hands them to its processes (issue 23)."""
    loaded = loaded_after(["run", "--mission", "missions/steps.yaml"], call_main=False)
    assert "qfsitl.apps.run" in loaded
    assert "qfsitl.telemetry.session" in loaded  # the options it parses are zenoh's
    assert _matching(loaded, (*HEAVY, "zenoh", "numpy")) == []
    # no other app either: the launcher starts them as processes of their own
    assert _matching(loaded, ("qfsitl.apps",)) == ["qfsitl.apps", "qfsitl.apps.run"]


def test_simulate_imports_its_app_only() -> None:
    loaded = loaded_after(["simulate", "--mission", "missions/steps.yaml"], call_main=False)
    assert "qfsitl.apps.simulate" in loaded
    assert _matching(loaded, ("dask", "distributed", "qfsitl.apps.campaign",
                              "qfsitl.apps.offboard", "qfsitl.apps.vehicle")) == []


def test_simulate_flies_without_scipy_linalg_the_bridges_or_pymavlink(tmp_path) -> None:
    """What ``simulate`` does not call it does not import: the flight stack, its links and
    the bridges (pymavlink with them), and, once its loop's exponential is on disk (the
    first flight), ``scipy.linalg``, which numba's BLAS check and ``expm`` imported."""
    argv = ["simulate", "--mission", "missions/steps_short.yaml", "--out", str(tmp_path),
            "--quiet"]
    loaded_after(argv, call_main=True)  # the exponential stored (if it was not)
    loaded = loaded_after(argv, call_main=True)
    assert (tmp_path / "overview.png").exists()  # flown and plotted
    assert "numba.np.arraymath" in loaded and "scipy.linalg.cython_blas" in loaded
    assert _matching(loaded, ("scipy.linalg", "pymavlink", "sim_vehicle.bridge",
                              "sim_vehicle.flightstack", "sim_vehicle.links",
                              "sim_vehicle.process")) == ["scipy.linalg.cython_blas"]


def test_offboard_of_the_simulated_stack_leaves_the_companion_out() -> None:
    """``qfsitl offboard`` flying qfsitl's own vehicle imports neither the real-stack
    companion nor the attitude-step identification's ``scipy.signal`` (a second of its
    start-up, on the lockstep's critical path in ``qfsitl run``); ``--stack px4`` does."""
    loaded = loaded_after(["offboard", "--mission", "missions/steps.yaml"], call_main=False)
    assert "qfsitl.apps.offboard.app" in loaded  # the probe parsed the subcommand
    assert _matching(loaded, ("qfsitl.apps.offboard.companion", "scipy.signal",
                              "qfsitl.analysis.identify")) == []
    from qfsitl.apps.offboard import cli as offboard_cli
    assert "StackCompanion" in offboard_cli.run_companion.__code__.co_names  # imported there


def test_the_companion_imports_the_attitude_fit_only_for_the_step_experiment() -> None:
    """``qfsitl offboard --stack`` without ``--attitude-steps`` loads neither the step
    experiment nor its fit (``scipy.optimize``, 0.3-0.4 CPU s of the companion's start)."""
    code = ("import json, sys; import qfsitl.apps.offboard.companion; "
            "print(json.dumps(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=True).stdout
    loaded = set(json.loads(out.strip().splitlines()[-1]))
    assert "qfsitl.apps.offboard.companion" in loaded
    assert _matching(loaded, ("qfsitl.apps.offboard.attitude_steps", "qfsitl.analysis.identify",
                              "scipy.optimize")) == []


def test_campaign_parses_without_dask_or_matplotlib() -> None:
    """The campaign's client imports Dask after it forked its plot workers (they import
    matplotlib meanwhile) and matplotlib never: its parser loads neither."""
    loaded = loaded_after(["campaign", "--mission", "missions/mass_low_pd.yaml"],
                          call_main=False)
    assert "qfsitl.apps.campaign" in loaded
    assert _matching(loaded, ("dask", "distributed", "matplotlib", "numba")) == []


def test_numba_finds_blas_and_scipy_linalg_imports_whole_after_the_shortcut() -> None:
    code = ("import qfsitl.math.jit, sys\n"
            "from numba.np import arraymath\n"  # what numba loads before a cached kernel
            "assert 'scipy.linalg' not in sys.modules\n"
            "import scipy.linalg, numpy\n"
            "assert arraymath._HAVE_BLAS\n"
            "assert scipy.linalg.expm(numpy.zeros((2, 2)))[0, 0] == 1.0\n"
            "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=True).stdout
    assert out.strip() == "ok"


def test_help_lists_every_subcommand_the_modules_register() -> None:
    full = cli.build_parser()  # every module imported, as before issue 17
    sub = next(a for a in full._actions if isinstance(a, cli._Subcommands))
    assert set(sub.choices) == set(cli.COMMANDS)
    lines = {a.dest: a.help for a in sub._choices_actions}
    assert lines == {name: text for name, (_, text) in cli.COMMANDS.items()}
    overview = cli.build_parser(()).format_help()
    for name, (_, text) in cli.COMMANDS.items():
        assert name in overview and text.split()[0] in overview


def test_a_subcommand_parses_as_with_every_module() -> None:
    argv = ["run", "--mission", "missions/steps.yaml", "--instance", "3", "--no-pin"]
    lazy = vars(cli.build_parser(("run",)).parse_args(argv))
    full = vars(cli.build_parser().parse_args(argv))
    assert lazy == full


# --- the end of a run -------------------------------------------------------------------


def _qfsitl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "qfsitl", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_console_keeps_exit_status_and_output() -> None:
    """``console`` ends without the interpreter's teardown: statuses and output unchanged."""
    ok = _qfsitl("--help")
    assert ok.returncode == 0 and "simulate" in ok.stdout and ok.stdout.endswith("\n")
    bad = _qfsitl("no-such-command")
    assert bad.returncode == 2 and "invalid choice" in bad.stderr
    missing = _qfsitl("simulate", "--mission", "no/such/mission.yaml")
    assert missing.returncode == 2 and "no/such/mission.yaml" in missing.stdout


def test_console_runs_atexit_handlers_and_joins_threads(tmp_path) -> None:
    """What a normal exit does that matters still happens: atexit handlers, non-daemon
    threads finished, buffered output flushed."""
    flag = tmp_path / "atexit.txt"
    code = f"""
import atexit, sys, threading, time
from pathlib import Path
from qfsitl import cli
atexit.register(lambda: Path({str(flag)!r}).write_text("ran"))
def late():
    time.sleep(0.3)
    sys.stdout.write("thread done")
cli.main = lambda argv=None, **_: (threading.Thread(target=late).start(), 7)[1]
cli.console()
"""
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 7
    assert p.stdout == "thread done"
    assert flag.read_text() == "ran"


def test_forked_work_runs_in_a_child_and_falls_back_here(tmp_path) -> None:
    import os

    from qfsitl.runtime.background import Forked

    where = tmp_path / "pid.txt"
    Forked(lambda: where.write_text(str(os.getpid()))).join()
    assert int(where.read_text()) != os.getpid()  # done by the child, waited for

    me = os.getpid()

    def fails_in_a_child() -> None:
        if os.getpid() != me:
            raise RuntimeError("the child fails")
        where.write_text("parent")

    Forked(fails_in_a_child).join()
    assert where.read_text() == "parent"  # the child failed: done here instead


def test_results_print_the_metrics_before_the_files(tmp_path, monkeypatch, capsys) -> None:
    """The result is on the screen before the plots are drawn."""
    from qfsitl.compose.closed_loop import fly
    from qfsitl.mission import load_mission
    from qfsitl.runtime import output
    from qfsitl.runtime.run_log import RunLog

    mission = load_mission(ROOT / "missions" / "steps_short.yaml")
    log = RunLog(tmp_path)  # the flight streams its timeseries as simulate's does
    fly(mission, log.append, progress=False)
    seen: list[str] = []
    real = output.write_results

    def spy(*args, **kwargs):
        seen.append(capsys.readouterr().out)
        return real(*args, **kwargs)

    monkeypatch.setattr(output, "write_results", spy)
    output.report_log(mission, log, tmp_path)
    assert "RMS" in seen[0]  # the metrics' table was printed before any file was written
    names = {p.name for p in tmp_path.iterdir()}
    assert {"timeseries.csv", "metrics.json", "x.png", "y.png", "z.png", "psi.png",
            "overview.png"} <= names


def test_no_plots_writes_the_numbers_only_and_forks_no_plot_worker(tmp_path, monkeypatch):
    """``simulate --no-plots``: the timeseries and metrics.json, no PNG, no plot worker forked
    (matplotlib not imported for it) and no ``--compare`` flight (only drawn); ``offboard``
    takes it, and ``run`` hands it to its offboard."""
    from qfsitl.apps import run as run_app
    from qfsitl.apps import simulate as simulate_app

    def no_workers(*_a, **_k):
        raise AssertionError("a plot worker was forked for --no-plots")

    monkeypatch.setattr(simulate_app, "PlotWorkers", no_workers)
    flown: list[str] = []
    real_fly = simulate_app.fly

    def fly(mission, *args, **kwargs):
        flown.append(mission.name)
        return real_fly(mission, *args, **kwargs)

    monkeypatch.setattr(simulate_app, "fly", fly)
    assert cli.main(["simulate", "--mission", "missions/steps_short.yaml", "--out",
                     str(tmp_path), "--quiet", "--no-plots", "--compare",
                     "missions/steps_no_yaw_compensation.yaml"]) == 0
    assert len(flown) == 1  # --compare's mission is only drawn: not flown without plots
    assert {p.name for p in tmp_path.iterdir()} == {"timeseries.csv", "metrics.json"}
    assert json.loads((tmp_path / "metrics.json").read_text())["check"]["status"] == "passed"
    parse = cli.build_parser(("offboard", "run")).parse_args
    assert parse(["offboard", "--mission", "m.yaml", "--no-plots"]).plots is False
    assert parse(["offboard", "--mission", "m.yaml"]).plots is True
    for argv, forwarded in ((["--no-plots"], True), ([], False)):
        args = parse(["run", "--mission", "m.yaml", *argv])
        assert ("--no-plots" in run_app.offboard_command(args)) is forwarded


def test_plot_workers_draw_every_plot_and_a_dead_one_is_replaced_here(tmp_path, monkeypatch):
    """Workers forked before the flight draw every figure (this process draws none); when
    they died meanwhile the figures are drawn here; not handed any, they exit and are reaped."""
    import os
    import signal

    from qfsitl.analysis.plots import plot_files
    from qfsitl.compose.closed_loop import fly
    from qfsitl.mission import load_mission
    from qfsitl.runtime import output
    from qfsitl.runtime.plot_workers import PlotWorkers
    from qfsitl.runtime.run_log import RunLog

    log = RunLog(None)
    fly(load_mission(ROOT / "missions" / "steps_short.yaml"), log.append, progress=False)
    cols = log.plot_columns()
    here: list[str] = []
    real = output.plot_run

    def spy(*args, **kwargs):
        here.append(str(os.getpid()))
        return real(*args, **kwargs)

    monkeypatch.setattr(output, "plot_run", spy)
    me = str(os.getpid())
    ts = tmp_path / "timeseries.csv"

    workers = PlotWorkers()
    assert workers.started
    paths = output.write_results(tmp_path / "a", ts, cols, {}, title="t", workers=workers)
    assert all(p.stat().st_size > 0 for p in plot_files(tmp_path / "a"))
    assert paths[2:] == plot_files(tmp_path / "a")
    assert me not in here  # drawn by the workers only

    dead = PlotWorkers()
    assert dead.pid is not None
    os.kill(dead.pid, signal.SIGKILL)
    output.write_results(tmp_path / "b", ts, cols, {}, title="t", workers=dead)
    assert all(p.stat().st_size > 0 for p in plot_files(tmp_path / "b"))
    assert me in here  # the per-axis figures drawn here, the overview by a child forked now

    idle = PlotWorkers()
    pid = idle.pid
    assert pid is not None
    idle.close()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped

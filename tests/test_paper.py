"""``qfsitl paper``: Figs. 2-5 flown and written as report.html / report.md / summary.json,
the page rendered in a real browser (Debian's headless Chromium, installed by scripts/test).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
import yaml

from qfsitl.apps import paper as paper_app
from qfsitl.cli import main
from qfsitl.compose.paper import FIGURES
from tests.conftest import MISSIONS
from tests.sitl import qfsitl

#: tier (see pyproject.toml): every figure flown (tens of seconds)
pytestmark = pytest.mark.slow

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--hide-scrollbars")


def paper(out: Path, *extra: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(qfsitl("paper", "--out", str(out), "--quiet", *extra),
                          capture_output=True, text=True, timeout=timeout, check=False)


def paper_here(out: Path, *extra: str, capsys) -> tuple[int, str]:
    """The same command line through ``qfsitl.cli.main`` in this process (no start-up)."""
    rc = main(["paper", "--out", str(out), "--quiet", *extra])
    return rc, capsys.readouterr().out


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("paper")
    return out, paper(out)


def test_every_figure_flown_checked_and_passed(report):
    out, proc = report
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["all_passed"] is True and s["mode"] == "simulate"
    assert [f["number"] for f in s["figures"]] == [2, 3, 4, 5]
    for fig, spec in zip(s["figures"], FIGURES, strict=True):
        assert set(fig["runs"]) == {r.key for r in spec.runs}
        assert all(r["complete"] for r in fig["runs"].values())
        assert fig["checks"] and all(c["passed"] is True for c in fig["checks"])
        assert spec.caption in (out / "report.html").read_text(encoding="utf-8")
    assert s["passed"] == s["total"] >= 25
    # the theory's Fig. 5 offset beside the measured one (§V: ≈ 0.85 m for Table I)
    assert s["theory"]["fig5_pd_offset_m"] == pytest.approx(0.85, abs=0.01)
    assert s["theory"]["fig5_pd_offset_measured_m"] == pytest.approx(
        s["theory"]["fig5_pd_offset_m"], rel=0.05)
    # design beside identified: both loops of §V, and the ×3 inertia prediction
    loops = {(lp["loop"], lp["source"]): lp for lp in s["loops"]}
    assert loops[("position x", "flight fig2-steps")]["design_hz"] == 0.27
    assert loops[("attitude phi", "attitude step experiment")]["design_zeta"] == 1.0
    x3 = loops[("attitude phi", "attitude step experiment, inertia estimates 3×")]
    assert x3["design_hz"] == pytest.approx(4.24 * 3**0.5)
    assert all(lp["passed"] is True for lp in s["loops"])
    assert s["seeds"]["steps"] == 0 and s["versions"]["qfsitl"]
    assert "33 of 33 checks pass" in proc.stdout or f"{s['total']} of {s['total']}" in proc.stdout


def test_markdown_has_every_figure_and_its_images(report):
    out, _ = report
    md = (out / "report.md").read_text(encoding="utf-8")
    for spec in FIGURES:
        assert f"## Fig. {spec.number}" in md
    links = [line.split("](")[1].rstrip(")") for line in md.splitlines() if line.startswith("![")]
    assert len(links) >= 4 and all((out / link).is_file() for link in links)


def test_html_is_self_contained(report):
    out, _ = report
    page = (out / "report.html").read_text(encoding="utf-8")
    assert page.count("src='data:image/png;base64,") >= 5
    assert "src='http" not in page and "src=\"http" not in page and "<link" not in page


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium (scripts/test installs Debian's "
                                              "chromium when it runs as root with apt)")
def test_report_renders_in_headless_chromium(report, tmp_path):
    out, _ = report
    url = (out / "report.html").resolve().as_uri()
    dom = subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'u1'}",
                          "--dump-dom", url], capture_output=True, text=True, timeout=120,
                         check=False).stdout
    total = dom.count("<img ")
    assert total >= 5
    # the page's own load handler counted the images the browser decoded
    assert f'data-loaded="{total}" data-total="{total}"' in dom, dom[:2000]
    shot = tmp_path / "report.png"
    subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'u2'}",
                    "--window-size=1200,2400", f"--screenshot={shot}", url],
                   capture_output=True, timeout=120, check=False)
    img = mpimg.imread(shot)[..., :3]
    assert img.shape[0] == 2400 and img.shape[1] == 1200
    ink = np.mean(np.any(img < 0.9, axis=-1))  # fraction of pixels that are not white
    assert ink > 0.05, f"page looks blank: {ink:.1%} of pixels drawn"
    assert np.std(img) > 0.05


def _images(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes()
            for p in sorted((out / "figures").rglob("*.png"))}


def test_the_reports_figures_are_drawn_by_its_workers_or_here_when_they_die(
        tmp_path, capsys, monkeypatch):
    """``qfsitl paper`` hands its drawings to two forked workers (every other one each) while
    it computes the checks; with its workers dead it draws them itself: the same files."""
    here: list[int] = []
    real = paper_app._DRAWERS["run"]

    def spy(*args, **kwargs):
        here.append(os.getpid())
        return real(*args, **kwargs)

    monkeypatch.setitem(paper_app._DRAWERS, "run", spy)  # forked after: the workers' too
    rc, out = paper_here(tmp_path / "workers", "--figures", "2,3", capsys=capsys)
    assert rc == 0, out
    assert here == []  # not one drawn here
    drawn = _images(tmp_path / "workers")
    assert set(drawn) == {"figures/fig2/overview.png", "figures/fig3/normalised.png",
                          "figures/fig3/steps_small/overview.png",
                          "figures/fig3/steps_large/overview.png"}

    started = paper_app.plot_workers

    def dead() -> paper_app.PlotWorkers:
        workers = started()
        assert workers.pid is not None
        os.kill(workers.pid, signal.SIGKILL)
        return workers

    monkeypatch.setattr(paper_app, "plot_workers", dead)
    rc, out = paper_here(tmp_path / "dead", "--figures", "2,3", capsys=capsys)
    assert rc == 0, out
    assert here == [os.getpid()] * 3  # Fig. 2's overview and Fig. 3's two, drawn here
    assert _images(tmp_path / "dead") == drawn


@pytest.mark.sitl
def test_a_failing_tolerance_fails_the_report(tmp_path, capsys):
    missions = tmp_path / "missions"
    shutil.copytree(MISSIONS, missions)
    x3 = missions / "inertia_x3.yaml"  # 20 s: the x and y steps, with a tolerance too tight
    doc = yaml.safe_load(x3.read_text())
    doc["duration_s"] = 20
    doc["reference"]["steps"] = [s for s in doc["reference"]["steps"] if s["t_s"] < 20]
    doc["check"]["rms_fraction"] = 0.001
    x3.write_text(yaml.safe_dump(doc))
    rc, out = paper_here(tmp_path / "out", "--figures", "4", "--missions", str(missions),
                         capsys=capsys)
    assert rc == 1, out
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    failed = [c["name"] for c in s["figures"][0]["checks"] if c["passed"] is False]
    assert failed and all("RMS / max" in name for name in failed)
    assert "CHECKS FAILED" in (tmp_path / "out" / "report.html").read_text(encoding="utf-8")


def test_bad_input_exits_2(tmp_path, capsys):
    assert paper_here(tmp_path / "a", "--figures", "7", capsys=capsys)[0] == 2
    broken = tmp_path / "missions"
    shutil.copytree(MISSIONS, broken)
    (broken / "inertia_x3.yaml").write_text("name: x\nduration_s: -1\n")
    rc, out = paper_here(tmp_path / "b", "--figures", "4", "--missions", str(broken),
                         capsys=capsys)
    assert rc == 2 and "inertia_x3.yaml" in out


@pytest.mark.sitl
def test_sitl_flies_through_the_processes(tmp_path):
    missions = tmp_path / "missions"  # Fig. 4 cut to 20 s: the yaw, x and y steps
    shutil.copytree(MISSIONS, missions)
    x3 = missions / "inertia_x3.yaml"
    doc = yaml.safe_load(x3.read_text())
    doc["duration_s"] = 20
    doc["reference"]["steps"] = [s for s in doc["reference"]["steps"] if s["t_s"] < 20]
    x3.write_text(yaml.safe_dump(doc))
    out = tmp_path / "out"
    proc = paper(out, "--sitl", "--figures", "4", "--missions", str(missions))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"].startswith("the vehicle and offboard processes")
    fig4 = s["figures"][0]
    assert fig4["checks"] and all(c["passed"] is True for c in fig4["checks"])
    assert (out / "runs" / "inertia_x3" / "vehicle.log").is_file()  # a real vehicle flew
    m = json.loads((out / "runs" / "inertia_x3" / "metrics.json").read_text())
    assert m["mode"].startswith("offboard") and m["complete"] is True

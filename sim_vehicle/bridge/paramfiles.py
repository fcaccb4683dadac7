"""The stack parameter files shipped in ``sim_vehicle/data/{px4,ardupilot}/``: paths,
reading, and how a value is written for a stack (``param_text``)."""

from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).resolve().parents[1] / "data"
#: PX4 parameters for the paper's "+" (NAME VALUE lines).
PX4_PARAMS_FILE = DATA / "px4" / "qfsitl_plus.params"
#: ArduCopter defaults file for the paper's "+" (NAME VALUE lines).
ARDUPILOT_PARM_FILE = DATA / "ardupilot" / "qfsitl_plus.parm"


def read_param_file(path: str | Path) -> dict[str, float]:
    """``NAME VALUE`` lines (blank lines and ``#`` comments skipped; ``,`` or tab also split)."""
    out: dict[str, float] = {}
    for n, raw in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        line = raw.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2:
            raise ValueError(f"{path}:{n}: expected 'NAME VALUE', got {raw!r}")
        out[parts[0]] = float(parts[1])
    return out


def param_text(value: float) -> str:
    """A parameter's value as a stack gets it (a defaults file, ``param set``): a whole
    number as an integer (the shortest float text, ``:g``, would write 20 000 000 as
    ``2e+07`` and round a seventh digit away), else the shortest text that reads back as the
    same float."""
    return str(int(value)) if float(value).is_integer() else repr(float(value))


def px4_param_args(path: str | Path = PX4_PARAMS_FILE) -> list[str]:
    """``["--param", "NAME=VALUE", ...]`` for ``run-px4.sh`` (values as written in the file)."""
    args: list[str] = []
    for raw in Path(path).read_text(encoding="utf-8").splitlines():
        line = raw.split("#", 1)[0].strip()
        if line:
            name, value = line.split()
            args += ["--param", f"{name}={value}"]
    return args

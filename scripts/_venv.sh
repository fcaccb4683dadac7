# Sourced by the scripts: make sure .venv exists and holds this project and its dev tools.
# Re-installs when pyproject.toml changed since the last install.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
  echo "== creating $VENV" >&2
  "$PY" -m venv "$VENV"
fi
STAMP="$VENV/.qfsitl-installed"
if [ ! -f "$STAMP" ] || [ "$ROOT/pyproject.toml" -nt "$STAMP" ]; then
  echo "== installing qfsitl and its dependencies into $VENV" >&2
  # uv (from PyPI, into the venv) installs what pip would, in parallel: 27 s against pip's
  # 58 s on the 2-core machine, its cache cold; pip does it where uv cannot be had. Bytecode
  # compiled as pip does (uv does not by default: without it, and with PYTHONDONTWRITEBYTECODE
  # set, every process compiled numpy, scipy, pymavlink ... anew, and ci69's suite took 1.7x
  # the CPU)
  install() {
    "$VENV/bin/python" -m uv pip install --quiet --compile-bytecode --python "$VENV/bin/python" "$@" >&2
  }
  if ! "$VENV/bin/python" -m pip install --quiet "uv==0.13.8" >&2; then
    echo "== no uv: pip installs" >&2
    "$VENV/bin/python" -m pip install --quiet --upgrade pip >&2
    install() { "$VENV/bin/python" -m pip install --quiet "$@" >&2; }
  fi
  install -e "$ROOT[dev]"
  # the ground station of the tests, headless (see pyproject.toml's dev extra)
  install --no-deps "MAVProxy==1.8.75"
  touch "$STAMP"
fi
# the project's own bytecode, written where it is stale: with PYTHONDONTWRITEBYTECODE (set on
# some machines) every process would compile qfsitl/ and sim_vehicle/ anew, 0.07 CPU-s a start
"$VENV/bin/python" -m compileall -q -j 0 "$ROOT/qfsitl" "$ROOT/sim_vehicle" >/dev/null 2>&1 || true
export PATH="$VENV/bin:$PATH"
cd "$ROOT"

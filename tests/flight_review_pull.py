"""Ask a running Flight Review (PX4's log viewer, its ``app/serve.py``) for the plot page of one
ULog file, as a browser would, and print what the page holds as JSON: the document's title and,
per plot, its title and the number of data points its glyphs hold.

Run with the Python that has Flight Review's requirements (bokeh among them), not qfsitl's:

    python tests/flight_review_pull.py http://127.0.0.1:PORT FILE.ulg

The server builds the page (its ``plot_app/main.py``: load the ULog, ``generate_plots``) when
the session is opened; ``bokeh.client.pull_session`` opens it and returns the document. The
server is waited for (bounded: :data:`CONNECT_TIMEOUT_S`).
"""

from __future__ import annotations

import json
import socket
import sys
import time
from urllib.parse import urlparse

CONNECT_TIMEOUT_S = 120.0  # Flight Review imports bokeh, scipy, pyfftw before it listens


def wait_for_port(url: str, timeout_s: float) -> None:
    """Return once the server at ``url`` accepts a TCP connection (SystemExit after
    ``timeout_s`` seconds)."""
    parsed = urlparse(url)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((parsed.hostname, parsed.port), timeout=1.0):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise SystemExit(f"no Flight Review server at {url} after {timeout_s} s"
                                 ) from None
            time.sleep(0.5)


def points(figure) -> int:
    """Data points held by a figure's glyph renderers (an image counts its columns)."""
    n = 0
    for r in figure.renderers:
        source = getattr(r, "data_source", None)
        if source is not None and source.data:
            n += len(next(iter(source.data.values())))
    return n


def main(url: str, ulog: str) -> None:
    from bokeh.client import pull_session
    from bokeh.plotting import figure as figure_type

    wait_for_port(url, CONNECT_TIMEOUT_S)
    with pull_session(url=f"{url}/plot_app", arguments={"log": ulog}) as session:
        doc = session.document
        plots = []
        texts = []
        for root in doc.roots:
            for model in root.references():
                if isinstance(model, figure_type):
                    title = model.title.text if model.title is not None else None
                    plots.append({"title": title, "points": points(model)})
                elif type(model).__name__ == "Div":
                    texts.append(model.text)
        print(json.dumps({"title": doc.title, "plots": plots, "texts": texts}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])

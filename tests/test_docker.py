"""docker/: compose.yaml is well-formed and its zenoh configs open on loopback.

No docker daemon is needed: the compose file is parsed with PyYAML and each zenoh config is
opened with its endpoints rewritten to tcp/127.0.0.1 on free ports.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import pytest
import yaml
import zenoh

from qfsitl.cli import build_parser
from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.runtime.ports import free_tcp_port as free_port
from tests.zenoh_relay import relay_once

DOCKER = Path(__file__).resolve().parents[1] / "docker"
CONFIGS = sorted(DOCKER.glob("*.json5"))

def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}




def compose() -> dict:
    return yaml.safe_load((DOCKER / "compose.yaml").read_text())


def test_compose_services_and_commands() -> None:
    services = compose()["services"]
    assert {"router", "vehicle", "offboard", "recorder"} <= set(services)
    parser = build_parser()
    known = subcommands(parser)
    for name, svc in services.items():
        cmd = svc["command"]
        words = cmd.split() if isinstance(cmd, str) else [str(w) for w in cmd]
        assert words[0] == "qfsitl", f"{name}: command must start with qfsitl: {words}"
        assert words[1] in known, f"{name}: {words[1]} is not a qfsitl command"
        args = parser.parse_args(words[1:])  # every option must parse (exits on error)
        assert callable(args.func)
        if "--zenoh-config" in words:
            path = words[words.index("--zenoh-config") + 1]
            assert (DOCKER / Path(path).name).exists(), f"{name}: {path} not in docker/"
        if "--mission" in words:
            path = words[words.index("--mission") + 1]
            assert (DOCKER.parent / path).exists(), f"{name}: {path} missing"


def test_host_network_override_parses() -> None:
    override = yaml.safe_load((DOCKER / "compose.host.yaml").read_text())
    assert set(override["services"]) <= set(compose()["services"])
    for svc in override["services"].values():
        assert svc["network_mode"] == "host"


def test_docker_files_stay_on_loopback() -> None:
    for path in [*DOCKER.iterdir()]:
        if path.is_file():
            text = path.read_text()
            # any IPv4 address but loopback (wildcard, multicast, private...) and the IPv6
            # wildcard are refused
            ips = set(re.findall(r"\b\d{1,3}\.\d{1,3}\.\d{1,3}\.\d{1,3}\b", text))
            assert ips <= {LOOPBACK}, (path, ips)
            assert "[" + "::]" not in text, path
    # The services share the router's network namespace, so 127.0.0.1 reaches them all.
    for name, svc in compose()["services"].items():
        if name != "router":
            assert svc.get("network_mode") == "service:router", name
        assert "ports" not in svc, f"{name} publishes ports to the host"


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_config_disables_scouting(path: Path) -> None:
    config = zenoh.Config.from_file(str(path))
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False
    for key in ("listen/endpoints", "connect/endpoints"):
        endpoints = json.loads(config.get_json(key))
        assert isinstance(endpoints, list), f"{path.name}: {key} must be explicit"
        assert all(e.startswith(f"tcp/{LOOPBACK}:") for e in endpoints), endpoints


def _load_on_port(name: str, port: int) -> zenoh.Config:
    """A docker/ config with every endpoint moved to tcp/127.0.0.1:``port``."""
    config = zenoh.Config.from_file(str(DOCKER / name))
    for key in ("listen/endpoints", "connect/endpoints"):
        if json.loads(config.get_json(key)):
            config.insert_json5(key, json.dumps([f"tcp/{LOOPBACK}:{port}"]))
    if json.loads(config.get_json("mode")) == "client":
        config.insert_json5("connect/timeout_ms", "10000")  # never wait forever in a test
    return config


def test_configs_open_and_relay_on_loopback() -> None:
    port = free_port()
    router = zenoh.open(_load_on_port("zenoh-router.json5", port))
    try:
        a = zenoh.open(_load_on_port("zenoh-client.json5", port))
        b = zenoh.open(_load_on_port("zenoh-client.json5", port))
        try:
            got = relay_once(a, b, "qfsitl/docker/events", b"{}")
        finally:
            a.close()
            b.close()
    finally:
        router.close()
    assert got == [b"{}"]

"""Declared state: every part of the SITL server and of the bridge's Link declares its
attributes (``__slots__`` / ``dataclass(slots=True)``), so none can be set elsewhere."""
from __future__ import annotations

import socket

import pytest

from autopilot_bridge.link import Link
from conftest import free_udp_port
from sitl.config import ServerConfig
from sitl.server import SitlServer
from sitl.transport import UdpLink


SERVER_PARTS = ("ctx", "signing", "budgets", "rejections", "transport", "telemetry", "replies",
                "offboard", "relay", "commands", "params", "missions", "inbox")


def _parts(owner: object, names: tuple[str, ...]) -> dict[str, object]:
    return {n: getattr(owner, n) for n in names}


def _assert_declared(name: str, obj: object) -> None:
    assert not hasattr(obj, "__dict__"), f"{name} ({type(obj).__name__}) has undeclared state"
    with pytest.raises(AttributeError):
        obj.undeclared_attribute = 1


def test_sitl_server_parts_declare_their_state() -> None:
    srv = SitlServer(ServerConfig(n=2))
    parts = _parts(srv, SERVER_PARTS)
    assert set(SERVER_PARTS) <= set(SitlServer.__slots__)
    parts["server"] = srv
    parts["airframes"] = srv.airframes
    parts["fleet telemetry"] = srv.telemetry.tel
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        parts["udp link"] = UdpLink(s, ("127.0.0.1", 9), srv.signing.frame_tx(0, 0), {}, "offboard")
        for name, obj in parts.items():
            _assert_declared(name, obj)
    for part, method in SitlServer.HANDLERS.values():     # every handler names a real part
        assert callable(getattr(getattr(srv, part), method))


def test_link_parts_declare_their_state() -> None:
    link = Link(f"udpin:127.0.0.1:{free_udp_port()}", target_sysid=1)
    try:
        for name in ("telemetry", "action", "offboard", "param", "mission", "neighbours"):
            _assert_declared(name, getattr(link, name))
        _assert_declared("link", link)
    finally:
        link.close()

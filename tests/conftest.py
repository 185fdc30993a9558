import socket
import sys
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
SCENARIOS = CONFIG / "scenarios"


def free_udp_port() -> int:
    """A UDP port nobody uses now (for a udp_multicast bus of one test)."""
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.bind(("::", 0))
        return s.getsockname()[1]


def unique_group() -> str:
    """An interface-local (ff11:) multicast group of its own."""
    return "ff11::" + ":".join(f"{x:x}" for x in uuid.uuid4().fields[1:4])


@pytest.fixture
def paper_path():
    return SCENARIOS / "paper.yaml"

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
SCENARIOS = CONFIG / "scenarios"


@pytest.fixture
def paper_path():
    return SCENARIOS / "paper.yaml"

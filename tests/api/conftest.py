from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from api.live import LiveServer, live_server


@pytest.fixture
def server(db_url: str, policy_dir: Path) -> Iterator[LiveServer]:
    with live_server(db_url, policy_dir) as live:
        yield live

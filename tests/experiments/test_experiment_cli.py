"""`lfd-study experiments NAME` writes its CSV and PNG and prints a parseable JSON summary."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lfd_study.cli.main import app


@pytest.mark.parametrize(
    ("name", "sizes"),
    [
        ("gridworld", ["--environments", "2", "--max-demos", "3"]),
        ("pointmass", ["--trials", "3", "--iterations", "2"]),
        ("dag", ["--seeds", "20", "--max-m", "3"]),
    ],
)
def test_experiment_command_writes_csv_png_and_json(
    name: str, sizes: list[str], tmp_path: Path
) -> None:
    result = CliRunner().invoke(
        app,
        ["experiments", name, "--quick", *sizes, "--seed", "1", "--out", str(tmp_path), "--json"],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["experiment"] == name
    assert summary["seed"] == 1
    for kind in ("csv", "png"):
        path = Path(summary["outputs"][kind])
        assert path == tmp_path / f"{name}.{kind}"
        assert path.stat().st_size > 0

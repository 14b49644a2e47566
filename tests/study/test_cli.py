"""The experimenter's commands, end to end on a fresh SQLite file."""

from __future__ import annotations

import re
from pathlib import Path

from tests.conftest import PROTOCOLS
from typer.testing import CliRunner

from lfd_study.cli.main import app

runner = CliRunner()


def test_db_study_enrol_status_export(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'cli.sqlite3'}"
    result = runner.invoke(app, ["db", "upgrade", "--db", db])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["db", "check", "--db", db])
    assert result.exit_code == 0, result.output
    assert "agree" in result.output

    broken = tmp_path / "broken.yaml"
    broken.write_text((PROTOCOLS / "pilot.yaml").read_text().replace("horizon: 40", "horizon: 0"))
    result = runner.invoke(app, ["study", "create", "--protocol", str(broken), "--db", db])
    assert result.exit_code == 1
    assert "broken.yaml" in result.output
    assert "settings.horizon" in result.output

    result = runner.invoke(
        app, ["study", "create", "--protocol", str(PROTOCOLS / "pilot.yaml"), "--db", db]
    )
    assert result.exit_code == 0, result.output
    study_id = int(re.search(r"study (\d+):", result.output).group(1))  # type: ignore[union-attr]

    result = runner.invoke(app, ["enrol", "--study", str(study_id), "-n", "3", "--db", db])
    assert result.exit_code == 0, result.output
    links = re.findall(r"http://127\.0\.0\.1:8000/p/([A-Za-z0-9_-]+)", result.output)
    assert len(links) == 3
    assert all(len(token) >= 43 for token in links)  # ≥ 256 random bits

    result = runner.invoke(app, ["study", "status", "--study", str(study_id), "--db", db, "--json"])
    assert result.exit_code == 0, result.output
    assert '"code": "P003"' in result.output
    result = runner.invoke(app, ["study", "status", "--study", "999", "--db", db])
    assert result.exit_code == 1
    assert "does not exist" in result.output

    out = tmp_path / "export"
    result = runner.invoke(app, ["export", "--study", str(study_id), "--out", str(out), "--db", db])
    assert result.exit_code == 0, result.output
    assert (out / "participants.csv").read_text().count("\n") == 4
    for token in links:  # the tokens themselves are never stored, so never exported
        assert token not in (out / "participants.csv").read_text()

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


def test_recruit_opens_closes_and_writes_the_payment_csv(sqlite_url: str, tmp_path: Path) -> None:
    from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
    from lfd_study.study import recruitment

    protocol = str(PROTOCOLS / "online_pilot.yaml")
    assert (
        runner.invoke(
            app, ["study", "create", "--protocol", protocol, "--db", sqlite_url]
        ).exit_code
        == 0
    )
    opened = runner.invoke(app, ["recruit", "--study", "1", "--cap", "5", "--db", sqlite_url])
    assert opened.exit_code == 0, opened.output
    token = re.search(r"/r/([A-Za-z0-9_-]+)\?PROLIFIC_PID=\{PROLIFIC_PID\}", opened.output)
    assert token is not None
    assert "state\topen\t0 of 5" in opened.output
    factory = make_session_factory(make_engine(sqlite_url))
    with unit_of_work(factory) as s:
        recruitment.visit(s, token.group(1), {"PROLIFIC_PID": "abc123", "STUDY_ID": "s1"})
    pay = tmp_path / "pay.csv"
    closed = runner.invoke(
        app, ["recruit", "--study", "1", "--close", "--payments", str(pay), "--db", sqlite_url]
    )
    assert closed.exit_code == 0, closed.output
    assert "state\tclosed\t1 of 5" in closed.output
    assert pay.read_text().splitlines()[1] == "abc123,s1,,P001,active,"

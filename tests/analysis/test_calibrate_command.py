"""`lfd-study calibrate` on a consistency study stored through the engine: the synthetic
participants' parameters come back from the database within the recovery tolerances, and
the file it writes is what `ParticipantParams.load` (and so `simulate`) reads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker
from tests.conftest import PROTOCOLS
from typer.testing import CliRunner

from lfd_study.cli.main import app
from lfd_study.study.protocol import load_protocol
from lfd_study.study.robots import SimRuntime
from lfd_study.study.simulate import simulate_study
from lfd_study.study.training.backends import FeatureRidgeBackend
from lfd_study.study.training.weights import LocalWeights
from lfd_study.supervisors.participants import ParticipantParams, RelabelParams, TeleopParams

KNOWN = ParticipantParams(
    TeleopParams(rotation_sd=0.12, extension_sd=0.1, delay_steps=2),
    RelabelParams(rotation_sd=0.45, extension_sd=0.8, contact_gain=1.0, lag_steps=1),
    spread=0.0,
)


@pytest.mark.slow
def test_calibrate_recovers_a_stored_consistency_study(
    factory: sessionmaker[Session], db_url: str, tmp_path: Path
) -> None:
    protocol, source = load_protocol(PROTOCOLS / "laskey2017_consistency.yaml")
    runtime = SimRuntime(FeatureRidgeBackend(), LocalWeights(factory))
    report = simulate_study(
        factory, protocol, source, n_participants=4, runtime=runtime,
        seed=5, timeout_s=300, population=KNOWN,
    )  # fmt: skip
    out = tmp_path / "participants.json"
    result = CliRunner().invoke(
        app, ["calibrate", "--study", str(report.study_id), "--db", db_url, "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    fitted = ParticipantParams.load(out)
    assert fitted.teleop.delay_steps == 2
    assert fitted.relabel.lag_steps == 1
    # 4 participants × 5 demonstrations: the same 15 % as the offline recovery test.
    assert fitted.teleop.sd == pytest.approx(KNOWN.teleop.sd, rel=0.15)
    assert fitted.relabel.sd == pytest.approx(KNOWN.relabel.sd, rel=0.15)
    assert fitted.relabel.missing_p == 0.0  # the protocol asks for every frame
    document = json.loads(out.read_text())
    assert document["fitted_from"]["trajectories"] == 4 * 5
    assert set(document["per_participant"]) == {p["code"] for p in report.participants}
    check = document["check"]
    assert (
        abs(check["observed_pearson"]["rotation"] - check["simulated_pearson"]["rotation"]) < 0.15
    )


def test_calibrate_refuses_a_study_without_consistency_data(
    factory: sessionmaker[Session], db_url: str, tmp_path: Path
) -> None:
    from lfd_study.db import unit_of_work
    from lfd_study.study.enrolment import create_study

    protocol, source = load_protocol(PROTOCOLS / "laskey2017_consistency.yaml")
    with unit_of_work(factory) as s:
        study_id = create_study(s, protocol, source, name="empty", actor="test").id
    result = CliRunner().invoke(app, ["calibrate", "--study", str(study_id), "--db", db_url])
    assert result.exit_code == 2
    assert "no relabelled consistency demonstrations" in result.output
    missing = CliRunner().invoke(app, ["calibrate", "--study", "999", "--db", db_url])
    assert missing.exit_code == 2


def test_null_run_gives_each_participant_their_teleop_noise_for_labels(
    factory: sessionmaker[Session],
) -> None:
    """`simulate_study(null=True)`: the same participants (same seed, same teleoperation
    draw) relabel with their own teleoperation noise and timing."""
    protocol, source = load_protocol(PROTOCOLS / "laskey2017_consistency.yaml")
    runtime = SimRuntime(FeatureRidgeBackend(), LocalWeights(factory))
    kwargs = {"n_participants": 2, "runtime": runtime, "seed": 3, "timeout_s": 300}
    study = simulate_study(factory, protocol, source, **kwargs)  # type: ignore[arg-type]
    null = simulate_study(factory, protocol, source, null=True, **kwargs)  # type: ignore[arg-type]
    for a, b in zip(study.participants, null.participants, strict=True):
        ours, theirs = (
            ParticipantParams.from_json(a["profile"]),
            ParticipantParams.from_json(b["profile"]),
        )
        assert theirs.teleop == ours.teleop
        assert theirs.relabel.sd == pytest.approx(ours.teleop.sd)
        assert theirs.relabel.lag_steps == ours.teleop.delay_steps
        assert ours.relabel.rotation_sd > 2 * ours.teleop.rotation_sd  # the real one differs


@pytest.mark.slow
def test_simulate_runs_each_seed_with_its_null_and_reads_a_calibration(tmp_path: Path) -> None:
    """`simulate --seeds 2 --null --participants-model F`: two studies and two null
    studies, recorded in the report; the participants are drawn from F's population."""
    model = tmp_path / "participants.json"
    model.write_text(json.dumps({"params": KNOWN.to_json()}))
    db = f"sqlite:///{tmp_path / 'sim.sqlite3'}"
    report = tmp_path / "report.json"
    result = CliRunner().invoke(
        app,
        [
            "simulate", "--protocol", str(PROTOCOLS / "laskey2017_consistency.yaml"),
            "--participants", "1", "--db", db, "--backend", "feature_ridge", "--workers", "1",
            "--drivers", "1", "--seeds", "2", "--null", "--participants-model", str(model),
            "--report", str(report),
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    written = json.loads(report.read_text())
    assert [r["seed"] for r in written["runs"]] == [0, 1]
    ids = [r["study_id"] for r in written["runs"]] + [r["null_study_id"] for r in written["runs"]]
    assert len(set(ids)) == 4
    profile = ParticipantParams.from_json(written["participants"][0]["profile"])
    assert profile.teleop.delay_steps == KNOWN.teleop.delay_steps  # drawn from the file
    assert profile.relabel.rotation_sd == KNOWN.relabel.rotation_sd  # spread 0

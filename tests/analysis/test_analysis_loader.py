"""A small study written through the store's models, read back by the loader and reported
by `lfd-study report`: withdrawn participants are left out, label edits resolve to their
latest revision, and the report's numbers are the ones put into the database."""

from __future__ import annotations

import csv
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from lfd_study.analysis.inputs import AnalysisInput
from lfd_study.analysis.loader import StudyNotFoundError, load_analysis_input
from lfd_study.cli.main import app
from lfd_study.db import make_engine, make_session_factory, migrate
from lfd_study.db import models as m
from lfd_study.study.protocol import load_protocol

REPO = Path(__file__).resolve().parents[2]
PROTOCOL = REPO / "study_protocols" / "laskey2017_singulation.yaml"
N_TRIALS = 30
#: (participant, condition, n_demos) → successes out of N_TRIALS.
SUCCESSES = {
    ("P01", "hc", 20): 9,
    ("P01", "rc", 20): 9,
    ("P01", "hc", 60): 20,
    ("P01", "rc", 60): 12,
    ("P02", "hc", 20): 6,
    ("P02", "rc", 20): 6,
    ("P02", "hc", 60): 17,
    ("P02", "rc", 60): 14,
    ("P03", "hc", 20): 8,
    ("P03", "rc", 20): 8,
    ("P03", "hc", 60): 19,
    ("P03", "rc", 60): 10,
    ("W01", "hc", 20): 30,
    ("W01", "rc", 20): 0,
    ("W01", "hc", 60): 30,
    ("W01", "rc", 60): 0,
}


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _state(x: float, y: float, t: int = 0) -> str:
    return json.dumps(
        {
            "step": t,
            "robot": {"rotation": 0.0, "extension": 25.0, "gripper_position": [x, y]},
            "objects": [],
        }
    )


def _trajectory(
    session: Session,
    participant: m.Participant,
    kind: m.TrajectoryKind,
    slot: int,
    *,
    initial_state: str | None = None,
    seed: int | None = None,
    source_trajectory_id: int | None = None,
) -> m.Trajectory:
    trajectory = m.Trajectory(
        participant_id=participant.id,
        phase_index=slot,
        phase_id=kind.value,
        kind=kind,
        conditions=[],
        slot=slot,
        initial_state=initial_state if initial_state is not None else _state(0, 0),
        initial_state_seed=seed if seed is not None else slot,
        source_trajectory_id=source_trajectory_id,
        kept=True,
    )
    session.add(trajectory)
    session.flush()
    return trajectory


def _step(
    session: Session,
    trajectory: m.Trajectory,
    t: int,
    xy: tuple[float, float],
    control: tuple[float, float],
    driver: m.Driver,
) -> m.Step:
    step = m.Step(
        trajectory_id=trajectory.id,
        t=t,
        state=_state(*xy, t),
        control_rotation=control[0],
        control_extension=control[1],
        driver=driver,
        payload_sha256=_sha(f"{trajectory.id}{t}"),
    )
    session.add(step)
    session.flush()
    return step


def _build(session: Session) -> int:
    protocol, source = load_protocol(PROTOCOL)
    study = m.Study(
        name="analysis-test",
        protocol_name=protocol.name,
        protocol_version=protocol.version,
        protocol_snapshot=protocol.model_dump(mode="json"),
        protocol_sha256=protocol.sha256(),
        protocol_source=source,
        seed=1,
    )
    session.add(study)
    session.flush()
    people = {}
    for seq, code in enumerate(("P01", "P02", "P03", "W01")):
        status = m.ParticipantStatus.WITHDRAWN if code == "W01" else m.ParticipantStatus.COMPLETED
        person = m.Participant(
            study_id=study.id, code=code, enrol_seq=seq, token_sha256=_sha(code), status=status
        )
        session.add(person)
        people[code] = person
    session.flush()
    for (code, condition, n_demos), successes in SUCCESSES.items():
        policy = m.Policy(
            participant_id=people[code].id,
            condition=condition,
            iteration=0,
            n_demos=n_demos,
            dataset_sha256="0" * 64,
            trajectory_ids=[],
            preset="fast",
            weights_sha256="0" * 64,
            code_version="test",
            training_metrics={
                "holdout_surrogate": {
                    "extension": 0.2 if condition == "hc" else 0.3,
                    "rotation": 0.3 + 0.01 * int(code[1:]) if condition == "hc" else 0.5,
                }
            }
            if n_demos == 60
            else {},
        )
        session.add(policy)
        session.flush()
        for i in range(N_TRIALS):
            session.add(
                m.Evaluation(
                    policy_id=policy.id,
                    evaluation_set="held_out_30",
                    state_index=i,
                    success=i < successes,
                    steps=50,
                )
            )
    # Fig. 1: two HC demos and one RC rollout on one initial state, one HC elsewhere.
    shared = _state(60.0, 25.0)
    for slot, (code, kind) in enumerate(
        (
            ("P01", m.TrajectoryKind.HC_DEMO),
            ("P02", m.TrajectoryKind.HC_DEMO),
            ("P03", m.TrajectoryKind.RC_ROLLOUT),
        )
    ):
        trajectory = _trajectory(session, people[code], kind, slot, initial_state=shared, seed=7)
        driver = m.Driver.ROBOT if kind == m.TrajectoryKind.RC_ROLLOUT else m.Driver.HUMAN
        for t in range(5):
            _step(session, trajectory, t, (60.0 + slot * t, 25.0 + t), (0.0, 1.0), driver)
    lonely = _trajectory(session, people["P01"], m.TrajectoryKind.HC_DEMO, 10)
    _step(session, lonely, 0, (1.0, 1.0), (0.0, 0.0), m.Driver.HUMAN)
    # A withdrawn participant's RC rollout on the shared state must not appear.
    hidden = _trajectory(
        session, people["W01"], m.TrajectoryKind.RC_ROLLOUT, 11, initial_state=shared, seed=7
    )
    _step(session, hidden, 0, (0.0, 0.0), (0.0, 0.0), m.Driver.ROBOT)
    # Consistency: P01 teleoperates 6 steps, then relabels them; step 2 is edited once.
    teleop = _trajectory(session, people["P01"], m.TrajectoryKind.CONSISTENCY_TELEOP, 20)
    relabel = _trajectory(
        session,
        people["P01"],
        m.TrajectoryKind.CONSISTENCY_RELABEL,
        21,
        source_trajectory_id=teleop.id,
    )
    controls = [(0.1, 0.9), (-0.5, 0.2), (0.8, -0.3), (0.0, 1.0), (-1.0, -1.0), (0.4, 0.4)]
    for t, control in enumerate(controls):
        step = _step(session, teleop, t, (0, 0), control, m.Driver.HUMAN)
        label = (control[0] * 0.5 + 0.1, control[1] * 0.8)
        session.add(
            m.Label(
                trajectory_id=relabel.id,
                step_id=step.id,
                t=t,
                revision=0,
                rotation=label[0] if t != 2 else -0.9,
                extension=label[1],
                payload_sha256=_sha(f"l{t}"),
            )
        )
        if t == 2:
            session.add(
                m.Label(
                    trajectory_id=relabel.id,
                    step_id=step.id,
                    t=t,
                    revision=1,
                    rotation=label[0],
                    extension=label[1],
                    payload_sha256=_sha("edit"),
                )
            )
    # NASA-TLX inside each block, and a final (block-less) questionnaire that is not per
    # condition.
    for code, person in people.items():
        for phase, block, base in ((40, "hc_block", 30.0), (45, "rc_block", 50.0)):
            for k, item in enumerate(("tlx_mental", "tlx_effort")):
                session.add(
                    m.QuestionnaireAnswer(
                        participant_id=person.id,
                        phase_index=phase,
                        phase_id=f"tlx_{block[:2]}",
                        questionnaire="nasa_tlx",
                        block_id=block,
                        item_id=item,
                        value=base + 5 * k + int(code[1:]),
                    )
                )
        session.add(
            m.QuestionnaireAnswer(
                participant_id=person.id,
                phase_index=50,
                phase_id="final_questionnaire",
                questionnaire="preferences",
                block_id=None,
                item_id="prefer_hc",
                value=6.0,
            )
        )
    session.flush()
    return study.id


@pytest.fixture(scope="module")
def database(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, int]:
    path = tmp_path_factory.mktemp("db") / "study.sqlite3"
    url = f"sqlite:///{path}"
    migrate.upgrade(url)
    engine = make_engine(url)
    with make_session_factory(engine)() as session:
        study_id = _build(session)
        session.commit()
    engine.dispose()
    return url, study_id


def _load(database: tuple[str, int]) -> AnalysisInput:
    url, study_id = database
    engine = make_engine(url)
    try:
        with make_session_factory(engine)() as session:
            return load_analysis_input(session, study_id)
    finally:
        engine.dispose()


def test_loader_excludes_withdrawn_and_reads_success(database: tuple[str, int]) -> None:
    data = _load(database)
    assert data.participants == ("P01", "P02", "P03")
    assert data.excluded == ("W01",)
    rates = {(s.participant, s.condition.lower(), s.n_demos): s.success_rate for s in data.success}
    expected = {k: v / N_TRIALS for k, v in SUCCESSES.items() if k[0] != "W01"}
    assert rates == pytest.approx(expected)
    assert {s.n_trials for s in data.success} == {N_TRIALS}


def test_loader_converts_surrogate_loss_to_mm_and_rad(database: tuple[str, int]) -> None:
    data = _load(database)
    p01_hc = next(r for r in data.surrogate_loss if r.participant == "P01" and r.condition == "HC")
    assert p01_hc.translation_mm == pytest.approx(0.2 * 10.0)
    assert p01_hc.rotation_rad == pytest.approx(0.31 * math.radians(1.5))
    assert p01_hc.n_demos == 60
    assert len(data.surrogate_loss) == 6


def test_loader_pairs_latest_label_with_teleop_control(database: tuple[str, int]) -> None:
    frames = _load(database).consistency
    assert len(frames) == 6
    edited = next(f for f in frames if f.t == 2)
    assert edited.teleop_rotation == 0.8
    assert edited.retro_rotation == pytest.approx(0.8 * 0.5 + 0.1)  # revision 1, not -0.9


def test_loader_reads_paths_of_the_shared_initial_state_only(database: tuple[str, int]) -> None:
    paths = _load(database).gripper_paths
    assert sorted((p.participant, p.condition) for p in paths) == [
        ("P01", "HC"),
        ("P02", "HC"),
        ("P03", "RC"),
    ]
    p02 = next(p for p in paths if p.participant == "P02")
    np.testing.assert_allclose(p02.xy_cm[:, 1], [25, 26, 27, 28, 29])


def test_loader_maps_questionnaire_blocks_to_conditions(database: tuple[str, int]) -> None:
    answers = _load(database).questionnaire
    assert {a.instrument for a in answers} == {
        "nasa_tlx"
    }  # the block-less one is not per condition
    p02_rc = {a.item: a.value for a in answers if a.participant == "P02" and a.condition == "RC"}
    assert p02_rc == {"tlx_mental": 52.0, "tlx_effort": 57.0}
    assert {(a.scale_min, a.scale_max) for a in answers} == {(0.0, 100.0)}


def test_unknown_study_is_a_clear_error(database: tuple[str, int]) -> None:
    with pytest.raises(StudyNotFoundError):
        _load((database[0], 999))


def test_report_command_writes_every_file(database: tuple[str, int], tmp_path: Path) -> None:
    url, study_id = database
    out = tmp_path / "report"
    result = CliRunner().invoke(
        app, ["report", "--study", str(study_id), "--out", str(out), "--db", url]
    )
    assert result.exit_code == 0, result.output
    for stem in (
        "fig5_success_vs_demos",
        "table1_surrogate_loss",
        "fig7_consistency",
        "fig1_trajectory_overlay",
        "questionnaire_nasa_tlx",
    ):
        assert (out / f"{stem}.png").is_file()
        assert (out / f"{stem}.svg").is_file()
    with (out / "success_vs_demos.csv").open() as handle:
        rows = {int(r["n_demos"]): r for r in csv.DictReader(handle)}
    hc60 = [SUCCESSES[(c, "hc", 60)] / N_TRIALS for c in ("P01", "P02", "P03")]
    assert float(rows[60]["hc_mean"]) == pytest.approx(np.mean(hc60))
    assert int(rows[60]["hc_n"]) == 3
    assert float(rows[20]["paired_t_p"]) == 1.0
    html = (out / "index.html").read_text()
    assert "W01" in html


def test_report_command_refuses_a_missing_database(tmp_path: Path) -> None:
    missing = f"sqlite:///{tmp_path / 'nope.sqlite3'}"
    result = CliRunner().invoke(
        app, ["report", "--study", "1", "--out", str(tmp_path / "o"), "--db", missing]
    )
    assert result.exit_code == 2
    assert not (tmp_path / "nope.sqlite3").exists()


def test_loader_reads_every_trial_for_the_mixed_model(database: tuple[str, int]) -> None:
    data = _load(database)
    assert len(data.trials) == 3 * 2 * 2 * N_TRIALS  # withdrawn W01 left out
    for (code, condition, n_demos), successes in SUCCESSES.items():
        if code == "W01":
            continue
        rows = [
            t
            for t in data.trials
            if (t.participant, t.condition.lower(), t.n_demos) == (code, condition, n_demos)
        ]
        assert [t.state for t in rows] == list(range(N_TRIALS))
        assert sum(t.success for t in rows) == successes


def test_power_command_uses_the_study_as_pilot(database: tuple[str, int]) -> None:
    """The pilot's gap at 60 demos (P01 8, P02 3, P03 9 states of 30) and its SD give d_z;
    the participants needed agree with statsmodels' TTestPower."""
    from statsmodels.stats.power import TTestPower

    url, study_id = database
    result = CliRunner().invoke(app, ["power", "--study", str(study_id), "--db", url, "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    diffs = np.array([8, 3, 9]) / N_TRIALS
    assert out["effect"] == pytest.approx(diffs.mean())
    assert out["sd_difference"] == pytest.approx(diffs.std(ddof=1))
    assert out["n_current"] == 3
    assert out["trials"] == N_TRIALS
    d_z = diffs.mean() / diffs.std(ddof=1)
    assert out["n_needed"] == math.ceil(TTestPower().solve_power(d_z, alpha=0.05, power=0.8))
    assert "60 demonstrations" in out["source"]


def test_power_command_from_assumptions_and_its_errors(tmp_path: Path) -> None:
    runner = CliRunner()
    ok = runner.invoke(app, ["power", "--effect", "0.2", "--sd", "0.2", "--participants", "10"])
    assert ok.exit_code == 0, ok.output
    assert "Participants needed for 80 % power: 10." in ok.output
    assert "SD 0.126" in ok.output
    assert runner.invoke(app, ["power", "--effect", "0.2"]).exit_code != 0
    missing = runner.invoke(
        app, ["power", "--study", "1", "--db", f"sqlite:///{tmp_path / 'no.db'}"]
    )
    assert missing.exit_code == 2

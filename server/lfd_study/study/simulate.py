"""Synthetic participants taking part through the engine, on a real database.

Each synthetic participant is the scripted supervisor seen through the calibratable models
of `supervisors.participants`: a delayed, unsteady hand when teleoperating, when watching
the robot in an intervention phase the take-over model of `supervisors.intervention`
(`intervention`, the same for everyone; while driving, the hand's teleoperation noise),
and when labelling a replay a lagged, noisier-near-contact one — the paper's explanation of why RC
underperformed with people. `population` (e.g. from `lfd-study calibrate`) sets them;
`null=True` gives each participant `ParticipantParams.with_teleop_labels`: the null run,
identical noise in both conditions.

They go through every phase of the protocol the way a browser
would: the same engine calls, in the same transactions, committed before the next call.

Participants are driven round-robin, one task each per turn, so that while one waits for
its policy to train the others keep demonstrating; workers (threads here, or
``lfd-study worker`` processes) train and evaluate meanwhile.
"""

from __future__ import annotations

import logging
import multiprocessing
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
from lfd_study.db.models import FINAL_STATUSES, Participant
from lfd_study.sim.rollout import label_episode, rollout
from lfd_study.sim.state import SceneState
from lfd_study.study.checks import answer_key, answer_quiz
from lfd_study.study.consent import give_consent
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.errors import Conflict
from lfd_study.study.interventions import finish_intervention, start_intervention
from lfd_study.study.kernel.steps import StepIn, record_steps
from lfd_study.study.kernel.trajectories import TrajectoryInfo
from lfd_study.study.labelling import finish_labelling, record_label, rollout_view, start_relabel
from lfd_study.study.progress import complete_phase
from lfd_study.study.protocol import Protocol
from lfd_study.study.protocol_settings import Settings
from lfd_study.study.questionnaires import answer_questionnaire
from lfd_study.study.robots import SimRuntime
from lfd_study.study.rollouts import (
    execute_rollout,
    plan_robot_rollout,
    store_robot_rollout,
)
from lfd_study.study.sim_setup import world_config
from lfd_study.study.simulation_results import JobsHook, report_jobs, success_table
from lfd_study.study.status import study_status
from lfd_study.study.tasks import (
    ConsentTask,
    DoneTask,
    InstructionsTask,
    InterventionTask,
    LabelTask,
    QuestionnaireTask,
    QuizTask,
    ReviewTask,
    StoppedTask,
    Task,
    TeleopTask,
    WaitingTask,
    WatchRobotTask,
    get_current_task,
)
from lfd_study.study.teleop import decide_trajectory, finish_trajectory, start_trajectory
from lfd_study.study.training.registry import load_backend
from lfd_study.study.training.weights import LocalWeights
from lfd_study.supervisors import AxisGaussianLabelNoise, NoisyPolicy, ScriptedSupervisor
from lfd_study.supervisors.intervention import InterventionParams, InterventionPolicy
from lfd_study.supervisors.participants import ParticipantParams, RelabelModel, TeleopModel

log = logging.getLogger(__name__)

STEP_BATCH = 3  # steps per record_steps call: ~300 ms of teleoperation at 10 Hz


@dataclass
class SyntheticParticipant:
    participant_id: int
    code: str
    block_order: list[str]
    profile: ParticipantParams
    rng: np.random.Generator
    done: bool = False
    tasks: int = 0
    phase_index: int = 0
    phase_id: str = ""


@dataclass
class SimulationReport:
    study_id: int
    participants: list[dict[str, Any]]
    success: dict[str, dict[str, dict[int, float]]]  # code -> condition -> n_demos -> rate
    wall_s: float
    order_counts: dict[str, int] = field(default_factory=dict)


ProgressHook = Callable[[str, int, str], None]


class Simulation:
    def __init__(
        self,
        factory: sessionmaker[Session],
        runtime: SimRuntime,
        settings: Settings,
        *,
        progress: ProgressHook | None = None,
        jobs_progress: JobsHook | None = None,
        intervention: InterventionParams | None = None,
    ) -> None:
        self.jobs_progress = jobs_progress
        self.intervention = intervention or InterventionParams()
        self.factory = factory
        self.runtime = runtime
        self.settings = settings
        self.config = world_config(settings)
        self.supervisor = ScriptedSupervisor(self.config)
        self.progress = progress

    # -- one task ------------------------------------------------------------------------

    def step(self, p: SyntheticParticipant) -> bool:
        """Do the participant's current task; False when they must wait (training)."""
        return self.do(p, self.current_task(p))

    def current_task(self, p: SyntheticParticipant) -> Task:
        with unit_of_work(self.factory) as s:
            return get_current_task(s, p.participant_id)

    def do(self, p: SyntheticParticipant, task: Task) -> bool:
        """Do `task`, the participant's current one as read by `current_task` (a caller that
        stops before some task acts on the task it looked at, not on a later read)."""
        match task:
            case DoneTask() | StoppedTask(reason="withdrawn" | "screened_out"):
                p.done = True
                p.phase_id = "done" if isinstance(task, DoneTask) else task.reason
                return True
            case WaitingTask() | StoppedTask():
                p.phase_index, p.phase_id = task.phase_index, f"{task.phase_id} ({task.kind})"
                return False
        p.phase_index, p.phase_id = task.phase_index, f"{task.phase_id} ({task.kind})"
        index = task.phase_index
        p.tasks += 1
        match task:
            case ConsentTask():
                with unit_of_work(self.factory) as s:
                    give_consent(s, p.participant_id, index, task.version)
            case InstructionsTask():
                with unit_of_work(self.factory) as s:
                    complete_phase(s, p.participant_id, index)
            case WatchRobotTask(needs_rollout=True):
                self._robot_rollout(p, index)
            case WatchRobotTask():
                with unit_of_work(self.factory) as s:
                    complete_phase(s, p.participant_id, index)
            case TeleopTask():
                self._teleoperate(p, index)
            case InterventionTask():
                self._intervene(p, index)
            case ReviewTask():
                with unit_of_work(self.factory) as s:
                    decide_trajectory(s, task.trajectory_id, redo=True)
            case LabelTask():
                self._label(p, task)
            case QuestionnaireTask():
                self._questionnaire(p, task)
            case QuizTask():
                with unit_of_work(self.factory) as s:
                    key = answer_key(s, p.participant_id, index)
                    answer_quiz(s, p.participant_id, index, task.attempt, key)
        return True

    def _robot_rollout(self, p: SyntheticParticipant, index: int) -> TrajectoryInfo:
        with unit_of_work(self.factory) as s:
            plan = plan_robot_rollout(s, p.participant_id, index)
        if plan.existing_trajectory_id is not None:
            with unit_of_work(self.factory) as s:
                return store_robot_rollout(s, plan, None)
        result = execute_rollout(plan, self.runtime)  # outside any transaction
        with unit_of_work(self.factory) as s:
            return store_robot_rollout(s, plan, result)

    def _teleoperate(self, p: SyntheticParticipant, index: int) -> None:
        with unit_of_work(self.factory) as s:
            info = start_trajectory(s, p.participant_id, index)
        hand = NoisyPolicy(self.supervisor, TeleopModel(p.profile.teleop, p.rng))
        episode = rollout(hand, self.config, SceneState.from_json(info.initial_state))
        batch: list[StepIn] = []
        for t, (state, u) in enumerate(episode.pairs()):
            control = (float(u[0]), float(u[1]))
            batch.append(
                StepIn(
                    t=t,
                    state=state,
                    control=control,
                    raw_input={"device": "synthetic", "axes": list(control)},
                )
            )
            if len(batch) >= STEP_BATCH:
                self._flush(info.trajectory_id, batch)
        if batch:
            self._flush(info.trajectory_id, batch)
        with unit_of_work(self.factory) as s:
            finish_trajectory(s, info.trajectory_id, success=episode.success)

    def _intervene(self, p: SyntheticParticipant, index: int) -> None:
        """Watch θ_k drive; take over where the supervisor disagrees (step by step, as the
        server would store a browser's rollout: who drove, and the person's commands)."""
        with unit_of_work(self.factory) as s:
            run = start_intervention(s, p.participant_id, index)
        robot = self.runtime.learned(
            run.policy_sha256, run.policy_preset, self.settings, run.policy_legacy_path
        )
        teleop = p.profile.teleop
        hand = AxisGaussianLabelNoise(teleop.rotation_sd, teleop.extension_sd, p.rng)
        gated = InterventionPolicy(robot, self.supervisor, self.intervention, hand)
        initial = SceneState.from_json(run.trajectory.initial_state)
        episode = rollout(gated, self.config, initial)
        tid = run.trajectory.trajectory_id
        batch: list[StepIn] = []
        for t, (state, u) in enumerate(episode.pairs()):
            control = (float(u[0]), float(u[1]))
            human = gated.drivers[t] == "human"
            raw = {"device": "synthetic", "axes": list(control)} if human else None
            batch.append(
                StepIn(t=t, state=state, control=control,
                       driver=gated.drivers[t], raw_input=raw)
            )  # fmt: skip
            if len(batch) >= STEP_BATCH:
                self._flush(tid, batch)
        if batch:
            self._flush(tid, batch)
        with unit_of_work(self.factory) as s:
            finish_intervention(s, tid, success=episode.success)

    def _flush(self, trajectory_id: int, batch: list[StepIn]) -> None:
        with unit_of_work(self.factory) as s:
            ack = record_steps(s, trajectory_id, batch)
        assert ack.highest_t == batch[-1].t
        batch.clear()

    def _label(self, p: SyntheticParticipant, task: LabelTask) -> None:
        index = task.phase_index
        info = task.trajectory
        if info is None:
            if task.phase_kind == "consistency_relabel":
                with unit_of_work(self.factory) as s:
                    info = start_relabel(s, p.participant_id, index)
            else:
                info = self._robot_rollout(p, index)
        relabel = RelabelModel(p.profile.relabel, self.config, p.rng)
        with unit_of_work(self.factory) as s:
            view = rollout_view(s, p.participant_id, info.trajectory_id)
        labelled = {label.t for label in view.labels}
        labels = relabel.label(view.states, label_episode(self.supervisor, view.states))
        pending: list[tuple[int, tuple[float, float]]] = []
        for t, label in enumerate(labels):
            if t in labelled:
                continue
            if label is not None:
                pending.append((t, (float(label[0]), float(label[1]))))
        # Labels are saved as they are given: one small transaction per few labels.
        for start in range(0, len(pending), 10):
            with unit_of_work(self.factory) as s:
                for t, (rot, ext) in pending[start : start + 10]:
                    record_label(s, info.trajectory_id, t, rot, ext)
        try:
            with unit_of_work(self.factory) as s:
                finish_labelling(s, info.trajectory_id)
        except Conflict:
            pass  # the rule is not met yet: the next turn labels the frames still missing

    def _questionnaire(self, p: SyntheticParticipant, task: QuestionnaireTask) -> None:
        answers: dict[str, Any] = {}
        for item in task.items:
            if item.type == "text":
                answers[item.id] = "" if p.rng.random() < 0.5 else "=synthetic comment"
            else:
                steps = round((item.max - item.min) / item.step)
                answers[item.id] = item.min + item.step * int(p.rng.integers(0, steps + 1))
        with unit_of_work(self.factory) as s:
            answer_questionnaire(s, p.participant_id, task.phase_index, answers)

    # -- the whole study -----------------------------------------------------------------

    def _report_jobs(self) -> None:
        report_jobs(self.factory, self.jobs_progress)

    def run(
        self,
        participants: list[SyntheticParticipant],
        *,
        poll_s: float = 0.2,
        timeout_s: float = 3600.0,
    ) -> None:
        started = time.monotonic()
        last_jobs = 0.0
        while not all(p.done for p in participants):
            progressed = False
            for p in participants:
                if p.done:
                    continue
                if self.step(p):
                    progressed = True
                if self.progress:
                    self.progress(p.code, p.phase_index, p.phase_id)
                if time.monotonic() - last_jobs > 2.0:
                    self._report_jobs()
                    last_jobs = time.monotonic()
            if not progressed:
                if time.monotonic() - started > timeout_s:
                    raise TimeoutError("synthetic participants still waiting for training")
                time.sleep(poll_s)


def _driver_main(
    url: str,
    backend: str,
    settings: dict[str, Any],
    participants: list[SyntheticParticipant],
    timeout_s: float,
    intervention: dict[str, Any],
) -> None:
    """Entry point of a driver process: run some of the participants to the end."""
    eng = make_engine(url)
    factory = make_session_factory(eng)
    try:
        sim = Simulation(
            factory, SimRuntime(load_backend(backend), LocalWeights(factory)),
            Settings.model_validate(settings),
            intervention=InterventionParams.from_json(intervention),
        )  # fmt: skip
        sim.run(participants, timeout_s=timeout_s)
    finally:
        eng.dispose()


def _run_in_processes(
    factory: sessionmaker[Session],
    protocol: Protocol,
    participants: list[SyntheticParticipant],
    *,
    drivers: int,
    backend: str,
    progress: ProgressHook | None,
    jobs_progress: JobsHook | None,
    timeout_s: float,
    intervention: InterventionParams,
) -> None:
    """Participants split over `drivers` processes; progress is read back from the database."""
    bind = factory.kw["bind"]
    url = bind.url.render_as_string(hide_password=False)
    context = multiprocessing.get_context("spawn")
    groups = [participants[i::drivers] for i in range(drivers)]
    procs = [
        context.Process(
            target=_driver_main,
            args=(
                url,
                backend,
                protocol.settings.model_dump(mode="json"),
                group,
                timeout_s,
                intervention.to_json(),
            ),
            daemon=True,
        )
        for group in groups
        if group
    ]
    for proc in procs:
        proc.start()
    ids = {p.participant_id: p for p in participants}

    def report() -> None:
        with unit_of_work(factory) as s:
            rows = s.execute(
                select(Participant.id, Participant.phase_index, Participant.status).where(
                    Participant.id.in_(ids)
                )
            ).all()
        for pid, phase_index, status in rows:
            p = ids[pid]
            done = status in FINAL_STATUSES
            if progress:
                progress(p.code, phase_index, "done" if done else f"phase {phase_index}")
        report_jobs(factory, jobs_progress)

    try:
        while any(proc.is_alive() for proc in procs):
            report()
            time.sleep(1.0)
    finally:
        for proc in procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
    failed = [proc.exitcode for proc in procs if proc.exitcode != 0]
    if failed:
        raise RuntimeError(f"{len(failed)} simulation driver process(es) failed: {failed}")
    report()  # the last participants and jobs finished after the last poll


def simulate_study(
    factory: sessionmaker[Session],
    protocol: Protocol,
    source: str,
    *,
    n_participants: int,
    runtime: SimRuntime | None = None,
    backend: str = "feature_ridge",
    drivers: int = 1,
    seed: int = 0,
    progress: ProgressHook | None = None,
    jobs_progress: JobsHook | None = None,
    timeout_s: float = 3600.0,
    population: ParticipantParams | None = None,
    null: bool = False,
    intervention: InterventionParams | None = None,
) -> SimulationReport:
    """Create a study, enrol `n_participants` and run them all to the end.

    Each participant is drawn from `population` (default: `ParticipantParams()`, the
    defaults calibrated to the paper's consistency pair); with `null`, each relabels with
    their own teleoperation noise, so HC and RC differ only in where the states come from.
    `intervention` sets when everyone takes over from the robot in hg_iterations phases.

    With ``drivers > 1`` the participants are split over that many processes (each with
    its own database connection and a `backend` runtime), since one Python process
    stepping ten simulations and supervisors becomes the bottleneck on a multi-core machine.
    """
    started = time.perf_counter()
    with unit_of_work(factory) as s:
        study = create_study(
            s, protocol, source, name=f"simulated {protocol.name}", actor="simulate"
        )
        enrolments = enrol(s, study.id, n_participants, actor="simulate")
        study_id = study.id
    root = np.random.SeedSequence(seed)
    participants = []
    for e, child in zip(enrolments, root.spawn(len(enrolments)), strict=True):
        rng = np.random.default_rng(child)
        profile = (population or ParticipantParams()).draw(rng)
        profile = profile.with_teleop_labels() if null else profile
        participants.append(
            SyntheticParticipant(e.participant_id, e.code, e.block_order, profile, rng)
        )
    if drivers > 1:
        _run_in_processes(
            factory, protocol, participants, drivers=drivers, backend=backend,
            progress=progress, jobs_progress=jobs_progress, timeout_s=timeout_s,
            intervention=intervention or InterventionParams(),
        )  # fmt: skip
    else:
        sim = Simulation(
            factory,
            runtime or SimRuntime(load_backend(backend), LocalWeights(factory)),
            protocol.settings,
            progress=progress,
            jobs_progress=jobs_progress,
            intervention=intervention,
        )
        sim.run(participants, timeout_s=timeout_s)
        sim._report_jobs()
    with unit_of_work(factory) as s:
        table = success_table(s, study_id)
        status = study_status(s, study_id)
        tasks = {
            row.id: row.phase_index
            for row in s.scalars(select(Participant).where(Participant.study_id == study_id))
        }
    return SimulationReport(
        study_id=study_id,
        participants=[
            {
                "code": p.code,
                "block_order": p.block_order,
                "phase_index": tasks[p.participant_id],
                "profile": p.profile.to_json(),
            }
            for p in participants
        ],
        success=table,
        wall_s=time.perf_counter() - started,
        order_counts=status.order_counts,
    )

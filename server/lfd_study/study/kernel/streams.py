"""Initial-state streams: which pile each trajectory slot starts from.

Streams are fixed by the study seed and the participant's enrolment number, so a slot's
initial state is the same however often (and by whichever build of the same state set) it
is drawn.

Every pile handed out is reachable within the protocol's horizon (`sim.reach`): a pile no
object of which the gripper can touch in time (the pilot's 40 steps reach 65 cm; some
piles lie further) is **resampled**, deterministically, from the same stream at the next
`RESAMPLE_STRIDE` offset, so the slot still draws the same pile every time and HC and RC
slots sharing a pile still share the resampled one. A protocol whose horizon reaches no
pile in `MAX_DRAWS` draws is refused with a problem naming the horizon and bounds.

At upload (`check_protocol_reach`, called by `enrolment.create_study`) a protocol is
**refused** when its horizon reaches fewer than one in eight of `REACH_SAMPLE` piles of its
state set: nearly every pile would be a redraw, no longer the set's distribution, so the
experimenter is told to raise the horizon or the control bounds instead. Above that, the
piles out of reach are resampled per slot as above (the short test protocols, 12 steps,
reach about a quarter). (Every slot's pile cannot be
checked at upload: the streams depend on participants not yet enrolled.)
"""

from __future__ import annotations

import collections
import concurrent.futures
import logging
import threading

from lfd_study.sim import pile_draws
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.reach import pile_gap_cm
from lfd_study.sim.state import SceneState
from lfd_study.study.errors import InvalidInput
from lfd_study.study.kernel.context import (
    ParticipantContext,
)
from lfd_study.study.protocol import (
    HcDemosPhase,
    IterationPhase,
)
from lfd_study.study.sim_setup import initial_state_json, require_state_set, world_config

log = logging.getLogger(__name__)


def _stream(ctx: ParticipantContext) -> int:
    """The participant's initial-state stream: one per participant, fixed by the study seed."""
    return (ctx.study.seed % 100_000) * 10_000 + ctx.participant.enrol_seq


#: Stream of the counterbalanced blocks' initial states, shared by every participant.
SHARED_BLOCK_STREAM = 9_999
#: Index offset of block data slots within that stream (clear of phase_index * 1000 + slot).
BLOCK_SLOT_BASE = 900_000
#: A resampled slot's k-th redraw is index + k * RESAMPLE_STRIDE (clear of every slot index).
RESAMPLE_STRIDE = 10_000_000
#: Draws before a slot's pile is declared out of the protocol's reach.
MAX_DRAWS = 50
#: Piles kept by `reachable_state_json` (~1.6 KB each).
STATE_CACHE_SIZE = 2048


#: Piles drawn at upload to check a protocol's reach, and the share that must be reachable.
REACH_SAMPLE = 32
MIN_REACHABLE_SHARE = 1 / 8
#: A stream no participant draws from (participants' streams end in their enrolment number).
REACH_CHECK_STREAM = 99_999
_reach_checked: dict[WorldConfig, tuple[int, float]] = {}


def check_protocol_reach(config: WorldConfig) -> tuple[int, float]:
    """Refuse a protocol whose horizon reaches too few of its state set's piles.

    Returns (reachable piles of `REACH_SAMPLE`, the largest gap in cm); cached per world.
    """
    if config not in _reach_checked:
        gaps = [
            pile_gap_cm(
                config,
                SceneState.from_json(initial_state_json(config, REACH_CHECK_STREAM, i)),
                config.horizon,
            )
            for i in range(REACH_SAMPLE)
        ]
        _reach_checked[config] = (sum(1 for g in gaps if g == 0.0), max(gaps))
    reachable, worst = _reach_checked[config]
    if reachable < MIN_REACHABLE_SHARE * REACH_SAMPLE:
        raise InvalidInput(
            f"the horizon of {config.horizon} steps reaches only {reachable} of {REACH_SAMPLE} "
            f"sample piles (the farthest {worst:.1f} cm out of reach): every pile a "
            "participant is handed must be reachable, and redrawing nearly all of them would "
            "no longer draw from the state set; raise the protocol's horizon or control "
            "bounds"
        )
    return reachable, worst


def reachable_state_json(config: WorldConfig, stream: int, index: int) -> tuple[str, int]:
    """Member `index` of `stream`, or its first redraw the gripper can reach in time.

    A pure function of its arguments (and of this build's state set), so it is kept: a draw
    costs 8-30 ms of rejection sampling, and an episode's start runs it on the database's
    writer thread, where every socket's group commit waits behind it (issue 14: a quarter
    of the web process's CPU at 40 sessions). The participant's page asks for a preview of
    the pile before Begin (`GET /api/participant/teleop/preview`, read-only, off the
    writer), so the start finds it drawn; a start that comes while that draw is still
    running waits for it rather than drawing the same pile twice. A web server draws in
    its pile helper process (`sim.pile_draws`), and there the next slot's pile is drawn
    ahead (`_prefetch`), so the preview finds it too.
    """
    key = (config, stream, index)
    while True:
        with _piles_lock:
            if key in _piles:
                _piles.move_to_end(key)
                return _piles[key]
            drawing = _drawing.get(key)
            if drawing is None:
                _drawing[key] = threading.Event()
        if drawing is None:
            break
        drawing.wait()  # then read it (or, if that draw failed, draw it here)
    try:
        pile = _draw_reachable(config, stream, index)
        with _piles_lock:
            _piles[key] = pile
            while len(_piles) > STATE_CACHE_SIZE:
                _piles.popitem(last=False)
        return pile
    finally:
        with _piles_lock:
            _drawing.pop(key).set()


_piles: collections.OrderedDict[tuple[WorldConfig, int, int], tuple[str, int]] = (
    collections.OrderedDict()
)
_drawing: dict[tuple[WorldConfig, int, int], threading.Event] = {}
_piles_lock = threading.Lock()


def _draw_reachable(config: WorldConfig, stream: int, index: int) -> tuple[str, int]:
    """The draw itself: in the web server's pile helper process, elsewhere in-process."""
    drawn = pile_draws.draw(config, stream, index, draws=MAX_DRAWS, stride=RESAMPLE_STRIDE)
    if drawn.state_json is None:
        raise InvalidInput(
            f"no pile within reach in {config.horizon} steps after {MAX_DRAWS} draws (the "
            f"nearest stayed {drawn.nearest_gap_cm:.1f} cm out of reach): raise the "
            "protocol's horizon or control bounds"
        )
    return drawn.state_json, drawn.drawn


def initial_state(ctx: ParticipantContext, phase_index: int, slot: int) -> tuple[str, int]:
    """The initial state of a trajectory slot, and its index in the stream it came from.

    Data slots of the counterbalanced blocks (HC demos, RC and HG rollouts) draw from one
    stream shared by every condition and participant: HC demo k, RC rollout k and HG
    rollout k of the blocks start from the same pile (common random numbers, so the
    conditions differ only in how data is collected), and the paper's Fig. 1 overlay of HC
    and RC trajectories on one initial state has every participant's paths. Other phases
    use the participant's own stream.
    """
    require_state_set(ctx.study.id, ctx.study.state_set_version)
    config = world_config(ctx.protocol.settings)
    planned = ctx.phase(phase_index)
    if (
        planned is not None
        and planned.block_id is not None
        and isinstance(planned.phase, HcDemosPhase | IterationPhase)
    ):
        index = BLOCK_SLOT_BASE + slot
        stream = (ctx.study.seed % 100_000) * 10_000 + SHARED_BLOCK_STREAM
    else:
        index = phase_index * 1000 + slot
        stream = _stream(ctx)
    pile = reachable_state_json(config, stream, index)
    _prefetch(config, stream, index + 1)
    return pile


def _prefetch(config: WorldConfig, stream: int, index: int) -> None:
    """Have the next slot's pile drawn while the participant works on this one.

    Only where draws run in a helper process (a web server): this process then only waits
    on a pipe. (In-process, on the GIL, it slowed 40 sessions' steps more than it sped
    their starts.) One prefetch at a time, so a preview that misses waits for at most one
    draw in the helper; at a phase's last slot the draw is wasted (~15 ms of the helper).
    """
    key = (config, stream, index)
    if not pile_draws.uses_helper_process():
        return
    with _piles_lock:
        if key in _piles or key in _drawing or key in _prefetching:
            return
        _prefetching.add(key)
    _prefetcher.submit(_prefetch_one, key)


def _prefetch_one(key: tuple[WorldConfig, int, int]) -> None:
    try:
        reachable_state_json(*key)
    except Exception:  # the slot's own start or preview will draw it and say why
        log.debug("prefetching pile %s failed", key[1:], exc_info=True)
    finally:
        with _piles_lock:
            _prefetching.discard(key)


_prefetching: set[tuple[WorldConfig, int, int]] = set()
_prefetcher = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="lfd-piles")

"""The world's hot chipmunk calls, made without giving up the GIL.

pymunk calls chipmunk through cffi, and cffi releases the GIL around every call. A control
step makes about forty (nineteen `cpSpaceStep` sub-steps, then the bodies' poses and
twists), each a few hundred nanoseconds of C. Alone that costs nothing; in the web server,
where database threads are runnable most of the time, each release hands the GIL to one of
them and the event loop waits for it back (up to a switch interval) forty times a step. In
one process beside a thread that only runs Python (`sys.setswitchinterval(2e-5)`, as the
server), a step with its state read took 317–446 µs at the median with cffi and 58–85 µs
through these calls; alone, 45–62 µs and 49–73 µs (three interleaved runs each, this
project's 2-core machine).

`ctypes.PyDLL` calls the same exported C functions of pymunk's own extension module and
keeps the GIL: the same C calls in the same order, so the same states bit for bit
(`tests/sim/test_world.py`). Chipmunk runs no Python during them (the world installs no
callbacks). Where the extension does not export the symbols, the cffi calls are used.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from typing import Any

import pymunk._chipmunk as _pymunk_chipmunk

_ffi: Any = _pymunk_chipmunk.ffi
_lib: Any = _pymunk_chipmunk.lib


class _Vect(ctypes.Structure):
    _fields_ = [("x", ctypes.c_double), ("y", ctypes.c_double)]


def address(handle: Any) -> int:
    """A cffi pointer (`Space._space`, `Body._body`) as the integer these calls take."""
    return int(_ffi.cast("uintptr_t", handle))


def _held_calls() -> tuple[Callable[..., Any], ...] | None:
    try:
        dll = ctypes.PyDLL(_pymunk_chipmunk.__file__)
        calls = (
            dll.cpSpaceStep,
            dll.cpBodyGetPosition,
            dll.cpBodyGetVelocity,
            dll.cpBodyGetAngle,
            dll.cpBodyGetAngularVelocity,
        )
    except (OSError, AttributeError):
        return None
    step, position, velocity, angle, spin = calls
    step.argtypes, step.restype = (ctypes.c_void_p, ctypes.c_double), None
    for vector in (position, velocity):
        vector.argtypes, vector.restype = (ctypes.c_void_p,), _Vect
    for scalar in (angle, spin):
        scalar.argtypes, scalar.restype = (ctypes.c_void_p,), ctypes.c_double
    return calls


def _cffi_calls() -> tuple[Callable[..., Any], ...]:
    def space(a: int) -> Any:
        return _ffi.cast("cpSpace *", a)

    def body(a: int) -> Any:
        return _ffi.cast("cpBody *", a)

    return (
        lambda a, dt: _lib.cpSpaceStep(space(a), dt),
        lambda a: _lib.cpBodyGetPosition(body(a)),
        lambda a: _lib.cpBodyGetVelocity(body(a)),
        lambda a: _lib.cpBodyGetAngle(body(a)),
        lambda a: _lib.cpBodyGetAngularVelocity(body(a)),
    )


_held = _held_calls()
#: Whether the calls keep the GIL (False: the cffi fallback).
HOLDS_GIL = _held is not None

#: (space address, dt) -> None; (body address) -> a vector with .x and .y, or a float.
space_step, body_position, body_velocity, body_angle, body_spin = _held or _cffi_calls()

"""The initial-state sampler's arithmetic is the recorded one on every machine.

The state sets were drawn on machines whose BLAS fused each 2-term product into one
rounding; `geometry.fma_array`, `matmul2` and `polygons_overlap` write that arithmetic out
so that a BLAS which does not (OpenBLAS's kernel for CPUs without FMA) draws the same piles.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
import sys

import numpy as np
import pytest

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import (
    dot2,
    edge_normals,
    fma,
    fma_array,
    matmul2,
    penetration_depth,
    polygons_overlap,
    random_convex_polygon,
)
from lfd_study.sim.initial_states import held_out_states, training_states
from lfd_study.sim.state_sets import V5


def _triples(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random products and addends, half of them cancelling to a few ulps, and exact ties."""
    a, b = rng.normal(size=n) * 30.0, rng.normal(size=n)
    c = rng.normal(size=n) * 30.0
    half = n // 2
    c[:half] = -(a[:half] * b[:half]) * (1.0 + rng.normal(size=half) * 1e-15)
    # Ties: (1 + i 2^-30)(1 + j 2^-30) + c is exactly halfway between two doubles, c exact.
    i, j = rng.integers(1, 11, size=(2, 200)).astype(np.float64)
    a[-200:], b[-200:] = 1.0 + i * 2.0**-30, 1.0 + j * 2.0**-30
    c[-200:] = (128.0 - i * j + rng.integers(-1, 2, size=200)) * 2.0**-60
    return a, b, c


def test_the_emulated_fma_is_rounded_once_bit_for_bit() -> None:
    a, b, c = _triples(np.random.default_rng(3), 6000)
    got = fma_array(a, b, c)
    want = [fma(x, y, z) for x, y, z in zip(a.tolist(), b.tolist(), c.tolist(), strict=True)]
    assert got.tolist() == want
    twice = a * b + c
    assert (twice != got).sum() > 100, "the cases must include ones where rounding twice differs"


def test_matmul2_is_the_fused_product_whatever_this_machines_blas_does() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(8, 2)) * 10.0, rng.normal(size=(2, 12))
    fused = [[fma(a[i, 1], b[1, j], a[i, 0] * b[0, j]) for j in range(12)] for i in range(8)]
    assert matmul2(a, b).tolist() == fused
    u, v = rng.normal(size=(2, 2))
    assert dot2(u, v) == fma(u[1], v[1], u[0] * v[0])


def test_the_fast_overlap_verdict_is_the_exact_one_at_contact() -> None:
    """Polygons slid to within 10^-14 cm of touching, where a BLAS's rounding could flip
    the verdict: `polygons_overlap` (BLAS, then exact near zero) agrees with the exact
    `penetration_depth`."""
    config, rng = WorldConfig(), np.random.default_rng(5)
    checked = 0
    for _ in range(40):
        a, b = random_convex_polygon(config, rng), random_convex_polygon(config, rng)
        direction = rng.normal(size=2)
        direction /= np.hypot(*direction)
        free, hit = 30.0, 0.0  # b at `free` along direction does not touch a; at 0 it does
        for _ in range(80):
            middle = 0.5 * (free + hit)
            if penetration_depth(a, b + middle * direction) > 0.0:
                hit = middle
            else:
                free = middle
        for k in range(-6, 7):
            moved = b + (free + k * 1e-14) * direction
            normals = edge_normals(moved)
            exact = penetration_depth(a, moved, normals) > 0.0
            assert polygons_overlap(a, moved, normals) is exact
            assert polygons_overlap(a, moved, normals, scale=100.0) is exact
            checked += 1
    assert checked == 40 * 13


DIGEST = """
import hashlib, sys
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import held_out_states, training_states
states = held_out_states(WorldConfig(), version=sys.argv[1])
states += training_states(WorldConfig(), 0, 5, version=sys.argv[1])
print(hashlib.sha256("\\n".join(s.to_json() for s in states).encode()).hexdigest())
"""


@pytest.mark.skipif(platform.machine() != "x86_64", reason="OpenBLAS's x86 kernels named")
def test_a_blas_without_fma_draws_the_same_piles() -> None:
    """Run the v5 sets' draw under OpenBLAS's Sandybridge kernel (no FMA: its dgemm rounds
    twice, checked below) and compare with this process's."""
    env = {**os.environ, "OPENBLAS_CORETYPE": "Sandybridge"}
    probe = (
        "import numpy as np; a, b = np.random.default_rng(0).normal(size=(2, 64, 2)); "
        "print(int(((a @ b.T) != (a[:, None, 0] * b[None, :, 0] + a[:, None, 1] * b[None, :, 1]))"
        ".sum()))"
    )
    unfused = subprocess.run(
        [sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True
    )
    assert unfused.stdout.strip() == "0", "the kernel must round twice, or this checks nothing"
    there = subprocess.run(
        [sys.executable, "-c", DIGEST, V5.version],
        env=env, capture_output=True, text=True, check=True,
    )  # fmt: skip
    states = held_out_states(WorldConfig(), version=V5.version)
    states += training_states(WorldConfig(), 0, 5, version=V5.version)
    here = hashlib.sha256("\n".join(s.to_json() for s in states).encode()).hexdigest()
    assert there.stdout.strip() == here

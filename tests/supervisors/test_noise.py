from __future__ import annotations

import math

import numpy as np
import pytest

from lfd_study.supervisors import (
    GaussianLabelNoise,
    NoNoise,
    RandomLabelNoise,
    RetroactiveLabelNoise,
)

CONTROL = np.array([0.6, -0.2])


def test_gaussian_noise_has_the_configured_spread() -> None:
    noise = GaussianLabelNoise(std=0.1, rng=np.random.default_rng(0))
    samples = np.array([noise.apply(CONTROL) for _ in range(4000)])
    assert samples.mean(axis=0) == pytest.approx(CONTROL, abs=0.01)
    assert samples.std(axis=0) == pytest.approx([0.1, 0.1], rel=0.1)


def test_gaussian_noise_stays_in_bounds() -> None:
    noise = GaussianLabelNoise(std=2.0, rng=np.random.default_rng(0))
    samples = np.array([noise.apply(np.array([1.0, 1.0])) for _ in range(500)])
    assert np.abs(samples).max() <= 1.0


def test_random_labels_replace_a_fraction_p() -> None:
    noise = RandomLabelNoise(p=0.3, rng=np.random.default_rng(1))
    replaced = [not np.array_equal(noise.apply(CONTROL), CONTROL) for _ in range(4000)]
    assert np.mean(replaced) == pytest.approx(0.3, abs=0.03)


def test_retroactive_labels_turn_shrink_and_go_missing() -> None:
    noise = RetroactiveLabelNoise(
        angle_std_rad=0.3, shrink=0.7, missing_p=0.1, rng=np.random.default_rng(2)
    )
    outputs = [noise.apply(CONTROL) for _ in range(4000)]
    given = [o for o in outputs if o is not None]
    assert 1 - len(given) / len(outputs) == pytest.approx(0.1, abs=0.02)
    norms = np.linalg.norm(given, axis=1)
    assert norms == pytest.approx(0.7 * np.linalg.norm(CONTROL))
    angles = [math.atan2(o[1], o[0]) - math.atan2(CONTROL[1], CONTROL[0]) for o in given]
    assert np.std(angles) == pytest.approx(0.3, rel=0.1)


def test_noise_is_reproducible_from_the_seed() -> None:
    def draw(seed: int) -> list[np.ndarray | None]:
        noise = RetroactiveLabelNoise(0.2, 0.8, 0.2, np.random.default_rng(seed))
        return [noise.apply(CONTROL) for _ in range(20)]

    a, b = draw(4), draw(4)
    assert all((x is None and y is None) or np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert np.array_equal(NoNoise().apply(CONTROL), CONTROL)


@pytest.mark.parametrize(
    "make",
    [
        lambda: GaussianLabelNoise(-1.0, np.random.default_rng()),
        lambda: RandomLabelNoise(1.5, np.random.default_rng()),
        lambda: RetroactiveLabelNoise(0.1, 2.0, 0.1, np.random.default_rng()),
    ],
)
def test_invalid_parameters_are_rejected(make: object) -> None:
    with pytest.raises(ValueError):  # noqa: PT011
        make()  # type: ignore[operator]


def test_axis_gaussian_noise_is_zero_mean_with_its_own_sd_per_axis() -> None:
    from lfd_study.learning.curve_supervisors import make_noise

    noise = make_noise("axes:0.05,0.2", np.random.default_rng(3))
    assert noise is not None
    samples = np.array([noise.apply(np.array([0.2, -0.1])) for _ in range(20_000)])
    assert samples.mean(axis=0) == pytest.approx([0.2, -0.1], abs=0.005)
    assert samples.std(axis=0) == pytest.approx([0.05, 0.2], rel=0.03)
    with pytest.raises(ValueError, match="axes:ROT_SD,EXT_SD"):
        make_noise("axes:0.1", np.random.default_rng(0))

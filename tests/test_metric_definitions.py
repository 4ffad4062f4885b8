"""The metric definitions of fdo.study.metrics on hand-built arrays (values worked out by hand)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdo.study.metrics import Accuracy


def _case() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ten samples, dt = 0.1, n = 2; x = 0 so that the estimate is the error itself.

    No estimate before k = 2; |e| = 3-4-5 triangles of shrinking size, then exactly 0 from
    k = 6 on except one relapse at k = 7 (so convergence is the sample after it, t = 0.8).
    """
    t = np.arange(10) * 0.1
    x = np.zeros((10, 2))
    xhat = np.full((10, 2), np.nan)
    xhat[2] = [3.0, 4.0]  # |e| = 5
    xhat[3] = [0.3, 0.4]  # 0.5
    xhat[4] = [0.03, 0.04]  # 0.05
    xhat[5] = [0.0, 0.0]
    xhat[6] = [0.0, 0.0]
    xhat[7] = [0.0, 2e-3]  # above the threshold 1e-3 below
    xhat[8] = [0.0, 0.0]
    xhat[9] = [0.0, 0.0]
    return t, x, xhat


def test_first_estimate_convergence_and_max_after_fixed_time() -> None:
    t, x, xhat = _case()
    a = Accuracy.of(xhat, x, t, k_fixed=3, thr=1e-3, steady=slice(5, 10))
    assert a.first_estimate_time == pytest.approx(0.2)
    # The last sample at or above 1e-3 is k = 7: converged from t_8 = 0.8 on.
    assert a.convergence_time == pytest.approx(0.8)
    assert a.max_error_after_fixed_time == pytest.approx(0.5)  # k >= 3: 0.5, 0.05, ..., 2e-3
    assert a.missing_after_fixed_time == 0
    # rms over k = 5..9 and both components: one nonzero entry 2e-3 among 10.
    assert a.rms_steady == pytest.approx(math.sqrt((2e-3) ** 2 / 10))


def test_missing_estimates_are_counted_and_block_the_window() -> None:
    t, x, xhat = _case()
    a = Accuracy.of(xhat, x, t, k_fixed=1, thr=1e-3, steady=slice(1, 10))
    assert a.missing_after_fixed_time == 1  # k = 1 has no estimate
    assert a.max_error_after_fixed_time == pytest.approx(5.0)
    assert a.rms_steady is None  # a NaN in the window: no rms rather than a wrong one


def test_never_converging_and_never_estimating() -> None:
    t, x, xhat = _case()
    xhat[9] = [1.0, 0.0]  # the last sample is bad: never converged
    a = Accuracy.of(xhat, x, t, k_fixed=3, thr=1e-3, steady=slice(5, 10))
    assert a.convergence_time is None
    none = Accuracy.of(np.full((10, 2), np.nan), x, t, k_fixed=3, thr=1e-3, steady=slice(5, 10))
    assert none.first_estimate_time is None and none.convergence_time is None
    assert none.max_error_after_fixed_time is None and none.missing_after_fixed_time == 7


def test_converged_from_the_start() -> None:
    t = np.arange(4, dtype=np.float64) * 0.5
    x = np.ones((4, 3))
    a = Accuracy.of(x.copy(), x, t, k_fixed=0, thr=1e-6, steady=slice(2, 4))
    assert a.convergence_time == 0.0 and a.first_estimate_time == 0.0
    assert a.rms_steady == 0.0 and a.max_error_after_fixed_time == 0.0

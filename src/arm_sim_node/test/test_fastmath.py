"""Branch-free elementary functions of the plant kernel vs numpy (a few ulp)."""
from __future__ import annotations

import numba
import numpy as np

from arm_sim_node import fastmath as fm


def _vec(f, two):
    if two:
        @numba.njit(fastmath=True, error_model='numpy')
        def g(x):
            a, b = np.empty_like(x), np.empty_like(x)
            for i in range(x.shape[0]):
                a[i], b[i] = f(x[i])
            return a, b
    else:
        @numba.njit(fastmath=True, error_model='numpy')
        def g(x):
            a = np.empty_like(x)
            for i in range(x.shape[0]):
                a[i] = f(x[i])
            return a
    return g


def _ulps(got, ref):
    return np.max(np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300)))


RNG = np.random.default_rng(0)


def test_sincos():
    x = np.linspace(-7, 7, 20001)   # joint angles
    s, c = _vec(fm.sincos, True)(x)
    assert np.max(np.abs(s - np.sin(x))) < 5e-16 and np.max(np.abs(c - np.cos(x))) < 5e-16
    x = RNG.uniform(-1e3, 1e3, 5000)  # larger: absolute error ~1e-16 |x| (fastmath reduction)
    s, c = _vec(fm.sincos, True)(x)
    assert np.all(np.abs(s - np.sin(x)) < 5e-16 + 1e-16 * np.abs(x))
    u = np.concatenate([RNG.random(20000), [0.0, 0.25, 0.5, 0.75, 1 - 2 ** -53]])
    s, c = _vec(fm.sincos_2pi, True)(u)
    assert np.max(np.abs(s - np.sin(2 * np.pi * u))) < 1e-15
    assert np.max(np.abs(c - np.cos(2 * np.pi * u))) < 1e-15


def test_exp_and_logs():
    a = np.concatenate([np.linspace(0, 50, 20001), RNG.uniform(0, 700, 2000)])
    assert _ulps(_vec(fm.exp_neg, False)(a), np.exp(-a)) <= 2
    y = np.concatenate([np.linspace(0, 1, 20001), 10.0 ** -RNG.uniform(0, 300, 2000)])
    assert _ulps(_vec(fm.log1p_unit, False)(y), np.log1p(y)) <= 3
    u = np.concatenate([np.linspace(2 ** -53, 1, 20001)[:-1], 2.0 ** -RNG.uniform(0, 63, 2000)])
    assert _ulps(_vec(fm.log_unit, False)(u), np.log(u)) <= 3
    assert _vec(fm.log_unit, False)(np.array([1.0]))[0] == 0.0

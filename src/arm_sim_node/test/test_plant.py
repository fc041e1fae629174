"""Plant core (Appendix A, DESIGN.md section 4): hand-computed values, signs, bounds, kernel."""
from __future__ import annotations

import numpy as np
import pytest

from arm_sim_node import plant
from arm_sim_node.noise import episode_keys, episode_noise
from arm_sim_node.plant import DEFAULT as P

K1 = 0.025 + 0.045 + 1.1 * 0.30 ** 2   # d1 + d2 + m2 l1^2 = 0.169
K2 = 1.1 * 0.30 * 0.16                  # m2 l1 s2 = 0.0528
K3 = 0.045                              # d2


def test_constants_as_printed():
    assert P.k1 == pytest.approx(0.169) and K1 == pytest.approx(0.169)
    assert P.k2 == pytest.approx(0.0528) and P.k3 == pytest.approx(0.045)
    assert P.A.shape == (6, 2) and P.A[5].tolist() == [-0.035, -0.035]
    assert P.AT[0].tolist() == pytest.approx([28.0, 0.0])


def test_mass_matrix_by_hand():
    M = plant.mass_matrix(np.array([0.0, np.pi / 2, np.pi]))
    assert M[0] == pytest.approx(np.array([[K1 + 2 * K2, K3 + K2], [K3 + K2, K3]]))
    assert M[1] == pytest.approx(np.array([[K1, K3], [K3, K3]]), abs=1e-15)
    assert M[2] == pytest.approx(np.array([[K1 - 2 * K2, K3 - K2], [K3 - K2, K3]]))


def test_mass_matrix_symmetric_even_positive_definite():
    q2 = np.linspace(P.q_min[1], P.q_max[1], 57)
    M = plant.mass_matrix(q2)
    assert np.array_equal(M, np.swapaxes(M, -1, -2))
    assert np.allclose(M, plant.mass_matrix(-q2))
    assert np.all(np.linalg.eigvalsh(M) > 0)


@pytest.mark.parametrize('m, tau', [
    (0, (28.0, 0.0)), (1, (-15.28, 0.0)), (2, (0.0, 14.3)), (3, (0.0, -11.125)),
    (4, (4.452, 4.452)), (5, (-11.13, -11.13))])
def test_single_muscle_torque(m, tau):
    """tau = A^T (T * u~) for one unit filtered activation: moment arm x tension."""
    uf = np.zeros((1, 6))
    uf[0, m] = 1.0
    assert plant.joint_torque(uf)[0] == pytest.approx(np.array(tau))


def test_softplus_filter_by_hand():
    kap = 25.0
    assert plant.filter_activation(np.array(0.0)) == pytest.approx(np.log(2.0) / kap)
    assert plant.filter_activation(np.array(1.0)) == pytest.approx(np.log(np.exp(kap) + 1) / kap)
    z = kap * 0.5 * (1 + 0.1)
    assert plant.filter_activation(np.array(0.5), 0.1) == pytest.approx(np.log(np.exp(z) + 1) / kap)
    # u is clipped to [0, 1] before filtering; the filter never goes negative
    assert plant.filter_activation(np.array([-3.0, 7.0])) == pytest.approx(
        plant.filter_activation(np.array([0.0, 1.0])))
    assert np.all(plant.filter_activation(np.linspace(0, 1, 11), -5.0) > 0)


def test_flexors_and_extensors_accelerate_the_right_way():
    """Mono-articular muscles accelerate their joint; bi-articular ones the elbow (M coupling)."""
    x = plant.start_state(1)
    base = plant.acceleration(x, plant.joint_torque(plant.filter_activation(np.zeros((1, 6)))))
    for m, joint, sign in [(0, 0, 1), (1, 0, -1), (2, 1, 1), (3, 1, -1), (4, 1, 1), (5, 1, -1)]:
        u = np.zeros((1, 6))
        u[0, m] = 1.0
        acc = plant.acceleration(x, plant.joint_torque(plant.filter_activation(u)))
        assert sign * (acc - base)[0, joint] > 0, (m, joint)


def test_coriolis_does_no_work_damping_dissipates():
    """Without torque: d/dt (qdot^T M qdot / 2) = -qdot^T B qdot (C is the true Coriolis term)."""
    rng = np.random.default_rng(3)
    x = np.column_stack([rng.uniform(-0.6, 2.6, 50), rng.uniform(-0.2, 3.0, 50),
                         rng.normal(0, 5, (50, 2))])
    acc = plant.acceleration(x, np.zeros((50, 2)))
    qd, q2 = x[:, 2:], x[:, 1]
    M = plant.mass_matrix(q2)
    dM = np.stack([np.stack([-2 * K2 * np.sin(q2), -K2 * np.sin(q2)], -1),
                   np.stack([-K2 * np.sin(q2), np.zeros(50)], -1)], -2) * x[:, 3, None, None]
    power = np.einsum('bi,bij,bj->b', qd, M, acc) + 0.5 * np.einsum('bi,bij,bj->b', qd, dM, qd)
    B = np.array(P.damping)
    assert power == pytest.approx(-np.einsum('bi,ij,bj->b', qd, B, qd), rel=1e-9, abs=1e-12)


def test_rest_without_torque_stays_at_rest():
    x = np.array([[0.3, 1.2, 0.0, 0.0]])
    assert plant.acceleration(x, np.zeros((1, 2))) == pytest.approx(np.zeros((1, 2)))


def test_semi_implicit_euler():
    x = plant.start_state(2)
    u = np.array([[0.2, 0, 0.7, 0, 0, 0.1], [1, 1, 1, 1, 1, 1.0]])
    acc = plant.acceleration(x, plant.joint_torque(plant.filter_activation(u)))
    x1 = plant.step(x, u)
    assert x1[:, 2:] == pytest.approx(x[:, 2:] + P.dt * acc)
    assert x1[:, :2] == pytest.approx(x[:, :2] + P.dt * x1[:, 2:])   # new velocity moves q


@pytest.mark.parametrize('j, q, v, edge', [(0, 2.599, 10.0, 2.6), (0, -0.599, -10.0, -0.6),
                                            (1, 2.999, 10.0, 3.0), (1, -0.199, -10.0, -0.2)])
def test_bounds_clamp_and_zero_velocity(j, q, v, edge):
    x = np.array([[1.0, 1.0, 0.0, 0.0]])
    x[0, j], x[0, 2 + j] = q, v
    for out in (plant.step(x, np.zeros((1, 6))), _kernel_step(x, np.zeros((1, 6)))):
        assert out[0, j] == edge and out[0, 2 + j] == 0.0
    free = plant.step(x, np.zeros((1, 6)), clamp=False)
    assert abs(free[0, j]) > abs(edge)


def test_kinematics():
    assert plant.forward_kinematics(np.array([0.0, 0.0])) == pytest.approx([0.65, 0.0])
    assert plant.forward_kinematics(np.array([np.pi / 2, np.pi / 2])) == pytest.approx([-0.35, 0.3])
    rng = np.random.default_rng(0)
    q = np.column_stack([rng.uniform(-0.6, 2.6, 200), rng.uniform(0.01, 3.0, 200)])
    xy = plant.forward_kinematics(q)
    assert plant.forward_kinematics(-q) == pytest.approx(xy * [1, -1])  # mirror symmetry
    q_back, ok = plant.inverse_kinematics(xy)
    assert ok.all() and q_back == pytest.approx(q, abs=1e-9)
    _, ok = plant.inverse_kinematics(np.array([[0.0, 0.0], [1.0, 0.0], [0.3, -0.5]]))
    assert not ok.any()   # inside the annulus hole, beyond reach, outside the joint box


def _kernel_step(x, u, eps_std=0.0, keys=None, t=0):
    B = len(x)
    xx = np.ascontiguousarray(x, dtype=float).copy()
    keys = episode_keys(0, np.arange(B)) if keys is None else keys
    plant.batch_step_inplace(xx, np.ascontiguousarray(u, dtype=float), keys,
                             np.full(B, t, dtype=np.int64), np.zeros((B, 2)), P.as_vector(),
                             eps_std, np.empty(B), np.empty(B))
    return xx


def test_numba_kernel_equals_numpy_step_with_the_same_noise():
    rng = np.random.default_rng(1)
    B = plant.PARALLEL_MIN_BATCH + 52   # split over threads
    x = np.column_stack([rng.uniform(-0.5, 2.5, B), rng.uniform(-0.1, 2.9, B), rng.normal(0, 3, (B, 2))])
    u = rng.uniform(-0.2, 1.2, (B, 6))
    keys = episode_keys(5, np.arange(B))
    for t in (0, 17):
        eps = 0.02 * episode_noise(keys, t, 1)[:, 0]
        ref = plant.step(x, u, eps)
        for n in (B, 3):   # threaded and serial kernels
            assert _kernel_step(x[:n], u[:n], 0.02, keys[:n], t) == pytest.approx(ref[:n], rel=1e-11, abs=1e-12)
    # effort and distance outputs
    e, d = np.empty(B), np.empty(B)
    xx, tg = x.copy(), rng.normal(0, 0.3, (B, 2))
    plant.batch_step_inplace(xx, u, keys, np.zeros(B, np.int64), tg, P.as_vector(), 0.0, e, d)
    assert e == pytest.approx(np.sum(np.clip(u, 0, 1) ** 2, 1))
    assert d == pytest.approx(np.linalg.norm(plant.forward_kinematics(xx[:, :2]) - tg, axis=1))


def test_noise_multiplicative_and_zero_std_is_deterministic():
    x, u = plant.start_state(4), np.full((4, 6), 0.5)
    a = _kernel_step(x, u, 0.0, episode_keys(1, np.arange(4)))
    b = _kernel_step(x, u, 0.0, episode_keys(2, np.arange(4)))
    assert np.array_equal(a, b)
    c = _kernel_step(x, u, 0.02, episode_keys(1, np.arange(4)))
    assert not np.allclose(a, c)
    z = _kernel_step(x, np.zeros((4, 6)), 0.5, episode_keys(1, np.arange(4)))  # u = 0: noise x 0
    assert np.array_equal(z, _kernel_step(x, np.zeros((4, 6)), 0.0))

"""ROS-free QOPS core: iLQR vs Riccati, derivatives, planner reach, execution."""
import numpy as np
import pytest

from arm_sim_node.plant import forward_kinematics, step
from arm_sim_node import task
from arm_sim_node.task import TASK
from arm_sim_node.plant_derivatives import linearize
from qops_node.execute import execute
from qops_node.ilqr import backward_pass
from qops_node.planner import PlannerSettings, plan, plan_warm

FAST = PlannerSettings(durations=(60, 90, 130), replan_durations=(20, 60, 120))


def _riccati(A, B, Q, R, QN, N):
    P, Ks = QN, []
    for _ in range(N):
        K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ A + A.T @ P @ B @ K
        Ks.append(K)
    return Ks[::-1]


def _lq_derivs(A, B, Q, R, QN, X, U, N):
    n, m = B.shape
    fx, fu = np.repeat(A[None], N, 0), np.repeat(B[None], N, 0)
    lx = np.concatenate([X[:N] @ Q, X[N:N + 1] @ QN])
    lxx = np.concatenate([np.repeat(Q[None], N, 0), QN[None]])
    return fx, fu, lx, lxx, U @ R, np.repeat(R[None], N, 0), np.zeros((N, m, n))


def test_ilqr_step_on_lq_problem_equals_riccati():
    rng = np.random.default_rng(3)
    n, m, N = 4, 2, 40
    A = np.eye(n) + 0.05 * rng.normal(size=(n, n))
    B = 0.1 * rng.normal(size=(n, m))
    Q, R, QN = np.diag(rng.uniform(0.5, 2, n)), np.diag(rng.uniform(0.1, 1, m)), 10 * np.eye(n)
    x0 = rng.normal(size=n)
    U = np.zeros((N, m))
    X = np.zeros((N + 1, n))
    X[0] = x0
    for h in range(N):
        X[h + 1] = A @ X[h] + B @ U[h]
    k, K = np.zeros((N, m)), np.zeros((N, m, n))
    ok, dV1, dV2 = backward_pass(N, *_lq_derivs(A, B, Q, R, QN, X, U, N), U,
                                 np.full(m, -np.inf), np.full(m, np.inf), 0.0, k, K)
    assert ok and dV1 < 0
    Kr = _riccati(A, B, Q, R, QN, N)
    np.testing.assert_allclose(K, np.array(Kr), atol=1e-9)
    # one full Newton step lands on the LQR optimum u = K_h x
    x, x_star = x0.copy(), x0.copy()
    for h in range(N):
        u = U[h] + k[h] + K[h] @ (x - X[h])
        u_star = Kr[h] @ x_star
        np.testing.assert_allclose(u, u_star, atol=1e-9)
        x, x_star = A @ x + B @ u, A @ x_star + B @ u_star
    # expected reduction = exact reduction of the quadratic cost
    def cost(xs, us):
        return 0.5 * (sum(a @ Q @ a + b @ R @ b for a, b in zip(xs[:-1], us)) + xs[-1] @ QN @ xs[-1])
    Xs, Us = [x0], []
    for h in range(N):
        Us.append(Kr[h] @ Xs[-1])
        Xs.append(A @ Xs[-1] + B @ Us[h])
    assert cost(Xs, Us) - cost(X, U) == pytest.approx(dV1 + dV2, rel=1e-9)


def test_box_constrained_step_stays_in_box_and_zeroes_clamped_gains():
    rng = np.random.default_rng(4)
    n, m, N = 4, 3, 20
    A, B = np.eye(n) + 0.05 * rng.normal(size=(n, n)), rng.normal(size=(n, m))
    Q, R, QN = np.eye(n), 0.01 * np.eye(m), 100 * np.eye(n)
    X = np.zeros((N + 1, n))
    X[0] = 5 * rng.normal(size=n)
    U = np.full((N, m), 0.5)
    for h in range(N):
        X[h + 1] = A @ X[h] + B @ U[h]
    k, K = np.zeros((N, m)), np.zeros((N, m, n))
    lo, hi = np.zeros(m), np.ones(m)
    ok, dV1, _ = backward_pass(N, *_lq_derivs(A, B, Q, R, QN, X, U, N), U, lo, hi, 0.0, k, K)
    assert ok and dV1 < 0
    unew = U + k
    assert np.all(unew >= -1e-12) and np.all(unew <= 1 + 1e-12)
    at_bound = (np.abs(unew) < 1e-12) | (np.abs(unew - 1) < 1e-12)
    assert at_bound.any()
    assert np.all(K[at_bound] == 0.0)


def test_dynamics_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    x = np.c_[rng.uniform(-0.5, 2.5, (6, 2)), rng.normal(0, 3, (6, 2))]
    u = rng.uniform(0.05, 0.95, (6, 6))
    xn, A, B = linearize(x, u)
    np.testing.assert_allclose(xn, step(x, u, clamp=False), atol=1e-14)
    h = 1e-6
    An = np.stack([(step(x + h * e, u, clamp=False) - step(x - h * e, u, clamp=False)) / (2 * h)
                   for e in np.eye(4)], -1)
    Bn = np.stack([(step(x, u + h * e, clamp=False) - step(x, u - h * e, clamp=False)) / (2 * h)
                   for e in np.eye(6)], -1)
    np.testing.assert_allclose(A, An, atol=1e-7)
    np.testing.assert_allclose(B, Bn, atol=1e-7)


@pytest.fixture(scope='module')
def few():
    """Five test targets: near, far, q2 < 0 corner, joint-bound corner, centre."""
    tt = task.test_targets()
    idx = np.array([60, 0, 110, 120, 64])
    return tt.q[idx], tt.xy[idx]


def test_planner_reaches_targets_deterministic_and_noisy(few):
    q, xy = few
    P = plan(xy, settings=FAST)
    assert P.reached.all(), P.reasons
    assert np.all(P.reach_step < P.N) and np.all(P.reach_step >= 0)
    assert np.all(P.J > 15), P.J
    assert P.U.min() >= 0 and P.U.max() <= 1
    for noise in (0.0, 0.02):
        res, pol = execute(P, q, seed=7, noise_std=noise, settings=FAST)
        assert res.reached.all(), (noise, res.final_distance)
        assert np.all(res.steps <= 300)
        assert res.J.mean() > 20
    # deterministic execution reproduces the plan's own score
    res, _ = execute(P, q, noise_std=0.0, settings=FAST)
    np.testing.assert_allclose(res.J, P.J, atol=1e-6)
    # larger noise (variance-0.02 reading, std 0.141): feedback + re-planning still reach
    res, pol = execute(P, q, seed=1, noise_std=0.141, settings=FAST)
    assert res.reached.all()


def test_planner_says_why_it_fails():
    tt = task.test_targets()
    P = plan(tt.xy[[0]], settings=FAST, durations=(5,))
    assert not P.reached[0]
    assert 'no duration' in P.reasons[0] and 'closest' in P.reasons[0]
    assert np.isnan(P.J[0])


def test_warm_plan_from_a_plans_own_state_continues_it(few):
    """Started from the rest of a plan's controls, a plan from that plan's state at step t
    is the rest of the plan (the same local optimum), at about its J; bad input refused."""
    q, xy = few
    P = plan(xy, settings=FAST)
    t = 20
    n = P.N - t
    W = plan_warm(xy, P.X[:, t], n, P.U[:, t:], settings=FAST)
    assert W.reached.all(), W.reasons
    for b in range(len(n)):
        np.testing.assert_allclose(W.U[b, :n[b]], P.U[b, t:P.N[b]], atol=1e-3)
    head = TASK.alpha * np.sum(P.U[:, :t] ** 2, 2) @ TASK.gamma ** np.arange(t)
    J_left = (P.J + head) / TASK.gamma ** t    # the J still to come, seen from step t
    np.testing.assert_allclose(W.J, J_left, atol=0.05)
    with pytest.raises(ValueError, match='durations'):
        plan_warm(xy, P.X[:, t], np.zeros(len(n), int), P.U[:, t:], settings=FAST)
    with pytest.raises(ValueError, match='U0'):
        plan_warm(xy, P.X[:, t], n, P.U[:, t:t + 5], settings=FAST)
    short = plan_warm(xy[:1], P.X[:1, t], [3], P.U[:1, t:], settings=FAST)
    assert not short.reached[0] and 'does not reach' in short.reasons[0]


def test_replanning_rescues_a_plan_that_ends_short(few):
    q, xy = few
    P = plan(xy[:2], settings=FAST, durations=(130,))
    assert P.reached.all()
    # truncate the plans to half their length: execution must re-plan and still reach
    P.N = P.N // 2
    res, pol = execute(P, q[:2], seed=3, settings=FAST)
    assert res.reached.all()
    assert np.all(pol.replans >= 1)


def test_settings_validation():
    with pytest.raises(ValueError):
        PlannerSettings(durations=(0, 10))
    with pytest.raises(ValueError):
        PlannerSettings(aim_radius=0.02)
    with pytest.raises(ValueError):
        PlannerSettings(w_pos=-1.0)
    assert forward_kinematics(np.array([0.5, 0.59])).shape == (2,)
    assert TASK.reach_radius == 0.01

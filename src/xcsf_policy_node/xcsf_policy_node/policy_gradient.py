"""Gradient of a smooth reaching surrogate with respect to the XCSF prediction weights, by
backpropagation through recorded closed-loop episodes (ROS-free).

The paper's J rewards reaching with a step (the bonus beta gamma^t when the end-effector
first comes within 1 cm), which has no useful gradient. The surrogate of an episode that
played T steps keeps J's effort term and replaces the bonus by a discounted distance cost:

    S = sum_{t<T} gamma^t (-alpha ||clip(u_t)||^2 - w_dist d(x_{t+1})) - w_close d_min   [J]

d the end-effector distance to the target [m], w_dist [J per m per step]; d_min = min_{t<T}
d(x_{t+1}), the closest approach, weighs w_close [J per m] (0 by default): a miss that passes
near the target is told where it was closest, not only to stay near all along. The episode
length T (the reaching step), the step of the closest approach and the match sets are held
fixed: all are piecewise constant in the weights, so this is the exact derivative almost
everywhere.

Closed loop, per step: z_t = normalise(q*, x_t) (policy.normalise_states);
u_t = sum_{i in M(z_t)} a_i W_i^T (x0, z_t) with a_i = F_i / sum_M F (Eq. 2, the match set
and fitness weights fixed); the plant applies clip(u_t) (1 + sigma e_t) inside the softplus
filter (e_t the episode's counter-based noise, so a recorded episode is replayed exactly);
x_{t+1} = f(x_t, .) with the joint clamp. Where the support (support.py) puts a state
outside, or nothing matches, u_t = 0 and no gradient passes through the policy.

Backward pass (adjoint lambda_t = dS_{>=t}/dx_t, 4-vector), t = T-1 .. 0:
    g_x = lambda_{t+1} - w_dist gamma^t dd/dx_{t+1}   (- w_close dd/dx_{t+1} at the closest t)
    g_u = (1 + sigma e_t) * (B_t^T g_x) - 2 alpha gamma^t clip(u_t),  0 where u_t is clipped
          (times `leak` there instead, for a straight-through pseudo-gradient; default 0)
    dS/dW_i += a_i (x0, z_t) g_u^T                 (i in M(z_t))
    lambda_t = A_t^T g_x + (dz/dx)^T (sum_i a_i W_i[1:])^g_u
with A_t, B_t the plant Jacobians (arm_sim_node.plant_derivatives, rows of a clamped joint
zeroed). Every episode touches few classifiers, so its gradient is sparse: `EpisodeGradients`
holds it per episode as (classifier, (n+1, m) block) rows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from arm_sim_node.noise import normal_pair_from_counter
from arm_sim_node.plant import DEFAULT, ArmParams, forward_kinematics
from arm_sim_node.plant_derivatives import f_step, fk_jac
from arm_sim_node.task import TASK, TaskParams

from .episode_records import EpisodeRecorder, KeptGeneration, Recorded
from .match_sets import match_sets
from .policy import VELOCITY_BOUND, normalise_states
from .xcsf import XCSF

W_DIST = 1.0
"""Default weight of the distance cost [J per m per step]: held 0.1 m off for 0.5 s costs
~25 J, about the reach bonus."""


@dataclass
class EpisodeGradients:
    """Per-episode surrogate and sparse gradient dS_e/dtheta.

    surrogate (E,) [J units]; off (E+1,) CSR over rows; cls (K,) classifier of each row;
    grad (K, n+1, m) dS_e/dW_cls. theta is classifier-major (XCSF.get_theta). The distill
    rule's answers carry the episodes' states too: soff (E+1,) CSR over states (R, 6),
    episode e's rows (q*, x_t) for t = 0 .. T_e (`played_states`); a trial line's, no rows."""

    surrogate: np.ndarray
    off: np.ndarray
    cls: np.ndarray
    grad: np.ndarray
    soff: np.ndarray | None = None
    states: np.ndarray | None = None

    @property
    def episodes(self) -> int:
        return len(self.off) - 1

    def total(self, size: int, episodes: np.ndarray | None = None) -> np.ndarray:
        """Sum over episodes (all, or a boolean/index selection) as a flat theta gradient (D,)."""
        rows = np.arange(len(self.cls))
        if episodes is not None:
            ep = np.repeat(np.arange(self.episodes), np.diff(self.off))
            rows = rows[np.isin(ep, np.arange(self.episodes)[episodes])]
        out = np.zeros((size,) + self.grad.shape[1:])
        np.add.at(out, self.cls[rows], self.grad[rows])
        return out.ravel()

    def subset(self, episodes: np.ndarray) -> 'EpisodeGradients':
        """The gradients of the episodes with the given indices, in that order."""
        episodes = np.asarray(episodes, np.int64)
        parts = [np.arange(self.off[e], self.off[e + 1]) for e in episodes]
        rows = np.concatenate(parts) if parts else np.zeros(0, np.int64)
        soff = states = None
        if self.states is not None:
            sp = [np.arange(self.soff[e], self.soff[e + 1]) for e in episodes]
            soff = np.r_[0, np.cumsum([len(p) for p in sp])].astype(np.int64)
            states = self.states[np.concatenate(sp) if sp else np.zeros(0, np.int64)]
        return EpisodeGradients(self.surrogate[episodes].copy(),
                                np.r_[0, np.cumsum([len(p) for p in parts])].astype(np.int64),
                                self.cls[rows].copy(), self.grad[rows].copy(), soff, states)

    @classmethod
    def concatenate(cls, parts: list['EpisodeGradients']) -> 'EpisodeGradients':
        if not parts:
            raise ValueError("nothing to concatenate")
        def joined(offsets):
            out = [offsets[0]]
            for o in offsets[1:]:
                out.append(o[1:] + out[-1][-1])
            return np.concatenate(out)
        soff = states = None
        if all(p.states is not None for p in parts):
            soff, states = joined([p.soff for p in parts]), \
                np.concatenate([p.states for p in parts])
        return cls(np.concatenate([p.surrogate for p in parts]), joined([p.off for p in parts]),
                   np.concatenate([p.cls for p in parts]),
                   np.concatenate([p.grad for p in parts]), soff, states)


# ------------------------------------------------------------------ backward pass
@njit(cache=True)
def _touched(off, moff, mcls, size):
    """Per episode, its distinct classifiers: CSR (eoff (E+1,), ecls)."""
    E = len(off) - 1
    mark = np.full(size, -1, np.int64)
    cnt = np.zeros(E + 1, np.int64)
    for e in range(E):
        for k in range(moff[off[e]], moff[off[e + 1]]):
            i = mcls[k]
            if mark[i] != e:
                mark[i] = e
                cnt[e + 1] += 1
    eoff = np.cumsum(cnt)
    ecls = np.empty(eoff[-1], np.int64)
    mark[:] = -1
    for e in range(E):
        q = eoff[e]
        for k in range(moff[off[e]], moff[off[e + 1]]):
            i = mcls[k]
            if mark[i] != e:
                mark[i] = e
                ecls[q] = i
                q += 1
        ecls[eoff[e]:q].sort()
    return eoff, ecls


@njit(parallel=True, cache=True)
def _backward(X, Z, off, final_x, keys, tgt, moff, mcls, ma, W, x0, p, noise_std, zscale,
              alpha, gamma, w_dist, decay, leak, eoff, ecls, w_close, closest, G, S_out):
    """Surrogate S_out (E,) and dS/dW rows G (K, n+1, m) (K = eoff[-1], row k the
    classifier ecls[k]) of every episode; X (R, 4) plant states, Z (R, n) inputs; closest
    (E,) the step t of each episode's closest approach."""
    E = len(off) - 1
    n1, m = W.shape[1], W.shape[2]
    lo0, lo1, hi0, hi1 = p[9], p[10], p[11], p[12]
    for e in prange(E):
        mine = ecls[eoff[e]:eoff[e + 1]]
        lam = np.zeros(4)
        gx = np.zeros(4)
        u = np.zeros(m)
        ueff = np.zeros(m)
        nf = np.zeros(m)
        gu = np.zeros(m)
        xt = np.empty(n1)
        xn = np.empty(4)
        A = np.empty((4, 4))
        B = np.empty((4, m))
        Jq = np.empty((2, 2))
        s_e = 0.0
        T = off[e + 1] - off[e]
        for t in range(T - 1, -1, -1):
            r = off[e] + t
            xt[0] = x0
            for j in range(n1 - 1):
                xt[j + 1] = Z[r, j]
            for o in range(m):
                u[o] = 0.0
            for k in range(moff[r], moff[r + 1]):
                i = mcls[k]
                for o in range(m):
                    acc = 0.0
                    for j in range(n1):
                        acc += W[i, j, o] * xt[j]
                    u[o] += ma[k] * acc
            for h in range(3):
                e0, e1 = normal_pair_from_counter(keys[e], t, h)
                nf[2 * h], nf[2 * h + 1] = 1.0 + noise_std * e0, 1.0 + noise_std * e1
            for o in range(m):
                ueff[o] = min(max(u[o], 0.0), 1.0) * nf[o]
            f_step(X[r], ueff, p, xn, A, B, True)
            for j in range(2):   # the clamp: a joint past its bound stops there
                lo, hi = (lo0, hi0) if j == 0 else (lo1, hi1)
                if xn[j] < lo or xn[j] > hi:
                    for c in range(4):
                        A[j, c] = 0.0
                        A[j + 2, c] = 0.0
                    for c in range(m):
                        B[j, c] = 0.0
                        B[j + 2, c] = 0.0
            if t == T - 1:
                qa, qb = final_x[e, 0], final_x[e, 1]
            else:
                qa, qb = X[r + 1, 0], X[r + 1, 1]
            ex, ey = fk_jac(qa, qb, p, Jq)
            ex -= tgt[e, 0]
            ey -= tgt[e, 1]
            d = np.sqrt(ex * ex + ey * ey)
            g = gamma ** t
            eff = 0.0
            for o in range(m):
                uc = min(max(u[o], 0.0), 1.0)
                eff += uc * uc
            s_e += g * (-alpha * eff - w_dist * d)
            wd = w_dist * g
            if t == closest[e]:
                s_e -= w_close * d
                wd += w_close
            for c in range(4):
                gx[c] = lam[c]
            if d > 1e-12:
                gx[0] -= wd * (Jq[0, 0] * ex + Jq[1, 0] * ey) / d
                gx[1] -= wd * (Jq[0, 1] * ex + Jq[1, 1] * ey) / d
            for o in range(m):
                inside = u[o] > 0.0 and u[o] < 1.0
                if moff[r + 1] > moff[r] and (inside or leak > 0.0):
                    acc = 0.0
                    for c in range(4):
                        acc += B[c, o] * gx[c]
                    uc = min(max(u[o], 0.0), 1.0)
                    gu[o] = (acc * nf[o] - 2.0 * alpha * g * uc) * (1.0 if inside else leak)
                else:
                    gu[o] = 0.0
            for c in range(4):   # lambda_t = A^T g_x + policy term
                acc = 0.0
                for a in range(4):
                    acc += A[a, c] * gx[a]
                lam[c] = acc
            for k in range(moff[r], moff[r + 1]):
                i = mcls[k]
                q = eoff[e] + np.searchsorted(mine, i)
                a = ma[k]
                for j in range(n1):
                    for o in range(m):
                        G[q, j, o] += a * xt[j] * gu[o]
                for c in range(4):   # z index 2 + c is plant state c
                    acc = 0.0
                    for o in range(m):
                        acc += W[i, 3 + c, o] * gu[o]
                    lam[c] += a * zscale[c] * acc
            for c in range(4):
                lam[c] *= decay
        S_out[e] = s_e


def episode_gradients(model: XCSF, theta: np.ndarray, rec: Recorded, *,
                      noise_std: float = 0.02, w_dist: float = W_DIST, decay: float = 1.0,
                      leak: float = 0.0, w_close: float = 0.0, params: ArmParams = DEFAULT,
                      task: TaskParams = TASK) -> EpisodeGradients:
    """Surrogate and dS/dtheta of each recorded episode played by the population with
    prediction weights theta (D,) (the same matching, fitness and support). leak > 0 lets
    leak times the gradient through where the clip holds an output at 0 or 1 (a
    straight-through pseudo-gradient, not S's derivative; 0: the exact gradient)."""
    theta = np.asarray(theta, dtype=np.float64)
    if theta.shape != (model.n_theta,):
        raise ValueError(f"theta must have shape ({model.n_theta},), got {theta.shape}")
    if model.n_in != 6 or model.n_out != 6:
        raise ValueError("the policy gradient needs the arm policy (6 inputs, 6 outputs)")
    off = np.asarray(rec.off, np.int64)
    if np.any(np.diff(off) < 1) or off[-1] != len(rec.states):
        raise ValueError("every recorded episode needs at least one step")
    S = np.ascontiguousarray(rec.states, dtype=np.float64)
    Z = normalise_states(S, params)
    active = None if model.support is None else model.support.inside(Z)
    moff, mcls, ma = match_sets(model, Z, active)
    size = model.pop.size
    W = np.ascontiguousarray(theta.reshape(size, model.n_in + 1, model.n_out))
    eoff, ecls = _touched(off, moff, mcls, size)
    G = np.zeros((len(ecls), model.n_in + 1, model.n_out))
    S_out = np.empty(len(off) - 1)
    lo, hi = np.asarray(params.q_min), np.asarray(params.q_max)
    zscale = np.r_[2.0 / (hi - lo), 1.0 / VELOCITY_BOUND, 1.0 / VELOCITY_BOUND]
    tgt = forward_kinematics(S[off[:-1], :2], params)
    closest = closest_steps(S, off, rec.final_x, params) if w_close else \
        np.full(len(off) - 1, -1, np.int64)   # no step is the closest: the term is off
    _backward(np.ascontiguousarray(S[:, 2:]), Z, off, np.ascontiguousarray(rec.final_x, float),
              np.asarray(rec.keys, np.uint64), np.ascontiguousarray(tgt), moff, mcls, ma, W,
              float(model.config.prediction_offset), params.as_vector(), float(noise_std),
              zscale, task.alpha, task.gamma, float(w_dist), float(decay), float(leak), eoff,
              ecls, float(w_close), closest, G, S_out)
    return EpisodeGradients(S_out, eoff, ecls, G)


def next_distances(states: np.ndarray, off: np.ndarray, final_x: np.ndarray,
                   params: ArmParams = DEFAULT) -> np.ndarray:
    """d(x_{t+1}) (R,) [m] of every recorded step: states (R, 6) rows (q*, x_t), off (E+1,)
    CSR over episodes, final_x (E, 4) the state after each episode's last step."""
    off = np.asarray(off, np.int64)
    nxt = np.empty((len(states), 2))
    nxt[:-1] = states[1:, 2:4]
    nxt[off[1:] - 1] = np.asarray(final_x)[:, :2]
    return np.linalg.norm(forward_kinematics(nxt, params)
                          - forward_kinematics(states[:, :2], params), axis=1)


def closest_steps(states: np.ndarray, off: np.ndarray, final_x: np.ndarray,
                  params: ArmParams = DEFAULT) -> np.ndarray:
    """Step t (E,) of each episode's closest approach, argmin_t d(x_{t+1}) (the first)."""
    off = np.asarray(off, np.int64)
    d = next_distances(states, off, final_x, params)
    episode = np.repeat(np.arange(len(off) - 1), np.diff(off))
    order = np.lexsort((d, episode))   # stable: the first of equal distances
    return (order[off[:-1]] - off[:-1]).astype(np.int64)


def surrogate(states: np.ndarray, actions: np.ndarray, steps: np.ndarray, *,
              w_dist: float = W_DIST, w_close: float = 0.0, params: ArmParams = DEFAULT,
              task: TaskParams = TASK) -> np.ndarray:
    """S of played episodes from run_episodes(record=True) arrays: states (E, H+1, 6),
    actions (E, H, 6) clipped, steps (E,) -> (E,). The reference the gradient is checked
    against (plain numpy, independent of the kernels)."""
    out = np.empty(len(steps))
    for e, T in enumerate(np.asarray(steps, np.int64)):
        d = np.linalg.norm(forward_kinematics(states[e, 1:T + 1, 2:4], params)
                           - forward_kinematics(states[e, 0, :2], params), axis=1)
        g = task.gamma ** np.arange(T)
        out[e] = np.sum(g * (-task.alpha * np.sum(actions[e, :T] ** 2, 1) - w_dist * d)) \
            - w_close * d.min()
    return out


def played_states(rec: Recorded, n1: int = 7, m: int = 6) -> EpisodeGradients:
    """The episodes of rec as a trial line's answer: no gradient rows, their states with the
    state after the last step appended, (q*, x_t) for t = 0 .. T_e."""
    E = len(rec.off) - 1
    T = np.diff(rec.off)
    soff = np.r_[0, np.cumsum(T + 1)].astype(np.int64)
    states = np.empty((soff[-1], 6))
    keep = np.ones(soff[-1], bool)
    keep[soff[1:] - 1] = False
    states[keep] = rec.states
    states[~keep, :2] = rec.states[rec.off[:-1], :2]
    states[~keep, 2:] = rec.final_x
    return EpisodeGradients(np.zeros(E), np.zeros(E + 1, np.int64), np.zeros(0, np.int64),
                            np.zeros((0, n1, m)), soff, states)


def _differentiate(model: XCSF, gen, theta: np.ndarray, rec: Recorded) -> EpisodeGradients:
    """The gradients of rec's episodes played with theta (D,) under gen's surrogate (its
    states too where gen.states)."""
    g = episode_gradients(model, theta, rec, noise_std=gen.noise_std, w_dist=gen.w_dist,
                          decay=gen.decay, leak=gen.leak, w_close=gen.w_close)
    if gen.states:
        played = played_states(rec)
        g.soff, g.states = played.soff, played.states
    return g


def generation_gradients(model: XCSF, gen, recorder: EpisodeRecorder, ids: np.ndarray,
                         keys: np.ndarray) -> EpisodeGradients:
    """Gradients of the finished episodes ids (E,) (noise keys (E,)) of a gradient generation
    (arm_sim_node.generation), each with its variant's weights gen.theta(id // M), in the
    order of ids; their rows leave the recorder. A trial line generation: their states
    (played_states), no gradient; gen.states: the gradients with the states."""
    ids, keys = np.asarray(ids, np.int64), np.asarray(keys, np.uint64)
    if gen.trial_dirs is not None:
        return played_states(recorder.take(ids, keys, gen.noise_std), model.n_in + 1,
                             model.n_out)
    var = gen.variant_of(ids)
    parts, order = [], []
    for v in np.unique(var):
        sel = np.flatnonzero(var == v)
        rec = recorder.take(ids[sel], keys[sel], gen.noise_std)
        parts.append(_differentiate(model, gen, gen.theta(int(v)), rec))
        order.append(sel)
    grads = EpisodeGradients.concatenate(parts)
    return grads.subset(np.argsort(np.concatenate(order)))


def kept_gradients(model: XCSF, gen, kept: KeptGeneration
                   ) -> tuple[np.ndarray, EpisodeGradients]:
    """The answer to a recorded generation gen (gen.recorded = k: mu alone, which is variant
    k of the kept generation, on the same noise) from the kept episodes, not played again:
    (result rows (E, 5) with ids j, their EpisodeGradients) for the E episodes of variant k
    the policy answered and saw finish, by trial (E = 0 when it kept none of this
    iteration). Their rows leave the recorder."""
    ids = np.zeros(0, np.int64)
    if kept.iteration == gen.iteration and kept.M == gen.M:
        ids, keys, res = kept.variant(gen.recorded)
    if not ids.size:
        return no_gradients(model, gen)
    rec = kept.recorder.take(ids, keys, gen.noise_std)
    return res, _differentiate(model, gen, gen.theta(0), rec)


def no_gradients(model: XCSF, gen) -> tuple[np.ndarray, EpisodeGradients]:
    """The answer of no episode to gen: result rows (0, 5) and empty EpisodeGradients (with
    empty states where gen.states)."""
    empty = EpisodeGradients(np.zeros(0), np.zeros(1, np.int64), np.zeros(0, np.int64),
                             np.zeros((0, model.n_in + 1, model.n_out)))
    if gen.states:
        empty.soff, empty.states = np.zeros(1, np.int64), np.zeros((0, 6))
    return np.zeros((0, 5)), empty

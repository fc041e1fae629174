"""Policy-search optimisers with an ask/tell interface (ROS-free): CEPS and separable CMA-ES.

Both draw their samples with the seed trick: theta_i = mu + sigma * eps(seed_i), with
eps = arm_sim_node.noise.gaussian_vector, so that a worker rebuilds any sample from the
published `Generation` (mu, sigma, seeds) alone. Both *maximise* J.

    opt = make_optimizer(cfg, theta0)
    while not opt.stop():
        gen = opt.ask()                      # Generation: mu, sigma (D,) or (1,), N seeds
        J = evaluate(gen, opt.noise_seed)    # (gen.N,) estimated J of each variant
        opt.tell(J)                          # the sample's order (then mu if eval_mean)
    opt.best_theta, opt.best_J               # best evaluated policy so far and its J
    opt.result_theta                         # the policy the search returns (cfg.final)

CEPS is Algorithm 1 of Marin et al. (2011). Reading of the variance update
"sigma^2_{t+1} = std(S_rho) + sigma_bar^2": with the paper's rho N = 1 elite, std(S_rho) = 0,
so sigma^2 = sigma_bar^2 = 0.01 (sigma = 0.1) at every iteration and mu_{t+1} is the best
sample. For more elites we implement the general formula per dimension; `elite_spread`
selects 'std' (as printed: the per-dimension standard deviation of the elites is added to
sigma_bar^2) or 'var' (the usual noisy cross-entropy update of Szita & Lorincz 2006:
their variance). The two agree on the paper's preset.

Best policy so far: every iteration also evaluates the current mean mu_t (eval_mean,
one more variant with seed -1, +1/N episodes; it takes no part in the elite selection,
so the update is Algorithm 1's). The evaluated policy (sample or mean) with the highest
J over all iterations is kept with its J (not re-evaluated), so `best_J` never
decreases and never falls below the start policy's own estimate (mu_0 = theta0 is
evaluated at iteration 0): the paper's "CEPS cannot decrease the global performance".
That J is the estimate of its own iteration (M episodes on that iteration's noise), an
optimistic one, so a final evaluation on fresh noise is the honest figure.

Returned policy (`final`, beyond the paper): 'best' is the best policy so far above (the
paper's). 'mean' is the mean of the final sampling distribution, the usual
recommendation of an evolution strategy. 'select': the best, by mean J on fresh noise
draws played after the search, of the `select_candidates` policies with the best J on
their own iteration's draw (selection.py; `opt.candidates`, kept whatever `final`). When the samples' differences are small next to
the evaluation noise, the best-of-N choice mostly picks lucky noise (a winner's curse).
A mean recombined from several parents averages that noise out (sep-CMA-ES: ~N/2
parents; CEPS: its rho N elites). `final` changes no sample, so a finished search can
return either policy from the same checkpoint.

Seeds: iteration t draws its N sample seeds and its episode-noise seed from
numpy.random.default_rng([seed, t]) (`iteration_seeds`), so a resumed run draws the
same seeds as an uninterrupted one. Seeds are below 2**53 (exact in the float64 wire
format).

State: `state_dict()` -> flat dict of numpy arrays (npz-able, no pickle) and
`load_state(state)`. CEPS stores mu, sigma and the best sample; sep-CMA-ES stores the
history of J (T x N) and rebuilds the `cma` object by replaying ask/tell, which is exact
because its samples are functions of (state, seeds) only.
"""
from __future__ import annotations

import json
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, fields, replace

import numpy as np
from arm_sim_node.generation import Generation
from arm_sim_node.noise import gaussian_vector

from .selection import Candidates

OPTIMIZERS = ('ceps', 'sep_cma', 'gradient')
CRITERIA = ('protect', 'sum')
ACCEPTS = ('mean', 'protect')
STEP_RULES = ('line', 'adam', 'distill')
LINE_STEPS = (0.25, 0.5, 1.0, 2.0)
"""Step multipliers of the gradient optimiser's line search (gradient_search.py)."""
FINALS = ('auto', 'best', 'mean', 'select')
SEED_LIMIT = 2 ** 53
"""Sample and noise seeds are drawn in [0, SEED_LIMIT): exact as float64 on the wire."""


def resolve_final(optimizer: str, final: str) -> str:
    """The policy a search returns: `final` as set, or for 'auto' 'select' with the gradient
    optimiser (its best by J on one draw is the luckiest of few noisy comparisons; measured,
    ceps README) and the paper's 'best' with the sampling searches."""
    if final != 'auto':
        return final
    return 'select' if optimizer == 'gradient' else 'best'


@dataclass
class CEPSConfig:
    """Settings of a policy search; the defaults are the paper's preset (section 3.3) and, for
    the gradient optimiser's own settings, the best search measured (ceps README)."""

    optimizer: str = 'ceps'
    """'ceps' (Algorithm 1), 'sep_cma' (separable CMA-ES of the `cma` library) or 'gradient'
    (Adam on the surrogate's gradient through the closed loop: gradient_search.py)."""
    T: int = 40
    """Number of iterations (the paper: 40)."""
    N: int = 100
    """Parameter samples per iteration (the paper: 100)."""
    M: int = 121
    """Trials per sample: episodes toward the test targets, one each (the paper: 121)."""
    rho: float = 0.01
    """Proportion of elite samples; n_elite = max(1, round(rho N)) (the paper: 0.01 -> 1)."""
    sigma0_sq: float = 0.01
    """Initial variance sigma_0^2 of every parameter (the paper: 0.01); sep-CMA-ES: sigma0^2."""
    sigma_bar_sq: float = 0.01
    """Additional noise sigma_bar^2 added to the elite spread (the paper: 0.01)."""
    H: int = 1000
    """Horizon of an episode [steps] (the paper: 1000)."""
    noise_std: float = 0.02
    """Standard deviation of the multiplicative activation noise of the plant."""
    seed: int = 0
    """Run seed: sample seeds and episode noise of every iteration derive from it."""
    elite_spread: str = 'std'
    """'std' (as printed in Algorithm 1) or 'var' (noisy CE): see the module docstring."""
    eval_mean: bool = True
    """Also evaluate the current mean mu_t each iteration (one more variant, seed -1, M
    more episodes): it competes for the best policy so far, not for the elite."""
    common_noise: bool = False
    """Common random numbers: every sample (and the mean) of an iteration meets the same
    activation noise on trial j, so their J differ by their parameters alone (the noise
    still changes from iteration to iteration). False: every episode has its own noise."""
    final: str = 'auto'
    """Policy the search returns: 'best' (the best evaluated policy so far, the paper's),
    'mean' (the final sampling distribution's mean; see the module docstring), 'select'
    (the best of the candidates on select_draws fresh draws: selection.py) or 'auto' (set
    to 'select' for the gradient optimiser, 'best' for the others, when the config is made)."""
    select_candidates: int = 5
    """Policies kept for `final: select`: each iteration's best, the best k by J on their
    own iteration's draw."""
    select_draws: int = 5
    """final 'select': noise draws of every trial each candidate plays after the search."""
    patience: int = 0
    """Stop before T once this many iterations in a row found no new best policy (0: never;
    early stopping). It changes no sample: a search stopped this way returns the policy the
    full run held at that iteration."""

    step_rule: str = 'distill'
    """gradient: 'distill' (each target's own line search, distilled into one population;
    the best measured, ceps README), 'line' (line search on J along the normalised gradient)
    or 'adam'."""
    step0: float = 0.1
    """gradient, line: first step length [norm in weight space]."""
    step_min: float = 0.0
    """gradient, line: the step length s never drops below this (0: no floor; a step won on
    one noise draw can shrink s to nothing)."""
    lr: float = 1e-3
    """gradient, adam: step size at iteration 0 (cosine decay to lr / 10 at T)."""
    w_dist: float = 1.0
    """gradient: weight of the surrogate's distance cost [J per m per step]."""
    w_close: float = 1000.0
    """gradient: weight of the surrogate's closest approach, -w_close min_t d(x_{t+1}) [J per
    m] (policy_gradient; distill: also in the score of a trial that misses; 0: none)."""
    decay: float = 1.0
    """gradient: the adjoint is multiplied by this per step back (1: the exact gradient;
    below 1 the credit of a cost reaches back ~1 / (1 - decay) steps)."""
    leak: float = 0.1
    """gradient: a pseudo-gradient through the clip of the muscle activations at 0 and 1,
    this times the unclipped one (0: the exact gradient; policy_gradient.episode_gradients;
    0.1 measured better on the paper protocol, ceps README)."""
    criterion: str = 'protect'
    """gradient: 'protect' (no update direction against a target reached this iteration) or
    'sum' (the plain summed gradient)."""
    accept: str = 'mean'
    """gradient, line and distill: the step taken (line: along the direction; distill: the
    scale of the shared step): 'mean' (the best variant by mean J) or 'protect' (the best
    whose trials mu reached keep their mean J: gradient_search.admissible)."""
    protect_tol: float = 0.0
    """gradient, accept 'protect': the mean J the trials mu reached may lose in an accepted
    step [J]."""
    reached_weight: float = 1.0
    """gradient, distill: weight of the states of the trials mu reached in the distillation's
    least squares (1: every state alike; above 1 their own steps, or their wish to keep
    their outputs, are reproduced more closely at the others' expense)."""
    missed_weight: float = 0.0
    """gradient, distill: weight of the states of the trials mu missed whose own line kept
    mu (a_j = 0): such a trial asks to keep outputs that miss its target anyway; 0 leaves
    its states out of the least squares, freeing the classifiers it shares for the others."""
    record_winner: bool = True
    """gradient, distill: the first generation of an iteration is recorded (Generation.record)
    and its winner differentiated from the records (Generation.recorded) instead of played
    again: the same search bit for bit, M fewer episodes and one lock-step generation fewer
    an iteration. False: the winner is played again (the rule as it ran until 2026-12-25)."""

    def __post_init__(self):
        self.final = resolve_final(self.optimizer, self.final)
        self.validate()

    def validate(self) -> None:
        """Raise ValueError with a clear message on a bad setting."""
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"unknown optimizer {self.optimizer!r}; expected one of {OPTIMIZERS}")
        for name, lo, hi in (('T', 1, 10_000), ('N', 2, 10_000), ('M', 1, 100_000),
                             ('H', 1, 1_000_000)):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        if not 0.0 < self.rho <= 1.0:
            raise ValueError(f"rho must be in (0, 1], got {self.rho}")
        for name in ('sigma0_sq', 'sigma_bar_sq', 'noise_std'):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if self.sigma0_sq <= 0:
            raise ValueError("sigma0_sq must be > 0")
        if not isinstance(self.patience, (int, np.integer)) or not 0 <= self.patience <= 10_000:
            raise ValueError(f"patience must be an integer in [0, 10000], got {self.patience!r}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.elite_spread not in ('std', 'var'):
            raise ValueError(f"elite_spread must be 'std' or 'var', got {self.elite_spread!r}")
        if not (np.isfinite(self.lr) and self.lr > 0) or not (np.isfinite(self.w_dist)
                                                              and self.w_dist >= 0):
            raise ValueError(f"lr must be > 0 and w_dist >= 0, got {self.lr}, {self.w_dist}")
        if not (np.isfinite(self.w_close) and self.w_close >= 0):
            raise ValueError(f"w_close must be >= 0, got {self.w_close}")
        if self.step_rule not in STEP_RULES:
            raise ValueError(f"step_rule must be one of {STEP_RULES}, got {self.step_rule!r}")
        if not (np.isfinite(self.step_min) and 0 <= self.step_min <= self.step0):
            raise ValueError(f"step_min must be in [0, step0 = {self.step0}], got {self.step_min}")
        if not (np.isfinite(self.step0) and self.step0 > 0):
            raise ValueError(f"step0 must be > 0, got {self.step0}")
        if not 0.0 <= self.decay <= 1.0:
            raise ValueError(f"decay must be in [0, 1], got {self.decay}")
        if not 0.0 <= self.leak <= 1.0:
            raise ValueError(f"leak must be in [0, 1], got {self.leak}")
        if not (np.isfinite(self.protect_tol) and self.protect_tol >= 0):
            raise ValueError(f"protect_tol must be >= 0, got {self.protect_tol}")
        if not (np.isfinite(self.reached_weight) and 0 < self.reached_weight <= 1e6):
            raise ValueError(f"reached_weight must be in (0, 1e6], got {self.reached_weight}")
        if not (np.isfinite(self.missed_weight) and 0 <= self.missed_weight <= 1e6):
            raise ValueError(f"missed_weight must be in [0, 1e6], got {self.missed_weight}")
        if self.accept not in ACCEPTS:
            raise ValueError(f"accept must be one of {ACCEPTS}, got {self.accept!r}")
        if self.accept != 'mean' and self.optimizer == 'gradient' and \
                self.step_rule not in ('line', 'distill'):
            raise ValueError(f"accept {self.accept!r} is for the line and distill rules")
        if self.criterion not in CRITERIA:
            raise ValueError(f"criterion must be one of {CRITERIA}, got {self.criterion!r}")
        if self.final not in FINALS:
            raise ValueError(f"final must be one of {FINALS}, got {self.final!r}")
        for name, hi in (('select_candidates', 100), ('select_draws', 100)):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or not 1 <= v <= hi:
                raise ValueError(f"{name} must be an integer in [1, {hi}], got {v!r}")

    @property
    def n_elite(self) -> int:
        return max(1, int(round(self.rho * self.N)))

    @property
    def variants(self) -> int:
        """Policies evaluated per iteration: N samples (+ the mean if eval_mean); the
        gradient search plays its mean (and the line search's steps)."""
        if self.optimizer == 'gradient':   # after the first iteration
            if self.step_rule == 'distill':  # 4 scales of Delta, mu again, the trial line
                return 4 + 1 + len(LINE_STEPS)
            return 1 + (len(LINE_STEPS) if self.step_rule == 'line' else 0)
        return self.N + int(self.eval_mean)

    @property
    def episodes(self) -> int:
        """Episode budget of the whole run, T (N + eval_mean) M."""
        return self.T * self.variants * self.M

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> 'CEPSConfig':
        d = json.loads(text)
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})

    def same_search(self, other: 'CEPSConfig') -> bool:
        """Do both draw the same samples and updates (every setting but `final`,
        `patience`, the selection's and `record_winner` equal)?"""
        return replace(self, final=other.final, patience=other.patience,
                       select_candidates=other.select_candidates,
                       select_draws=other.select_draws,
                       record_winner=other.record_winner) == other


def paper() -> CEPSConfig:
    """The paper's preset: T=40, N=100, M=121, rho=0.01, sigma0^2 = sigma_bar^2 = 0.01, H=1000."""
    return CEPSConfig()


def iteration_seeds(seed: int, t: int, N: int) -> tuple[np.ndarray, int]:
    """(N sample seeds (N,) int64, episode-noise seed) of iteration t of run `seed`."""
    rng = np.random.default_rng([int(seed), int(t)])
    seeds = rng.integers(0, SEED_LIMIT, size=N, dtype=np.int64)
    return seeds, int(rng.integers(0, SEED_LIMIT))


def sample_matrix(gen: Generation) -> np.ndarray:
    """All samples of a generation, (N, D): theta_i = mu + sigma * eps(seed_i)."""
    return gen.thetas(np.arange(gen.N))


class _SearchBase(ABC):
    """Iteration counter, seeds, best-so-far and history shared by the optimisers."""

    kind = ''
    per_trial = False
    """Told the episodes' result rows (tell_results) instead of mean J (tell)?"""

    @property
    def width(self) -> int:
        """Variants per iteration that the history keeps: the N samples."""
        return self.cfg.N

    def __init__(self, cfg: CEPSConfig, theta0: np.ndarray):
        self.cfg = cfg
        self.theta0 = np.asarray(theta0, dtype=np.float64).ravel().copy()
        if self.theta0.size == 0 or not np.all(np.isfinite(self.theta0)):
            raise ValueError("theta0 must be a non-empty finite vector")
        self.iteration = 0
        self.best_theta = self.theta0.copy()
        self.best_J = -np.inf
        self.best_iteration = -1
        self.candidates = Candidates(cfg.select_candidates)
        self.selection: dict | None = None
        """final 'select': selection.select_policy's result, once played."""
        self.history_J = np.zeros((0, self.width))
        self.history_mean_J = np.zeros(0)
        self.iteration_s = np.zeros(0)
        """Wall time of each finished iteration [s] (NaN: untimed, from an older checkpoint)."""
        self._pending: Generation | None = None
        self.noise_seed = 0

    @property
    def dim(self) -> int:
        return self.theta0.size

    def stop(self) -> bool:
        """T iterations done, or cfg.patience of them in a row without a new best."""
        return self.iteration >= self.cfg.T or self.stalled

    @property
    def stalled(self) -> bool:
        """The last cfg.patience iterations found no new best (patience > 0)."""
        p = self.cfg.patience
        return p > 0 and self.iteration - 1 - self.best_iteration >= p

    @abstractmethod
    def _mean_sigma(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean (D,) and scale (D,) or (1,) of the current sampling distribution."""

    @property
    def episodes(self) -> int:
        """Episodes played so far: iteration x variants x M."""
        return int(self.iteration * self.cfg.variants * self.cfg.M)

    @property
    def result_theta(self) -> np.ndarray:
        """The policy (D,) the search returns (cfg.final): best_theta, the current mean, or
        the selected candidate (raises RuntimeError before select_policy has run)."""
        if self.cfg.final == 'mean':
            return np.array(self._mean_sigma()[0], dtype=np.float64)
        if self.cfg.final == 'select':
            if self.selection is None:
                raise RuntimeError("final 'select': the candidates have not been played yet "
                                   "(selection.select_policy)")
            return self.candidates.thetas[self.selection['chosen']].copy()
        return self.best_theta.copy()

    def _consider(self, theta: np.ndarray, J: float, iteration: int) -> None:
        """An evaluated policy theta (D,) with J on its iteration's draw: the best so far?"""
        if J > self.best_J:
            self.best_J, self.best_theta, self.best_iteration = float(J), theta.copy(), iteration

    def _offer(self, theta: np.ndarray, J: float, iteration: int) -> None:
        """The iteration's best policy theta (D,): a candidate of `final: select`."""
        self.candidates.offer(theta, J, iteration)

    def progress(self) -> dict:
        """Summary of the last iteration: iteration, best J so far, mean and max J."""
        last = self.history_J[-1] if len(self.history_J) else np.zeros(0)
        return {'iteration': self.iteration, 'T': self.cfg.T, 'optimizer': self.kind,
                'best_J': float(self.best_J) if np.isfinite(self.best_J) else None,
                'best_iteration': self.best_iteration,
                'mean_J': float(last.mean()) if last.size else None,
                'max_J': float(last.max()) if last.size else None,
                'mu_J': float(self.history_mean_J[-1]) if len(self.history_mean_J) and
                np.isfinite(self.history_mean_J[-1]) else None}

    # -- state round trip (npz-able arrays only)
    def state_dict(self) -> dict[str, np.ndarray]:
        return {'kind': np.array(self.kind), 'config': np.array(self.cfg.to_json()),
                'theta0': self.theta0, 'iteration': np.array(self.iteration),
                'best_theta': self.best_theta, 'best_J': np.array(self.best_J),
                'best_iteration': np.array(self.best_iteration), 'history_J': self.history_J,
                'history_mean_J': self.history_mean_J, 'iteration_s': self.iteration_s,
                **self.candidates.state_dict(self.dim)}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        if str(state['kind']) != self.kind:
            raise ValueError(f"state of a {str(state['kind'])!r} search, not {self.kind!r}")
        if not CEPSConfig.from_json(str(state['config'])).same_search(self.cfg):
            raise ValueError("state was saved with a different configuration")
        if not np.array_equal(state['theta0'], self.theta0):
            raise ValueError("state was saved from a different starting policy theta0")
        self.iteration = int(state['iteration'])
        self.best_theta = np.array(state['best_theta'], dtype=np.float64)
        self.best_J = float(state['best_J'])
        self.best_iteration = int(state['best_iteration'])
        self.history_J = np.array(state['history_J'], dtype=np.float64).reshape(-1, self.width)
        self.history_mean_J = np.array(state['history_mean_J'], dtype=np.float64).ravel()
        t = np.array(state.get('iteration_s', []), dtype=np.float64).ravel()[:self.iteration]
        self.iteration_s = np.concatenate([np.full(self.iteration - t.size, np.nan), t])
        self.candidates.load_state(state)
        self._pending = None


class _SampleSearch(_SearchBase):
    """An evolution strategy: each iteration samples N parameter vectors by the seed trick,
    is told their J and updates its distribution (_update)."""

    def ask(self) -> Generation:
        """The generation of the current iteration (the same object until tell)."""
        if self.stop():
            raise RuntimeError("the search is finished (T iterations, or patience run out)")
        if self._pending is None:
            seeds, self.noise_seed = iteration_seeds(self.cfg.seed, self.iteration, self.cfg.N)
            if self.cfg.eval_mean:
                seeds = np.append(seeds, -1)
            mu, sigma = self._mean_sigma()
            self._pending = Generation(self.iteration, self.cfg.M, seeds, mu, sigma)
        return self._pending

    def tell(self, J: np.ndarray) -> None:
        """Performance of each variant of ask()'s generation, (gen.N,) = the N samples
        (then the mean if eval_mean), higher is better."""
        gen = self.ask()
        J = np.asarray(J, dtype=np.float64).ravel()
        if J.shape != (gen.N,) or not np.all(np.isfinite(J)):
            raise ValueError(f"tell needs {gen.N} finite values, got shape {J.shape}")
        N = self.width
        b = int(np.argmax(J))
        theta_b = gen.theta(b)
        self._consider(theta_b, float(J[b]), gen.iteration)
        self._offer(theta_b, float(J[b]), gen.iteration)
        self._update(gen, J[:N])
        self.history_J = np.vstack([self.history_J, J[None, :N]])
        self.history_mean_J = np.append(self.history_mean_J, J[N] if gen.N > N else np.nan)
        self.iteration += 1
        self._pending = None

    @abstractmethod
    def _update(self, gen: Generation, J: np.ndarray) -> None:
        """Update the distribution from the J (N,) of the generation's N samples (rebuilt
        from it as needed: gen.thetas(indices) (K, D))."""


class CEPS(_SampleSearch):
    """Cross-Entropy Policy Search, Algorithm 1: mu <- mean(S_rho),
    sigma^2 <- spread(S_rho) + sigma_bar^2."""

    kind = 'ceps'

    def __init__(self, cfg: CEPSConfig, theta0: np.ndarray):
        super().__init__(cfg, theta0)
        self.mu = self.theta0.copy()
        self.sigma = np.array([np.sqrt(cfg.sigma0_sq)])

    def _mean_sigma(self):
        return self.mu, self.sigma

    def _update(self, gen, J):
        # only the elites are rebuilt (the paper's 1 of 100: at D = 222k, 0.4 s less per
        # iteration in the ceps node, which the workers wait for)
        elite = gen.thetas(np.argsort(-J, kind='stable')[:self.cfg.n_elite])
        self.mu = elite.mean(axis=0)
        if len(elite) == 1:  # std of one sample is 0: sigma^2 = sigma_bar^2, kept scalar
            self.sigma = np.array([np.sqrt(self.cfg.sigma_bar_sq)])
        else:
            spread = elite.std(axis=0)
            if self.cfg.elite_spread == 'var':
                spread = spread ** 2
            self.sigma = np.sqrt(spread + self.cfg.sigma_bar_sq)

    def state_dict(self):
        return {**super().state_dict(), 'mu': self.mu, 'sigma': self.sigma}

    def load_state(self, state):
        super().load_state(state)
        self.mu = np.array(state['mu'], dtype=np.float64)
        self.sigma = np.array(state['sigma'], dtype=np.float64)


class SepCMA(_SampleSearch):
    """Separable CMA-ES (`cma` with CMA_diagonal=True, popsize N), sampled by the seed trick.

    The samples theta_i = m + sigma * sqrt(diag C) * eps(seed_i) are told to `cma` as they
    are (check_points=False) with f = -J. `cma` insists on an ask() before each tell; its
    own draws are discarded, so they never influence the search. Step size by CSA (the
    TPA rule that cma picks in large dimensions needs its own mirrored samples). The
    ask() asks for one point only: its draws are discarded, and with CSA and no mirrors
    tell() reads nothing of them (the same mean, sigma and variances as with a full
    population, bit for bit; at D = 230k, N = 100: tell 1.1 s instead of 2.1 s per
    iteration, and a replay 1.2 s per iteration instead of 2.25 s)."""

    kind = 'sep_cma'

    def __init__(self, cfg: CEPSConfig, theta0: np.ndarray):
        super().__init__(cfg, theta0)
        import cma
        self.es = cma.CMAEvolutionStrategy(self.theta0, float(np.sqrt(cfg.sigma0_sq)), {
            'CMA_diagonal': True, 'popsize': cfg.N, 'seed': cfg.seed + 1, 'verbose': -9,
            'maxiter': cfg.T + 1, 'tolfun': 0, 'tolx': 0, 'tolfunhist': 0,
            'tolstagnation': 10 ** 9, 'CMA_mirrors': 0,
            # CSA step size: TPA (cma's default in large D) assumes its own mirrored pair
            'AdaptSigma': cma.sigma_adaptation.CMAAdaptSigmaCSA})

    def _mean_sigma(self):
        return np.array(self.es.mean, dtype=np.float64), np.asarray(self.es.stds, dtype=np.float64)

    def _update(self, gen, J):
        """J (N,): the performance of the samples X = sample_matrix(gen) (N, D)."""
        X = sample_matrix(gen)[:len(J)]
        state = np.random.get_state()  # cma's ask() draws from numpy's global RNG: restore it
        try:
            self.es.ask(1)
        finally:
            np.random.set_state(state)
        self.es.tell(X, -J, check_points=False)

    def load_state(self, state):
        hist = np.array(state['history_J'], dtype=np.float64).reshape(-1, self.cfg.N)
        self.__init__(self.cfg, self.theta0)
        for J in hist:  # replay: the samples are functions of (state, seeds) only
            super().tell(np.append(J, [0.0] * int(self.cfg.eval_mean)))
        super().load_state(state)


def make_optimizer(cfg: CEPSConfig, theta0: np.ndarray, model=None) -> _SearchBase:
    """The optimiser named by cfg.optimizer, starting from theta0 (D,); model: the XCSF
    population theta0 belongs to (the gradient optimiser's distill rule needs it)."""
    cfg.validate()
    if cfg.optimizer == 'gradient':
        from .gradient_search import GradientAscent
        return GradientAscent(cfg, theta0, model)
    return {'ceps': CEPS, 'sep_cma': SepCMA}[cfg.optimizer](cfg, theta0)

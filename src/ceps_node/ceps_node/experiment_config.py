"""Configuration of the experiment: one ROS parameter YAML for every node plus the pipeline.

The file is an ordinary ROS 2 parameter file: each node reads its own section
(`/**/arm_sim`, `/**/qops`, `/**/xcsf_policy`, `/**/ceps`) through `--params-file`; the
`experiment` section holds the pipeline's own settings (ExperimentConfig). Stage outputs
are cached under results/<name>/cache/ by a hash of exactly the settings they depend on.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
from dataclasses import dataclass
from pathlib import Path

import yaml
from arm_sim_node.param_table import as_declared, check_value

from .faults import KILL_FORMAT, parse_kill

NODE_SECTIONS = ('arm_sim', 'qops', 'xcsf_policy', 'ceps')
NODE_PACKAGES = {'arm_sim': 'arm_sim_node', 'qops': 'qops_node',
                 'xcsf_policy': 'xcsf_policy_node', 'ceps': 'ceps_node'}


def node_parameters(section: str) -> dict:
    """The parameter table (name -> arm_sim_node.param_table.Spec) of a node section."""
    return importlib.import_module(f'{NODE_PACKAGES[section]}.params').PARAMS


@dataclass(frozen=True)
class ExperimentConfig:
    """Settings of the pipeline itself (section `experiment` of the YAML)."""

    name: str = 'default'
    """Output directory results/<name>/."""
    workers: int = 2
    """Evaluation workers (arm_sim + xcsf_policy pairs, namespaces /w0 ...) for CEPS."""
    remote_workers: tuple = ()
    """Namespaces of workers started on other hosts (ceps_node worker.launch.py, population
    from /ceps/population): the CEPS stage uses them beside /w0 ... (one that is not up
    joins when it comes up; see the ceps_node README, Workers on another machine)."""
    learning_seed: int = 0
    """Seed of the 100 learning targets."""
    demo_seed: int = 0
    """Noise seed of the QOPS demonstration episodes."""
    demo_noise_std: float | None = None
    """Noise (std) of the learning demonstrations' episodes; None: arm_sim's noise_std.
    Above it (e.g. 0.2) the demonstrations explore off the nominal paths (DART-style)."""
    demo_repeats: int = 1
    """Executions of each learning target's plan (qops record_repeats)."""
    eval_seed: int = 7
    """Noise seed of the evaluation episodes of the XCSF policies (test targets)."""
    eval_repeats: int = 10
    """Noise draws of every evaluation episode: Table 1 is the first (one episode per
    target, as the paper); report.json's noise_averaged holds the mean over all of them."""
    run_ceps: bool = True
    """Run the CEPS stage (False: stop after the XCSF policy's evaluation)."""
    figure_targets: int = 12
    """Test targets whose trajectories are drawn in Fig. 5."""
    stage_timeout_s: float = 3600.0
    """A stage that takes longer fails [s]."""
    seeds: int | list = 1
    """XCSF training seeds of report.json's over_seeds: K (the config's train_seed and K - 1
    more pools, train_seed + i * max(train_candidates, train_runs), so that no two pools share
    a run) or the list of train_seed values (its first must be the config's). 1: no
    over_seeds. The training-dependent stages (XCSF training, evaluation, policy search) are
    repeated per seed; the demonstrations are the same unless seeds_demos."""
    ceps_seeds: int = 0
    """How many of the seeds (the first ones) also run the policy search; 0: all of them."""
    seeds_demos: bool = False
    """Seed i also records its own learning demonstrations, with demo_seed + i."""

    def seed_list(self, train_seed: int, pool: int) -> list[int]:
        """The XCSF training seeds: train_seed first (pool: runs per training)."""
        if isinstance(self.seeds, list):
            return [int(s) for s in self.seeds]
        return [train_seed + i * pool for i in range(int(self.seeds))]
    respawn_limit: int = 3
    """During the CEPS stage a worker process (/wN/arm_sim, /wN/xcsf_policy) or the ceps
    node that dies is started again, at most this often each (0: a death ends the run)."""
    respawn_delay_s: float = 1.0
    """Wait before a dead node is started again [s]."""
    kill: str = ''
    """Fault injection (tests), off when empty: 'NODE@K[+S]' kills NODE (/wN/arm_sim,
    /wN/xcsf_policy or /ceps) with SIGKILL during search iteration K (ceps_node.faults)."""
    # correction stage (DAgger): meanings and ranges in correction_params.DAGGER_PARAMS
    dagger_rounds: int = 0
    dagger_targets: int = 60
    dagger_states: int = 360
    dagger_budget: int = 100000
    dagger_iterations: int = 50000
    dagger_val_targets: int = 100
    dagger_seed: int = 0
    wide_demos: bool = True
    wide_learning_repeats: int = 1
    dagger_tune: bool = False
    wide_tune: bool = False

    def validate(self) -> None:
        if not self.name or '/' in self.name or self.name.startswith('.'):
            raise ValueError(f"experiment.name must be a plain directory name, got {self.name!r}")
        if not 1 <= self.workers <= 16:
            raise ValueError(f"experiment.workers must be in [1, 16], got {self.workers}")
        rw = self.remote_workers
        if not (isinstance(rw, (list, tuple)) and all(isinstance(w, str) and w.strip('/')
                                                     and ' ' not in w for w in rw)):
            raise ValueError(f"experiment.remote_workers must be a list of namespaces, got {rw!r}")
        local = {f'/w{k}' for k in range(self.workers)}
        if local & {'/' + w.strip('/') for w in rw}:
            raise ValueError(f"experiment.remote_workers {list(rw)} repeat a local worker "
                             f"namespace ({sorted(local)})")
        if not 0 <= self.figure_targets <= 121:
            raise ValueError(f"experiment.figure_targets must be in [0, 121], got {self.figure_targets}")
        if self.demo_noise_std is not None and not 0.0 <= float(self.demo_noise_std) <= 1.0:
            raise ValueError(f"experiment.demo_noise_std must be in [0, 1], got {self.demo_noise_std}")
        if not 1 <= self.demo_repeats <= 100:
            raise ValueError(f"experiment.demo_repeats must be in [1, 100], got {self.demo_repeats}")
        if not 1 <= self.eval_repeats <= 100:
            raise ValueError(f"experiment.eval_repeats must be in [1, 100], got {self.eval_repeats}")
        if self.stage_timeout_s <= 0:
            raise ValueError("experiment.stage_timeout_s must be > 0")
        seeds = self.seeds
        if isinstance(seeds, bool) or not (
                (isinstance(seeds, int) and 1 <= seeds <= 100) or
                (isinstance(seeds, list) and 1 <= len(seeds) <= 100 and len(set(seeds)) == len(seeds)
                 and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds))):
            raise ValueError("experiment.seeds must be a count in [1, 100] or a list of distinct "
                             f"non-negative ints, got {seeds!r}")
        k = len(seeds) if isinstance(seeds, list) else seeds
        if isinstance(self.ceps_seeds, bool) or not isinstance(self.ceps_seeds, int) \
                or not 0 <= self.ceps_seeds <= k:
            raise ValueError(f"experiment.ceps_seeds must be in [0, {k}] (0: all seeds), "
                             f"got {self.ceps_seeds!r}")
        if not isinstance(self.seeds_demos, bool):
            raise ValueError(f"experiment.seeds_demos must be true or false, got {self.seeds_demos!r}")
        if not 0 <= self.respawn_limit <= 100:
            raise ValueError(f"experiment.respawn_limit must be in [0, 100], got {self.respawn_limit}")
        if not 0.0 <= self.respawn_delay_s <= 600.0:
            raise ValueError(f"experiment.respawn_delay_s must be in [0, 600], got {self.respawn_delay_s}")
        if not isinstance(self.kill, str):
            raise ValueError(f"experiment.kill must be text ({KILL_FORMAT}), got {self.kill!r}")
        from .correction_params import check_dagger
        check_dagger(self.__dict__)


@dataclass(frozen=True)
class Config:
    """The parsed file: pipeline settings and each node's ros__parameters."""

    path: Path
    experiment: ExperimentConfig
    nodes: dict
    overrides: tuple[str, ...] = ()
    """The `--set SECTION.KEY=VALUE` settings applied over the file."""
    raw: dict = dataclasses.field(default_factory=dict)
    """The file's sections with the overrides applied (what params_file() writes)."""
    coerced: bool = False
    """Whether a node value in raw was rewritten as declared (an int as a float)."""

    def node(self, name: str) -> dict:
        return dict(self.nodes.get(name, {}))

    def params_file(self, out: Path) -> Path:
        """The ROS parameter file the nodes read: the config itself, or with overrides, its
        sections with the overrides applied, written to out/config.yaml (removed otherwise,
        so that it always describes the last run)."""
        f = out / 'config.yaml'
        if not self.overrides and not self.coerced:
            f.unlink(missing_ok=True)
            return self.path
        out.mkdir(parents=True, exist_ok=True)
        how = f"with --set {' '.join(self.overrides)}" if self.overrides else \
            "with integers of double parameters written as floats"
        f.write_text(f"# {self.display_path} {how}\n" + yaml.safe_dump(self.raw, sort_keys=False))
        return f

    @property
    def display_path(self) -> str:
        """The config's path relative to the workspace root where it lies inside it (reports
        name no machine's absolute path), else its file name."""
        from .launcher import workspace_root
        try:
            return str(self.path.relative_to(workspace_root().resolve()))
        except (ValueError, FileNotFoundError):
            return self.path.name

    def key(self, stage: str, *parts) -> str:
        """Cache key of a stage: hash of the stage name and the settings it depends on."""
        blob = json.dumps([stage, *parts], sort_keys=True, default=str).encode()
        return f"{stage}-{hashlib.sha1(blob).hexdigest()[:12]}"


def apply_overrides(raw: dict, overrides: tuple[str, ...] | list[str]) -> dict:
    """raw sections with `SECTION.KEY=VALUE` overrides set (VALUE read as YAML: 40, 1.0e-5,
    true, sep_cma); a section missing from the file is added. ValueError on a malformed one.
    raw's sections are mappings with a ros__parameters mapping (load_config checks); they
    are copied, not changed."""
    raw = {k: {**v, 'ros__parameters': dict(v['ros__parameters'])} for k, v in raw.items()}
    for item in overrides:
        where, eq, value = item.partition('=')
        section, dot, key = where.partition('.')
        if not (eq and dot and section and key):
            raise ValueError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. ceps.T=40")
        if section not in ('experiment',) + NODE_SECTIONS:
            raise ValueError(f"--set {item!r}: unknown section {section!r} (expected "
                             f"experiment or one of {NODE_SECTIONS})")
        try:
            parsed = yaml.safe_load(value) if value.strip() else ''
        except yaml.YAMLError as e:
            raise ValueError(f"--set {item!r}: value is not valid YAML: {e}") from e
        if section != 'experiment':
            table = node_parameters(section)
            if key not in table:
                raise ValueError(f"--set {item!r}: {section} has no parameter {key!r} "
                                 f"(it has {sorted(table)})")
            why = check_value(table[key], parsed)
            if why and isinstance(table[key].default, float) and isinstance(parsed, str):
                why += " (YAML reads 1e-5 as text: write 1.0e-5)"
            if why:
                raise ValueError(f"--set {item!r}: {section}.{key} {why}")
        keys = [k for k in raw if str(k).split('/')[-1] == section]
        name = keys[0] if keys else (section if section == 'experiment' else f'/**/{section}')
        sec = raw.setdefault(name, {'ros__parameters': {}})
        sec['ros__parameters'][key] = parsed
    return raw


def check_node(section: str, params: dict, path: Path) -> bool:
    """Check a node section's values against its table (ValueError with the reason) and
    write them as declared (an int of a double parameter as a float: rclpy would refuse it
    and the node run with its default), in place; True if a value was rewritten."""
    table, coerced = node_parameters(section), False
    for name, v in params.items():
        if name in table:
            if (why := check_value(table[name], v)):
                raise ValueError(f"{path}: {section}.{name} {why}")
            params[name] = as_declared(table[name], v)
            coerced |= type(params[name]) is not type(v)
    return coerced


def load_config(path: str | Path, name: str | None = None,
                overrides: tuple[str, ...] | list[str] = ()) -> Config:
    """Parse and validate a config file, with `SECTION.KEY=VALUE` overrides applied over it;
    raises ValueError with the reason."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"config file {path} not found")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}") from e
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a mapping of node sections")
    for key, sec in raw.items():
        if not (isinstance(sec, dict) and isinstance(sec.get('ros__parameters'), dict)):
            raise ValueError(f"{path}: section {key!r} has no ros__parameters mapping")
    overrides = tuple(overrides)
    raw = apply_overrides(raw, overrides)
    nodes, exp, coerced = {}, {}, False
    for key, sec in raw.items():
        short = str(key).split('/')[-1]
        params = sec['ros__parameters']
        if short == 'experiment':
            exp = params
        elif short in NODE_SECTIONS:
            coerced |= check_node(short, params, path)
            nodes[short] = params
        else:
            raise ValueError(f"{path}: unknown section {key!r} (expected experiment or one of "
                             f"{NODE_SECTIONS})")
    fields = {f.name for f in dataclasses.fields(ExperimentConfig)}
    unknown = set(exp) - fields
    if unknown:
        raise ValueError(f"{path}: unknown experiment settings {sorted(unknown)}")
    if name:
        exp = {**exp, 'name': name}
    cfg = ExperimentConfig(**exp)
    cfg.validate()
    parse_kill(cfg.kill, cfg.workers, int(nodes.get('ceps', {}).get('T', 40)))
    return Config(path.resolve(), cfg, nodes, overrides, raw, coerced)

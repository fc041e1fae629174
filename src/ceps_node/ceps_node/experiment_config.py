"""Configuration of the experiment: one ROS parameter YAML for every node plus the pipeline.

The file is an ordinary ROS 2 parameter file: each node reads its own section
(`/**/arm_sim`, `/**/qops`, `/**/xcsf_policy`, `/**/ceps`) through `--params-file`; the
`experiment` section holds the pipeline's own settings (ExperimentConfig). Stage outputs
are cached under results/<name>/cache/ by a hash of exactly the settings they depend on.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import yaml

NODE_SECTIONS = ('arm_sim', 'qops', 'xcsf_policy', 'ceps')


@dataclass(frozen=True)
class ExperimentConfig:
    """Settings of the pipeline itself (section `experiment` of the YAML)."""

    name: str = 'default'
    """Output directory results/<name>/."""
    workers: int = 2
    """Evaluation workers (arm_sim + xcsf_policy pairs, namespaces /w0 ...) for CEPS."""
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

    def validate(self) -> None:
        if not self.name or '/' in self.name or self.name.startswith('.'):
            raise ValueError(f"experiment.name must be a plain directory name, got {self.name!r}")
        if not 1 <= self.workers <= 16:
            raise ValueError(f"experiment.workers must be in [1, 16], got {self.workers}")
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


@dataclass(frozen=True)
class Config:
    """The parsed file: pipeline settings and each node's ros__parameters."""

    path: Path
    experiment: ExperimentConfig
    nodes: dict

    def node(self, name: str) -> dict:
        return dict(self.nodes.get(name, {}))

    def key(self, stage: str, *parts) -> str:
        """Cache key of a stage: hash of the stage name and the settings it depends on."""
        blob = json.dumps([stage, *parts], sort_keys=True, default=str).encode()
        return f"{stage}-{hashlib.sha1(blob).hexdigest()[:12]}"


def load_config(path: str | Path, name: str | None = None) -> Config:
    """Parse and validate a config file; raises ValueError with the reason."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"config file {path} not found")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}") from e
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a mapping of node sections")
    nodes, exp = {}, {}
    for key, sec in raw.items():
        short = str(key).split('/')[-1]
        params = (sec or {}).get('ros__parameters') if isinstance(sec, dict) else None
        if not isinstance(params, dict):
            raise ValueError(f"{path}: section {key!r} has no ros__parameters mapping")
        if short == 'experiment':
            exp = params
        elif short in NODE_SECTIONS:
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
    return Config(path.resolve(), cfg, nodes)

"""qops parameters: the table, the validator and the shipped YAML agree."""
from pathlib import Path

import yaml

from qops_node.params import PARAMS, settings_from, validate

ROOT = Path(__file__).resolve().parents[3]


def test_defaults_valid_and_yaml_complete():
    assert validate({k: s.default for k, s in PARAMS.items()}) == {}
    cfg = yaml.safe_load((ROOT / 'ros_ws/config/qops.yaml').read_text())['qops']['ros__parameters']
    assert set(cfg) == set(PARAMS)
    assert validate(cfg) == {}
    assert settings_from(cfg).durations == tuple(cfg['durations'])


def test_bad_values_rejected_with_reasons():
    ok = {k: s.default for k, s in PARAMS.items()}
    for name, bad in [('durations', [0]), ('durations', []), ('w_pos', -1.0), ('sim_mode', 'fast'),
                      ('target_set', 'all'), ('targets_xy', [0.1]), ('max_iter', 0),
                      ('start_active', 1), ('aim_radius', 0.02), ('replan_durations', [1.5])]:
        err = validate({**ok, name: bad}, only=[name])
        assert err, (name, bad)

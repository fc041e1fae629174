"""Population files: a versioned, documented .npz (numpy arrays only, loaded with
allow_pickle=False).

Keys (S = macro-classifiers, n inputs, m outputs):
- `format`: the string FORMAT; `version`: int array [VERSION];
- `config`: JSON of XCSFConfig.as_dict(); `shape`: int array [n, m];
- `meta`: int array [S, micro, iterations];
- every field of population.FLOAT_FIELDS and INT_FIELDS, rows [0, S): center (S, n),
  stretch (S, n), angles (S, n(n-1)/2), inv (S, n, n), fwd (S, n, n), hw (S, n),
  W (S, n+1, m), P (S, n+1, n+1), err, fit, setsize (S,), num, exp, stamp (S,) int;
- since version 2, optionally the policy's demonstration support (support.py):
  `support_points` (P, n), `support_radius` [r], `support_lead` int [g].
Version 1 files (no support) are read as they were. A truncated, foreign or inconsistent file raises ValueError; load(save(x)) predicts
identically (all derived matrices are stored, not recomputed).
"""
from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from .config import XCSFConfig
from .population import FLOAT_FIELDS, INT_FIELDS, Population
from .support import Support
from .xcsf import XCSF

FORMAT = 'xcsf_policy_node.population'
VERSION = 2
READABLE = (1, 2)


def save(model: XCSF, path: str | os.PathLike) -> Path:
    """Write the model to path (.npz appended if missing) atomically; returns the path."""
    path = Path(path)
    if path.suffix != '.npz':
        path = path.with_name(path.name + '.npz')
    d = model.pop.state_dict()
    arrays = {f: d[f] for f in FLOAT_FIELDS + INT_FIELDS}
    if model.support is not None:
        arrays.update(support_points=model.support.points,
                      support_radius=np.array([model.support.radius]),
                      support_lead=np.array([model.support.lead]))
    buf = io.BytesIO()
    np.savez(buf, format=np.array(FORMAT), version=np.array([VERSION]),
             config=np.array(json.dumps(model.config.as_dict())),
             shape=np.array([model.n_in, model.n_out]), meta=d['meta'], **arrays)
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
    return path


def load(path: str | os.PathLike, n_in: int | None = None, n_out: int | None = None) -> XCSF:
    """Read a population file; n_in / n_out, if given, must match. FileNotFoundError if the
    file is missing, ValueError if it is truncated, foreign or inconsistent."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no population file {path}")
    return _parse(path, path, n_in, n_out)


def from_bytes(data: bytes, origin: str = 'population bytes', n_in: int | None = None,
               n_out: int | None = None) -> XCSF:
    """A population from the bytes of a population file (e.g. received on a topic); the
    same checks as load(), errors named after origin."""
    return _parse(io.BytesIO(bytes(data)), origin, n_in, n_out)


def _parse(src, path, n_in: int | None, n_out: int | None) -> XCSF:
    try:
        with np.load(src, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as e:
        raise ValueError(f"{path}: not a readable .npz population file ({e})") from e
    except (AttributeError, TypeError) as e:   # np.load of a .npy returns a bare array
        raise ValueError(f"{path}: not a readable .npz population file ({e})") from e
    if 'format' not in data or str(data['format']) != FORMAT:
        raise ValueError(f"{path}: not an XCSF population file (format key missing or foreign)")
    if int(data['version'][0]) not in READABLE:
        raise ValueError(f"{path}: population file version {int(data['version'][0])}, "
                         f"this reader knows {list(READABLE)}")
    missing = {'config', 'shape', 'meta', *FLOAT_FIELDS, *INT_FIELDS} - set(data)
    if missing:
        raise ValueError(f"{path}: population file lacks {sorted(missing)}")
    try:
        config = XCSFConfig.from_dict(json.loads(str(data['config'])))
    except (ValueError, TypeError) as e:
        raise ValueError(f"{path}: bad config in population file ({e})") from e
    fn_in, fn_out = (int(v) for v in data['shape'])
    if (n_in is not None and fn_in != n_in) or (n_out is not None and fn_out != n_out):
        raise ValueError(f"{path}: population maps {fn_in} -> {fn_out}, expected {n_in} -> {n_out}")
    model = XCSF(fn_in, fn_out, config)
    try:
        model.pop = Population.from_state(data, config.max_size)
    except (ValueError, IndexError) as e:
        raise ValueError(f"{path}: inconsistent population ({e})") from e
    s = model.pop.size
    if not all(np.all(np.isfinite(model.pop.view(f))) for f in FLOAT_FIELDS) or \
            np.any(model.pop.view('stretch') <= 0) or model.pop.micro > config.max_size:
        raise ValueError(f"{path}: population has non-finite values, bad stretches or "
                         f"more than N = {config.max_size} micro-classifiers ({s} rows)")
    if 'support_points' in data:
        try:
            model.support = Support(data['support_points'], float(data['support_radius'][0]),
                                    int(data['support_lead'][0]))
        except (KeyError, IndexError, ValueError, TypeError) as e:
            raise ValueError(f"{path}: bad support in population file ({e})") from e
        if model.support.n_in != fn_in:
            raise ValueError(f"{path}: support of {model.support.n_in} inputs for a "
                             f"population of {fn_in}")
    return model

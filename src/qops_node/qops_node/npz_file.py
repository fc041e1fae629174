"""Versioned .npz files of the qops package (demonstrations, plans, labels): one writer, one
reader. No pickle; written atomically (temporary file + rename); a reader says why a file is
not one of its kind (ValueError) and lets a missing file raise FileNotFoundError."""
from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np


def write_npz(path: str | Path, schema: str, version: int, metadata: dict, **arrays) -> Path:
    """Write arrays with `schema`, `schema_version` and `metadata` (JSON) as a compressed
    .npz, atomically; returns the path."""
    path = Path(path)
    tmp = path.with_name(path.name + '.tmp')
    with open(tmp, 'wb') as f:
        np.savez_compressed(f, schema=np.array(schema), schema_version=np.array(version),
                            metadata=np.array(json.dumps(metadata, sort_keys=True)), **arrays)
    os.replace(tmp, path)
    return path


def read_npz(path: str | Path, schema: str, version: int, what: str) -> dict:
    """Every array of a `schema` v`version` file, 'metadata' parsed from JSON. ValueError
    naming `what` (e.g. 'demonstrations') for an unreadable, foreign or other-version file."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise ValueError("not an .npz archive")
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except ValueError as e:
        raise ValueError(f"{path}: not a readable {what} file ({e})") from e
    except (zipfile.BadZipFile, EOFError, OSError, KeyError) as e:
        raise ValueError(f"{path}: not a readable {what} file: truncated or corrupted archive "
                         f"({type(e).__name__}: {e})") from e
    if 'schema' not in data or str(data['schema']) != schema:
        raise ValueError(f"{path}: foreign file (schema {data.get('schema')!r}, expected {schema!r})")
    ver = data.get('schema_version')
    if ver is None or int(ver) != version:
        raise ValueError(f"{path}: schema version {ver}, this reader supports {version}")
    try:
        data['metadata'] = json.loads(str(data['metadata'])) if 'metadata' in data else {}
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: metadata is not JSON ({e})") from e
    return data

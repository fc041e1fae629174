"""Where a result was made: the machine (CPU model, widest SIMD, cores) and the commit.

Figures and the last bits of results differ between machines (AVX2 and AVX-512 round
differently, and through XCSF's learning a rounding difference grows into another policy),
so every report and bench file records both.
"""
from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from pathlib import Path


def machine() -> dict:
    """{'cpu', 'simd', 'cores', 'python', 'platform', 'date'} of this machine."""
    out = {'python': sys.version.split()[0], 'platform': platform.platform(),
           'date': time.strftime('%Y-%m-%d %H:%M:%S'), 'cpu': platform.processor()}
    try:
        info = Path('/proc/cpuinfo').read_text()
    except OSError:
        return out
    lines = info.splitlines()
    out['cpu'] = next((ln.split(':', 1)[1].strip() for ln in lines
                       if ln.startswith('model name')), out['cpu'])
    flags = next((ln.split(':', 1)[1].split() for ln in lines if ln.startswith('flags')), [])
    out['simd'] = next((f for f in ('avx512f', 'avx2', 'avx', 'sse4_2') if f in flags), 'unknown')
    out['cores'] = len(os.sched_getaffinity(0))
    return out


def commit(repo: Path | None = None) -> dict:
    """{'sha', 'dirty'} of the git checkout holding this package (None where git is missing
    or this is no checkout); 'dirty' is True when tracked files other than results/ (which a
    run writes) differ from the commit."""
    where = str(repo or Path(__file__).resolve().parent)
    try:
        sha = subprocess.run(['git', '-C', where, 'rev-parse', 'HEAD'], capture_output=True,
                             text=True, timeout=10)
        if sha.returncode != 0:
            return {'sha': None, 'dirty': None}
        dirty = subprocess.run(['git', '-C', where, 'status', '--porcelain', '--untracked-files=no',
                                '--', ':/', ':!/results'], capture_output=True, text=True, timeout=10)
        return {'sha': sha.stdout.strip(), 'dirty': bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return {'sha': None, 'dirty': None}

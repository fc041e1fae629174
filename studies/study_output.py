"""What every study writes beside its numbers: the command that made its table, its time
and the machine (figures differ between machines: ceps_node.provenance)."""
from __future__ import annotations

from pathlib import Path


def write_table(out: Path, lines: list[str], command: str, seconds: float, mc: dict) -> Path:
    """Write OUT/table.md: lines, then `command` (s; CPU, SIMD, cores); returns its path."""
    path = Path(out) / 'table.md'
    tail = f"`{command}` ({seconds:.0f} s; {mc['cpu']}, {mc['simd']}, {mc['cores']} cores)."
    path.write_text('\n'.join(list(lines) + ['', tail]) + '\n')
    return path

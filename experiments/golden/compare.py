"""Compare two captures of ``capture.sh``: prints ``identical`` or what differs.

JSON files are compared exactly except timing keys (wall and step times, the
machine); keys present only in the second (new) capture are reported as ``ADDED``,
not as differences — a contract may gain keys, never lose or change one. Every
other file (CSV, generated C, Makefiles) is compared byte for byte.

Usage::

    python experiments/golden/compare.py BEFORE_DIR AFTER_DIR
"""

from __future__ import annotations

import filecmp
import json
import sys
from pathlib import Path

IGNORED = {"wall_time_s", "solve_time_ms", "machine", "build_time_s", "cold_solve_ms"}
SKIPPED_SUFFIXES = (".txt", ".o", ".so")


def strip(document):
    """``document`` without timing keys (any key containing ``time`` or in IGNORED)."""
    if isinstance(document, dict):
        return {k: strip(v) for k, v in document.items()
                if k not in IGNORED and "time" not in k}
    if isinstance(document, list):
        return [strip(v) for v in document]
    return document


def added(old, new, path: str = ""):
    """Paths of the keys only in ``new``; None when the two differ otherwise."""
    if isinstance(old, dict) and isinstance(new, dict):
        if not set(old) <= set(new):
            return None
        out = [f"{path}/{k}" for k in new if k not in old]
        for k in old:
            sub = added(old[k], new[k], f"{path}/{k}")
            if sub is None:
                return None
            out += sub
        return out
    if isinstance(old, list) and isinstance(new, list):
        if len(old) != len(new):
            return None
        out = []
        for i, (x, y) in enumerate(zip(old, new, strict=True)):
            sub = added(x, y, f"{path}[{i}]")
            if sub is None:
                return None
            out += sub
        return out
    return [] if old == new else None


def main(argv=None) -> int:
    """Compare the two directories; exit status 1 when they differ."""
    before, after = map(Path, (argv or sys.argv[1:])[:2])
    bad = 0
    for old in sorted(before.rglob("*")):
        if old.is_dir() or old.suffix in SKIPPED_SUFFIXES:
            continue
        new = after / old.relative_to(before)
        name = old.relative_to(before)
        if not new.exists():
            print("MISSING", name)
            bad += 1
        elif old.suffix == ".json":
            a, b = strip(json.loads(old.read_text())), strip(json.loads(new.read_text()))
            if a != b:
                keys = added(a, b)
                if keys is None:
                    print("DIFF", name)
                    bad += 1
                else:
                    print("ADDED", name, " ".join(sorted(set(keys)))[:2000])
        elif not filecmp.cmp(old, new, shallow=False):
            print("DIFF", name)
            bad += 1
    print("identical" if not bad else f"{bad} differences")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())

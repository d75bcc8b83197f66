#!/usr/bin/env python3
"""Compares two `astrocal solve --json` outputs: the same keys everywhere, numbers equal to a relative tolerance.

Issue 13's refactoring promise ("no behaviour change"): run the golden sessions through the old and the new
build and compare. Timing fields (summary.time_s, and summary.message, which held milliseconds before) are left out.

  compare_solve_json.py BEFORE.json[.gz] AFTER.json[.gz] [--rtol 1e-12] [--atol 0]
"""
import argparse
import gzip
import json
import math
import sys

SKIP = {("summary", "time_s"), ("summary", "message"), ("paper", "summary")}
# Keys a later schema added (issue 26: schema_version and the header keys of a stored one)
# are allowed after; a key that is gone, or a value that changed, is a difference.


def compare(a, b, path, rtol, problems, worst, added, atol=0.0, keys_only=False):
    if len(path) >= 2 and tuple(path[-2:]) in SKIP:
        return
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) - set(b):
            problems.append(f"{'/'.join(path)}: keys gone: {sorted(set(a) - set(b))}")
        if set(b) - set(a):
            added.update("/".join(path + [k]) for k in set(b) - set(a))
        for k in set(a) & set(b):
            compare(a[k], b[k], path + [k], rtol, problems, worst, added, atol, keys_only)
    elif isinstance(a, list) and isinstance(b, list):
        if keys_only and tuple(path[-2:]) == ("summary", "cost_per_iteration_rad2"):
            return  # its length is the iteration count, a number
        if len(a) != len(b):
            problems.append(f"{'/'.join(path)}: {len(a)} items before, {len(b)} after")
        for i, (x, y) in enumerate(zip(a, b)):
            compare(x, y, path + [str(i)], rtol, problems, worst, added, atol, keys_only)
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) and keys_only:
        pass  # the shape only: a number is a number
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        scale = max(abs(a), abs(b))
        diff = abs(a - b)
        if scale > 0 and math.isfinite(scale):
            rel = diff / scale
            if rel > worst[0]:
                worst[0], worst[1] = rel, "/".join(path)
            if rel > rtol and diff > atol:
                problems.append(f"{'/'.join(path)}: {a!r} before, {b!r} after (relative {rel:.2e})")
    elif a != b:
        problems.append(f"{'/'.join(path)}: {a!r} before, {b!r} after")


def load(path):
    opener = gzip.open if path.endswith(".gz") else open
    with opener(path, "rt") as f:
        return json.load(f)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("before")
    p.add_argument("after")
    p.add_argument("--rtol", type=float, default=1e-12)
    p.add_argument("--atol", type=float, default=0.0, help="differences below this are equal whatever rtol says")
    p.add_argument("--keys-only", action="store_true",
                   help="compare the keys, the lists' lengths and the strings, not the numbers")
    args = p.parse_args()
    a, b = load(args.before), load(args.after)
    problems, worst, added = [], [0.0, ""], set()
    compare(a, b, [], args.rtol, problems, worst, added, args.atol, args.keys_only)
    for line in problems[:40]:
        print(line)
    # Keys added inside lists are counted once per path without the index.
    shown = sorted({"/".join(p for p in k.split("/") if not p.isdigit()) for k in added})
    print(f"{args.after}: {len(problems)} differences; largest relative difference {worst[0]:.2e} at {worst[1]}"
          + (f"; keys added: {', '.join(shown)}" if shown else ""))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())

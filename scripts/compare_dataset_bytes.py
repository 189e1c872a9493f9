"""Compare two dataset folders file by file, byte by byte (the refactor's "behaviour unchanged" check).

    python scripts/compare_dataset_bytes.py BASELINE_DATASET NEW_DATASET

Prints the files only in one folder, and for every file whose bytes differ: for JSON files the key paths
whose values differ (each with both values), for other files their sizes. Values under keys named in
``--timing-keys`` (default: the annotation timings, ``annotation_time_s`` and the statistics derived from
it) are reported separately as timing differences. `report.html` comes from `multilog report` (the demo runs
it after annotate), not from annotate: compare it after running that too. Exit status 0 when everything but
timing fields is identical, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

TIMING_KEYS = r"(annotation_time\w*|\w*_time_s|\w*_time_min|\w*seconds)"


def _json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None


def _diff(a, b, path: str, out: list) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            _diff(a.get(k, "<absent>"), b.get(k, "<absent>"), f"{path}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _diff(x, y, f"{path}[{i}]", out)
    elif a != b:
        out.append((path, a, b))


def _text_lines_diff(pa: Path, pb: Path, timing: re.Pattern) -> tuple[list, list]:
    """Differing lines of two text files: (timing-looking ones, others)."""
    la = pa.read_text(encoding="utf-8", errors="replace").splitlines()
    lb = pb.read_text(encoding="utf-8", errors="replace").splitlines()
    t, o = [], []
    for i in range(max(len(la), len(lb))):
        x = la[i] if i < len(la) else "<absent>"
        y = lb[i] if i < len(lb) else "<absent>"
        if x != y:
            (t if re.search(r"\b(time|seconds|ms|s/image|per image)\b", x + y, re.I) else o).append((i + 1, x, y))
    return t, o


def compare(a: Path, b: Path, timing_keys: str = TIMING_KEYS) -> dict:
    timing = re.compile(timing_keys)
    fa = {p.relative_to(a).as_posix() for p in a.rglob("*") if p.is_file()}
    fb = {p.relative_to(b).as_posix() for p in b.rglob("*") if p.is_file()}
    result = {"only_a": sorted(fa - fb), "only_b": sorted(fb - fa), "identical": 0, "timing_only": {},
              "different": {}}
    for rel in sorted(fa & fb):
        pa, pb = a / rel, b / rel
        ba, bb = pa.read_bytes(), pb.read_bytes()
        if ba == bb:
            result["identical"] += 1
            continue
        ja, jb = (_json(pa), _json(pb)) if rel.endswith(".json") else (None, None)
        if ja is not None and jb is not None:
            diffs: list = []
            _diff(ja, jb, "$", diffs)
            keys = [(p, x, y) for p, x, y in diffs if not timing.fullmatch(re.split(r"[.\[]", p)[-1].rstrip("]"))]
            tkeys = [(p, x, y) for p, x, y in diffs if (p, x, y) not in keys]
            if keys or not diffs:
                result["different"][rel] = keys or [("$", "bytes differ", "same values")]
            else:
                result["timing_only"][rel] = tkeys
        elif rel.endswith((".md", ".html", ".txt", ".csv")):
            t, o = _text_lines_diff(pa, pb, timing)
            (result["different"] if o else result["timing_only"])[rel] = o or t
        else:
            result["different"][rel] = [("$", f"{len(ba)} bytes", f"{len(bb)} bytes")]
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path, help="baseline dataset folder")
    ap.add_argument("b", type=Path, help="dataset folder to compare")
    ap.add_argument("--timing-keys", default=TIMING_KEYS, help="regex of JSON keys holding timings")
    ap.add_argument("--show", type=int, default=3, help="differences shown per file")
    args = ap.parse_args(argv)
    r = compare(args.a, args.b, args.timing_keys)
    print(f"{r['identical']} files identical; {len(r['timing_only'])} differ in timing fields only; "
          f"{len(r['different'])} differ otherwise; only in a: {len(r['only_a'])}, only in b: {len(r['only_b'])}")
    for rel in r["only_a"]:
        print(f"  only in a: {rel}")
    for rel in r["only_b"]:
        print(f"  only in b: {rel}")
    for title, group in (("timing only", r["timing_only"]), ("DIFFERENT", r["different"])):
        for rel, diffs in group.items():
            fields = sorted({str(d[0]).split("[")[0] if isinstance(d[0], str) else "line" for d in diffs})
            print(f"  {title}: {rel} ({len(diffs)} values; {', '.join(fields[:4])})")
            for d in diffs[:args.show]:
                print(f"      {d[0]}: {str(d[1])[:80]!s} -> {str(d[2])[:80]!s}")
    return 0 if not (r["different"] or r["only_a"] or r["only_b"]) else 1


if __name__ == "__main__":
    sys.exit(main())

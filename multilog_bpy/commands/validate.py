"""``multilog validate DATASET [--json]``: BOP rules and self-consistency; exit 2 on any violation."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("validate", help="check a BOP dataset folder; every violation one line, exit 2 if any")
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--json", action="store_true", help='print {"images", "instances", "violations"} as JSON')
    p.add_argument("--no-pixels", action="store_true", help="check files and JSON only, not mask contents")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..dataset.validate import validate_dataset
    from ..fileio import dumps_json

    res = validate_dataset(args.dataset, check_pixels=not args.no_pixels)
    if args.json:
        print(dumps_json(res), end="")
    else:
        for v in res["violations"]:
            print(v)
        n = len(res["violations"])
        print(f"{res['images']} images, {res['instances']} instances: "
              + (f"{n} violation(s)" if n else "OK"))
    return 2 if res["violations"] else 0

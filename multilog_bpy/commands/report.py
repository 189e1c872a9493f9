"""``multilog report DATASET --out report.html``: a self-contained HTML page to judge a dataset."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("report", help="write a self-contained HTML report of a dataset")
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--out", required=True, help="HTML file to write")
    p.add_argument("--frames", type=int, default=3, help="frames shown per camera (default 3)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..dataset.outdir import require_writable
    from ..dataset.report import write_report_html

    require_writable(args.out, what="report file")
    path = write_report_html(args.dataset, args.out, frames_per_camera=args.frames)
    print(f"report: {path}")
    return 0

"""``multilog synth STUDIO --out DIR [--size tiny|quick|demo|full] [--seed N] [--no-noise]``."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("synth", help="generate a synthetic recording (session folder + truth/) from a studio TOML")
    p.add_argument("studio", help="studio definition, e.g. scenes/demo_warehouse.toml")
    p.add_argument("--out", required=True, help="output session folder")
    p.add_argument("--size", default="tiny", help="tiny (tests, < 1 min), quick (make demo: 4 cameras, half "
                   "resolution), demo (8 cameras), full (benchmarks)")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same output)")
    p.add_argument("--no-noise", action="store_true", help="exact mocap (no noise, no dropouts) and exact clocks")
    p.add_argument("--samples", type=int, default=None, help="Cycles samples per pixel (default: the size's)")
    p.add_argument("--force", action="store_true", help="overwrite an existing session in --out")
    p.set_defaults(func=run)


def run(args) -> int:
    import logging

    from ..dataset.outdir import require_writable
    from ..synth import generate, load_studio

    spec = load_studio(args.studio)
    spec.size(args.size)  # fail early on an unknown size
    require_writable(args.out, folder=True, what="session folder")   # before any rendering

    def factory(scene, samples):
        from ..blender.synth_render import StudioRenderer

        return StudioRenderer(scene, samples=args.samples or samples, seed=args.seed)

    res = generate(spec, args.out, size=args.size, seed=args.seed, no_noise=args.no_noise,
                   renderer_factory=factory, overwrite=args.force,
                   progress=logging.getLogger().getEffectiveLevel() <= logging.INFO)
    n = res.n_images
    print(f"synth {spec.name!r} ({args.size}, seed {args.seed}): {len(res.cameras)} cameras, "
          f"{n.get('intrinsics', 0)} intrinsics + {n.get('board', 0)} board + {n.get('frames', 0)} frame images, "
          f"{res.n_masks} hand masks -> {res.root}")
    for msg in res.dropped:
        print(f"  note: {msg}")
    print(f"check it with: multilog session check {res.root}")
    return 0

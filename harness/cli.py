"""The comparison's command line (``python compare.py`` and the ``strawberry-compare`` console script).

Methods: scripted (privileged reference), classical (perceive-plan-pick), act, epact-l, epact-ee
(one per checkpoint found under ``--checkpoints``) and hybrid (classical for simple cases, EPACT
for clusters). Results, summary.json, report.md and plots go to ``--out``; a rerun resumes.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size must look like 128x96, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError("image size must be positive")
    return w, h


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Compare picking methods across occlusion states.")
    p.add_argument("--states", default="all", help="'all', a list '0,2,5' or a range '1-5'")
    p.add_argument("--methods", default=None,
                   help="comma-separated subset of scripted,classical,act,epact-l,epact-ee,hybrid (default: all available)")
    p.add_argument("--trials", type=int, default=10, help="trials per method and state (default 10, as in the paper)")
    p.add_argument("--seed", type=int, default=100_000, help="base seed of the (state, seed) list")
    p.add_argument("--cameras", choices=("wrist_up", "wrist_down", "both"), default=None,
                   help="only learned checkpoints trained on this camera set (default: every checkpoint)")
    p.add_argument("--checkpoints", default="checkpoints", help="folder searched for learned checkpoints")
    p.add_argument("--workers", type=int, default=2, help="parallel worker processes")
    p.add_argument("--out", default="results/compare", help="output folder (resumed if it exists)")
    p.add_argument("--image-size", type=_parse_size, default=None, help="camera resolution WxH (default: the sim's)")
    p.add_argument("--timeout", type=float, default=None, help="episode timeout in sim seconds (default: the sim's 20 s)")
    p.add_argument("--hybrid-threshold", type=float, default=None, help="occlusion score above which hybrid uses EPACT")
    p.add_argument("--no-pictures", action="store_true", help="skip the predicted-trajectory pictures")
    p.add_argument("--videos", action="store_true",
                   help="save every episode as an H.264 mp4 of both wrist views with the predicted path "
                        "(videos/, linked from report.md; needs PyAV, the interop extra)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def supports_videos() -> bool:
    """Whether the comparison's configuration carries the ``videos`` option (harness.compare)."""
    from harness.compare import CompareConfig

    return "videos" in {f.name for f in dataclasses.fields(CompareConfig)}


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    args = build_parser(prog).parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    from harness.compare import CompareConfig, run_comparison
    from sim.states import parse_states

    try:
        extra = {}
        if args.videos:
            if not supports_videos():
                raise ValueError("--videos needs the videos option of harness.compare.CompareConfig")
            from robot.video import require_av

            require_av()
            extra["videos"] = True
        states = tuple(parse_states(args.states))
        methods = tuple(m.strip() for m in args.methods.split(",") if m.strip()) if args.methods else None
        cfg = CompareConfig(states=states, methods=methods, trials=args.trials, seed=args.seed,
                            cameras=args.cameras, checkpoints=args.checkpoints, workers=args.workers,
                            out=args.out, image_width=args.image_size[0] if args.image_size else None,
                            image_height=args.image_size[1] if args.image_size else None,
                            timeout_s=args.timeout, hybrid_threshold=args.hybrid_threshold,
                            pictures=not args.no_pictures, **extra)
        paths = run_comparison(cfg)
    except (ValueError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"report: {paths['report']}")
    print(f"summary: {paths['summary']}")
    print((paths["report"]).read_text())
    return 0


def console_main() -> int:
    """Entry point of the ``strawberry-compare`` console script."""
    return main(prog="strawberry-compare")


if __name__ == "__main__":
    sys.exit(main())

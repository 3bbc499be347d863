"""``teeter simulate``: label a scene file with a physics engine, and with --noise judge it as the IPE."""

from __future__ import annotations

import argparse
import functools
import json
from typing import Any

from teeter.cli.common import Default, Subparsers, UsageError, given, load_scene_arg, positive
from teeter.cli.options import add_engine_flags


def add_parser(sub: Subparsers) -> None:
    """Add ``simulate`` and its arguments to the parent's subparsers ``sub``."""
    s = sub.add_parser(
        "simulate",
        help="label a scene file with a physics engine",
        description="Label a scene file with a physics engine (Bullet by default), and with --noise "
        "also judge it as the noisy-simulation observer (IPE).",
    )
    s.add_argument("scene", help="scene JSON file")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--label-only", action="store_true", help="stop as soon as a block is beyond tau")
    sim = functools.partial(Default, "physics.simulation", "simulate")
    add_engine_flags(s, sim("engine"), sim("early_exit"))
    s.add_argument("--noise", type=float, default=None, help="also judge as the IPE: noise sigma (m)")
    s.add_argument("--samples", type=positive("--samples"), default=None, help="IPE samples K (default 9)")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Label the scene file, and with --noise judge it as the IPE too."""
    from teeter.physics.simulation import simulate

    ipe = _ipe_params(args)
    scene = load_scene_arg(args.scene)
    result = simulate(scene, label_only=args.label_only, **given(args, "engine", "early_exit"))
    out = result.to_dict()
    if ipe is not None:
        from teeter.judge.baselines import ipe_judge

        judged = ipe_judge(scene, ipe, label_only=args.label_only)
        out.update(p_fall=judged.p_fall, frac_fall=judged.frac_fall, ipe=judged.to_dict())
    if args.json:
        print(json.dumps(out, allow_nan=False))
    else:
        verdict = "stable" if result.stable else f"unstable: blocks {result.moved} moved"
        print(f"{verdict} (max displacement {result.max_displacement:.4f} m)")
        if ipe is not None:
            print(
                f"IPE sigma={ipe.sigma:g} m, K={ipe.samples}: p_fall {out['p_fall']:.3f}, "
                f"expected fraction of blocks falling {out['frac_fall']:.3f}"
            )
    return 0


def _ipe_params(args: argparse.Namespace) -> Any:
    """The IPE observer asked for by --noise/--samples (None without --noise)."""
    from teeter.judge.baselines import DEFAULT_SAMPLES, IPEParams

    if args.noise is None:
        if args.samples is not None:
            raise UsageError("--samples needs --noise SIGMA (the observer's position noise in m, >= 0)")
        return None
    if args.noise < 0:
        raise UsageError(f"--noise must be >= 0 (position noise in m), got {args.noise:g}")
    return IPEParams(sigma=args.noise, samples=args.samples or DEFAULT_SAMPLES, seed=getattr(args, "seed", 0))

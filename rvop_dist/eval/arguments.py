"""The command lines of ``rvop-dist eval`` and ``rvop-dist render``: their options, and the checks
of the values given, which run before any episode runs or any file is written."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rvop_dist.config import UserError
from rvop_dist.eval.output_folder import check_output_argument
from rvop_dist.eval.policies import ORCA_MARGIN, ORIGINAL_ORCA_MARGIN
from rvop_dist.outputs import check_picture_path
from rvop_dist.scenes.validation import check_seed

RENDER_SUFFIXES = (".gif", ".mp4", ".png")


def _add_policy_args(p: argparse.ArgumentParser) -> None:
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", metavar="PATH", help="checkpoint folder or run directory (latest)")
    which.add_argument(
        "--policy",
        choices=["orca", "goal"],
        help="a non-learning baseline: orca (ORCA, holonomic lines, --orca-margin) or goal (straight "
        "at the goal; with --safety-filter: ORCA's rule on the filter's dynamics-aware lines)",
    )
    p.add_argument(
        "--orca-margin",
        type=float,
        default=ORCA_MARGIN,
        help=f"ORCA safety margin added to the robot radius, m (default {ORCA_MARGIN:g}; "
        f"{ORIGINAL_ORCA_MARGIN:g} is the original's setting, docs/reference.md#the-orca-baseline)",
    )
    p.add_argument(
        "--safety-filter",
        action="store_true",
        help="pass every action through the safety filter (rvop_dist.safety), with the config "
        "section safety (e.g. --set safety.margin=0.05); results record its settings, how often it "
        "acted and its mean change of the command",
    )
    p.add_argument("--seed", type=int, default=0, help="base seed; episode k of a scene gets its own seed")
    p.add_argument("--control-hz", type=float, default=None, help="control rate (default: the protocol's)")
    p.add_argument(
        "--protocol",
        choices=["evaluation", "training"],
        default="evaluation",
        help="evaluation (default): 25 Hz, 30 s episodes, each scene's gate ratio, default "
        "physics, whatever the run trained with; training: the checkpoint run's env settings",
    )
    p.add_argument(
        "--allow-default-config",
        action="store_true",
        help="evaluate a checkpoint without its run's config.yaml under the default settings "
        "(otherwise an error: they may not be what it was trained with)",
    )


def add_eval_parsers(sub: Any, add_config_args: Callable[[argparse.ArgumentParser], None]) -> None:
    """Register the ``eval`` and ``render`` subcommands on the main parser's subparsers."""
    ev = sub.add_parser("eval", help="evaluate a checkpoint or ORCA on scenes (metrics table)")
    _add_policy_args(ev)
    ev.add_argument(
        "--scenes",
        default="all",
        help="all|training|control|difference|2-0,6-1|circle:N=20,r=4[,obstacles=10]|random:N=10,size=8",
    )
    ev.add_argument("--episodes", type=int, default=100, help="episodes per scene")
    ev.add_argument(
        "--out", type=Path, default=None, help="output folder (default: a new eval_results/<time>-<policy>)"
    )
    ev.add_argument("--json", action="store_true", help="print only a JSON object on stdout")
    ev.add_argument(
        "--workers",
        type=int,
        default=None,
        help="parallel episode workers (default: 1 process locally, one per CPU on Ray)",
    )
    ev.add_argument(
        "--backend",
        choices=["auto", "processes", "ray"],
        default="auto",
        help="where episodes run: ray (actors; a private local Ray unless --address), processes "
        "(this machine, spawn pool), auto (default): ray when --address or RAY_ADDRESS "
        "names a cluster, else processes",
    )
    ev.add_argument("--address", default=None, help="Ray cluster address (auto|HOST:PORT) for --backend ray")
    again = ev.add_mutually_exclusive_group()
    again.add_argument(
        "--resume",
        action="store_true",
        help="keep the scenes already finished in OUT/partial.jsonl and run only the rest",
    )
    again.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the results already in --out (partial.jsonl is kept as partial.jsonl.prev)",
    )
    ev.add_argument(
        "--sweep",
        default=None,
        metavar="KEY=V1,V2",
        help="control_hz=25,10 | added_mass=0,50,100,300 | robots=10,16,20 | obstacles=0,5,10 "
        "| orca_margin=0.03,0.05,0.1,0.15,0.2 (--policy orca)",
    )
    ev.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_config_args(ev)

    rd = sub.add_parser("render", help="render one episode to .gif/.mp4 (animation) or .png (summary)")
    _add_policy_args(rd)
    rd.add_argument("--scene", default="6-0")
    rd.add_argument("--episode", type=int, default=0, help="episode k: the same layout as eval's episode k")
    rd.add_argument("--out", type=Path, default=Path("demo.gif"))
    rd.add_argument("--every", type=int, default=3, help="draw every n-th control step")
    add_config_args(rd)


def check_arguments(args: argparse.Namespace) -> None:
    """Argument ranges and output paths, before any episode runs or any file is written."""
    if not (math.isfinite(args.orca_margin) and args.orca_margin >= 0):
        raise UserError(f"--orca-margin {args.orca_margin}: must be a finite number >= 0")
    check_seed("--seed", args.seed)
    sweep_key = (getattr(args, "sweep", None) or "").partition("=")[0].strip()
    if sweep_key == "orca_margin" and args.policy != "orca":
        raise UserError("--sweep orca_margin needs --policy orca")
    unused = [o for o in args.overrides if o.partition("=")[0].strip().startswith("safety.")]
    if unused and not args.safety_filter:  # it would do nothing, yet be listed as a change
        raise UserError(f"--set {unused[0]}: the safety filter is off; add --safety-filter to use it")
    if args.control_hz is not None and not (math.isfinite(args.control_hz) and args.control_hz > 0):
        raise UserError(f"--control-hz {args.control_hz}: must be a finite number > 0")
    if args.command == "render":
        if args.every < 1 or args.episode < 0:
            raise UserError("--every must be >= 1 and --episode >= 0")
        check_picture_path(args.out, RENDER_SUFFIXES)
        return
    if args.episodes < 1 or (args.workers is not None and args.workers < 1):
        raise UserError("--episodes and --workers must be >= 1")
    check_output_argument(args)


GIF_MAX_FRAME_SECONDS = 655.35  # a GIF frame's delay is a 16-bit count of 1/100 s


def check_every(args: argparse.Namespace, env: Any) -> None:
    """--every within one episode (and a GIF frame's longest delay), before anything runs:
    --every 100000 once overflowed PIL and left a corrupt GIF."""
    steps, seconds = env.max_steps, args.every / env.control.hz
    if args.every > steps:
        raise UserError(
            f"--every {args.every}: more than the {steps} control steps of an episode "
            f"({env.episode_seconds:g} s at {env.control.hz:g} Hz); use 1 to {steps}"
        )
    if Path(args.out).suffix.lower() == ".gif" and seconds > GIF_MAX_FRAME_SECONDS:
        raise UserError(
            f"--every {args.every}: {seconds:g} s per frame, longer than a GIF frame may last "
            f"({GIF_MAX_FRAME_SECONDS} s)"
        )

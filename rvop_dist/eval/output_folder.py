"""Where ``eval`` writes: ``--out``, or a new ``eval_results/<time>-<policy>`` folder. A folder
that already holds results is refused unless ``--resume`` continues it or ``--overwrite``
replaces it, and a training run's folder is never written into."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from rvop_dist.config import UserError
from rvop_dist.eval.partial import FILE_NAME
from rvop_dist.eval.policies import PolicySpec
from rvop_dist.io import check_output_folder
from rvop_dist.outputs import refuse_run_folder

RESULT_FILES = ("results.*", "episodes.parquet", "sweep-*", FILE_NAME)  # an --out holding any has results


def check_output_argument(args: argparse.Namespace) -> None:
    """``--out`` (or the default's parent) may be written, before anything runs."""
    if args.out is not None:
        check_output_folder(args.out, "--out")
        refuse_run_folder(args.out, f"--out {args.out}")
    elif args.resume:
        raise UserError("--resume needs --out FOLDER: the folder of the evaluation to continue")
    else:  # the default, eval_results/<time>-<policy> below the current folder
        refuse_run_folder(Path("eval_results"), "--out (default eval_results/)")


def output_folder(args: argparse.Namespace, spec: PolicySpec) -> Path:
    """``--out``, refused if it holds results and neither --resume nor --overwrite is given;
    without ``--out`` a new folder named by the time and the policy."""
    if args.out is None:
        name = spec.kind if spec.kind != "checkpoint" else Path(str(spec.path)).resolve().name
        base = Path("eval_results") / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"
        out, n = base, 1
        while out.exists():
            n += 1
            out = base.with_name(f"{base.name}-{n}")
        return out
    out = Path(args.out)
    found = sorted(p.name for pattern in RESULT_FILES for p in out.glob(pattern)) if out.is_dir() else []
    if found and not (args.resume or args.overwrite):
        raise UserError(
            f"--out {out} already holds results ({', '.join(found[:3])}): continue them with "
            "--resume, replace them with --overwrite, or choose another --out"
        )
    return out

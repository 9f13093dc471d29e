"""``rvop-dist`` command line. Thin: parse, load the config, hand over.

A user error (a bad setting, file, argument or run folder: the project's error types below)
prints one line ``rvop-dist: ...`` on stderr and exits with 2, before anything is written; add
``--debug`` for its traceback. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from rvop_dist.config import ConfigError, UserError, describe, load_config
from rvop_dist.io import OutputPathError
from rvop_dist.train.backend import Backend, LearnerLost, LocalBackend


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", action="append", default=[], help="YAML override file (repeatable)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config value, e.g. --set sac.lr=1e-4",
    )


DESCRIPTION = """\
Decentralised multi-robot collision avoidance (RVOp-SAC) in MuJoCo: train with SAC, locally or
on a Ray cluster, evaluate against ORCA, render episodes, and export a trained policy to run on
robots. Start with `rvop-dist launch --local --config configs/debug.yaml` (seconds); each
command has its own --help."""


LAUNCH_DESCRIPTION = """\
Train a policy: in one process (--local), or with N Ray rollout actors (--workers N), on an
embedded local Ray or on a cluster (--address auto|HOST:PORT).

Every setting lives in one config tree with the sections env, sac, replay, train, rollout,
resources, run and safety (the filter of eval/render --safety-filter). See every key with its
help and range, resolved with your files and overrides:
  rvop-dist config show [--config FILE ...] [--set KEY=VALUE ...]
Change them with --config FILE (YAML, repeatable, applied in order) and --set KEY=VALUE
(e.g. --set sac.lr=3e-4)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rvop-dist", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--debug", action="store_true", help="show the traceback of a user error too")
    sub = parser.add_subparsers(dest="command", required=True)

    config = sub.add_parser("config", help="config tools")
    config_sub = config.add_subparsers(dest="config_command", required=True)
    config_show = config_sub.add_parser(
        "show", help="print the resolved config tree with each setting's help"
    )
    _add_config_args(config_show)

    sub.add_parser("scenes", help="list the named scenes")
    scene = sub.add_parser("scene", help="scene tools")
    scene_sub = scene.add_subparsers(dest="scene_command", required=True)
    show = scene_sub.add_parser("show", help="draw a scene layout to a PNG")
    show.add_argument("name", help="scene name, parametric family or scene YAML")
    show.add_argument("--seed", type=int, default=0, help="layout seed, in [0, 2^32)")
    show.add_argument("--out", type=Path, default=None, help="PNG path (default: scene-NAME-SEED.png)")

    launch = sub.add_parser(
        "launch",
        help="train (local single process, or Ray with --workers N)",
        description=LAUNCH_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_config_args(launch)
    mode = launch.add_mutually_exclusive_group()
    mode.add_argument("--local", action="store_true", help="one process, no Ray (debug mode)")
    mode.add_argument("--workers", type=int, help="number of Ray rollout actors")
    launch.add_argument(
        "--address", default=None, help="Ray cluster address (auto|HOST:PORT); default: embedded local Ray"
    )
    launch.add_argument("--run-dir", default=None, help="run directory (default: run.run_dir)")
    launch.add_argument("--resume", metavar="RUN_DIR", default=None, help="continue the run in RUN_DIR")
    launch.add_argument(
        "--init-from",
        metavar="MODEL",
        type=Path,
        default=None,
        help="fine-tune: a new run starting from MODEL's weights, optimisers and normaliser (a model, "
        "run or checkpoint folder; its config.yaml under --config/--set), acting with MODEL's policy "
        "from the first step; MODEL is only read",
    )
    launch.add_argument(
        "--init-replay", action="store_true", help="with --init-from: also load MODEL's replay snapshots"
    )
    launch.add_argument("--learner-device", default=None, help="cpu or cuda")
    launch.add_argument(
        "--learners",
        type=int,
        default=None,
        help="Ray: N learner processes that share each gradient step (resources.learners)",
    )
    launch.add_argument(
        "--learner-restarts",
        type=int,
        default=0,
        metavar="N",
        help="a lost learner (it does not restart by itself) resumes the run from its last checkpoint, "
        "up to N times; 0 (default): the run stops with exit status 3 and how to resume",
    )
    launch.add_argument(
        "--accept-changed-scenes",
        action="store_true",
        help="with --resume: train on scene files that changed since the launch (refused otherwise)",
    )

    from rvop_dist.eval.commands import add_eval_parsers

    add_eval_parsers(sub, _add_config_args)

    export = sub.add_parser("export", help="write a checkpoint's policy as ONNX + npz/JSON for robots")
    export.add_argument(
        "--checkpoint", metavar="PATH", required=True, help="checkpoint folder or run directory (latest)"
    )
    export.add_argument(
        "--out",
        type=Path,
        default=Path("policy.onnx"),
        help="ONNX file; the .npz weights and .json sidecar go beside it (none of the three may exist)",
    )
    export.add_argument(
        "--allow-default-config",
        action="store_true",
        help="export the default robot/observation settings when the run's config.yaml is missing or empty",
    )
    _add_config_args(export)

    robot = sub.add_parser(
        "robot",
        help="one robot's ROS 2 node: odometry and goal in, cmd_vel out (needs rclpy)",
        description='Run an exported policy as one robot\'s ROS 2 node (docs/export.md, "ROS 2"): it '
        "subscribes to /NS/odom and /NS/goal of this robot and its neighbours and publishes /NS/cmd_vel "
        "at the policy's control rate, through the safety filter unless --no-safety-filter.",
    )
    robot.add_argument("--policy", type=Path, required=True, help="the export's policy.npz")
    robot.add_argument("--namespace", required=True, help="this robot's namespace, e.g. r0")
    robot.add_argument(
        "--neighbours",
        default="",
        help="the other robots' namespaces, comma-separated, or a pattern found on the graph (r*)",
    )
    robot.add_argument("--scene", default=None, help="static obstacles: a scene name or scene file")
    robot.add_argument("--scene-seed", type=int, default=0, help="layout seed of a generated scene")
    robot.add_argument(
        "--map-topic",
        default=None,
        help="static obstacles also from a nav_msgs/OccupancyGrid topic (a map server's /map)",
    )
    robot.add_argument("--no-safety-filter", action="store_true", help="the raw policy's commands")
    robot.add_argument(
        "--tick",
        choices=["timer", "odom"],
        default="timer",
        help="command on a timer at the control rate (a robot) or on each own odometry (lockstep sim)",
    )
    robot.add_argument(
        "--stale-after", type=float, default=0.5, help="s: older odometry stops the robot (default 0.5)"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    previous = _stop_on_signals()
    try:
        return _dispatch(args)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print("rvop-dist: interrupted", file=sys.stderr)
        return 130
    except LearnerLost as err:  # a fault, not bad input: its own exit status, and how to go on
        if args.debug:
            raise
        print(f"rvop-dist: training stopped: {' '.join(str(err).split())}", file=sys.stderr)
        return 3
    except Exception as err:
        message = user_error_message(err)
        if message is None or args.debug:
            raise
        print(f"rvop-dist: {message}", file=sys.stderr)
        return 2
    finally:
        for signum, handler in previous.items():  # main() may run inside another program (tests)
            signal.signal(signum, handler)


def _stop_on_signals() -> dict[int, Any]:
    """SIGTERM and SIGINT both stop the way Ctrl-C does (a training run writes its final checkpoint).

    SIGINT is set explicitly because a shell's background job (``nohup ... &``) starts with it
    ignored, and ``kill``, schedulers and ``timeout`` send SIGTERM.
    """
    if threading.current_thread() is not threading.main_thread():  # signals need the main thread
        return {}

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    previous: dict[int, Any] = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, interrupt)
    return previous


def _user_error_types() -> tuple[type[BaseException], ...]:
    """The project's error types for bad input. Modules that pull in torch or Ray are only
    consulted when they are already imported (their errors cannot occur otherwise)."""
    from rvop_dist.scenes.validation import SceneError
    from rvop_dist.train.replay import SnapshotError

    types: list[type[BaseException]] = [
        UserError,
        SceneError,
        SnapshotError,
        OutputPathError,
        FileNotFoundError,
        NotADirectoryError,
        IsADirectoryError,
    ]
    for module, name in (
        ("rvop_dist.sac.learner", "NonFiniteLossError"),
        ("rvop_dist.distributed.placement", "PlacementError"),
    ):
        if module in sys.modules:
            types.append(getattr(sys.modules[module], name))
    return tuple(types)


def user_error_message(err: BaseException) -> str | None:
    """One line for a user error (also one raised inside a Ray actor); None for anything else."""
    cause = getattr(err, "cause", None)  # ray.exceptions.RayTaskError carries the actor's exception
    if isinstance(cause, BaseException):
        err = cause
    if not isinstance(err, _user_error_types()):
        return None
    text = " ".join(str(err).split()) or type(err).__name__
    if isinstance(err, ConfigError):
        return f"config error: {text}"
    if type(err).__name__ == "NonFiniteLossError":
        return f"training stopped: {text}"
    return text


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "scenes":
        from rvop_dist.scenes.registry import list_scenes

        for name, description in list_scenes():
            print(f"{name:12s} {description}")
        return 0
    if args.command == "config":
        print(describe(load_config(list(args.config), list(args.overrides))))
        return 0
    if args.command == "scene":
        from rvop_dist.scenes.draw import show_scene

        print(show_scene(args.name, args.seed, args.out))
        return 0
    if args.command == "launch":
        return _launch(args)
    if args.command == "export":
        from rvop_dist.export import export_config, export_policy

        cfg = export_config(
            args.checkpoint, args.config, args.overrides, allow_defaults=args.allow_default_config
        )
        files = export_policy(args.checkpoint, args.out, cfg)
        print(f"{files.onnx}\n{files.npz}\n{files.json}")
        return 0
    if args.command == "robot":
        return _robot(args)
    from rvop_dist.eval.commands import run_eval_command

    return run_eval_command(args, lambda: _eval_backend(args))


def _robot(args: argparse.Namespace) -> int:
    if not args.policy.is_file():
        raise UserError(f"--policy {args.policy}: no such file (the policy.npz that rvop-dist export writes)")
    if not args.stale_after > 0:
        raise UserError(f"--stale-after {args.stale_after}: must be > 0 (seconds)")
    from rvop_dist.scenes.validation import check_seed

    check_seed("--scene-seed", args.scene_seed)
    try:
        import rclpy  # noqa: F401
    except ImportError as err:
        raise UserError(
            f"rvop-dist robot needs ROS 2's rclpy ({err}): source your ROS 2 install's setup.bash, "
            "or pip install -e '.[ros2]' for the registry's wheels"
        ) from err
    from rvop_dist.ros2.node import is_pattern, run_robot

    pattern = args.neighbours.strip() if is_pattern(args.neighbours) else None
    neighbours = [] if pattern else [n.strip() for n in args.neighbours.split(",") if n.strip()]
    if args.namespace in neighbours:
        raise UserError(f"--neighbours names this robot's own namespace {args.namespace!r}")
    run_robot(
        str(args.policy),
        args.namespace,
        neighbours,
        scene=args.scene,
        scene_seed=args.scene_seed,
        safety=not args.no_safety_filter,
        tick=args.tick,
        stale_after_s=args.stale_after,
        discover=pattern,
        map_topic=args.map_topic,
    )
    return 0


def _eval_backend(args: argparse.Namespace) -> Backend:
    """Where eval episodes run (``--backend``): Ray actors, or processes on this machine."""
    address = args.address or os.environ.get("RAY_ADDRESS")
    backend = args.backend
    if backend == "auto":
        backend = "ray" if address else "processes"
    if backend == "processes":
        if args.address:
            raise UserError("--address needs --backend ray (or auto)")
        return LocalBackend(processes=args.workers or 1)
    from rvop_dist.config import ResourcesConfig
    from rvop_dist.distributed.ray_backend import RayBackend

    return RayBackend(ResourcesConfig(), address=address, num_cpus=args.workers or os.cpu_count() or 1)


def _launch(args: argparse.Namespace) -> int:
    paths, overrides = list(args.config), list(args.overrides)
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: must be >= 1 (for one process without Ray use --local)")
    if args.resume and args.run_dir:
        raise UserError("--resume RUN_DIR names the run folder; drop --run-dir")
    if args.learner_restarts < 0:
        raise UserError(f"--learner-restarts {args.learner_restarts}: must be >= 0")
    if args.init_from is not None and args.resume:
        raise UserError("--init-from starts a new run, --resume continues one: give one of them")
    if args.init_replay and args.init_from is None:
        raise UserError("--init-replay loads the replay of --init-from MODEL: give --init-from")
    _refuse_conflicting_launch_flags(args)
    from rvop_dist.train.run_dir import RunDirError, check_run_dir  # imports torch: after the quick checks

    if args.resume:
        saved = Path(args.resume) / "config.yaml"
        if not saved.is_file():
            raise RunDirError(f"--resume {args.resume}: no run there (no config.yaml in that folder)")
        paths = [saved, *paths]
        overrides.append(f"run.run_dir={args.resume}")
    if args.init_from is not None:
        paths, overrides = _init_from_config(args, paths, overrides)
    if args.run_dir:
        overrides.append(f"run.run_dir={args.run_dir}")
    if args.workers is not None:
        overrides.append(f"rollout.num_workers={args.workers}")
    if args.local:
        overrides.append("rollout.num_workers=0")
    if args.learner_device:
        overrides.append(f"resources.learner_device={args.learner_device}")
    if args.learners is not None:
        overrides.append(f"resources.learners={args.learners}")
    cfg = load_config(paths, overrides)
    accept = bool(args.accept_changed_scenes)
    check_run_dir(cfg, resume=bool(args.resume), accept_changed_scenes=accept)  # before Ray starts
    if args.init_from is not None:
        from rvop_dist.train.init_from import check_source

        check_source(cfg, args.init_from)  # the network fits, before a run folder is made

    from rvop_dist.train.driver import run

    backend: Backend
    if cfg.rollout.num_workers == 0:
        backend = LocalBackend()
    else:
        from rvop_dist.distributed.ray_backend import RayBackend

        backend = RayBackend(
            cfg.resources,
            address=args.address,
            num_workers=cfg.rollout.num_workers,
            num_shards=cfg.total_shards,
        )
    resume, restarts_left = bool(args.resume), args.learner_restarts
    try:
        while True:
            try:
                summary = run(
                    cfg,
                    backend,
                    resume=resume,
                    accept_changed_scenes=accept,
                    init_from=args.init_from,
                    init_replay=args.init_replay,
                )
                break
            except LearnerLost as err:  # the run kept its last checkpoint: go on from it, if allowed
                if restarts_left <= 0:
                    raise
                restarts_left -= 1
                logging.getLogger("rvop_dist.cli").warning(
                    "%s: resuming from it (--learner-restarts: %d left)", err, restarts_left
                )
                resume = True
    finally:
        backend.shutdown()
    _print_summary(summary)
    return 130 if summary.interrupted else 0


def _init_from_config(args: argparse.Namespace, paths: list, overrides: list[str]) -> tuple[list, list[str]]:
    """Fine-tuning's config: the source's own config.yaml (its robot, observation and network),
    then the user's files and settings; a new run folder unless one is named."""
    import time

    from rvop_dist.eval.policies import run_config_path

    source = args.init_from
    if not source.exists():
        raise UserError(f"--init-from {source}: no such folder")
    own = run_config_path(source)
    if own is None and not paths:
        raise UserError(
            f"--init-from {source}: no config.yaml there; give the config it was trained with (--config)"
        )
    if not args.run_dir and not any(o.split("=", 1)[0].strip() == "run.run_dir" for o in overrides):
        stamp = time.strftime("%Y%m%d-%H%M%S")
        overrides = [*overrides, f"run.run_dir=runs/{Path(source).resolve().name}-finetune-{stamp}"]
    # the model acts from the first step (no random warm-up) and learns as soon as replay holds a
    # batch; the user's --set come after, so they can say otherwise
    starts_at_once = ["train.warmup_env_steps=0", "train.update_after_env_steps=0"]
    return ([own] if own else []) + paths, [*starts_at_once, *overrides]


def _refuse_conflicting_launch_flags(args: argparse.Namespace) -> None:
    """Two flags that say different things are an error, never one of them silently ignored."""
    settings = [o.split("=", 1) for o in args.overrides if "=" in o]
    run_dirs = [value.strip() for key, value in settings if key.strip() == "run.run_dir"]
    for flag, value in (("--resume", args.resume), ("--run-dir", args.run_dir)):
        other = [d for d in run_dirs if value and Path(d) != Path(value)]
        if other:
            raise UserError(f"{flag} {value} and --set run.run_dir={other[0]} name two run folders; keep one")
    if args.local and args.address:
        raise UserError(f"--local runs without Ray, so --address {args.address} would be ignored; drop one")
    if args.accept_changed_scenes and not args.resume:
        raise UserError(
            "--accept-changed-scenes is for --resume (a new launch records the scene files it finds)"
        )


def _print_summary(summary) -> None:
    m, c = summary.last_metrics, summary.counters
    print(f"\nrun directory: {summary.run_dir.resolve()}")
    print(
        f"env steps {c.env_steps}  robot transitions {c.robot_transitions}  updates {c.updates}  "
        f"episodes {c.episodes}"
    )
    for key in (
        "charts/success_rate",
        "charts/arrival_rate",
        "charts/collision_rate",
        "charts/episode_return",
        "time/robot_steps_per_s",
        "time/updates_per_s",
        "alpha",
    ):
        if key in m:
            print(f"  {key:28s} {m[key]:.4g}")
    print(f"metrics: {summary.run_dir / 'metrics.csv'}   tensorboard --logdir {summary.run_dir / 'tb'}")
    if Path("models/rvop-sac-cpu").is_dir():
        print("next, the shipped model:")
        print("  rvop-dist eval --checkpoint models/rvop-sac-cpu --scenes training --episodes 20 --workers 2")
        print("  rvop-dist render --checkpoint models/rvop-sac-cpu --scene 6-2 --out 6-2.gif")
    if "charts/success_rate" in m:
        print(f"training success {m['charts/success_rate']:.2f} (robot success, last 20 training episodes)")


if __name__ == "__main__":
    sys.exit(main())

"""``rvop-dist eval`` and ``rvop-dist render``: argument parsing and the result files.

eval writes to ``--out`` (default: a new ``eval_results/<time>-<policy>`` folder per run; an existing
folder that holds results is refused unless ``--resume`` continues it or ``--overwrite`` replaces
it): ``results.parquet`` (one row per scene, every ``metrics.aggregate``
column), ``episodes.parquet`` (one row per episode), ``results.md`` and ``results.json``, and the
resolved ``config.yaml``. It prints the Markdown table on stdout, or with ``--json`` only one JSON
object ``{scene: {metric: value}}`` (NaN/inf as null); progress and the table go to stderr then.
With ``--sweep KEY=V1,V2`` the files are ``sweep-KEY.{parquet,md,png}`` and the JSON object is
``{"KEY=V": {scene: {metric: value}}}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rvop_dist.config import UserError, control_steps
from rvop_dist.eval.partial import FILE_NAME, append_scene, env_digest, resumed_scenes, set_aside
from rvop_dist.eval.policies import (
    ORCA_MARGIN,
    ORIGINAL_ORCA_MARGIN,
    PolicySpec,
    checkpoint_identity,
    config_changes,
    eval_config,
    run_base_config,
)
from rvop_dist.io import atomic_write, atomic_write_text, check_output_folder
from rvop_dist.outputs import check_picture_path, refuse_run_folder
from rvop_dist.protocol import protocol_fields, protocol_header
from rvop_dist.safety import SafetyConfig
from rvop_dist.train.backend import Backend, LocalBackend

RESULT_FILES = ("results.*", "episodes.parquet", "sweep-*", FILE_NAME)  # an --out holding any has results
RENDER_SUFFIXES = (".gif", ".mp4", ".png")

MARKDOWN_COLUMNS: tuple[tuple[str, str], ...] = (
    ("robot_success_rate", "robot success [95 %]"),
    ("episode_success_rate", "episode success [95 %]"),
    ("arrival_rate", "arrival"),
    ("robot_collision_rate", "robot coll."),
    ("episode_collision_rate", "episode coll."),
    ("avg_speed", "speed (m/s)"),
    ("avg_speed_norm", "speed / v_max"),
    ("extra_distance", "extra dist."),
    ("time_to_goal", "time to goal (s)"),
    ("min_separation", "min sep. (m)"),
)


def _add_policy_args(p: argparse.ArgumentParser) -> None:
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", metavar="PATH", help="checkpoint folder or run directory (latest)")
    which.add_argument("--policy", choices=["orca"], help="a non-learning baseline")
    p.add_argument(
        "--orca-margin",
        type=float,
        default=ORCA_MARGIN,
        help=f"ORCA safety margin added to the robot radius, m (default {ORCA_MARGIN:g}; "
        f"{ORIGINAL_ORCA_MARGIN:g} is the original's setting, spec §8)",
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


def run_eval_command(args: argparse.Namespace, make_backend: Callable[[], Backend] | None = None) -> int:
    """``make_backend()``: where eval episodes run (the CLI picks it from ``--backend``; default: this
    machine, ``--workers`` processes). Called once the arguments are known to be good."""
    _check_arguments(args)
    if args.policy:
        spec = PolicySpec("orca", margin=args.orca_margin)
    else:
        if not Path(args.checkpoint).exists():
            raise FileNotFoundError(f"--checkpoint {args.checkpoint}: no such file or folder")
        from rvop_dist.train.checkpoint import load_checkpoint

        load_checkpoint(Path(args.checkpoint))  # a damaged checkpoint fails now, naming its file
        # Resolved once: a run that trains on must not hand later workers a newer checkpoint.
        spec = PolicySpec("checkpoint", str(args.checkpoint))
        spec = dataclasses.replace(spec, folder=checkpoint_identity(spec)[0])
    overrides = list(args.overrides)
    if args.control_hz is not None:
        overrides.append(f"env.control.hz={args.control_hz}")
    if args.safety_filter:  # a bad --set safety.* fails here, before any file is written
        spec = dataclasses.replace(spec, safety=SafetyConfig.of(_config(args, spec, overrides).safety))
    if args.command == "render":
        return _render(args, spec, overrides)
    from rvop_dist.eval.episodes import check_episode_memory
    from rvop_dist.scenes.registry import resolve_scenes

    try:
        scenes = resolve_scenes(args.scenes)
    except ValueError as err:  # an unknown scene or group name
        raise UserError(f"--scenes {args.scenes}: {err}") from None
    check_episode_memory(args.episodes, len(scenes))
    _config(args, spec, overrides)  # a bad --set fails before any file is moved
    if args.sweep:  # check the sweep now: its errors must come before any file is moved or written
        from rvop_dist.eval.sweep import parse_sweep, sweep_points

        try:
            points = sweep_points(*parse_sweep(args.sweep), scenes)
        except ValueError as err:
            raise UserError(str(err)) from None
        for point in points:  # each point's settings too (control_hz=25,30: 30 Hz is not realisable)
            _config(args, spec, [*overrides, *point.overrides])
    args.out = _output_folder(args, spec)
    partial = Path(args.out) / FILE_NAME
    if not args.resume and (previous := set_aside(partial)) is not None:
        print(
            f"previous partial results moved to {previous} (use --resume to continue them)", file=sys.stderr
        )
    backend = make_backend() if make_backend is not None else LocalBackend(processes=args.workers or 1)
    try:
        if args.sweep:
            return _sweep(args, spec, scenes, overrides, backend)
        cfg = _config(args, spec, overrides)
        start = time.perf_counter()
        rows, episodes, resumed = _evaluate(args, spec, cfg, scenes, backend)
    finally:
        backend.shutdown()
    wall = time.perf_counter() - start
    out = Path(args.out)
    header = protocol_header(cfg.env, args.protocol) + "\n" + _provenance_line(rows[0])
    _write_outputs(out, "results", rows, episodes, cfg, header)
    compute = sum(float(r.get("compute_seconds") or 0.0) for r in rows)
    summary = (
        f"{len(rows)} scenes x {args.episodes} episodes: {len(rows) - resumed} evaluated now in "
        f"{wall:.1f} s wall"
        + (f", {resumed} resumed from {FILE_NAME}" if resumed else "")
        + f"; episode compute {compute:.0f} s summed over workers"
    )
    _emit(
        args,
        header + "\n\n" + markdown_table(rows) + "\n\n" + summary,
        {r["scene"]: _json_row(r) for r in rows},
        out / "results.json",
    )
    return 0


def _check_arguments(args: argparse.Namespace) -> None:
    """Argument ranges and output paths, before any episode runs or any file is written."""
    if not (math.isfinite(args.orca_margin) and args.orca_margin >= 0):
        raise UserError(f"--orca-margin {args.orca_margin}: must be a finite number >= 0")
    if args.seed < 0:
        raise UserError(f"--seed {args.seed}: must be >= 0")
    sweep_key = (getattr(args, "sweep", None) or "").partition("=")[0].strip()
    if sweep_key == "orca_margin" and not args.policy:
        raise UserError("--sweep orca_margin needs --policy orca")
    if args.control_hz is not None and not (math.isfinite(args.control_hz) and args.control_hz > 0):
        raise UserError(f"--control-hz {args.control_hz}: must be a finite number > 0")
    if args.command == "render":
        if args.every < 1 or args.episode < 0:
            raise UserError("--every must be >= 1 and --episode >= 0")
        check_picture_path(args.out, RENDER_SUFFIXES)
        return
    if args.episodes < 1 or (args.workers is not None and args.workers < 1):
        raise UserError("--episodes and --workers must be >= 1")
    if args.out is not None:
        check_output_folder(args.out, "--out")
        refuse_run_folder(args.out, f"--out {args.out}")
    elif args.resume:
        raise UserError("--resume needs --out FOLDER: the folder of the evaluation to continue")
    else:  # the default, eval_results/<time>-<policy> below the current folder
        refuse_run_folder(Path("eval_results"), "--out (default eval_results/)")


def _config(args: argparse.Namespace, spec: PolicySpec, overrides: list[str]) -> Any:
    return eval_config(
        spec,
        list(args.config),
        overrides,
        protocol=args.protocol,
        allow_defaults=args.allow_default_config,
    )


def _provenance(spec: PolicySpec, cfg: Any) -> dict[str, Any]:
    """What a result measured, as row fields: the checkpoint folder and its manifest's SHA-256,
    the control period the physics step really gives, and every setting that differs from the
    run's config (from the defaults without one), as JSON {key: {"run": old, "eval": new}}."""
    folder, sha = checkpoint_identity(spec)
    steps, _ = control_steps(cfg.env.control.hz, cfg.env.physics.timestep)
    base, base_name = run_base_config(spec)
    return {
        "checkpoint": folder,
        "checkpoint_sha256": sha,
        "physics_steps_per_control": steps,
        "control_period_s": steps * cfg.env.physics.timestep,
        "config_base": base_name,
        "config_changes": json.dumps(config_changes(base, cfg), sort_keys=True, default=str),
        "safety_filter": spec.safety is not None,
        **{  # the filter's settings; None without it
            f"safety_{f.name}": None if spec.safety is None else getattr(spec.safety, f.name)
            for f in dataclasses.fields(SafetyConfig)
        },
    }


def _provenance_line(row: dict[str, Any]) -> str:
    checkpoint = (
        f"checkpoint {row['checkpoint']} (manifest sha256 {row['checkpoint_sha256'][:12]})"
        if row.get("checkpoint")
        else "no checkpoint"
    )
    return (
        f"Measured: {checkpoint}; control period {row['control_period_s']:g} s "
        f"({row['physics_steps_per_control']} physics steps); settings changed from "
        f"{row['config_base']}: {row['config_changes']}."
    )


def _output_folder(args: argparse.Namespace, spec: PolicySpec) -> Path:
    """``--out``, refused if it holds results and neither --resume nor --overwrite is given;
    without ``--out`` a new folder named by the time and the policy."""
    if args.out is None:
        name = "orca" if spec.kind == "orca" else Path(str(spec.path)).resolve().name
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


def _evaluate(
    args: argparse.Namespace,
    spec: PolicySpec,
    cfg: Any,
    scenes: Sequence[str],
    backend: Backend,
    labels: dict[str, Any] | None = None,
) -> tuple[list[dict], list[dict], int]:
    """(scene rows, episode rows, how many scenes were resumed) for ``scenes``: those already in
    ``OUT/partial.jsonl`` when ``--resume``, the rest evaluated now (each appended to
    ``partial.jsonl`` as soon as it is done)."""
    from rvop_dist.eval.episodes import evaluate

    partial = Path(args.out) / FILE_NAME
    digest = env_digest(cfg.env)
    provenance = _provenance(spec, cfg)
    expected = {
        "policy": spec.label,
        "control_hz": cfg.env.control.hz,
        "added_mass": cfg.env.robot.added_mass,
        "episodes": args.episodes,
        "seed": args.seed,
        **provenance,
        **(labels or {}),
    }
    # Earlier scenes stay in the results, also those not asked for this time.
    done = resumed_scenes(partial, expected, digest) if args.resume else {}
    todo = [s for s in scenes if s not in done]
    order = [s for s in done if s not in scenes] + list(scenes)
    if done:
        print(f"resuming: {len(done)} scenes already in {partial}", file=sys.stderr)

    def on_scene(row: dict[str, Any], episode_rows: list[dict[str, Any]]) -> None:
        row.update(env_digest=digest, **provenance)
        append_scene(partial, row, episode_rows)

    new_rows: list[dict[str, Any]] = []
    new_episodes: list[dict[str, Any]] = []
    if todo:
        new_rows, new_episodes = evaluate(
            cfg.env,
            spec,
            todo,
            episodes=args.episodes,
            seed=args.seed,
            progress=not args.no_progress,
            labels=labels,
            on_scene=on_scene,
            workers=args.workers,
            backend=backend,
        )
    by_scene = {r["scene"]: (r, [e for e in new_episodes if e["scene"] == r["scene"]]) for r in new_rows}
    by_scene.update(done)
    rows = [{**by_scene[s][0], **protocol_fields(cfg.env, args.protocol)} for s in order]
    return rows, [{**e, **provenance} for s in order for e in by_scene[s][1]], len(done)


def _sweep(
    args: argparse.Namespace, spec: PolicySpec, scenes: Sequence[str], overrides: list[str], backend: Backend
) -> int:
    from rvop_dist.eval.sweep import base_scene_label, parse_sweep, plot_sweep, sweep_points, sweep_summary

    key, values = parse_sweep(args.sweep)
    points = sweep_points(key, values, scenes)
    if any(p.policy for p in points) and spec.kind != "orca":
        raise UserError(f"--sweep {key} needs --policy orca")
    rows, episodes, by_value = [], [], {}
    for point in points:
        cfg = _config(args, spec, [*overrides, *point.overrides])
        labels = {"sweep_key": key, "sweep_value": point.value}
        point_spec = dataclasses.replace(spec, **dict(point.policy))  # type: ignore[arg-type]
        new_rows, new_eps, _ = _evaluate(args, point_spec, cfg, point.scenes, backend, labels)
        for r in new_rows:
            r["sweep_scene"] = base_scene_label(key, r["scene"])
        rows += new_rows
        episodes += new_eps
        by_value[f"{key}={point.value:g}"] = {r["scene"]: _json_row(r) for r in new_rows}
    out = Path(args.out)
    base = _config(args, spec, overrides).env  # before the sweep's
    header = protocol_header(base, args.protocol) + f" Swept: {key} (the table's second column)."
    header += "\n" + _provenance_line(rows[0])
    _write_outputs(out, f"sweep-{key}", rows, episodes, cfg, header, sweep_summary(rows, key))
    plot_sweep(rows, key, out / f"sweep-{key}.png")
    table = (
        header
        + "\n\n"
        + markdown_table(rows, first=("sweep_value", f"swept {key}"))
        + "\n\n"
        + sweep_summary(rows, key)
    )
    _emit(args, table, by_value, out / f"sweep-{key}.json")
    return 0


def _write_outputs(
    out: Path, stem: str, rows: list[dict], episodes: list[dict], cfg: Any, header: str, footer: str = ""
) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from rvop_dist.config import dump_config

    def table(items: list[dict]) -> Any:
        # Columns are the union over rows (rows resumed from an older partial.jsonl may lack some).
        names = list(dict.fromkeys(k for item in items for k in item))
        return pa.table({name: [item.get(name) for item in items] for name in names})

    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / f"{stem}.parquet", lambda tmp: pq.write_table(table(rows), tmp))
    episodes_name = "episodes.parquet" if stem == "results" else f"{stem}-episodes.parquet"
    atomic_write(out / episodes_name, lambda tmp: pq.write_table(table(episodes), tmp))
    first = ("sweep_value", f"swept {rows[0]['sweep_key']}") if "sweep_key" in rows[0] else None
    footer = f"\n{footer}\n" if footer else ""
    atomic_write_text(out / f"{stem}.md", header + "\n\n" + markdown_table(rows, first=first) + "\n" + footer)
    dump_config(cfg, out / "config.yaml")


def _emit(args: argparse.Namespace, table: str, payload: dict, json_path: Path) -> None:
    text = json.dumps(payload, indent=None if args.json else 2, allow_nan=False)
    atomic_write_text(json_path, text + "\n")
    if args.json:
        print(table, file=sys.stderr)
        print(text)
    else:
        print(table)
        print(f"\nresults in {Path(args.out).resolve()}")


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _json_row(row: dict[str, Any]) -> dict[str, Any]:
    return {k: _clean(v) for k, v in row.items() if k != "scene"}


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "∞"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def markdown_table(rows: Sequence[dict[str, Any]], *, first: tuple[str, str] | None = None) -> str:
    """One Markdown row per scene row; rates with their 95 % interval."""
    head = (
        ["scene"]
        + ([first[1]] if first else [])
        + ["robots", "episodes"]
        + [title for _, title in MARKDOWN_COLUMNS]
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r["scene"])] + ([_fmt(r[first[0]], 4).rstrip("0").rstrip(".")] if first else [])
        cells += [str(int(r["num_robots"] // max(r["num_episodes"], 1))), str(int(r["num_episodes"]))]
        for key, _ in MARKDOWN_COLUMNS:
            cell = _fmt(r.get(key))
            if f"{key}_lo" in r and key.endswith("rate"):
                cell += f" [{_fmt(r[f'{key}_lo'], 2)}, {_fmt(r[f'{key}_hi'], 2)}]"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


GIF_MAX_FRAME_SECONDS = 655.35  # a GIF frame's delay is a 16-bit count of 1/100 s


def _check_every(args: argparse.Namespace, env: Any) -> None:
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


def _render(args: argparse.Namespace, spec: PolicySpec, overrides: list[str]) -> int:
    from rvop_dist.env import MultiRobotEnv
    from rvop_dist.eval.episodes import run_episode
    from rvop_dist.eval.policies import needs_observation
    from rvop_dist.eval.render import render_episode
    from rvop_dist.protocol import episode_seed

    cfg = _config(args, spec, overrides)
    _check_every(args, cfg.env)
    policy = spec.build(cfg.env)
    env = MultiRobotEnv(cfg.env, observe=needs_observation(policy))
    seed = episode_seed(args.seed, args.scene, args.episode)
    trajectory = run_episode(env, policy, scene=args.scene, seed=seed)
    title = f"{spec.label} on {args.scene} (seed {args.seed}, episode {args.episode})"
    path = render_episode(
        trajectory, args.out, robot_radius=cfg.env.robot.radius, every=args.every, title=title
    )
    print(path)
    return 0

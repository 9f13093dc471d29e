"""``rvop-dist eval`` and ``rvop-dist render``, step by step: check the arguments, resolve the
policy and the config, choose the output folder, run the episodes (resuming finished scenes),
write the results.

eval writes to ``--out`` (default: a new ``eval_results/<time>-<policy>`` folder per run; an existing
folder that holds results is refused unless ``--resume`` continues it or ``--overwrite`` replaces
it): ``results.parquet`` (one row per scene, every ``metrics.aggregate``
column), ``episodes.parquet`` (one row per episode), ``results.md`` and ``results.json``, and the
resolved ``config.yaml``. It prints the Markdown table on stdout, or with ``--json`` only one JSON
object ``{scene: {metric: value}}`` (NaN/inf as null); progress and the table go to stderr then.
With ``--sweep KEY=V1,V2`` the files are ``sweep-KEY.{parquet,md,png}`` and the JSON object is
``{"KEY=V": {scene: {metric: value}}}``.

The steps of both commands are here, in the order they run; each step's rules live in a module of
its own: ``arguments`` (the options and their checks), ``output_folder`` (where results go),
``provenance`` (what a result measured) and ``writers`` (the files and what is printed).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rvop_dist.config import UserError
from rvop_dist.eval.arguments import add_eval_parsers, check_arguments, check_every
from rvop_dist.eval.output_folder import output_folder
from rvop_dist.eval.partial import FILE_NAME, append_scene, env_digest, resumed_scenes, set_aside
from rvop_dist.eval.policies import PolicySpec, checkpoint_identity, eval_config, run_config_path
from rvop_dist.eval.provenance import provenance, provenance_line
from rvop_dist.eval.writers import emit, json_row, markdown_table, write_outputs
from rvop_dist.folder_lock import release_lock, take_lock
from rvop_dist.protocol import protocol_fields, protocol_header
from rvop_dist.safety import SafetyConfig
from rvop_dist.train.backend import Backend, LocalBackend

__all__ = ["add_eval_parsers", "run_eval_command"]
EVAL_LOCK = (
    "eval.lock"  # one writer per results folder (rvop_dist.folder_lock)  # what rvop_dist/cli.py calls
)


def run_eval_command(args: argparse.Namespace, make_backend: Callable[[], Backend] | None = None) -> int:
    """``make_backend()``: where eval episodes run (the CLI picks it from ``--backend``; default: this
    machine, ``--workers`` processes). Called once the arguments are known to be good."""
    check_arguments(args)
    if args.policy:
        spec = PolicySpec(args.policy, margin=args.orca_margin)
    else:
        if not Path(args.checkpoint).exists():
            raise FileNotFoundError(f"--checkpoint {args.checkpoint}: no such file or folder")
        from rvop_dist.train.checkpoint import load_checkpoint

        state, _ = load_checkpoint(Path(args.checkpoint))  # a damaged checkpoint fails now, naming its file
        # Resolved once: a run that trains on must not hand later workers a newer checkpoint.
        spec = PolicySpec("checkpoint", str(args.checkpoint))
        spec = dataclasses.replace(spec, folder=checkpoint_identity(spec)[0])
    overrides = list(args.overrides)
    if args.control_hz is not None:
        overrides.append(f"env.control.hz={args.control_hz}")
    if args.safety_filter:  # a bad --set safety.* fails here, before any file is written
        spec = dataclasses.replace(spec, safety=SafetyConfig.of(_config(args, spec, overrides).safety))
    if spec.kind == "checkpoint" and run_config_path(str(spec.path), allow_empty=True) is not None:
        # the run's config.yaml describes these weights (not one beside a learner.pt from elsewhere)
        from rvop_dist.train.checkpoint import check_weights_fit_config

        check_weights_fit_config(state, _config(args, spec, overrides), args.checkpoint)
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
    args.out = output_folder(args, spec)
    # Where the episodes run first: joining a cluster can fail, and --out is not touched before.
    backend = make_backend() if make_backend is not None else LocalBackend(processes=args.workers or 1)
    lock = Path(args.out) / EVAL_LOCK
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        take_lock(lock, "one evaluation at a time writes a results folder")  # a second writer: refused
    except BaseException:
        backend.shutdown()
        raise
    try:
        return _evaluate_into_out(args, spec, scenes, overrides, backend)
    finally:
        release_lock(lock)


def _evaluate_into_out(
    args: argparse.Namespace, spec: PolicySpec, scenes: Sequence[str], overrides: list[str], backend: Backend
) -> int:
    """The evaluation itself, once every argument is checked and ``--out`` is this process's;
    ``backend`` is shut down once the episodes are done."""
    partial = Path(args.out) / FILE_NAME
    if not args.resume and (previous := set_aside(partial)) is not None:
        print(
            f"previous partial results moved to {previous} (use --resume to continue them)", file=sys.stderr
        )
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
    header = protocol_header(cfg.env, args.protocol) + "\n" + provenance_line(rows[0])
    write_outputs(out, "results", rows, episodes, cfg, header)
    compute = sum(float(r.get("compute_seconds") or 0.0) for r in rows)
    summary = (
        f"{len(rows)} scenes x {args.episodes} episodes: {len(rows) - resumed} evaluated now in "
        f"{wall:.1f} s wall"
        + (f", {resumed} resumed from {FILE_NAME}" if resumed else "")
        + f"; episode compute {compute:.0f} s summed over workers"
    )
    emit(
        args,
        header + "\n\n" + markdown_table(rows) + "\n\n" + summary,
        {r["scene"]: json_row(r) for r in rows},
        out / "results.json",
    )
    return 0


def _config(args: argparse.Namespace, spec: PolicySpec, overrides: list[str]) -> Any:
    """The config the episodes run under: the protocol's, the run's and the command line's."""
    return eval_config(
        spec,
        list(args.config),
        overrides,
        protocol=args.protocol,
        allow_defaults=args.allow_default_config,
    )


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
    measured = provenance(spec, cfg)
    expected = {
        "policy": spec.label,
        "control_hz": cfg.env.control.hz,
        "added_mass": cfg.env.robot.added_mass,
        "episodes": args.episodes,
        "seed": args.seed,
        **measured,
        **(labels or {}),
    }
    # Earlier scenes stay in the results, also those not asked for this time.
    done = resumed_scenes(partial, expected, digest) if args.resume else {}
    todo = [s for s in scenes if s not in done]
    order = [s for s in done if s not in scenes] + list(scenes)
    if done:
        print(f"resuming: {len(done)} scenes already in {partial}", file=sys.stderr)

    def on_scene(row: dict[str, Any], episode_rows: list[dict[str, Any]]) -> None:
        row.update(env_digest=digest, **measured)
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
    return rows, [{**e, **measured} for s in order for e in by_scene[s][1]], len(done)


def _sweep(
    args: argparse.Namespace, spec: PolicySpec, scenes: Sequence[str], overrides: list[str], backend: Backend
) -> int:
    """``--sweep``: one evaluation per point, all rows in one table, one plot and one JSON object."""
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
        by_value[f"{key}={point.value:g}"] = {r["scene"]: json_row(r) for r in new_rows}
    out = Path(args.out)
    base = _config(args, spec, overrides).env  # before the sweep's
    header = protocol_header(base, args.protocol) + f" Swept: {key} (the table's second column)."
    header += "\n" + provenance_line(rows[0])
    write_outputs(out, f"sweep-{key}", rows, episodes, cfg, header, sweep_summary(rows, key))
    plot_sweep(rows, key, out / f"sweep-{key}.png")
    table = (
        header
        + "\n\n"
        + markdown_table(rows, first=("sweep_value", f"swept {key}"))
        + "\n\n"
        + sweep_summary(rows, key)
    )
    emit(args, table, by_value, out / f"sweep-{key}.json")
    return 0


def _render(args: argparse.Namespace, spec: PolicySpec, overrides: list[str]) -> int:
    """``render``: episode ``--episode`` of ``--scene`` (eval's layout and seed) drawn to ``--out``."""
    from rvop_dist.env import MultiRobotEnv
    from rvop_dist.eval.episodes import run_episode
    from rvop_dist.eval.policies import needs_observation
    from rvop_dist.eval.render import render_episode
    from rvop_dist.protocol import episode_seed

    cfg = _config(args, spec, overrides)
    check_every(args, cfg.env)
    policy = spec.build(cfg.env)
    env = MultiRobotEnv(cfg.env, observe=needs_observation(policy))
    seed = episode_seed(args.seed, args.scene, args.episode)
    # One writer per picture, as per results folder: OUT.lock beside it while this one is made.
    out = Path(args.out)
    lock = out.with_name(out.name + ".lock")
    out.parent.mkdir(parents=True, exist_ok=True)
    take_lock(lock, f"one render at a time writes {out.name}")
    try:
        trajectory = run_episode(env, policy, scene=args.scene, seed=seed)
        title = f"{spec.label} on {args.scene} (seed {args.seed}, episode {args.episode})"
        path = render_episode(
            trajectory, out, robot_radius=cfg.env.robot.radius, every=args.every, title=title
        )
    finally:
        release_lock(lock)
    print(path)
    return 0

"""What a result measured, recorded with it: the checkpoint and its manifest's hash, the control
period the physics step really gives, the settings changed from the run's config and the safety
filter's settings (as columns of every row), and the one line of the tables that says so."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from rvop_dist.config import control_steps
from rvop_dist.eval.policies import PolicySpec, checkpoint_identity, config_changes, run_base_config
from rvop_dist.safety import SafetyConfig, fast


def provenance(spec: PolicySpec, cfg: Any) -> dict[str, Any]:
    """What a result measured, as row fields: the checkpoint folder and its manifest's SHA-256,
    the control period the physics step really gives, and every setting that differs from the
    run's config (from the defaults without one), as JSON {key: {"run": old, "eval": new}}."""
    folder, sha, hashed = checkpoint_identity(spec)  # without a manifest: its learner.pt's hash
    steps, _ = control_steps(cfg.env.control.hz, cfg.env.physics.timestep)
    base, base_name = run_base_config(spec)
    return {
        "checkpoint": folder,
        "checkpoint_sha256": sha,
        "checkpoint_hashed": hashed,
        "physics_steps_per_control": steps,
        "control_period_s": steps * cfg.env.physics.timestep,
        "config_base": base_name,
        "config_changes": json.dumps(config_changes(base, cfg), sort_keys=True, default=str),
        "safety_filter": spec.safety is not None,
        **{  # the filter's settings; None without it
            f"safety_{f.name}": None if spec.safety is None else getattr(spec.safety, f.name)
            for f in dataclasses.fields(SafetyConfig)
        },
        # the filter's implementation: compiled lines equal the numpy ones to rounding only, and an
        # episode can amplify rounding (a contact by a hair), so a result says which ran
        "safety_kernel": None if spec.safety is None else fast.kernel_for(spec.safety),
    }


def provenance_line(row: dict[str, Any]) -> str:
    """The line under each table's protocol header that says what was measured."""
    checkpoint = (
        f"checkpoint {row['checkpoint']} ({_hashed(row)} sha256 {row['checkpoint_sha256'][:12]})"
        if row.get("checkpoint")
        else "no checkpoint"
    )
    return (
        f"Measured: {checkpoint}; control period {row['control_period_s']:g} s "
        f"({row['physics_steps_per_control']} physics steps); settings changed from "
        f"{row['config_base']}: {row['config_changes']}."
    )


def _hashed(row: dict[str, Any]) -> str:
    """Which file the checkpoint's hash is of (rows written before this field: the manifest)."""
    return (
        "manifest"
        if row.get("checkpoint_hashed", "manifest.json") == "manifest.json"
        else "no manifest; learner.pt"
    )

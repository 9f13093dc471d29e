# Mirrors .ci/run with the same pinned tools from .venv (run `bash tools/setup.sh` first), then
# `.venv/bin/pre-commit install --hook-type pre-commit --hook-type pre-push`.
# On commit: lint, format check, types, no file over 5 MB. On push: also the fast test tier (CI runs every test).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (rvop_dist/)
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false  # the files to check are configured in pyproject.toml
      - id: check-added-large-files
        name: no file over 5 MB (as check-added-large-files --maxkb=5120)
        # tests/test_tree_size.py checks the whole tree the same way; large artefacts are remade by
        # a command (experiments/README.md), never committed
        entry: bash -c 'big=$(find "$@" -maxdepth 0 -type f -size +5120k); [ -z "$big" ] || { echo "over 5 MB:" $big; exit 1; }' --
        language: system
      - id: fast-tests
        name: pytest -m "not slow and not ray"
        entry: .venv/bin/python -m pytest -q -m "not slow and not ray"
        language: system
        pass_filenames: false
        always_run: true
        stages: [pre-push]

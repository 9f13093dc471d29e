"""The README and the guide in docs/ say what the code does: every ``rvop-dist ...`` command in their
code blocks is accepted by the real argument parser (and the configs and ``--set``s it names load),
every relative link and image exists, the error messages they quote are the real ones, and what
they say about loading files matches the code. A renamed flag, config key or file fails here."""

from __future__ import annotations

import argparse
import inspect
import re
import shlex
from pathlib import Path

import pytest
import torch

from rvop_dist import cli
from rvop_dist.config import load_config

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# Research logs and the experiments' README: their links must hold too, but their commands are a
# record of what was run then, not what the CLI takes today.
RECORDS = [*sorted((ROOT / "docs" / "research").glob("*.md")), ROOT / "experiments" / "README.md"]
GUIDE = ROOT / "docs" / "what-happens-when.md"
PLACEHOLDERS = {"...", "…"}  # "rvop-dist launch --address auto ...": the rest is up to the reader


def _rel(page: Path) -> str:
    return str(page.relative_to(ROOT))


def code_blocks(text: str) -> list[tuple[str, str]]:
    """(language, body) of every fenced code block."""
    return re.findall(r"^```(\w*)\n(.*?)^```", text, flags=re.S | re.M)


def cli_calls(text: str) -> list[tuple[list[str], bool]]:
    """(arguments, runs) of every ``rvop-dist`` (or ``.venv/bin/rvop-dist``) call in the shell code
    blocks, and of the ``$ rvop-dist ...`` lines of the text blocks (examples of bad input, so
    ``runs`` is False: they only have to parse). Continuation lines are joined, ``# ...`` comments
    and placeholders dropped, a call ends at ``&&``, ``;`` or ``|``; optional parts written
    ``[--flag value]`` are kept without brackets."""
    calls = []
    for lang, body in code_blocks(text):
        shell = lang in ("bash", "sh", "shell", "console")
        if not shell and lang != "text":
            continue
        for line in re.sub(r"\\\n\s*", " ", body).splitlines():
            line = line.strip()
            if not shell:
                if not line.startswith("$ "):
                    continue
                line = line[2:]
            if "rvop-dist " not in line:
                continue
            tokens = shlex.split(line, comments=True)
            for i, tok in enumerate(tokens):
                if tok == "rvop-dist" or tok.endswith("/rvop-dist"):
                    args = []
                    for t in tokens[i + 1 :]:
                        if t in ("&&", ";", "|"):
                            break
                        args.append(t.strip("[]") if t.startswith("[") or t.endswith("]") else t)
                    calls.append(([a for a in args if a not in PLACEHOLDERS], shell))
    return calls


def _all_calls() -> list[tuple[str, list[str], bool]]:
    return [(_rel(p), call, runs) for p in PAGES for call, runs in cli_calls(p.read_text())]


CALLS = _all_calls()


def _option_strings(parser: argparse.ArgumentParser) -> set[str]:
    """Every option string of the parser and its subparsers, spelled out (argparse would also take
    an abbreviation, so a flag renamed to a longer name would still parse)."""
    names = set(parser._option_string_actions)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                names |= _option_strings(sub)
    return names


OPTIONS = _option_strings(cli.build_parser())


def test_the_pages_have_commands():
    assert len(CALLS) >= 50, len(CALLS)
    for page in ("README.md", "docs/training.md", "docs/evaluation.md", "docs/export.md"):
        assert any(p == page for p, _, _ in CALLS), page


@pytest.mark.parametrize(
    ("page", "call", "runs"), CALLS, ids=[f"{p}: {' '.join(c)[:70]}" for p, c, _ in CALLS]
)
def test_command_parses_and_its_config_loads(page, call, runs):
    try:
        args = cli.build_parser().parse_args(call)
    except SystemExit:
        pytest.fail(f"{page}: rvop-dist {' '.join(call)}: rejected by the CLI parser")
    for tok in call:
        if tok.startswith("--"):
            assert tok.split("=")[0] in OPTIONS, f"{page}: rvop-dist {' '.join(call)}: no option {tok}"
    configs = [Path(c) for c in getattr(args, "config", [])]
    for path in configs:
        assert (ROOT / path).is_file(), f"{page}: rvop-dist {' '.join(call)}: no file {path}"
    if not runs or (getattr(args, "resume", None) and args.command == "launch"):
        return  # a quoted bad input; a resumed run reads its own saved config first
    if hasattr(args, "overrides"):
        load_config([ROOT / p for p in configs], args.overrides)  # unknown keys, bad values


# --------------------------------------------------------------------------- links and length


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.S | re.M)
    return {_slug(h) for h in re.findall(r"^#+ (.+)$", text, flags=re.M)}


@pytest.mark.parametrize("page", [*PAGES, *RECORDS], ids=_rel)
def test_links_and_pictures_exist(page):
    text = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.S | re.M)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"https?:", target):
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        assert dest.exists(), f"{_rel(page)}: link to {target}: no such file"
        if anchor and dest.suffix == ".md":
            assert anchor in _anchors(dest), f"{_rel(page)}: link to {target}: no such heading"


def test_readme_is_a_front_page():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    assert not re.search(r"\bissues? #?\d", text, flags=re.I), "the front page names no issue numbers"
    assert "shared/" not in text  # a clone has no shared/: the reference page is docs/reference.md
    for page in ("training", "distributed", "evaluation", "scenes", "export", "method", "what-happens-when"):
        assert f"(docs/{page}.md)" in text, page


def test_readme_test_command_is_what_ci_runs():
    command = "bash tools/setup.sh && .venv/bin/python -m pytest -q"
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()
    assert ci[-1] == command
    assert command in (ROOT / "README.md").read_text()


def test_the_resume_section_names_files_that_exist():
    """The resume guarantees point at the test and the audit that back them."""
    section = GUIDE.read_text().split("## Resume\n", 1)[1].split("\n## ", 1)[0]
    for name in ("tests/test_resume_exact.py", "tools/soak_faults.py"):
        assert name in section and (ROOT / name).is_file(), name


# --------------------------------------------------------------------------- quoted messages


def _run(argv: list[str], capsys) -> str:
    assert cli.main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    return lines[-1]


def _quoted_pairs(page: Path) -> list[tuple[list[str], str]]:
    """``$ rvop-dist ARGS`` lines of the text blocks, each with the ``rvop-dist: ...`` line after it."""
    pairs = []
    for _lang, body in code_blocks(page.read_text()):
        lines = body.splitlines()
        for cmd, out in zip(lines, lines[1:], strict=False):
            if cmd.startswith("$ rvop-dist ") and out.startswith("rvop-dist: "):
                pairs.append((shlex.split(cmd[2:], comments=True)[1:], out))
    return pairs


PAIRS = [(p, argv, out) for p in PAGES for argv, out in _quoted_pairs(p) if "scene.yaml" not in argv]


def test_quoted_pairs_are_found():
    assert len(PAIRS) >= 3


@pytest.mark.parametrize(("page", "argv", "message"), PAIRS, ids=[" ".join(a) for _, a, _ in PAIRS])
def test_quoted_error_is_the_real_one(page, argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # "--resume runs/nothere" and friends: nothing of the repo is touched
    assert _run(argv, capsys) == message, _rel(page)


def test_readme_and_training_quote_the_real_unknown_key_message(capsys):
    real = _run(["config", "show", "--set", "sac.lrr=1"], capsys)
    assert real == "rvop-dist: config error: unknown key 'sac.lrr' (did you mean 'lr'?)"
    for page in ("README.md", "docs/training.md"):
        text = " ".join((ROOT / page).read_text().split())  # the README wraps it inside backticks
        assert real in text, page
    for page in PAGES:  # the old, made-up form
        assert "'sac.lrr'; did you mean" not in page.read_text(), _rel(page)


@pytest.mark.parametrize(
    ("scene", "needle"),
    [
        (
            "robots:\n  - {start: [-4, 0], goal: [4, 0]}\n  - {strat: [4, 0], goal: [-4, 0]}\n",
            "unknown field",
        ),
        ("robots:\n  - {start: [0, 0], goal: [4, 0]}\n  - {start: [0.3, 0], goal: [-4, 0]}\n", "overlaps"),
    ],
)
def test_quoted_scene_file_errors_are_the_real_ones(scene, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("scene.yaml").write_text(scene)
    real = _run(["scene", "show", "scene.yaml", "--out", "scene.png"], capsys)
    quoted = [out for argv, out in _quoted_pairs(GUIDE) if "scene.yaml" in argv and needle in out]
    assert quoted == [real]
    assert not Path("scene.png").exists()


def test_quoted_run_folder_refusal_is_the_real_one(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("runs/quickstart").mkdir(parents=True)
    Path("runs/quickstart/config.yaml").write_text("{}\n")
    argv = ["launch", "--local", "--config", str(ROOT / "configs/quickstart.yaml")]
    real = _run(argv, capsys)
    assert real in GUIDE.read_text()


# --------------------------------------------------------------------------- what is unpickled


class NotATensor:
    """Anything but a tensor or a plain container: the restricted unpickler must refuse it."""


def test_checkpoints_load_with_the_restricted_unpickler(tmp_path):
    from rvop_dist.train import checkpoint

    assert "weights_only=True" in inspect.getsource(checkpoint)
    assert "torch.load(weights_only=True)" in GUIDE.read_text()
    state = {"actor": {"w": torch.zeros(2)}, "extra": NotATensor()}
    counters = {"env_steps": 1, "updates": 1}
    folder = checkpoint.save_checkpoint(
        tmp_path, learner_state=state, counters={"counters": counters, **counters}
    )
    with pytest.raises(checkpoint.CheckpointError) as err:
        checkpoint.load_checkpoint(folder)
    quoted = (
        "holds objects other than tensors and plain containers; it is not loaded, "
        "since unpickling it could run arbitrary code"
    )
    assert quoted in str(err.value)
    assert quoted in " ".join(GUIDE.read_text().split())


def test_what_is_loaded_is_stated_exactly():
    from rvop_dist.deploy import network
    from rvop_dist.train import replay

    text = " ".join(GUIDE.read_text().split())
    assert "allow_pickle=False" in inspect.getsource(network._build)  # what load_exported reads with
    assert "numpy.load(allow_pickle=False)" in text
    assert "pa.ipc" in inspect.getsource(replay)
    assert "Arrow IPC" in text
    assert "restricted unpickler" in text
    for page in PAGES:  # the old overstatement
        assert "nothing is unpickled" not in page.read_text(), _rel(page)

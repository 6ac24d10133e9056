"""Every ``python train.py ...`` / ``python evaluate.py ...`` / ``python train_perception.py ...`` command shown in
README.md and docs/, and every step of `make reference-runs`, still composes (what ``--cfg job`` prints); the
reference steps also pass the start-up checks their command runs first."""

from __future__ import annotations

import re
import shlex

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import open_dict

from scripts.reference_runs import steps
from src.evaluation.checks import check_eval_config
from src.training.checks import check_perception_config, check_train_config
from tests.helpers import CONF_DIR, REPO

SCRIPTS = {"train.py": "train", "evaluate.py": "eval", "train_perception.py": "train_perception"}
COMMAND = re.compile(r"python (train|evaluate|train_perception)\.py(?=\s|$)")
PLACEHOLDER = re.compile(r"<[^<>]*>")  # runs:/<training run id>, <ckpt>, <same overrides>
HOLE = "PLACEHOLDER"


def documented_commands(text: str) -> list[tuple[str, str]]:
    """(script, argument string) of each command in a Markdown text: in fenced blocks line by line (a trailing
    backslash continues the line), elsewhere inside inline code spans (which may wrap)."""
    found, inline = [], []
    blocks = re.split(r"^```[^\n]*\n", text, flags=re.M)
    for i, chunk in enumerate(blocks):
        if i % 2 == 0:  # prose
            inline.append(chunk)
            continue
        for line in re.sub(r"\\\n\s*", " ", chunk).splitlines():
            found += _commands_in(line.split(" #")[0])
    for span in re.findall(r"`([^`]+)`", "\n".join(inline)):
        found += _commands_in(span.replace("\n", " "))
    return found


def _commands_in(line: str) -> list[tuple[str, str]]:
    out = []
    for m in COMMAND.finditer(line):
        rest = re.split(r"&&|\|\||;|\s\|\s|\s\d?>", line[m.end() :])[0]  # where the shell's next command starts
        out.append((f"{m.group(1)}.py", rest.strip()))
    return out


def overrides_of(args: str) -> list[str]:
    """The Hydra overrides of a command's arguments, a sweep's first value standing for the sweep (one job of
    ``-m`` composes as the first one does); flags such as ``-m`` and words of prose are dropped."""
    tokens = [t for t in shlex.split(PLACEHOLDER.sub(HOLE, args)) if "=" in t and not t.startswith("-")]
    tokens = [t for t in tokens if t.split("=", 1)[1] != HOLE]  # key=<value>: a template, nothing to compose
    out = []
    for override in OverridesParser.create().parse_overrides(tokens):
        if override.is_sweep_override():
            value = next(iter(override.sweep_string_iterator()))
            out.append(f"{override.get_key_element()}={value}")
        else:
            out.append(override.input_line)
    return out


def compose_command(script: str, overrides: list[str]):
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        return compose(config_name=SCRIPTS[script], overrides=overrides, return_hydra_config=True)


DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
SHOWN = sorted({(p.relative_to(REPO).as_posix(), s, a) for p in DOCS for s, a in documented_commands(p.read_text())})


def test_the_docs_show_commands_to_check():
    assert len(SHOWN) >= 20, SHOWN
    assert any(path == "README.md" and script == "evaluate.py" for path, script, _ in SHOWN)


@pytest.mark.parametrize(("path", "script", "args"), SHOWN, ids=[f"{p}:{s} {a}"[:90] for p, s, a in SHOWN])
def test_every_documented_command_composes(path, script, args):
    compose_command(script, overrides_of(args))


def test_a_command_broken_by_hand_does_not_compose(tmp_path):
    text = (
        (REPO / "README.md")
        .read_text()
        .replace("python train.py experiment=robust", "python train.py experiment=robuste", 1)
    )
    broken = [(s, a) for s, a in documented_commands(text) if "experiment=robuste" in a]
    assert broken, "the README shows `python train.py experiment=robust`"
    with pytest.raises(Exception, match="robuste"):
        compose_command(*broken[0][:1], overrides_of(broken[0][1]))
    assert overrides_of("-m seed=0,1,2 model=lstm3 eval/failures=<profile>") == ["seed=0", "model=lstm3"]
    assert documented_commands("run `python evaluate.py checkpoint=runs:/<run id>\neval.episodes=5` then") == [
        ("evaluate.py", "checkpoint=runs:/<run id> eval.episodes=5")
    ]


@pytest.mark.parametrize("step", steps(), ids=lambda s: s.name)
def test_every_reference_step_composes_and_passes_its_checks(step, tmp_path):
    cfg = compose_command(step.script, step.command()[2:])
    with open_dict(cfg):
        del cfg["hydra"]
        cfg.paths.mlruns_dir = str(tmp_path)
    checks = {"train.py": check_train_config, "train_perception.py": check_perception_config}
    checks.get(step.script, check_eval_config)(cfg)

"""The README's commands are the tools' commands: every `truss-codesign`/`truss-host` line in
its code blocks names a real command with options it has and as many arguments as it takes,
and the ones that need no hardware and no search or training run as shown, on the committed
files, the emulator included."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import click
import pytest
from host_helpers import ENV, start_sil

from codesign.cli import cli as codesign_cli
from host.cli import cli as host_cli

ROOT = Path(__file__).resolve().parents[1]
PROGRAMS = {"truss-codesign": codesign_cli, "truss-host": host_cli}


def readme_commands() -> list[list[str]]:
    """Every command line of the README's indented code blocks, comments and `&` removed,
    continuation lines joined, split as a shell would."""
    out, pending = [], ""
    text = (ROOT / "README.md").read_text()
    for block in re.split(r"\n(?! {4})[^\n]*", text):  # runs of indented lines
        if "-->" in block:  # the diagram, not commands
            continue
        for raw in block.splitlines():
            line = pending + raw.strip()
            words, pending = _words(line), ""
            if words is None:
                pending = line[:-1] + " "
            elif words and words[0] in PROGRAMS:
                out.append(words)
    return out


def _words(line: str) -> list[str] | None:
    """A shell line as words, without comments, `&` and what follows `&&`; None when the
    line continues on the next one."""
    if line.endswith("\\"):
        return None
    words = shlex.split(line, comments=True)
    if words and words[-1] == "&":
        words = words[:-1]
    if "&&" in words:
        words = words[: words.index("&&")]
    return words


COMMANDS = readme_commands()


def _command(words: list[str]) -> click.Command:
    group = PROGRAMS[words[0]]
    ctx = click.Context(group)
    cmd = group.get_command(ctx, words[1])
    assert cmd is not None, f"README: {words[0]} has no command {words[1]!r}: {shlex.join(words)}"
    return cmd


def test_the_readme_shows_the_commands_of_every_users_road() -> None:
    shown = {(w[0], w[1]) for w in COMMANDS}
    for prog, group in PROGRAMS.items():
        names = group.list_commands(click.Context(group))
        assert len(names) >= 5, (prog, names)
        for name in names:
            assert (prog, name) in shown, f"the README shows no `{prog} {name}`"


@pytest.mark.parametrize("words", COMMANDS, ids=[" ".join(w[:3]) for w in COMMANDS])
def test_every_readme_command_has_the_options_and_arguments_it_shows(words) -> None:
    cmd = _command(words)
    options = {}
    for p in cmd.params:
        if isinstance(p, click.Option):
            for o in (*p.opts, *p.secondary_opts):
                options[o] = p
    n_args = sum(p.nargs for p in cmd.params if isinstance(p, click.Argument))
    positional, rest = [], list(words[2:])
    while rest:
        w = rest.pop(0)
        if w.startswith("--"):
            assert w in options, f"README: `{words[0]} {words[1]}` has no option {w}"
            if not (options[w].is_flag or options[w].count):
                assert rest, f"README: {w} needs a value"
                rest.pop(0)
        else:
            positional.append(w)
    assert len(positional) == n_args, (shlex.join(words), positional)


def _run(words: list[str], cwd: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name(words[0])
    r = subprocess.run(
        [str(exe), *words[1:]], cwd=cwd, capture_output=True, text=True, env=ENV, timeout=300
    )
    assert r.returncode == 0, f"{shlex.join(words)}\n{r.stdout}\n{r.stderr}"
    return r


def _workdir(tmp_path: Path) -> Path:
    """A folder where the README's relative paths reach the committed examples and its
    outputs land in the test's own folder."""
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    return tmp_path


def _uses_only_committed_files(words: list[str]) -> bool:
    text = " ".join(words)
    return "runs/" not in text and "my.json" not in text and "/dev/" not in text


OFFLINE = [
    w
    for w in COMMANDS
    if w[0] == "truss-codesign"
    and w[1] in ("check", "simulate", "build-sheet")
    and _uses_only_committed_files(w)
]


def test_the_readme_shows_commands_on_committed_files() -> None:
    assert len(OFFLINE) >= 4  # check, two simulations, the build sheet


@pytest.mark.slow
@pytest.mark.parametrize("words", OFFLINE, ids=[" ".join(w[1:3]) for w in OFFLINE])
def test_readme_commands_on_committed_files_run_as_shown(words, tmp_path) -> None:
    cwd = _workdir(tmp_path)
    _run(words, cwd)
    for i, w in enumerate(words):
        if w in ("--out", "--rrd"):
            assert (cwd / words[i + 1]).exists(), f"{shlex.join(words)} wrote no {words[i + 1]}"


@pytest.mark.slow
def test_the_readme_runs_a_committed_policy_on_the_emulator(tmp_path) -> None:
    sil_words = next(w for w in COMMANDS if w[1] == "sil" and "examples/table_policies" in str(w))
    run_words = next(w for w in COMMANDS if w[1] == "run" and "examples/table_policies" in str(w))
    cwd = _workdir(tmp_path)
    link = str(tmp_path / "plant.sock")
    sil_args = [link if a == "/tmp/plant.sock" else a for a in sil_words[2:]]
    sil = start_sil(*[str(ROOT / a) if a.startswith("examples/") else a for a in sil_args])
    try:
        run = [sil.port if a == "/dev/pts/N" else a for a in run_words]
        run = [link if a == "/tmp/plant.sock" else a for a in run]
        r = _run(run, cwd)
        moved = re.search(r"twin: moved ([-+][\d.]+) m forward", r.stdout)
        assert moved and float(moved.group(1)) > 0.5, r.stdout  # the committed walk: 0.69 m
        assert (cwd / "forward_run.rrd").exists()
    finally:
        sil.stop()


def test_the_files_the_guides_name_exist() -> None:
    """A module or file named in the READMEs or docs/ exists, so a rename cannot leave the
    guides pointing at nothing."""
    named = re.compile(
        r"(?<![\w/.-])((?:sim|codesign|host|export|bench|firmware|tests|examples|docs)/[\w/.-]+\.\w+)"
    )
    missing = []
    guides = [ROOT / "README.md", ROOT / "host" / "README.md", ROOT / "firmware" / "README.md"]
    for doc in [*guides, *sorted((ROOT / "docs").glob("*.md"))]:
        if doc.name == "experiments.md":  # a log: it names files as they were
            continue
        for path in named.findall(doc.read_text()):
            if not (ROOT / path).exists():
                missing.append(f"{doc.relative_to(ROOT)}: {path}")
    assert not missing, missing

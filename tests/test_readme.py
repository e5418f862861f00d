"""The README holds as written.

* every ```python block runs in a fresh interpreter (each is self-contained and small);
* every ```toml block is a sweep file that ``lapjax.runs.sweep.load`` accepts;
* every ``lapjax ...`` command line -- in a shell block or an inline code span -- parses
  with the CLI's own parsers (the subcommand's, and for ``sweep`` the parser of the flags
  after ``FILE`` / ``report``), and the methods a benchmark line names exist;
* the cheap commands run, and ``lapjax plan --preset paper`` prints the worked example
  shown in the README, line for line;
* every relative link points at a file of the repository, and ``make`` has the targets
  the README names;
* ``lapjax train --help`` lists every preset, descriptor and reward there is.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _fenced(lang: str) -> list[str]:
    return [m.group(1) for m in re.finditer(rf"```{lang}\n(.*?)```", README, re.S)]


def _shell_lines() -> list[str]:
    """Every ``lapjax ...`` line of the README's shell blocks (continuations joined,
    ``srun`` and ``.venv/bin/`` dropped): complete commands."""
    lines = []
    for block in _fenced("bash"):
        for line in block.replace("\\\n", " ").splitlines():
            s = re.sub(r"^(srun |\.venv/bin/)", "", line.strip())
            if s.startswith("lapjax "):
                lines.append(s)
    return lines


def _inline_commands() -> list[str]:
    """Every ``lapjax ...`` inline code span of the prose (``[--flag]`` usage brackets opened):
    a command or the part of one the sentence is about."""
    prose = re.sub(r"```.*?```", "", README, flags=re.S)
    return [re.sub(r"\[([^\]]*)\]", r"\1", m.group(1))
            for m in re.finditer(r"`([^`\n]+)`", prose) if re.match(r"lapjax [a-z-]", m.group(1))]


def _argv(line: str) -> list[str]:
    argv = shlex.split(line, comments=True)
    assert argv[0] == "lapjax"
    return argv[1:]


def _optional_flags(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``parser`` and its subparsers with no flag required (for a span that shows part of a
    command: each flag it shows must exist and take its value, the rest may be missing)."""
    for action in parser._actions:
        if action.option_strings:
            action.required = False
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _optional_flags(sub)
    return parser


def _parse(argv: list[str], complete: bool = True) -> argparse.Namespace:
    """Parse ``argv`` the way ``lapjax`` does, without running anything; a bad flag fails
    (and with ``complete``, a missing required one)."""
    from lapjax import cli
    from lapjax.commands import sweep as sweep_cmd

    parser, modules = cli._build()
    if not complete and len(argv) <= 2 and not any(a.startswith("-") for a in argv):
        # a span naming a command ("`lapjax sweep`", "`lapjax bench env`"): it must exist
        assert argv[0] in modules, argv
        if len(argv) == 2 and argv[0] == "bench":
            from lapjax.commands import bench

            assert argv[1] in bench._BENCHES, argv
        elif len(argv) == 2:
            assert argv[0] == "sweep" and argv[1] == "report", argv
        return argparse.Namespace(command=argv[0])
    if not complete:
        _optional_flags(parser)
    args = parser.parse_args(argv)  # argparse exits 2 on an unknown flag or a bad choice
    if args.command == "sweep":
        rest = sweep_cmd.rest_parser(args)
        if not complete:
            _optional_flags(rest)
        rest.parse_args(args.rest)  # raises InputError when bad
    if args.command == "bench" and args.bench == "sample-efficiency":
        from lapjax.bench import sample_efficiency

        sample_efficiency._parse(args)  # the method names it lists exist
    return args


SHELL = _shell_lines()
INLINE = _inline_commands()
COMMANDS = SHELL + INLINE


def test_the_readme_has_commands_to_check():
    assert len(SHELL) >= 15 and len(INLINE) >= 10
    assert {_argv(c)[0] for c in SHELL} >= {"plan", "train", "sweep", "evaluate", "render",
                                             "bench", "info"}


@pytest.mark.parametrize("line", COMMANDS)
def test_every_command_line_parses(line, capsys):
    try:
        _parse(_argv(line), complete=line in SHELL)
    except SystemExit:  # argparse's error exit
        pytest.fail(f"{line!r} does not parse: {capsys.readouterr().err.strip()}")
    except ValueError as e:  # InputError from the sweep / bench parsers
        pytest.fail(f"{line!r} does not parse: {e}")


def test_a_wrong_flag_is_caught():
    """The check above can fail: a flag the CLI does not have is refused."""
    with pytest.raises(SystemExit):
        _parse(["train", "--preset", "fast", "--no-such-flag", "--out", "x"])
    with pytest.raises(SystemExit):
        _parse(["train", "--preset", "fast", "--no-such-flag"], complete=False)
    with pytest.raises(SystemExit):  # a shell line must be complete
        _parse(["train", "--preset", "fast"])
    with pytest.raises(ValueError):
        _parse(["sweep", "report", "DIR", "--no-such-flag"])
    with pytest.raises(ValueError):
        _parse(["bench", "sample-efficiency", "--methods", "efficient,no-such-method"])


def _run(argv: list[str], cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, "-m", "lapjax.cli", *argv], cwd=cwd, env=env,
                       capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"lapjax {' '.join(argv)}: {p.stderr[-2000:]}"
    return p


def test_the_worked_example_prints_what_the_readme_shows(tmp_path):
    section = README.split("## The paper's worked example", 1)[1]
    shown = re.search(r"```\n(.*?)```", section, re.S).group(1)
    assert "lapjax plan --preset paper" in section.split("```", 1)[0]
    out = _run(["plan", "--preset", "paper"], tmp_path).stdout
    assert out.strip().splitlines() == shown.strip().splitlines()


@pytest.mark.parametrize("line", sorted({c.split("#")[0].strip() for c in COMMANDS
                                         if re.match(r"lapjax (plan|info)( |$)", c)}))
def test_the_cheap_commands_run(line, tmp_path):
    from lapjax import jsonout

    argv = _argv(line)
    out = _run(argv, tmp_path).stdout
    if "--json" in argv:
        jsonout.loads_strict(out)
    if "--plot" in argv:
        assert (tmp_path / argv[argv.index("--plot") + 1]).stat().st_size > 0


@pytest.mark.parametrize("i", range(len(_fenced("python"))))
def test_python_block_runs_in_a_fresh_interpreter(i, tmp_path):
    code = _fenced("python")[i]
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                       text=True, timeout=600, env={**os.environ, "MPLBACKEND": "Agg"})
    assert p.returncode == 0, f"README python block {i}:\n{code}\n{p.stderr[-3000:]}"


def test_the_python_blocks_are_there():
    blocks = _fenced("python")
    assert len(blocks) >= 2 and any("plan(" in b for b in blocks)
    assert any("LaparoscopeEnv" in b for b in blocks)


@pytest.mark.parametrize("i", range(len(_fenced("toml"))))
def test_toml_block_is_a_sweep_file(i, tmp_path):
    from lapjax.runs import sweep

    f = tmp_path / "s.toml"
    f.write_text(_fenced("toml")[i])
    spec = sweep.load(f)
    assert sweep.n_runs(spec) >= 1


def test_relative_links_exist():
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", README)
    rel = [u for u in links if not re.match(r"[a-z]+://", u)]
    assert rel, "no relative links found"
    missing = [u for u in rel if not (ROOT / u).exists()]
    assert not missing, missing


def test_make_targets_exist():
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([a-z][\w-]*):", makefile, re.M))
    named = set(re.findall(r"`make ([a-z][\w-]*)`", README)) | set(
        re.findall(r"^make ([a-z][\w-]*)", "\n".join(_fenced("bash")), re.M))
    assert named >= {"demo", "test"}
    assert named <= targets, named - targets


def test_train_help_lists_every_choice():
    from lapjax.env import descriptors, rewards
    from lapjax.train import presets
    from lapjax.commands import train

    assert tuple(train.DESCRIPTORS) == tuple(sorted(descriptors.names()))
    assert tuple(train.REWARDS) == tuple(sorted(rewards.names()))
    p = argparse.ArgumentParser()
    train.add_arguments(p)
    text = " ".join(p.format_help().split())
    for name in [*presets.PRESETS, *descriptors.names(), *rewards.names()]:
        assert re.search(rf"\b{re.escape(name)}\b", text), name


def test_bench_help_is_not_garbled():
    p = _run(["bench", "--help"], ROOT)
    assert "option_strings" not in p.stdout and "95 % success" in " ".join(p.stdout.split())
    for name in ("planner", "env", "learner", "sweep", "sample-efficiency"):
        assert name in p.stdout

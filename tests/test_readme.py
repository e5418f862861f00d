"""The README and every page under docs/ hold as written.

Pages: ``README.md`` and every ``docs/**/*.md``.  On each page:

* every ```python block runs in a fresh interpreter (each is self-contained and small; it
  runs in an empty directory where ``runs/reward_shaping`` is a copy of a committed sweep's
  ``results.csv``, the one sweep a snippet reads); a ```py block needs an optional extra or
  trains for long, so it is only compiled;
* every ```toml block is a sweep file that ``lapjax.runs.sweep.load`` accepts;
* every ``lapjax ...`` command line -- in a shell block, an indented code block or an inline
  code span -- parses with the CLI's own parsers (the subcommand's, and for ``sweep`` the
  parser of the flags after ``FILE`` / ``report``), and the methods a benchmark line names
  exist (pages under ``docs/results/`` are records: a method they name may have been
  renamed since, see ``FORMER_METHODS``);
* every script a command runs (``python benchmarks/X.py``, ``bash X.sh``, ``python -m M``)
  exists;
* the cheap commands run, and ``lapjax plan --preset paper`` prints the worked example
  shown in docs/cli.md, line for line;
* every relative link points at a file of the repository, and a link's ``#anchor`` at a
  heading of the page it names; ``make`` has the targets the pages name;
* docs/README.md links every page directly in docs/ and docs/results/README.md, and every
  page under docs/ can be reached from it by links;
* the README is at most 250 lines, in the order of its outline, with its Python example of
  at most 15 lines (plan + env + train) and a headline table of at most 8 rows;
* ``lapjax train --help`` lists every preset, descriptor and reward there is.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README = (ROOT / "README.md").read_text()
PAGES = [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]
TEXT = {p: p.read_text() for p in PAGES}
COMMANDS_ = ("plan", "train", "sweep", "evaluate", "render", "bench", "demo", "info")
#: benchmark methods that records under docs/results/ name as they ran, renamed since
FORMER_METHODS = {"efficient-utd-4-gamma-rise"}


def _rel(page: Path) -> str:
    return page.relative_to(ROOT).as_posix()


def _is_record(page: Path) -> bool:
    return (DOCS / "results") in page.parents


_FENCE = re.compile(r"^```([\w-]*)[^\n]*\n(.*?)^```", re.M | re.S)


def _fenced(text: str, *langs: str) -> list[str]:
    return [m.group(2) for m in _FENCE.finditer(text) if m.group(1) in langs]


def _prose(text: str) -> str:
    """The page without its fenced blocks."""
    return _FENCE.sub("", text)


def _indented(text: str) -> list[str]:
    """The indented code blocks of the prose (4+ spaces after a blank line)."""
    blocks, cur, prev_blank = [], None, True
    for line in _prose(text).splitlines():
        if cur is not None and (line.startswith("    ") or not line.strip()):
            cur.append(line)
            continue
        if cur is not None:
            blocks.append("\n".join(cur))
            cur = None
        if prev_blank and line.startswith("    ") and line.strip():
            cur = [line]
        prev_blank = not line.strip()
    if cur is not None:
        blocks.append("\n".join(cur))
    return blocks


_PREFIX = re.compile(r"^(srun |\.venv/bin/|/usr/bin/time |env |[A-Z_][A-Z0-9_]*=\S+ )+")
_LAPJAX = re.compile(rf"^lapjax (--matmul-precision \S+ )?({'|'.join(COMMANDS_)})\b")


def _shell_lines(text: str) -> list[str]:
    """Every ``lapjax ...`` line of the page's shell and indented code blocks (continuations
    joined; ``srun``, ``.venv/bin/``, ``/usr/bin/time``, ``env`` and ``VAR=value`` dropped):
    complete commands."""
    lines = []
    for block in _fenced(text, "bash", "sh", "shell") + _indented(text):
        for line in block.replace("\\\n", " ").splitlines():
            s = _PREFIX.sub("", line.strip())
            if _LAPJAX.match(s):
                lines.append(re.sub(r"\[(--[^\]]*)\]", r"\1", s))  # [--optional flags] opened
    return lines


def _spans(text: str) -> list[str]:
    return re.findall(r"`([^`\n]+)`", _prose(text))


def _inline_commands(text: str) -> list[str]:
    """Every ``lapjax ...`` inline code span of the prose (``[--flag]`` usage brackets opened):
    a command or the part of one the sentence is about."""
    return [re.sub(r" *(…|\.\.\.)$", "", re.sub(r"\[([^\]]*)\]", r"\1", s))  # "…": and the rest
            for s in _spans(text) if re.match(r"lapjax [a-z-]", s)]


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


def _parse(argv: list[str], complete: bool = True, record: bool = False) -> argparse.Namespace:
    """Parse ``argv`` the way ``lapjax`` does, without running anything; a bad flag fails
    (and with ``complete``, a missing required one).  ``record``: a method renamed since
    (``FORMER_METHODS``) is allowed."""
    from lapjax import cli
    from lapjax.commands import sweep as sweep_cmd

    parser, modules = cli._build()
    naming = not complete and len(argv) <= 2 and not any(a.startswith("-") for a in argv)
    if naming and not (argv[0] == "sweep" and argv[1:] not in ([], ["report"])):  # not "sweep FILE"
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

        if record and args.methods:
            args.methods = ",".join(m for m in args.methods.split(",")
                                    if m.strip() not in FORMER_METHODS) or "fast"
        sample_efficiency._parse(args)  # the method names it lists exist
    return args


def _collect():
    shell, inline = [], []
    for p in PAGES:
        shell += [(p, c) for c in _shell_lines(TEXT[p])]
        inline += [(p, c) for c in _inline_commands(TEXT[p])]
    return shell, inline


SHELL, INLINE = _collect()
COMMANDS = [(p, c, True) for p, c in SHELL] + [(p, c, False) for p, c in INLINE]


def test_the_pages_have_commands_to_check():
    readme = [c for p, c in SHELL + INLINE if p.name == "README.md" and p.parent == ROOT]
    assert len(readme) >= 10
    assert {_argv(c)[0] for _, c in SHELL} >= set(COMMANDS_) - {"demo"}
    assert len(SHELL) >= 40 and len(INLINE) >= 40


@pytest.mark.parametrize("page,line,complete", COMMANDS,
                         ids=[f"{_rel(p)}:{c[:60]}" for p, c, _ in COMMANDS])
def test_every_command_line_parses(page, line, complete, capsys, monkeypatch):
    from lapjax.bench import sb3_peer

    monkeypatch.setattr(sb3_peer, "require", lambda *a, **k: None)  # the peers extra need not be installed
    try:
        _parse(_argv(line), complete=complete, record=_is_record(page))
    except SystemExit:  # argparse's error exit
        pytest.fail(f"{_rel(page)}: {line!r} does not parse: {capsys.readouterr().err.strip()}")
    except ValueError as e:  # InputError from the sweep / bench parsers
        pytest.fail(f"{_rel(page)}: {line!r} does not parse: {e}")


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
    with pytest.raises(ValueError):  # a former name is allowed in records only
        _parse(["bench", "sample-efficiency", "--methods", "efficient-utd-4-gamma-rise"])
    _parse(["bench", "sample-efficiency", "--methods", "efficient-utd-4-gamma-rise"], record=True)


def test_the_command_extraction_sees_every_form():
    text = ("```bash\nsrun lapjax info --json\n```\n\n    /usr/bin/time env A=1 lapjax plan \\\n"
            "        --preset paper\n\nSee `lapjax sweep report DIR [--json]`.\n")
    assert _shell_lines(text) == ["lapjax info --json", "lapjax plan          --preset paper"]
    assert _inline_commands(text) == ["lapjax sweep report DIR --json"]


_SCRIPT = re.compile(r"(?:python3?|bash) +((?:benchmarks|docs|notebooks|tests)/[\w./-]+)"
                     r"|^((?:benchmarks|docs)/[\w./-]+\.sh)\b|python3? -m +([\w.]+)", re.M)


def _scripts() -> list[tuple[Path, str]]:
    out = []
    for p in PAGES:
        t = TEXT[p]
        chunks = _fenced(t, "bash", "sh", "shell") + _indented(t) + _spans(t)
        for chunk in chunks:
            for line in chunk.replace("\\\n", " ").splitlines():
                for m in _SCRIPT.finditer(_PREFIX.sub("", line.strip())):
                    out.append((p, next(g for g in m.groups() if g)))
    return sorted(set(out))


def test_every_script_a_command_runs_exists():
    import importlib.util

    found = _scripts()
    assert any(s == "benchmarks/heldout.sh" for _, s in found)
    missing = []
    for page, s in found:
        ok = (importlib.util.find_spec(s) is not None if "/" not in s and not s.endswith((".py", ".sh"))
              else (ROOT / s).exists())
        if not ok:
            missing.append(f"{_rel(page)}: {s}")
    assert not missing, missing


def _run(argv: list[str], cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, "-m", "lapjax.cli", *argv], cwd=cwd, env=env,
                       capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"lapjax {' '.join(argv)}: {p.stderr[-2000:]}"
    return p


def test_the_worked_example_prints_what_the_docs_show(tmp_path):
    section = TEXT[DOCS / "cli.md"].split("## The paper's worked example", 1)[1]
    shown = re.search(r"```\n(.*?)```", section, re.S).group(1)
    assert "lapjax plan --preset paper" in section.split("```", 1)[0]
    out = _run(["plan", "--preset", "paper"], tmp_path).stdout
    assert out.strip().splitlines() == shown.strip().splitlines()


CHEAP = sorted({c.split("#")[0].strip() for _, c, _ in COMMANDS
                if re.match(r"lapjax (plan|info)( |$)", c) and "[" not in c
                and not re.search(r"\b[A-Z]{2,}\b", c)})  # no placeholders


@pytest.mark.parametrize("line", CHEAP)
def test_the_cheap_commands_run(line, tmp_path):
    from lapjax import jsonout

    argv = _argv(line)
    out = _run(argv, tmp_path).stdout
    if "--json" in argv:
        jsonout.loads_strict(out)
    if "--plot" in argv:
        assert (tmp_path / argv[argv.index("--plot") + 1]).stat().st_size > 0


def _blocks(lang: str) -> list[tuple[Path, int, str]]:
    return [(p, i, b) for p in PAGES for i, b in enumerate(_fenced(TEXT[p], lang))]


PYTHON = _blocks("python")


@pytest.mark.parametrize("page,i,code", PYTHON, ids=[f"{_rel(p)}:{i}" for p, i, _ in PYTHON])
def test_python_block_runs_in_a_fresh_interpreter(page, i, code, tmp_path):
    sweep = tmp_path / "runs" / "reward_shaping"  # the sweep docs/SWEEP_REPORT.md reads
    sweep.mkdir(parents=True)
    shutil.copy(DOCS / "results" / "reward_her" / "results.csv", sweep / "results.csv")
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                       text=True, timeout=600, env={**os.environ, "MPLBACKEND": "Agg"})
    assert p.returncode == 0, f"{_rel(page)} python block {i}:\n{code}\n{p.stderr[-3000:]}"


@pytest.mark.parametrize("page,i,code", _blocks("py"), ids=[f"{_rel(p)}:{i}" for p, i, _ in _blocks("py")])
def test_py_block_compiles(page, i, code):
    compile(code, f"{_rel(page)} py block {i}", "exec")


def test_the_python_blocks_are_there():
    blocks = [b for _, _, b in PYTHON]
    assert len(blocks) >= 4 and any("plan(" in b for b in blocks)
    assert any("LaparoscopeEnv" in b for b in blocks)
    assert any("gymnasium" in b for b in blocks)


TOML = _blocks("toml")


@pytest.mark.parametrize("page,i,text", TOML, ids=[f"{_rel(p)}:{i}" for p, i, _ in TOML])
def test_toml_block_is_a_sweep_file(page, i, text, tmp_path):
    from lapjax.runs import sweep

    f = tmp_path / "s.toml"
    f.write_text(text)
    spec = sweep.load(f)
    assert sweep.n_runs(spec) >= 1


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(text: str) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for m in re.finditer(r"^#{1,6} +(.+?) *#*$", _prose(text), re.M):
        s = _slug(m.group(1))
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def _links(text: str) -> list[str]:
    prose = re.sub(r"`[^`\n]*`", "``", _prose(text))
    return re.findall(r"\]\(([^)\s]+)\)", prose)


def test_slugs_are_githubs():
    assert _slug("Sweep files (`lapjax sweep FILE --out DIR`)") == "sweep-files-lapjax-sweep-file---out-dir"
    assert _slug("`efficient` on the validation split") == "efficient-on-the-validation-split"


def test_relative_links_exist():
    bad = []
    n = 0
    for page in PAGES:
        for url in _links(TEXT[page]):
            if re.match(r"[a-z]+:", url):
                continue
            n += 1
            path, _, anchor = url.partition("#")
            target = (page.parent / path).resolve() if path else page
            if not target.exists():
                bad.append(f"{_rel(page)}: {url} (no such file)")
            elif anchor and target.suffix == ".md" and anchor not in _anchors(target.read_text()):
                bad.append(f"{_rel(page)}: {url} (no such heading)")
    assert n > 50, "too few relative links found"
    assert not bad, bad


def test_the_docs_index_lists_every_page():
    index = DOCS / "README.md"
    direct = {(index.parent / u.partition("#")[0]).resolve() for u in _links(TEXT[index])}
    must = {p.resolve() for p in DOCS.glob("*.md") if p != index} | {(DOCS / "results" / "README.md").resolve()}
    assert not must - direct, sorted(_rel(p) for p in must - direct)
    # every page under docs/ is reachable from the index by links
    seen, todo = {index.resolve()}, [index.resolve()]
    while todo:
        page = todo.pop()
        for u in _links(page.read_text()):
            path = u.partition("#")[0]
            if not path or re.match(r"[a-z]+:", u):
                continue
            t = (page.parent / path).resolve()
            if t.is_dir() and (t / "README.md").exists():
                t = t / "README.md"
            if t.suffix == ".md" and t.exists() and t not in seen:
                seen.add(t)
                todo.append(t)
    unreached = {p.resolve() for p in DOCS.rglob("*.md")} - seen
    assert not unreached, sorted(_rel(p) for p in unreached)


def test_make_targets_exist():
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([a-z][\w-]*):", makefile, re.M))
    named = set()
    for p in PAGES:
        named |= set(re.findall(r"`make ([a-z][\w-]*)`", TEXT[p]))
        named |= set(re.findall(r"^make ([a-z][\w-]*)", "\n".join(_fenced(TEXT[p], "bash")), re.M))
    assert named >= {"demo", "test", "notebooks"}
    assert named <= targets, named - targets


def test_the_readme_is_short_and_in_order():
    lines = README.splitlines()
    assert len(lines) <= 250, f"README.md has {len(lines)} lines"
    heads = [l[3:] for l in lines if l.startswith("## ")]
    order = ["Results", "Quick start", "Python", "Command line", "Extend it", "Documentation"]
    at = [next(i for i, h in enumerate(heads) if h.startswith(o)) for o in order]
    assert at == sorted(at), heads
    intro = lines[1:next(i for i, l in enumerate(lines) if l.startswith("!["))]
    assert sum(1 for l in intro if l.strip()) <= 6  # what lapjax is, then a figure
    results = README.split("## Results", 1)[1].split("\n## ", 1)[0]
    table = [l for l in results.splitlines() if l.startswith("|")]
    assert 3 <= len(table) - 2 <= 8  # header and rule, then at most 8 rows
    for row in ("`efficient`", "`fast`", "SAC", "PPO", "SB3", "the paper"):
        assert row in "\n".join(table[2:]), row
    caption = results.split("\nValidation split:", 1)[1].split("\n\n", 1)[0]
    assert len(caption.strip().splitlines()) <= 4
    for word in ("CPU", "validation", "test split", "tuning", "HER"):
        assert word in results, word
    example = _fenced(README, "python")
    assert len(example) == 1 and len(example[0].strip().splitlines()) <= 15
    assert all(s in example[0] for s in ("plan(", "LaparoscopeEnv(", "run_training("))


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

"""Every example in README.md and docs/*.md runs: ``python`` blocks (doctests too), ``console``
blocks and the command outputs that the prose shows.

The documents are parsed with sybil; each example is one test, with the id
``FILE:LINE`` (``README.md:104``, ``docs/engine.md:15``). The examples of one document share
one namespace and run in document order (selecting one test runs the examples before it
first), in a temporary working directory holding copies of ``scenarios/`` and ``studies/``,
so relative paths work and nothing is written into the repository.

The markers (HTML comments, invisible on the rendered page) are documented in README.md,
"Examples in the docs":

- ``<!-- skip: next "reason" -->`` (sybil's): the next example is an illustration only;
  the reason is shown as the test's skip reason.
- ``<!-- output: checked -->`` before a ``console`` block: the lines after each ``$`` command
  are compared with what it printed.
- ``<!-- exit-code: N -->`` before a ``console`` block: its commands exit with ``N``.
- ``<!-- output-of: COMMAND -->`` before any other fenced block: the block is ``COMMAND``'s
  output, compared the same way.

A ``console`` block is a list of ``$ command`` lines, each followed by its output. A leading
``.venv/bin/`` is dropped; ``predsync ...`` runs in this process (``predsync.cli.main``, stdout
and stderr captured), ``python ...`` with this interpreter, anything else as a process. The
pipes the docs use, ``| grep [-E] PATTERN``, ``| sed -n A,Bp``, ``| head -N`` and ``| tail -N``,
are applied here. Output is compared as an in-order subsequence of the lines printed (stdout,
then stderr), whitespace runs counting as one space and ``...`` matching anything within a
line (a line of only ``...`` marks an excerpt).
"""

from __future__ import annotations

import contextlib
import doctest
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from unittest import SkipTest

import pytest
from sybil import Document, Example, Region
from sybil.evaluators.skip import Skipper
from sybil.parsers.markdown import PythonCodeBlockParser, SkipParser
from sybil.parsers.markdown.lexers import (
    DirectiveInHTMLCommentLexer,
    FencedCodeBlockLexer,
    RawFencedCodeBlockLexer,
)

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: folders of the repository copied into every document's working directory
SHARED = ("scenarios", "studies")
#: the markers of this module (sybil's own ``skip`` aside)
MARKERS = ("output", "output-of", "exit-code")
#: at least this many examples are collected (the docs promise it)
MIN_EXAMPLES = 30


# ----------------------------------------------------------------------------- lexing


@dataclass(frozen=True)
class Block:
    """A fenced block: ``start`` (its opening fence) .. ``end`` (after its closing fence)."""

    start: int
    end: int
    language: str
    source: str


@dataclass(frozen=True)
class Marker:
    start: int
    end: int
    directive: str
    argument: str
    block: Block | None  # the fenced block it stands before (only comments between)


_ANY_FENCE = RawFencedCodeBlockLexer(
    info_pattern=re.compile(r"(?P<language>[\w+-]*)[^\n]*$\n", re.MULTILINE),
    mapping={"language": "language", "source": "source"},
)
_MARKER = DirectiveInHTMLCommentLexer(
    directive="|".join(re.escape(m) for m in sorted(MARKERS, key=len, reverse=True)),
    arguments=".*?",
    mapping={"directive": "directive", "arguments": "arguments"},
)
_COMMENT = re.compile(r"^[ \t]*<!--.*?-->", re.DOTALL | re.MULTILINE)


def fenced_blocks(document: Document) -> list[Block]:
    return [
        Block(r.start, r.end, str(r.lexemes["language"]), str(r.lexemes["source"]))
        for r in _ANY_FENCE(document)
    ]


def _inside(pos: int, blocks: list[Block]) -> bool:
    return any(b.start <= pos < b.end for b in blocks)


def markers(document: Document) -> list[Marker]:
    """This module's markers outside fenced blocks, each with the block it stands before."""
    blocks = fenced_blocks(document)
    found = []
    for r in _MARKER(document):
        if _inside(r.start, blocks):
            continue
        end = document.text.index("-->", r.end) + 3
        following = next((b for b in blocks if b.start >= end), None)
        if following is not None:
            gap = _COMMENT.sub("", document.text[end : following.start])
            if gap.strip():
                following = None
        argument = str(r.lexemes["arguments"]).strip()
        found.append(Marker(r.start, end, str(r.lexemes["directive"]), argument, following))
    return found


# ----------------------------------------------------------------------------- commands


@dataclass
class Ran:
    code: int
    out: str
    err: str


def _filter(stage: list[str], lines: list[str]) -> tuple[list[str], int]:
    """Apply one pipe stage; returns the lines and the stage's exit code."""
    name, args = stage[0], stage[1:]
    if name == "grep" and args[:-1] in ([], ["-E"]):  # Python's re reads both alike here
        kept = [ln for ln in lines if re.search(args[-1], ln)]
        return kept, 0 if kept else 1
    if name == "sed" and len(args) == 2 and args[0] == "-n":
        m = re.fullmatch(r"(\d+)(?:,(\d+))?p", args[1])
        if m:
            a = int(m.group(1))
            b = int(m.group(2) or a)
            return lines[a - 1 : b], 0
    if name in ("head", "tail"):
        m = re.fullmatch(r"-(?:n ?)?(\d+)", " ".join(args))
        if m:
            n = int(m.group(1))
            return (lines[:n] if name == "head" else lines[-n:] if n else []), 0
    raise ValueError(f"unsupported pipe stage {' '.join(stage)!r} (see tests/test_docs.py)")


def _predsync(argv: list[str]) -> Ran:
    from predsync.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse: usage errors, --help
            code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    return Ran(code, out.getvalue(), err.getvalue())


def run_command(command: str) -> Ran:
    """Run one ``$`` line of a console block in the current directory."""
    tokens = shlex.split(command, comments=True)
    stages: list[list[str]] = [[]]
    for tok in tokens:
        if tok == "|":
            stages.append([])
        else:
            stages[-1].append(tok)
    argv, filters = stages[0], stages[1:]
    env = dict(os.environ)
    while argv and re.fullmatch(r"[A-Za-z_]\w*=.*", argv[0]):
        key, _, value = argv.pop(0).partition("=")
        env[key] = value
    if not argv or any(not s for s in filters) or any(t in (">", "<", ">>", "&&") for t in argv):
        raise ValueError(f"unsupported command line {command!r} (see tests/test_docs.py)")
    argv[0] = argv[0].removeprefix(".venv/bin/")
    if argv[0] == "predsync":
        with _environ(env):
            ran = _predsync(argv[1:])
    else:
        if argv[0] in ("python", "python3"):
            argv[0] = sys.executable
        bindir = str(Path(sys.executable).parent)
        env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
        proc = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=600)
        ran = Ran(proc.returncode, proc.stdout, proc.stderr)
    lines = ran.out.splitlines()
    for stage in filters:
        lines, code = _filter(stage, lines)
        ran.code = ran.code or code
    ran.out = "".join(ln + "\n" for ln in lines)
    return ran


@contextlib.contextmanager
def _environ(env: dict[str, str]) -> Iterator[None]:
    saved = dict(os.environ)
    os.environ.update(env)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


def _normal(line: str) -> str:
    return " ".join(line.split())


def mismatch(expected: list[str], actual: str) -> str | None:
    """``None`` if ``expected`` (``...`` a wildcard within a line) is an in-order subsequence
    of the lines of ``actual``, whitespace runs normalized; else what is missing."""
    got = [_normal(ln) for ln in actual.splitlines()]
    at = 0
    for want in expected:
        want = _normal(want)
        if not want or want == "...":
            continue
        pattern = re.compile(".*".join(re.escape(p) for p in want.split("...")))
        while at < len(got) and not pattern.fullmatch(got[at]):
            at += 1
        if at == len(got):
            shown = "\n".join(f"    {ln}" for ln in actual.splitlines())
            return f"expected line not printed (in this order):\n    {want}\nprinted:\n{shown}"
        at += 1
    return None


# ----------------------------------------------------------------------------- parsers


@dataclass(frozen=True)
class Console:
    commands: tuple[tuple[int, str, tuple[str, ...]], ...]  # (line offset, command, output)
    checked: bool
    exit_code: int


def _console_commands(source: str) -> tuple[tuple[int, str, tuple[str, ...]], ...]:
    commands: list[tuple[int, str, list[str]]] = []
    for offset, line in enumerate(source.splitlines()):
        if line.startswith("$ "):
            commands.append((offset, line[2:], []))
        elif commands:
            commands[-1][2].append(line)
        elif line.strip():
            raise ValueError(f"a console block starts with {line!r}: commands start with '$ '")
    return tuple((o, c, tuple(out)) for o, c, out in commands)


def evaluate_console(example: Example) -> str | None:
    console: Console = example.parsed
    for offset, command, expected in console.commands:
        where = f"line {example.line + 1 + offset}: $ {command}"
        ran = run_command(command)
        if ran.code != console.exit_code:
            return f"{where}\nexit code {ran.code}, expected {console.exit_code}\n{ran.err}"
        if console.checked:
            problem = mismatch(list(expected), ran.out + ran.err)
            if problem:
                return f"{where}\n{problem}"
    return None


class ConsoleParser:
    """``console`` blocks: one example per block, its commands run in order."""

    lexer = FencedCodeBlockLexer("console")

    def __call__(self, document: Document) -> Iterator[Region]:
        options: dict[int, dict[str, str]] = {}
        for m in markers(document):
            if m.block is not None and m.directive in ("output", "exit-code"):
                options.setdefault(m.block.start, {})[m.directive] = m.argument
        for region in self.lexer(document):
            line = document.text.count("\n", 0, region.start) + 1
            opts = options.get(region.start, {})
            if opts.get("output", "checked") != "checked":
                raise ValueError(f"line {line}: 'output: {opts['output']}': expected 'checked'")
            try:
                commands = _console_commands(str(region.lexemes["source"]))
            except ValueError as exc:
                raise ValueError(f"line {line}: {exc}") from None
            region.parsed = Console(
                commands,
                checked="output" in opts,
                exit_code=int(opts.get("exit-code", "0")),
            )
            region.evaluator = evaluate_console
            yield region


@dataclass(frozen=True)
class OutputOf:
    command: str
    expected: tuple[str, ...]


def evaluate_output_of(example: Example) -> str | None:
    shown: OutputOf = example.parsed
    ran = run_command(shown.command)
    if ran.code != 0:
        return f"$ {shown.command}\nexit code {ran.code}\n{ran.err}"
    problem = mismatch(list(shown.expected), ran.out + ran.err)
    return f"$ {shown.command}\n{problem}" if problem else None


class OutputOfParser:
    """``<!-- output-of: COMMAND -->`` and the fenced block after it: one example."""

    def __call__(self, document: Document) -> Iterator[Region]:
        for m in markers(document):
            if m.directive != "output-of" or m.block is None:
                continue
            if m.block.language in ("python", "console"):
                line = document.text.count("\n", 0, m.start) + 1
                raise ValueError(f"line {line}: output-of before a {m.block.language} block")
            parsed = OutputOf(m.argument, tuple(m.block.source.splitlines()))
            yield Region(m.start, m.block.end, parsed, evaluate_output_of)


PARSERS = [
    PythonCodeBlockParser(doctest_optionflags=doctest.ELLIPSIS),
    SkipParser(),
    ConsoleParser(),
    OutputOfParser(),
]


def parse(path: Path) -> Document:
    try:
        return Document.parse(str(path), *PARSERS)
    except ValueError as exc:  # a malformed block or marker: test_every_document_parses says so
        PARSE_ERRORS[_name(path)] = f"{_name(path)}: {exc}"
        return Document("", str(path))


PARSE_ERRORS: dict[str, str] = {}


def _name(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _is_directive(example: Example) -> bool:
    """A marker that steers the examples after it (sybil's skip), not an example itself."""
    return isinstance(example.region.evaluator, Skipper)


PARSED = {_name(p): parse(p) for p in DOCUMENTS}
EXAMPLES = {name: list(doc.examples()) for name, doc in PARSED.items()}
KEYS = [
    (name, i) for name, examples in EXAMPLES.items() for i, ex in enumerate(examples)
    if not _is_directive(ex)
]  # fmt: skip
IDS = [f"{name}:{EXAMPLES[name][i].line}" for name, i in KEYS]


# ----------------------------------------------------------------------------- running


class DocumentRun:
    """The examples of one document, evaluated once each, in order, in its own directory."""

    def __init__(self, name: str, workdir: Path) -> None:
        self.examples = EXAMPLES[name]
        self.workdir = workdir
        self.outcomes: list[BaseException | None] = []
        for folder in SHARED:
            shutil.copytree(ROOT / folder, workdir / folder)

    def outcome(self, index: int) -> BaseException | None:
        pending: BaseException | None = None  # a directive that failed fails the next example
        for i in range(len(self.outcomes), index + 1):
            result = self._evaluate(self.examples[i])
            if _is_directive(self.examples[i]):
                pending = pending or result
                result = None
            elif pending is not None:
                result, pending = pending, None
            self.outcomes.append(result)
        return self.outcomes[index]

    def _evaluate(self, example: Example) -> BaseException | None:
        cwd = os.getcwd()
        os.chdir(self.workdir)
        try:
            example.evaluate()
        except Exception as exc:  # SkipTest, SybilFailure, what the example raised
            return exc
        finally:
            os.chdir(cwd)
            if "matplotlib.pyplot" in sys.modules:
                sys.modules["matplotlib.pyplot"].close("all")
        return None


@pytest.fixture(scope="module")
def document_runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, DocumentRun]]:
    saved = os.environ.get("MPLBACKEND")
    os.environ["MPLBACKEND"] = "Agg"  # figures drawn by the examples: no display

    class Runs(dict[str, DocumentRun]):
        def __missing__(self, name: str) -> DocumentRun:
            run = DocumentRun(name, tmp_path_factory.mktemp(re.sub(r"\W", "_", name)))
            self[name] = run
            return run

    yield Runs()
    if saved is None:
        os.environ.pop("MPLBACKEND", None)
    else:
        os.environ["MPLBACKEND"] = saved


@pytest.mark.parametrize("key", KEYS, ids=IDS)
def test_doc_example(key: tuple[str, int], document_runs: dict[str, DocumentRun]) -> None:
    name, index = key
    outcome = document_runs[name].outcome(index)
    if isinstance(outcome, SkipTest):
        pytest.skip(f"{name}:{EXAMPLES[name][index].line}: {outcome}")
    if outcome is not None:
        raise outcome


# ----------------------------------------------------------------------------- the markers


@pytest.mark.parametrize("name", list(PARSED))
def test_every_document_parses(name):
    assert name not in PARSE_ERRORS, PARSE_ERRORS[name]


def test_enough_examples_are_collected():
    assert len(KEYS) >= MIN_EXAMPLES


@pytest.mark.parametrize("name", list(PARSED))
def test_every_command_is_in_a_console_block(name):
    """A fenced block of ``$`` commands is a ``console`` block, so that it runs or says why not."""
    for block in fenced_blocks(PARSED[name]):
        first = next((ln for ln in block.source.splitlines() if ln.strip()), "")
        if first.startswith("$ "):
            line = PARSED[name].text.count("\n", 0, block.start) + 1
            assert block.language == "console", f"{name}:{line}: a command outside a console block"


@pytest.mark.parametrize("name", list(PARSED))
def test_every_marker_is_known_and_placed(name):
    doc = PARSED[name]
    blocks = fenced_blocks(doc)
    for m in _COMMENT.finditer(doc.text):
        if _inside(m.start(), blocks):
            continue
        line = doc.text.count("\n", 0, m.start()) + 1
        body = m.group(0)[4:-3].strip()
        directive = body.split(":", 1)[0]
        assert directive in (*MARKERS, "skip"), f"{name}:{line}: unknown marker {m.group(0)!r}"
        if directive == "skip":
            action, _, reason = body.split(":", 1)[1].strip().partition(" ")
            assert action == "end" or reason.strip().startswith('"'), (
                f'{name}:{line}: a skip names its reason: <!-- skip: next "why" -->'
            )
    for marker in markers(doc):
        line = doc.text.count("\n", 0, marker.start) + 1
        assert marker.block is not None, f"{name}:{line}: {marker.directive} stands before no block"
        want = "console" if marker.directive in ("output", "exit-code") else None
        if want:
            assert marker.block.language == want, f"{name}:{line}: {marker.directive} needs {want}"


def test_mismatch_reads_excerpts_and_wildcards():
    printed = "a  b 1.23 s\nc\nd 42\n"
    assert mismatch(["a b ... s", "...", "d 42"], printed) is None
    assert mismatch(["d 42", "a b ... s"], printed) is not None  # order counts
    assert mismatch(["c d"], printed) is not None  # whole lines


def test_pipes_are_applied_here():
    lines = [f"line {i}" for i in range(1, 11)]
    assert _filter(["sed", "-n", "2,3p"], lines) == (["line 2", "line 3"], 0)
    assert _filter(["tail", "-2"], lines) == (["line 9", "line 10"], 0)
    assert _filter(["head", "-n", "1"], lines) == (["line 1"], 0)
    assert _filter(["grep", "line 1"], lines) == (["line 1", "line 10"], 0)
    assert _filter(["grep", "nothing"], lines) == ([], 1)
    assert _filter(["grep", "-E", "line (2|3)$"], lines) == (["line 2", "line 3"], 0)
    with pytest.raises(ValueError, match="unsupported pipe stage"):
        _filter(["sort"], lines)

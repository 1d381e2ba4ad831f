"""Docs that cannot drift (issue 26): what the markdown docs say is checked against the code.

- **Commands**: every command line of README.md, ARCHITECTURE.md, benchmarks/README.md and
  tests/README.md (fenced ``bash`` blocks, any block line that starts a command, and inline code
  spans that start one), with ``\\`` continuations, indented continuation lines, ``[optional ...]``
  brackets, ``a|b`` alternatives and ``# comments``. ``ptzcbf-bench SUBCOMMAND ...``: the
  subcommand exists and every flag is one its parser (built in-process by
  :func:`ptzcbf_bench.cli.build_parser`) accepts; values of enumerated flags are valid choices,
  and names of methods, solvers, scenarios, properties, Hypothesis and solver profiles, bench
  settings, tiers and scalings are registered ones. ``python benchmarks/X.py --flag``: the
  script exists and defines the flag (read from its source). ``python -m M``: the module exists.
  ``bash .ci/X``: the file exists.
  Options named alone in prose (``--engine compiled``) are taken by some command or script.
- **Names**: every repository path named in backticks exists (globs match something); every
  dotted name (``ptzcbf_bench.x.y``, ``model.kernels.PlantKernel``, ``Scenario.initial_set``)
  resolves; a backticked identifier occurs in the code; a backticked call of one of our classes
  names its dataclass fields in their order (``RawResult(z, y, claimed, raw_status, iterations)``)
  and only keywords it takes; a python block's imports from ptzcbf_bench exist. README's layout
  block names files that exist; ARCHITECTURE's package table names modules or definitions of
  that package.
- **Fields**: the sections that tell you what to write (Add a method / solver / system) name
  attributes the base class has; the record names README gives are ``STEP_RECORD``'s; the
  ``simulate`` columns README lists are the columns a run's frame has, in order.
- **Hypothesis profiles**: which profile is the default (locally and under ``CI``), which are
  derandomized and their ``max_examples``, as the docs state them, are
  :mod:`ptzcbf_bench.verify.profiles` and :func:`ptzcbf_bench.verify.pytest_plugin.default_profile`.
- **benchmarks/README.md**: no section twice; every script of ``benchmarks/`` in its table.

Docs follow the code: when a check here fails, fix the doc. ``KNOWN`` lists the drift left on
purpose (each with its reason); an entry that no longer matches anything fails too, so the list
cannot outlive what it excuses.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import importlib
import importlib.util
import inspect
import re
import shlex
import subprocess
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ("README.md", "ARCHITECTURE.md", "benchmarks/README.md", "tests/README.md")


@dataclasses.dataclass(frozen=True)
class Problem:
    doc: str
    line: int
    section: str
    message: str

    def __str__(self) -> str:
        return f"{self.doc}:{self.line} [{self.section}] {self.message}"


# Drift left in the docs on purpose: (doc, section heading, words of the problem, why).
KNOWN: tuple[tuple[str, str, str, str], ...] = (
    # A removed script, named as removed (its figures stay as history).
    (
        "benchmarks/README.md",
        "Removed: the gi kernel's C build and the DAQP C path",
        "perf_daqp.py",
        "named as removed",
    ),
)


# -- markdown ----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Block:
    lang: str
    first: int  # line number of its first content line
    lines: tuple[str, ...]


_FENCE = re.compile(r"^\s*(```+|~~~+)\s*([\w+-]*)")


def blocks(text: str) -> list[Block]:
    """The fenced code blocks of a markdown text."""
    out: list[Block] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, lang, start = m.group(1), m.group(2).lower(), i + 1
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence):
            i += 1
        out.append(Block(lang, start + 1, tuple(lines[start:i])))
        i += 1
    return out


def prose(text: str) -> str:
    """The text with every fenced block's lines blanked (line numbers unchanged)."""
    lines = text.splitlines()
    for b in blocks(text):
        for k in range(b.first - 2, b.first + len(b.lines)):
            if 0 <= k < len(lines):
                lines[k] = ""
    return "\n".join(lines)


def headings(text: str) -> list[tuple[int, str]]:
    """``(line, title)`` of every heading outside code blocks."""
    out = []
    for i, line in enumerate(prose(text).splitlines(), 1):
        m = re.match(r"^#{1,6}\s+(.*?)\s*$", line)
        if m:
            out.append((i, m.group(1)))
    return out


def section_at(text: str, line: int) -> str:
    title = "(top)"
    for start, name in headings(text):
        if start > line:
            break
        title = name
    return title


def section_text(text: str, title: str) -> tuple[int, str]:
    """The prose of one section (to the next heading of any level): ``(first line, text)``."""
    lines = prose(text).splitlines()
    hs = headings(text)
    for k, (start, name) in enumerate(hs):
        if name == title:
            end = hs[k + 1][0] - 1 if k + 1 < len(hs) else len(lines)
            return start, "\n".join(lines[start - 1 : end])
    raise AssertionError(f"no section {title!r}")


def spans(text: str, first_line: int = 1) -> list[tuple[int, str]]:
    """Inline code spans of the prose, whitespace collapsed (a span may wrap a line)."""
    out = []
    offset = first_line
    for para in re.split(r"(\n\s*\n)", prose(text)):
        if para.strip():
            for m in re.finditer(r"(?<!`)`([^`]+)`(?!`)", para):
                out.append((offset + para.count("\n", 0, m.start()), " ".join(m.group(1).split())))
        offset += para.count("\n")
    return out


# -- commands ----------------------------------------------------------------------------------
SHELL = {"bash", "sh", "shell", "console"}
_WRAPPERS = re.compile(r"^(?:(?:/usr/bin/)?time\s+|env\s+|[A-Z_][A-Z0-9_]*=\S*\s+)+")
_START = re.compile(
    r"^(?:\.venv/bin/)?(?:ptzcbf-bench(?:\s|$)|python3?\s+(?:-m\s+\S+|\S*benchmarks/\S+\.py)|bash\s+\.ci/)"
    r"|^benchmarks/\w+\.py\s+-"  # a script named with its options, without `python`
)


def starts_command(line: str) -> bool:
    return bool(_START.match(_WRAPPERS.sub("", line.strip())))


def strip_comment(line: str) -> str:
    return re.sub(r"(^|\s)#.*$", "", line)


def block_commands(block: Block) -> list[tuple[int, str]]:
    """The command lines of one block: ``\\`` and indented continuation lines joined, comments dropped."""
    out: list[tuple[int, str]] = []
    open_, cont = False, False
    for k, raw in enumerate(block.lines):
        body = strip_comment(raw).strip()
        if not body:
            cont = cont and not raw.strip()  # a comment line inside a continuation keeps it
            continue
        text = body.removesuffix("\\").strip()
        begins = starts_command(body)
        if open_ and (cont or (raw[:1].isspace() and not begins)):
            out[-1] = (out[-1][0], f"{out[-1][1]} {text}")
        elif block.lang in SHELL or begins:
            out.append((block.first + k, text))
            open_ = True
        else:
            open_ = False
        cont = body.endswith("\\")
    return out


def doc_commands(text: str) -> list[tuple[int, str]]:
    """Every command of a markdown text: its blocks' command lines and inline spans that start one."""
    out = [c for b in blocks(text) if b.lang not in ("python", "toml") for c in block_commands(b)]
    out += [(line, s) for line, s in spans(text) if starts_command(s)]
    return sorted(out)


def words(command: str) -> list[str]:
    try:
        return shlex.split(command)
    except ValueError:  # an unbalanced quote in prose
        return command.split()


def segments(command: str) -> Iterator[list[str]]:
    """The simple commands of a line (``a && b; c``), each as words, wrappers (``time``, ``VAR=1``) dropped."""
    current: list[str] = []
    for w in [*words(command), "&&"]:
        if w in ("&&", "||", ";"):
            while current and (
                current[0] in ("time", "/usr/bin/time", "env") or re.fullmatch(r"[A-Z_]\w*=\S*", current[0])
            ):
                current = current[1:]
            if current:
                yield current
            current = []
        else:
            current.append(w)


def clean(word: str) -> str:
    """A word of synopsis notation without its optional-part brackets: ``[--out`` -> ``--out``."""
    word = word.lstrip("[")
    while word.endswith("]") and word.count("]") > word.count("["):
        word = word[:-1]
    return word


def is_flag(word: str) -> bool:
    return word.startswith("-") and len(word) > 1 and not re.fullmatch(r"-[\d.]+(?:e[+-]?\d+)?", word)


def is_placeholder(value: str) -> bool:
    """``N``, ``KEY=VALUE``, ``FILE.toml``, ``<key>``, ``...``: synopsis, not a value."""
    return "..." in value or "<" in value or bool(re.fullmatch(r"[A-Z][A-Z0-9_]*(?:[.=:/][\w.:=/-]*)?", value))


def is_external(value: str) -> bool:
    """A file, an import path (``module:Class``) or an address: not a registry name."""
    return any(c in value for c in "/:") or value.endswith((".toml", ".npz", ".parquet", ".csv"))


def alternatives(value: str) -> list[str]:
    """``pt_zcbf[,clf_cbf]`` -> ``["pt_zcbf,clf_cbf"]``; ``ci|dev|thorough`` -> three."""
    return [a for a in value.replace("[", "").replace("]", "").split("|") if a]


# -- the CLI, in-process --------------------------------------------------------------------------
@functools.cache
def cli_parser() -> argparse.ArgumentParser:
    from ptzcbf_bench.cli import build_parser

    return build_parser()


def subparsers(p: argparse.ArgumentParser) -> argparse._SubParsersAction[Any] | None:
    return next((a for a in p._actions if isinstance(a, argparse._SubParsersAction)), None)


@functools.cache
def value_domains() -> dict[tuple[str, str], frozenset[str]]:
    """Valid values of flags that take names, keyed by ``(subcommand or "*", dest)``."""
    from ptzcbf_bench.bench.configs import TIERS
    from ptzcbf_bench.bench.qpb_run import ALL_SETTINGS
    from ptzcbf_bench.bench.scaling import PRESETS
    from ptzcbf_bench.model.registry import registry
    from ptzcbf_bench.model.solver import SolverBackend
    from ptzcbf_bench.verify.profiles import PROFILES

    reg = registry()
    names = {kind: frozenset(reg.names(kind)) for kind in ("methods", "solvers", "scenarios", "properties")}
    hypothesis, solver_profiles = frozenset(PROFILES), frozenset(SolverBackend.profiles)
    return {
        ("*", "method"): names["methods"],
        ("*", "methods"): names["methods"],
        ("*", "solver"): names["solvers"],
        ("*", "solvers"): names["solvers"],
        ("*", "fallback_solvers"): names["solvers"],
        ("*", "driver"): names["solvers"],
        ("*", "scenario"): names["scenarios"],
        ("*", "scenarios"): names["scenarios"],
        ("*", "properties"): names["properties"],
        ("verify", "profile"): hypothesis,
        ("reproduce", "verify"): hypothesis,
        ("simulate", "profile"): solver_profiles,
        ("sweep", "profile"): solver_profiles,
        ("verify", "solver_profile"): solver_profiles,
        ("bench", "driver_profile"): solver_profiles,
        ("bench", "settings"): frozenset(ALL_SETTINGS),
        ("bench", "tiers"): frozenset(TIERS),
        ("bench", "scaling"): frozenset(PRESETS),
    }


def take_values(ws: list[str], i: int, nargs: Any) -> tuple[list[str], int]:
    """The values of an option whose name is at ``ws[i - 1]``: ``(values, next index)``."""
    if nargs is None:
        return ws[i : i + 1], i + 1
    if nargs == "?":
        return (ws[i : i + 1], i + 1) if i < len(ws) and not is_flag(ws[i]) else ([], i)
    if isinstance(nargs, int):
        return ws[i : i + nargs], i + nargs
    j = i
    while j < len(ws) and not is_flag(ws[j]):
        j += 1
    return ws[i:j], j


def check_value(command: str, action: argparse.Action, value: str) -> list[str]:
    flag = "/".join(action.option_strings)
    domain = value_domains().get((command, action.dest)) or value_domains().get(("*", action.dest))
    out = []
    for alt in alternatives(value):
        if is_placeholder(alt):
            continue
        if action.choices is not None and alt not in action.choices:
            out.append(f"`{flag} {alt}`: not one of its choices {sorted(action.choices)}")
        if domain is None:
            continue
        for item in alt.split(","):
            if item and not is_placeholder(item) and not is_external(item) and item not in domain:
                out.append(f"`{flag} {item}`: {item!r} is not one of {sorted(domain)}")
    return out


def check_cli(args: list[str], parser: argparse.ArgumentParser | None = None) -> list[str]:
    """What is wrong with ``ptzcbf-bench ARGS`` as the docs write it (synopsis notation allowed)."""
    p = parser or cli_parser()
    path, out = ["ptzcbf-bench"], []
    ws = [clean(w) for w in args]
    i = 0
    while i < len(ws):
        w = ws[i]
        i += 1
        if not w or w == "|" or "..." in w:
            continue
        if is_flag(w):
            flag, eq, inline = w.partition("=")
            action = p._option_string_actions.get(flag)
            if action is None:
                out.append(f"`{' '.join(path)}` has no option {flag}")
                continue
            if action.nargs == 0:
                continue
            values, i = ([inline], i) if eq else take_values(ws, i, action.nargs)
            for v in values:
                out += check_value(path[1] if len(path) > 1 else "", action, v)
            continue
        sub = subparsers(p)
        if sub is None or is_placeholder(w):
            continue  # a positional argument
        if w not in sub.choices:
            out.append(f"`{' '.join(path)}` has no subcommand {w!r} (has {sorted(sub.choices)})")
            break
        p = sub.choices[w]
        path.append(w)
    return out


# -- benchmark scripts, from their source ----------------------------------------------------------
@functools.cache
def script_options(path: Path) -> dict[str, tuple[bool, tuple[Any, ...] | None]]:
    """``--flag -> (takes a value, choices)`` of every ``add_argument`` call in a script."""
    out: dict[str, tuple[bool, tuple[Any, ...] | None]] = {"-h": (False, None), "--help": (False, None)}
    for node in ast.walk(ast.parse(path.read_text())):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
            continue
        if node.func.attr != "add_argument":
            continue
        kw = {k.arg: k.value for k in node.keywords}
        action = kw.get("action")
        takes = not (isinstance(action, ast.Constant) and action.value in ("store_true", "store_false", "count"))
        choices = None
        if "choices" in kw:
            try:
                choices = tuple(ast.literal_eval(kw["choices"]))
            except ValueError:  # not a literal: not checked
                choices = None
        for a in node.args:
            if isinstance(a, ast.Constant) and isinstance(a.value, str) and a.value.startswith("-"):
                out[a.value] = (takes, choices)
    return out


def check_script(script: str, args: list[str]) -> list[str]:
    """What is wrong with ``python SCRIPT ARGS`` (the script exists, defines each flag, choices)."""
    path = ROOT / script.removeprefix("./")
    if not path.is_file():
        return [f"`{script}` does not exist"]
    options = script_options(path)
    out = []
    ws = [clean(w) for w in args]
    i = 0
    while i < len(ws):
        w = ws[i]
        i += 1
        if not is_flag(w):
            continue
        flag, eq, inline = w.partition("=")
        if flag not in options:
            out.append(f"`{script}` defines no option {flag}")
            continue
        takes, choices = options[flag]
        if takes and not eq and i < len(ws) and not is_flag(ws[i]):
            inline, i = ws[i], i + 1
        for alt in alternatives(inline) if choices else []:
            if not is_placeholder(alt) and alt not in [str(c) for c in choices or ()]:
                out.append(f"`{script} {flag} {alt}`: not one of its choices {list(choices or ())}")
    return out


def check_command(ws: list[str]) -> list[str]:
    """What is wrong with one simple command (words); commands of other tools are not checked."""
    prog = ws[0]
    if prog.endswith("ptzcbf-bench"):
        return check_cli(ws[1:])
    if re.fullmatch(r"(?:\.venv/bin/)?python3?", prog) and len(ws) > 1:
        if ws[1] == "-m" and len(ws) > 2:
            module = ws[2]
            if module in ("ptzcbf_bench", "ptzcbf_bench.cli"):
                main = f"{module}.__main__"
                return check_cli(ws[3:]) if importlib.util.find_spec(main) else [f"`python -m {module}`: no {main}"]
            if module.startswith("ptzcbf_bench.") and importlib.util.find_spec(module) is None:
                return [f"`python -m {module}`: no such module"]
            return []
        if ws[1].endswith(".py"):
            return check_script(ws[1], ws[2:])
    if prog.startswith("benchmarks/") and prog.endswith(".py"):
        return check_script(prog, ws[1:])
    if prog == "bash" and len(ws) > 1 and ws[1].startswith(".ci/") and not (ROOT / ws[1]).is_file():
        return [f"`bash {ws[1]}`: no such file"]
    return []


def all_parsers(p: argparse.ArgumentParser | None = None) -> list[argparse.ArgumentParser]:
    p = p or cli_parser()
    sub = subparsers(p)
    return [
        p,
        *(
            q
            for child in ({id(c): c for c in sub.choices.values()}.values() if sub else ())
            for q in all_parsers(child)
        ),
    ]


# Options of other tools the docs name in passing (pytest, Hypothesis, Dask).
OTHER_OPTIONS = {"--hypothesis-profile", "--nworkers", "--nthreads", "--port"}


def check_loose_flags(ws: list[str]) -> list[str]:
    """Options named without their command (``--engine compiled``): some command or script takes each."""
    out = []
    for k, w in enumerate(ws):
        flag = clean(w).partition("=")[0]
        if not flag.startswith("--") or flag in OTHER_OPTIONS:
            continue
        actions = [q._option_string_actions[flag] for q in all_parsers() if flag in q._option_string_actions]
        in_scripts = any(flag in script_options(p) for p in sorted((ROOT / "benchmarks").glob("*.py")))
        ours = f'"{flag}"' in inspect.getsource(importlib.import_module("ptzcbf_bench.verify.pytest_plugin"))
        if not actions and not in_scripts and not ours:
            out.append(f"no command or benchmark script takes `{flag}`")
            continue
        value = clean(ws[k + 1]) if k + 1 < len(ws) and not is_flag(ws[k + 1]) else ""
        choices = [list(a.choices) for a in actions if a.nargs != 0 and a.choices is not None]
        if value and choices and len(choices) == len([a for a in actions if a.nargs != 0]) and not in_scripts:
            for alt in alternatives(value):
                if not is_placeholder(alt) and not any(alt in c for c in choices):
                    out.append(f"`{flag} {alt}`: not one of its choices {sorted(set().union(*choices))}")
    return out


def command_problems(doc: str, text: str) -> list[Problem]:
    out = []
    for line, command in doc_commands(text):
        for ws in segments(command):
            out += [Problem(doc, line, section_at(text, line), m) for m in check_command(ws)]
    for line, span in spans(text):
        if re.match(r"\[?--[a-z]", span):
            out += [Problem(doc, line, section_at(text, line), m) for m in check_loose_flags(words(span))]
    return out


# -- paths and names ---------------------------------------------------------------------------------
_REPO_TOP = ("ptzcbf_bench", "methods", "properties", "benchmarks", "tests", "examples", "reports", ".ci")
_PACKAGES = tuple(sorted(p.name for p in (ROOT / "ptzcbf_bench").iterdir() if (p / "__init__.py").is_file()))
_EXT = {"py", "md", "toml", "html", "csv", "json", "parquet", "png", "npz", "txt", "pem", "key", "gz", "whl", "pkl"}


def path_exists(doc: str, path: str) -> bool:
    """Relative to the repository, the package or the doc; a bare ``name.py`` anywhere in the repository."""
    here = (ROOT / doc).parent
    if "/" not in path:
        return any(any((ROOT / top).rglob(path)) for top in _REPO_TOP if (ROOT / top).is_dir())
    for base in (ROOT, ROOT / "ptzcbf_bench", here):
        if any(c in path for c in "*?"):
            if any(base.glob(path.rstrip("/"))):
                return True
        elif (base / path).exists():
            return True
    return False


def is_repo_path(doc: str, span: str) -> bool:
    if not re.fullmatch(r"\.?[\w.*-]+(?:/[\w.*-]*)+|\w+\.py", span) or re.search(
        r"(?:^|/)[A-Z][A-Z0-9_]*(?:[./]|$)", span
    ):
        return False
    first, last = span.split("/")[0], span.rstrip("/").split("/")[-1]
    if "." in last and last.rsplit(".", 1)[1] not in _EXT:
        return False  # `solvers/_gi_kernel.gi_range`: a module's attribute (name_problems)
    return first in _REPO_TOP or first in _PACKAGES or (ROOT / doc).parent.joinpath(first).exists() or "/" not in span


def path_problems(doc: str, text: str) -> list[Problem]:
    out = []
    found = [(line, s) for line, s in spans(text)]
    found += [(line, clean(w)) for line, c in doc_commands(text) for w in words(c)]
    for line, s in found:
        s = s.strip("`.,;()")
        if is_repo_path(doc, s) and not path_exists(doc, s):
            out.append(Problem(doc, line, section_at(text, line), f"`{s}` does not exist"))
    return out


@functools.cache
def search_modules() -> tuple[Any, ...]:
    import ptzcbf_bench

    names = ("solver", "solution", "record", "kernels", "scenario", "spec", "system", "qp", "controller", "registry")
    return (ptzcbf_bench, *(importlib.import_module(f"ptzcbf_bench.model.{n}") for n in names))


def has_attr(obj: Any, name: str) -> bool:
    if hasattr(obj, name):
        return True
    if not inspect.isclass(obj):
        return False
    if dataclasses.is_dataclass(obj) and name in {f.name for f in dataclasses.fields(obj)}:
        return True
    for klass in obj.__mro__:
        if name in getattr(klass, "__annotations__", {}):
            return True
        try:
            if re.search(rf"\bself\.{name}\b\s*(?::[^=\n]+)?=", inspect.getsource(klass)):
                return True
        except (OSError, TypeError):
            continue
    return False


def known_object(name: str) -> Any:
    """One of our classes or functions by its bare name (``RawResult``, ``run_case``), or None."""
    for mod in search_modules():
        obj = getattr(mod, name, None)
        if obj is not None and (inspect.isclass(obj) or inspect.isfunction(obj)):
            return obj
    return None


_MISSING = object()


@functools.cache
def short_modules() -> dict[str, str]:
    """Module names the docs use without their package (``qp``, ``codegen``): name -> dotted path, if unique."""
    found: dict[str, list[str]] = {}
    for path in (ROOT / "ptzcbf_bench").rglob("*.py"):
        dotted = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        found.setdefault(path.stem, []).append(dotted)
    return {k: v[0] for k, v in found.items() if len(v) == 1 and not k.startswith("__")}


def import_longest(parts: list[str]) -> tuple[Any, list[str]]:
    """The longest importable prefix of ``parts`` and what is left."""
    for k in range(len(parts), 0, -1):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return importlib.import_module(".".join(parts[:k])), parts[k:]
        except ImportError:
            continue
    return None, parts


def resolve(dotted: str) -> tuple[bool, Any, str | None]:
    """``(ours, object, what is missing or None)`` for a dotted name; not ours: not checked.

    ``ptzcbf_bench.x.y``, ``model.kernels.PlantKernel`` (a subpackage), ``Scenario.initial_set``
    (one of our classes), ``qp.residuals`` (a module by its unique name: its attribute, or an
    attribute of one of its classes, as in ``verdict.findings``).
    """
    parts = dotted.split(".")
    shorthand = parts[0] not in _PACKAGES and parts[0] != "ptzcbf_bench" and parts[0] in short_modules()
    if parts[0] in _PACKAGES:
        parts = ["ptzcbf_bench", *parts]
    elif shorthand:
        parts = [*short_modules()[parts[0]].split("."), *parts[1:]]
    if parts[0] == "ptzcbf_bench":
        obj, rest = import_longest(parts)
    else:
        obj, rest = known_object(parts[0]), parts[1:]
        if obj is None or not inspect.isclass(obj):
            return False, None, None
    for k, part in enumerate(rest):
        if not has_attr(obj, part):
            if shorthand and k == 0 and inspect.ismodule(obj):
                classes = [c for _, c in inspect.getmembers(obj, inspect.isclass) if c.__module__ == obj.__name__]
                if any(has_attr(c, part) for c in classes):
                    return True, None, None
            return True, obj, f"{getattr(obj, '__name__', obj)!s} has no {part!r}"
        nxt = getattr(obj, part, _MISSING)
        if nxt is _MISSING:  # a field or instance attribute: nothing further to resolve
            return True, None, None
        obj = nxt
    return True, obj, None


_DOTTED = re.compile(r"(?<![\w./-])([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+)(?![\w/-])")
_SLASHED = re.compile(r"(?<![\w./])((?:\w+/)+\w+)\.([A-Za-z_]\w*)(?![\w/])")


def name_problems_in_span(span: str) -> list[str]:
    out = []
    for m in _DOTTED.finditer(span):
        dotted = m.group(1)
        if dotted.split(".")[-1] in _EXT:
            continue
        _, _, missing = resolve(dotted)
        if missing:
            out.append(f"`{dotted}`: {missing}")
    for m in _SLASHED.finditer(span):
        path, attr = m.groups()
        if attr in _EXT:
            continue
        for base in ("", "ptzcbf_bench/"):
            if (ROOT / f"{base}{path}.py").is_file():
                module = importlib.import_module(f"{base}{path}".replace("/", "."))
                if not has_attr(module, attr):
                    out.append(f"`{path}.{attr}`: {module.__name__} has no {attr!r}")
                break
    return out + call_problems(span)


def split_args(text: str) -> list[str]:
    out, depth, current = [], 0, ""
    for c in text:
        depth += c in "([{"
        depth -= c in ")]}"
        if c == "," and depth == 0:
            out.append(current.strip())
            current = ""
        else:
            current += c
    return [*out, current.strip()] if current.strip() else out


def parameters(obj: Any) -> tuple[list[str], bool]:
    """``(parameter names in order, takes **kwargs)`` of a class (its dataclass fields) or function."""
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
        return [f.name for f in dataclasses.fields(obj) if f.init], False
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return [], True
    ps = [p for p in sig.parameters.values() if p.name != "self"]
    var_kw = any(p.kind is p.VAR_KEYWORD for p in ps)
    return [p.name for p in ps if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)], var_kw


def call_problems(span: str) -> list[str]:
    """A backticked call of one of our classes or functions: keywords it takes; a class's fields in order."""
    out = []
    for m in re.finditer(r"((?:[A-Za-z_]\w*\.)*[A-Za-z_]\w*)\(", span):
        callee, depth, j = m.group(1), 1, m.end()
        while j < len(span) and depth:
            depth += {"(": 1, ")": -1}.get(span[j], 0)
            j += 1
        if depth:
            continue
        obj = resolve(callee)[1] if "." in callee else known_object(callee)
        if obj is None or not callable(obj):
            continue
        names, var_kw = parameters(obj)
        for k, arg in enumerate(split_args(span[m.end() : j - 1])):
            kw = re.fullmatch(r"(\w+)\s*=(?!=).*", arg)
            if kw and kw.group(1) not in names and not var_kw:
                out.append(f"`{callee}(... {kw.group(1)}=...)`: it takes no {kw.group(1)!r} (takes {names})")
            elif (
                inspect.isclass(obj)
                and not kw
                and re.fullmatch(r"[A-Za-z_]\w*", arg)
                and (k >= len(names) or names[k] != arg)
            ):
                out.append(f"`{callee}(...)` names {arg!r} at position {k + 1}; its fields are {names}")
    return out


@functools.cache
def code_words() -> frozenset[str]:
    """Every word of the package, the plugins, the benchmarks, the examples, CI and pyproject.toml."""
    text = [(ROOT / "pyproject.toml").read_text()]
    for top in ("ptzcbf_bench", "methods", "properties", "benchmarks", "examples", ".ci"):
        for path in (ROOT / top).rglob("*"):
            if (
                path.is_file()
                and "__pycache__" not in path.parts
                and path.suffix in ("", ".py", ".toml", ".j2", ".html")
            ):
                text.append(path.read_text(errors="replace"))
    return frozenset(re.findall(r"\w+", " ".join(text)))


def python_block_problems(code: str) -> list[str]:
    """A python block's ``from ptzcbf_bench... import`` names exist and its calls of them take their keywords."""
    try:
        tree = ast.parse(code)
    except SyntaxError as exc:
        return [f"python block does not parse: {exc}"]
    out, imported = [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("ptzcbf_bench"):
            mod = importlib.import_module(node.module or "")
            for alias in node.names:
                if not hasattr(mod, alias.name):
                    out.append(f"`from {node.module} import {alias.name}`: no such name")
                else:
                    imported[alias.asname or alias.name] = getattr(mod, alias.name)
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in imported:
            names, var_kw = parameters(imported[node.func.id])
            out += [
                f"`{node.func.id}(... {k.arg}=...)`: it takes no {k.arg!r}"
                for k in node.keywords
                if k.arg and k.arg not in names and not var_kw
            ]
    return out


def name_problems(doc: str, text: str) -> list[Problem]:
    out = []
    for line, s in spans(text):
        out += [Problem(doc, line, section_at(text, line), m) for m in name_problems_in_span(s)]
        m = re.fullmatch(r"([A-Za-z_]\w{2,})(?:\(.*\))?", s)
        if m and m.group(1) not in code_words():
            out.append(Problem(doc, line, section_at(text, line), f"`{m.group(1)}` occurs nowhere in the code"))
    for b in blocks(text):
        if b.lang == "python":
            section = section_at(text, b.first)
            out += [Problem(doc, b.first, section, m) for m in python_block_problems("\n".join(b.lines))]
    return out


def layout_problems(doc: str, text: str) -> list[Problem]:
    """A layout block (``folder/   what it holds``): each folder or file exists, each ``x.py`` it lists is in it."""
    out = []
    for b in blocks(text):
        if b.lang or not b.lines or not re.match(r"^pyproject\.toml\s", b.lines[0]):
            continue
        entry = ""
        for k, line in enumerate(b.lines):
            m = re.match(r"^(\S+)\s+(.*)$", line)  # an entry starts in column 0; continuations are indented
            if m:
                entry, rest = m.group(1), m.group(2)
                if not (ROOT / entry).exists():
                    out.append(Problem(doc, b.first + k, section_at(text, b.first), f"`{entry}` does not exist"))
            else:
                rest = line
            folder = ROOT / entry if entry.endswith("/") else (ROOT / entry).parent
            for name in re.findall(r"(?<![\w/.])(\w+\.py)\b", rest):
                if not (folder / name).is_file():
                    out.append(Problem(doc, b.first + k, section_at(text, b.first), f"`{entry}{name}` does not exist"))
    return out


def package_table_problems(doc: str, text: str) -> list[Problem]:
    """A table row ``| `pkg/` | what lives there | ...``: each backticked name is a module of the package
    or a word of its source (``kernel_mismatch`` in ``model/``)."""
    out = []
    for k, line in enumerate(text.splitlines(), 1):
        m = re.match(r"^\| `([\w/]+)/` (?:\([^|]*\) )?\| ([^|]*) \|", line)
        if not m:
            continue
        base = next((b / m.group(1) for b in (ROOT / "ptzcbf_bench", ROOT) if (b / m.group(1)).is_dir()), None)
        if base is None:
            out.append(Problem(doc, k, section_at(text, k), f"`{m.group(1)}/` is no package"))
            continue
        source = " ".join(p.read_text() for p in base.rglob("*.py"))
        for name in re.findall(r"`(\w+)`", m.group(2)):
            if not ((base / f"{name}.py").is_file() or (base / name).is_dir() or re.search(rf"\b{name}\b", source)):
                out.append(
                    Problem(
                        doc, k, section_at(text, k), f"`{name}` is neither a module of nor defined in {m.group(1)}/"
                    )
                )
    return out


# -- the fields the README tells you to write ------------------------------------------------------
def _attributes_of(dotted: str) -> Callable[[str], bool]:
    return lambda name: has_attr(resolve(dotted)[1], name)


def _source_mentions(module: str, word: str) -> Callable[[], bool]:
    return lambda: re.search(rf"\b{word}\b", inspect.getsource(importlib.import_module(module))) is not None


def _record_names(name: str) -> bool:
    from ptzcbf_bench.model.record import STEP_RECORD

    return name in {f.name for f in STEP_RECORD}


def _on_failure_policies(name: str) -> bool:
    sub = subparsers(cli_parser())
    assert sub is not None
    return name in (sub.choices["simulate"]._option_string_actions["--on-failure"].choices or ())


# (doc, section, anchor: None for the whole section, else its paragraph or list item from there on;
#  valid(name), names that are something else with their own check)
SCOPES: tuple[tuple[str, str, str | None, Callable[[str], bool], dict[str, Callable[[], bool]]], ...] = (
    ("README.md", "Add a method", None, _attributes_of("ptzcbf_bench.Method"), {}),
    (
        "README.md",
        "Add a solver",
        None,
        _attributes_of("ptzcbf_bench.SolverBackend"),
        {
            "default": lambda: "default" in resolve("ptzcbf_bench.SolverBackend.profiles")[1],
            "matched": lambda: "matched" in resolve("ptzcbf_bench.SolverBackend.profiles")[1],
            "perf_counter_ns": _source_mentions("ptzcbf_bench.model.solver", "perf_counter_ns"),
        },
    ),
    (
        "README.md",
        "Add a system and a scenario",
        None,
        _attributes_of("ptzcbf_bench.ControlAffineSystem"),
        {
            "factory": lambda: has_attr(resolve("ptzcbf_bench.Scenario")[1], "factory"),
            "certify": lambda: importlib.util.find_spec("ptzcbf_bench.verify.certify") is not None,
            "run_case": lambda: known_object("run_case") is not None,
        },
    ),
    ("README.md", "The data flow", "**Solution**", _attributes_of("ptzcbf_bench.Solution"), {}),
    (
        "README.md",
        "When a solve fails",
        "The primary solver's status is always what is recorded",
        _record_names,
        {"n_fallbacks": _source_mentions("ptzcbf_bench.engine.metrics", "n_fallbacks")},
    ),
    (
        "README.md",
        "When a solve fails",
        "A controller's failure policy",
        _on_failure_policies,
        {"h_s": lambda: True},  # the safe function, not a policy
    ),
)


def scope_text(text: str, section: str, anchor: str | None) -> tuple[int, str]:
    start, body = section_text(text, section)
    if anchor is None:
        return start, body
    k = body.index(anchor)
    end = re.search(r"\n\s*\n|\n- ", body[k:])  # the paragraph or list item, from the anchor on
    scope = body[k : k + (end.start() if end else len(body) - k)]
    stop = next((scope.index(x) for x in STOPS if x in scope and scope.index(x) > 0), len(scope))
    return start + body.count("\n", 0, k), scope[:stop]


# Where an anchored scope ends when another scope's anchor follows in the same paragraph.
STOPS = ("The primary solver's status is always what is recorded",)


def field_problems(doc: str, text: str) -> list[Problem]:
    out = []
    for sdoc, section, anchor, valid, extra in SCOPES:
        if sdoc != doc:
            continue
        first, body = scope_text(text, section, anchor)
        for line, s in spans(body, first):
            m = re.fullmatch(r"(_?[a-z]\w*)(?:\(.*\))?(?:\s*(?:->|=).*)?", s)
            if not m:
                continue
            name = m.group(1)
            ok = extra[name]() if name in extra else valid(name)
            if not ok:
                out.append(Problem(doc, line, section, f"`{name}` is not what the section says it is"))
    return out


def simulate_columns() -> list[str]:
    """The columns ``simulate`` writes for the seed scenario with pt_zcbf (a one-row frame)."""
    import numpy as np

    from ptzcbf_bench.model.record import Trajectory, step_records
    from ptzcbf_bench.model.registry import registry

    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]
    method = registry().method("pt_zcbf")(case.system, case.spec, **case.params_for("pt_zcbf"))
    m = len(case.system.input_names)
    slacks = method.var_names[m:]
    recs = step_records(
        slacks, np.zeros((1, len(slacks))), [0.0], [0.0], ["optimal"], ["optimal"], [False], [""], [0.0], [0.0], [1]
    )
    tr = Trajectory(
        np.zeros(1),
        np.zeros((1, case.system.n)),
        np.zeros((1, m)),
        case.system.state_names,
        case.system.input_names,
        recs,
    )
    return [str(c) for c in tr.to_frame().columns]


# -- Hypothesis profiles ------------------------------------------------------------------------------
def profile_problems(doc: str, text: str) -> list[Problem]:
    from ptzcbf_bench.verify.profiles import PROFILES
    from ptzcbf_bench.verify.pytest_plugin import default_profile

    local, under_ci = default_profile({}), default_profile({"CI": "true"})
    flat = prose(text)
    out = []

    def at(m: re.Match[str], message: str) -> None:
        line = flat.count("\n", 0, m.start()) + 1
        out.append(Problem(doc, line, section_at(text, line), message))

    def joined(pattern: str) -> Iterator[re.Match[str]]:
        return re.finditer(pattern, flat.replace("\n", " "))

    for m in joined(r"`(\w+)`[^`.;]{0,60}?\(the local default"):
        if m.group(1) != local:
            at(m, f"says `{m.group(1)}` is the local default; default_profile() is `{local}`")
    for m in joined(r"`(\w+)` \((?:[^()]*; )?used when `CI` is set"):
        if m.group(1) != under_ci:
            at(m, f"says `{m.group(1)}` is used when CI is set; default_profile(CI=true) is `{under_ci}`")
    for m in joined(r"derandomized `(\w+)`"):
        if not PROFILES.get(m.group(1), {}).get("derandomize"):
            at(m, f"says `{m.group(1)}` is derandomized; PROFILES says not")
    for m in joined(r"uses the [\w ]*`(\w+)` Hypothesis profile unless you choose another"):
        if m.group(1) != local:
            at(m, f"says `{m.group(1)}` is the default; default_profile() is `{local}`")
    for m in joined(r"with or without `CI` set"):
        if local != under_ci:
            at(m, f"says the default is the same with or without CI; it is `{local}` / `{under_ci}`")
    for m in joined(
        r"`(?:HYPOTHESIS_PROFILE=)?(\w+)` \((\d[\d,]*)(?: (?:random|derandomized|deterministic))?(?: examples)?[),;]"
    ):
        name, n = m.group(1), int(m.group(2).replace(",", ""))
        if name in PROFILES and PROFILES[name].get("max_examples") != n:
            at(m, f"says `{name}` runs {n} examples; PROFILES says {PROFILES[name].get('max_examples')}")
    return out


# -- all of it, per doc ---------------------------------------------------------------------------------
CHECKS = (
    command_problems,
    path_problems,
    name_problems,
    layout_problems,
    package_table_problems,
    field_problems,
    profile_problems,
)


@functools.cache
def problems(doc: str) -> tuple[Problem, ...]:
    text = (ROOT / doc).read_text()
    return tuple(p for check in CHECKS for p in check(doc, text))


def known(p: Problem) -> bool:
    return any(p.doc == d and p.section == s and words_ in p.message for d, s, words_, _ in KNOWN)


@pytest.mark.parametrize("doc", DOCS)
def test_doc_matches_the_code(doc):
    unexpected = [str(p) for p in problems(doc) if not known(p)]
    assert not unexpected, "docs drifted from the code (fix the doc):\n" + "\n".join(unexpected)


def test_known_drift_is_still_there():
    """Each excused drift must still occur; once fixed, delete its entry from KNOWN."""
    stale = [
        k for k in KNOWN if not any(p.doc == k[0] and p.section == k[1] and k[2] in p.message for p in problems(k[0]))
    ]
    assert not stale, f"KNOWN entries that match nothing any more (delete them): {stale}"


def test_docs_name_commands():
    """The extraction finds the commands (a parser that found nothing would pass everything)."""
    text = (ROOT / "README.md").read_text()
    subcommands = {ws[1] for _, c in doc_commands(text) for ws in segments(c) if ws[0].endswith("ptzcbf-bench")}
    assert set(subparsers(cli_parser()).choices) <= subcommands
    bench = (ROOT / "benchmarks/README.md").read_text()
    assert any(ws[1].startswith("benchmarks/") for _, c in doc_commands(bench) for ws in segments(c) if len(ws) > 1)


def test_simulate_columns_in_readme():
    text = (ROOT / "README.md").read_text().replace("\n", " ")
    m = re.search(r"`simulate` writes one row per sample `t_k` with columns `([^`]+)` \(then `([^`]+)`\)", text)
    assert m, "README no longer lists simulate's columns in the form this test reads"
    listed = [c.strip() for c in f"{m.group(1)},{m.group(2)}".split(",")]
    assert listed == simulate_columns()


def test_solver_profiles_in_readme():
    from ptzcbf_bench.model.solver import SolverBackend

    _, body = section_text((ROOT / "README.md").read_text(), "Add a solver")
    m = re.search(r"`profiles` \(([^)]*)\)", " ".join(body.split()))
    assert m and set(re.findall(r"`(\w+)`", m.group(1))) == set(SolverBackend.profiles)


def test_benchmarks_readme_has_no_repeated_section():
    titles = [t for _, t in headings((ROOT / "benchmarks/README.md").read_text())]
    assert sorted({t for t in titles if titles.count(t) > 1}) == []


def test_benchmarks_readme_lists_every_script():
    text = (ROOT / "benchmarks/README.md").read_text()
    table = {m.group(1) for m in re.finditer(r"^\| `(\w+\.py)` \|", text, flags=re.M)}
    scripts = {p.name for p in (ROOT / "benchmarks").glob("*.py")}
    assert scripts - table == set(), "scripts missing from benchmarks/README.md's table"
    assert table - scripts == set(), "the table names scripts that do not exist"


def test_cli_entry_point_runs():
    """The one subprocess: the installed entry point starts and lists every subcommand."""
    exe = Path(sys.executable).with_name("ptzcbf-bench")
    cmd = [str(exe), "--help"] if exe.exists() else [sys.executable, "-m", "ptzcbf_bench.cli", "--help"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    assert all(name in done.stdout for name in subparsers(cli_parser()).choices)


# -- the checker can fail ----------------------------------------------------------------------------
def test_checker_reports_made_up_flags_values_and_subcommands():
    assert any("--no-such-flag" in m for m in check_cli(["simulate", "--no-such-flag", "1"]))
    assert any("turbo" in m for m in check_cli(["simulate", "--engine", "turbo"]))
    assert any("'nope'" in m for m in check_cli(["nope", "--out", "x"]))
    assert any("'nosuch'" in m for m in check_cli(["verify", "[--profile", "ci|nosuch]"]))
    assert any("'nomethod'" in m for m in check_cli(["reproduce", "--method", "pt_zcbf[,nomethod]"]))
    assert check_cli(["reproduce", "[--verify", "[ci|dev|thorough]]", "[--jobs", "N]", "--set", "KEY=VALUE"]) == []
    assert check_cli(["verify", "--method", "my_package.mod:MyCBF", "--scenario", "FILE.toml"]) == []
    assert check_cli(["bench", "export", "--replay", "SET", "--format", "qpbenchmark", "OUT"]) == []
    assert any("--no-such-flag" in m for m in check_script("benchmarks/perf_batch.py", ["--no-such-flag"]))
    assert check_script("benchmarks/perf_batch.py", ["--check", "all"]) == []
    assert check_script("benchmarks/no_such_script.py", []) != []


def test_extraction_of_synopsis_notation():
    md = (
        "```bash\n"
        "ptzcbf-bench simulate --scenario acc_seed_4_2 \\\n"
        "    --dt 0.01      # a comment\n"
        "    [--setting KEY=VALUE] [--no-such-flag]\n"
        "```\n\n"
        "and `ptzcbf-bench verify --method pt_zcbf [--profile\nci|dev|thorough]` inline.\n"
    )
    commands = [c for _, c in doc_commands(md)]
    assert commands == [
        "ptzcbf-bench simulate --scenario acc_seed_4_2 --dt 0.01 [--setting KEY=VALUE] [--no-such-flag]",
        "ptzcbf-bench verify --method pt_zcbf [--profile ci|dev|thorough]",
    ]
    found = [p.message for p in command_problems("x.md", md)]
    assert len(found) == 1 and "--no-such-flag" in found[0]


def test_checker_reports_wrong_fields_paths_and_profiles():
    assert any(
        "claimed_status" in m
        for m in call_problems("_solve(qp) -> RawResult(z, y, claimed_status, raw_status, iterations)")
    )
    assert call_problems("RawResult(z, y, claimed, raw_status, iterations)") == []
    assert any("nope" in m for m in call_problems("QPController(nope=1)"))
    assert any("no_such_field" in m for m in name_problems_in_span("Scenario.no_such_field"))
    assert name_problems_in_span("Scenario.initial_set") == []
    assert [p.message for p in path_problems("README.md", "see `benchmarks/no_such.py`")] != []
    assert any("import nope" in m for m in python_block_problems("from ptzcbf_bench.verify.pytest_plugin import nope"))
    code = "from ptzcbf_bench.verify.pytest_plugin import parametrize_with_checks\nparametrize_with_checks([], [], x=1)"
    assert any("'x'" in m for m in python_block_problems(code))
    assert [p.message for p in name_problems("x.md", "the `NO_SUCH_EMITTERS` table")] != []
    bad = "`ci` (deterministic; used when `CI` is set), `dev` (the local default), `thorough` (999)"
    assert len(profile_problems("x.md", bad)) == 2

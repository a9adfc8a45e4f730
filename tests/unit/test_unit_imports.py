"""The layout's rules, checked on the project's own source files (not tests) by reading their syntax trees:

- a pure package (the protocol ``swarm_proto``, the tasks ``swarm_tasks``, the consensus math ``swarm_consensus``)
  imports neither Zenoh (nor ``swarm_transport``, its wrapper), nor a process package, nor ``launch`` or ``bench``;
- the process packages ``env_server``, ``topology`` and ``agent_node`` do not import each other;
- no key expression string (``dpdac/...``) is built outside ``swarm_proto/keys.py``;

and, at run time, that importing every pure module in a fresh interpreter leaves ``zenoh`` out of ``sys.modules``.

A rule is a function from the parsed modules to its violations, registered with ``@rule``; a new one is one more
such function in the marked place below. Each rule also has a test that plants a violation in a made-up module and
sees it caught.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[2]
PURE = ("swarm_proto", "swarm_tasks", "swarm_consensus")
PROCESSES = ("agent_node", "env_server", "topology", "monitor")
NOT_FOR_PURE = ("zenoh", "swarm_transport", *PROCESSES, "launch", "bench")
SEPARATE = ("env_server", "topology", "agent_node")   # none of these imports another
KEYS_MODULE = "swarm_proto.keys"
KEY_HEAD = "dpdac/"          # what every key expression starts with (swarm_proto.keys.PREFIX)


@dataclass
class Module:
    name: str        # dotted, e.g. "agent_node.node"
    path: str        # relative to the repository root, for the messages
    tree: ast.Module

    @property
    def package(self) -> str:
        return self.name.split(".")[0]


def parse(name: str, source: str, path: str = "") -> Module:
    return Module(name, path or name.replace(".", "/") + ".py", ast.parse(source))


def project_modules() -> list[Module]:
    """Every .py file of every top-level package of the repository (a folder with an ``__init__.py``), tests aside."""
    out = []
    for init in sorted(ROOT.glob("*/__init__.py")):
        if init.parent.name == "tests":
            continue
        for path in sorted(init.parent.rglob("*.py")):
            rel = path.relative_to(ROOT)
            parts = list(rel.with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out.append(parse(".".join(parts), path.read_text(), str(rel)))
    return out


MODULES = project_modules()


def imported(module: Module) -> list[tuple[int, str]]:
    """(line, dotted name) of everything the module imports, at any depth (function-level imports too)."""
    out = []
    for node in ast.walk(module.tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:   # relative: resolved against the module's own package
                is_package = module.path.endswith("__init__.py")
                base = module.name.split(".")[:len(module.name.split(".")) - node.level + is_package]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))
    return out


def top(name: str) -> str:
    return name.split(".")[0]


RULES = {}


def rule(fn):
    """Register a layout rule: ``fn(modules) -> ["path:line: what is wrong", ...]``."""
    RULES[fn.__name__] = fn
    return fn


@rule
def pure_packages_import_nothing_impure(modules: list[Module]) -> list[str]:
    return [f"{m.path}:{line}: pure package {m.package} imports {name}"
            for m in modules if m.package in PURE
            for line, name in imported(m) if top(name) in NOT_FOR_PURE]


@rule
def process_packages_do_not_import_each_other(modules: list[Module]) -> list[str]:
    return [f"{m.path}:{line}: {m.package} imports {name}"
            for m in modules if m.package in SEPARATE
            for line, name in imported(m) if top(name) in SEPARATE and top(name) != m.package]


def _docstrings(tree: ast.Module) -> set[int]:
    """ids of the docstring constants of the module, its classes and functions (prose, never keys)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                out.add(id(first.value))
    return out


def _starts_a_key(node: ast.AST) -> bool:
    """A string that begins a key expression: a literal or an f-string whose text starts with ``dpdac/``, an f-string
    that starts with the key prefix constant, or ``"dpdac" + ...``."""
    if isinstance(node, ast.Constant):
        return isinstance(node.value, str) and node.value.startswith(KEY_HEAD)
    if isinstance(node, ast.JoinedStr) and node.values:
        first = node.values[0]
        if isinstance(first, ast.FormattedValue):
            return _names_prefix(first.value)
        return _starts_a_key(first)
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        left = node.left
        return (isinstance(left, ast.Constant) and isinstance(left.value, str)
                and left.value.startswith(KEY_HEAD.rstrip("/"))) or _starts_a_key(left)
    return False


def _names_prefix(node: ast.AST) -> bool:
    return (isinstance(node, ast.Name) and node.id == "PREFIX") or (isinstance(node, ast.Attribute)
                                                                     and node.attr == "PREFIX")


@rule
def key_strings_are_built_only_in_keys(modules: list[Module]) -> list[str]:
    out = []
    for m in modules:
        if m.name == KEYS_MODULE:
            continue
        docs = _docstrings(m.tree)
        inner = set()   # parts of a string already looked at as a whole
        for node in ast.walk(m.tree):
            if id(node) in docs or id(node) in inner:
                continue
            if _starts_a_key(node):
                inner.update(id(n) for n in ast.walk(node))
                out.append(f"{m.path}:{node.lineno}: a key string is built outside swarm_proto/keys.py "
                           f"(call a function of swarm_proto.keys)")
                continue
            if isinstance(node, ast.JoinedStr):   # the text after the f-string's start is not the start of a key
                inner.update(id(v) for v in node.values if isinstance(v, ast.Constant))
            elif isinstance(node, ast.Attribute) and node.attr == "PREFIX" and isinstance(node.value, ast.Name) \
                    and node.value.id == "keys":
                out.append(f"{m.path}:{node.lineno}: keys.PREFIX read outside swarm_proto/keys.py")
            elif isinstance(node, ast.ImportFrom) and node.module == KEYS_MODULE and any(
                    a.name == "PREFIX" for a in node.names):
                out.append(f"{m.path}:{node.lineno}: swarm_proto.keys.PREFIX imported outside swarm_proto/keys.py")
    return out


# --- one more rule goes here -------------------------------------------------------------------------------------
# Write it as ``@rule def the_rule(modules) -> list[str]`` and add a planted-violation case for it to PLANTED below.
# ("Nothing outside the spawn helper starts processes" is held by tests/unit/test_unit_spawn_rule.py.)


PLANTED = {
    "pure_packages_import_nothing_impure": [
        ("swarm_consensus.bad", "import zenoh\n"),
        ("swarm_tasks.bad", "def f():\n    from agent_node.node import AgentNode\n"),
        ("swarm_proto.bad", "from launch import run_swarm\n"),
        ("swarm_proto.sub.bad", "from ...bench import common\n"),
        ("swarm_tasks.bad", "import swarm_transport.mailbox\n"),
    ],
    "process_packages_do_not_import_each_other": [
        ("env_server.bad", "from agent_node.exits import EXIT_UNRECOVERABLE\n"),
        ("topology.bad", "import env_server.config\n"),
        ("agent_node.bad", "def f():\n    import topology.service\n"),
    ],
    "key_strings_are_built_only_in_keys": [
        ("agent_node.bad", "KEY = 'dpdac/run/env/ready/3'\n"),
        ("env_server.bad", "def f(rid):\n    return f'dpdac/{rid}/env/'\n"),
        ("monitor.bad", "from swarm_proto import keys\ndef f(rid):\n    return f'{keys.PREFIX}/{rid}/alive/'\n"),
        ("launch.bad", "def f(rid):\n    return 'dpdac' + '/' + rid\n"),
        ("launch.bad", "from swarm_proto.keys import PREFIX\n"),
        ("bench.bad", "def f(rid):\n    return 'dpdac/{}/**'.format(rid)\n"),
    ],
}


@pytest.mark.parametrize("name", sorted(RULES))
def test_the_project_keeps_the_rule(name):
    assert RULES[name](MODULES) == []


def test_the_rules_read_the_whole_project():
    names = {m.name for m in MODULES}
    assert {"swarm_proto.keys", "swarm_consensus.graph", "swarm_tasks.contract", "env_server.server",
            "agent_node.node", "topology.service", "launch.run_swarm", "monitor.links"} <= names
    assert not any(n.startswith("tests") for n in names)


@pytest.mark.parametrize("name", sorted(RULES))
def test_a_planted_violation_is_caught(name):
    assert PLANTED.get(name), f"rule {name} has no planted violation in PLANTED"
    for module, source in PLANTED[name]:
        found = RULES[name]([parse(module, source)])
        assert len(found) == 1, (module, source, found)


def test_what_is_allowed_is_not_caught():
    allowed = [parse("swarm_tasks.ok", "import numpy\nfrom swarm_tasks import make_env\nfrom . import toy\n"),
               parse("agent_node.ok", "from swarm_consensus.mixing import mix\nfrom swarm_proto import keys\n"
                                      "from agent_node.exits import Stopped\n"),
               parse("monitor.ok", '"""Listens on ``dpdac/<run>/monitor/**``."""\nALGO = "dpdac"\n'
                                   "NAME = f'{ALGO}-er'\nfrom env_server.config import EnvConfig\n")]
    assert [found for fn in RULES.values() for found in fn(allowed)] == []


def test_importing_the_pure_packages_loads_no_zenoh():
    pure = sorted(m.name for m in MODULES if m.package in PURE)
    code = ("import importlib, sys\n"
            f"for name in {pure!r}:\n    importlib.import_module(name)\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            f"{('zenoh', 'swarm_transport', *PROCESSES, 'launch', 'bench')!r}))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=90)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"

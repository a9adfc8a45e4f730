"""Nothing in the project's source but ``launch/spawn.py`` starts processes: no other module imports
subprocess, multiprocessing or pty, takes a ProcessPoolExecutor, or calls os.fork / os.exec* / os.spawn* /
os.system / os.popen / os.posix_spawn* or asyncio's subprocess functions. Checked on the syntax tree of every
source file, and shown to catch planted violations. Also: the helper's stop and its log files work."""
from __future__ import annotations

import ast
import signal
import sys
from pathlib import Path

import pytest

from launch import spawn

ROOT = Path(__file__).resolve().parents[2]
HELPER = Path("launch") / "spawn.py"
MODULES = {"subprocess", "multiprocessing", "pty"}
NAMES = {"concurrent.futures": {"ProcessPoolExecutor"}, "concurrent.futures.process": {"ProcessPoolExecutor"},
         "asyncio": {"create_subprocess_exec", "create_subprocess_shell"}}
OS_CALLS = {"fork", "forkpty", "system", "popen", "posix_spawn", "posix_spawnp", "execv", "execve", "execvp",
            "execvpe", "execl", "execle", "execlp", "execlpe", "spawnv", "spawnve", "spawnvp", "spawnvpe", "spawnl",
            "spawnle", "spawnlp", "spawnlpe"}
ATTRS = {"os": OS_CALLS, "asyncio": NAMES["asyncio"], "concurrent.futures": NAMES["concurrent.futures"]}


def source_files(root: Path) -> list[Path]:
    """Every .py file of the top-level packages (folders with an __init__.py), tests left out."""
    return sorted(p for pkg in root.iterdir() if (pkg / "__init__.py").exists() and pkg.name != "tests"
                  for p in pkg.rglob("*.py"))


def violations(path: Path, root: Path) -> list[str]:
    """``file:line what`` for each way the file starts processes itself."""
    rel = path.relative_to(root)
    if rel == HELPER:
        return []
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        what = None
        if isinstance(node, ast.Import):
            bad = [a.name for a in node.names if a.name.split(".")[0] in MODULES]
            what = f"import {bad[0]}" if bad else None
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.module.split(".")[0] in MODULES:
                what = f"from {node.module} import"
            bad = [a.name for a in node.names if a.name in NAMES.get(node.module, ())]
            what = what or (f"from {node.module} import {bad[0]}" if bad else None)
        elif isinstance(node, ast.Attribute) and isinstance(node.value, (ast.Name, ast.Attribute)):
            owner = ast.unparse(node.value)
            what = f"{owner}.{node.attr}" if node.attr in ATTRS.get(owner, ()) else None
        if what:
            found.append(f"{rel}:{node.lineno} {what}")
    return found


def all_violations(root: Path) -> list[str]:
    return [v for p in source_files(root) for v in violations(p, root)]


@pytest.mark.timeout(60)
def test_only_the_spawn_helper_starts_processes():
    files = source_files(ROOT)
    assert len(files) > 50 and ROOT / HELPER in files
    assert all_violations(ROOT) == []


@pytest.mark.timeout(30)
def test_the_rule_catches_planted_violations(tmp_path):
    (tmp_path / "launch").mkdir()
    (tmp_path / "launch" / "__init__.py").write_text("")
    (tmp_path / "launch" / "spawn.py").write_text("import subprocess\nimport os\nos.fork()\n")   # allowed there
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "bad.py").write_text(
        "import os\nimport subprocess\nfrom multiprocessing import Pool\n"
        "from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor\n"
        "import concurrent.futures\nimport asyncio\n\n\ndef go():\n    os.system('true')\n"
        "    concurrent.futures.ProcessPoolExecutor(2)\n    return asyncio.create_subprocess_exec('true')\n")
    (tmp_path / "pkg" / "fine.py").write_text("import os\nfrom concurrent.futures import ThreadPoolExecutor\n"
                                              "os.getpid()\n")
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "__init__.py").write_text("")
    (tmp_path / "tests" / "helper.py").write_text("import subprocess\n")   # tests may start processes
    assert all_violations(tmp_path) == [
        "pkg/bad.py:2 import subprocess", "pkg/bad.py:3 from multiprocessing import",
        "pkg/bad.py:4 from concurrent.futures import ProcessPoolExecutor", "pkg/bad.py:10 os.system",
        "pkg/bad.py:11 concurrent.futures.ProcessPoolExecutor", "pkg/bad.py:12 asyncio.create_subprocess_exec"]


@pytest.mark.timeout(30)
def test_a_log_file_gets_stdout_and_stderr_appended(tmp_path):
    log = tmp_path / "child.log"
    log.write_text("before\n")
    code = "import sys; print('out', flush=True); print('err', file=sys.stderr, flush=True)"
    assert spawn.start([sys.executable, "-c", code], log=log).wait(timeout=20) == 0
    assert log.read_text() == "before\nout\nerr\n"


@pytest.mark.timeout(30)
def test_stop_sends_sigterm(tmp_path):
    proc = spawn.start([sys.executable, "-c", "import time; print('ready', flush=True); time.sleep(60)"],
                       stdout=spawn.PIPE)
    assert proc.stdout.readline() == b"ready\n"
    assert spawn.stop(proc, grace_s=10) == -signal.SIGTERM
    proc.stdout.close()


@pytest.mark.timeout(30)
def test_stop_kills_a_child_that_ignores_sigterm(tmp_path):
    code = ("import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('ready', flush=True); "
            "time.sleep(60)")
    proc = spawn.start([sys.executable, "-c", code], stdout=spawn.PIPE)
    assert proc.stdout.readline() == b"ready\n"
    assert spawn.stop(proc, grace_s=0.5) == -signal.SIGKILL
    proc.stdout.close()

"""py-spy sampling of running processes, and a summary of its collapsed stacks (``--format raw``)."""
from __future__ import annotations

import re
import shutil
import sys
from collections import Counter
from pathlib import Path

from bench.common import ROOT
from launch import spawn

FRAME = re.compile(r"^(?P<func>.*?) \((?P<file>[^()]*?)(?::(?P<line>\d+))?\)$")
# Two views of every sample: the iteration phase it belongs to (outermost matching frame) and the operation
# it is in (innermost matching frame). Names are py-spy's qualified function names.
AGENT_PHASES = (("episode (acting)", "AgentNode.run_episode"), ("train", "AgentNode.train"),
                ("consensus round", "AgentNode.consensus_round"), ("ready report", "AgentNode.send_ready"),
                ("checkpoint", "AgentNode.save_checkpoint"), ("waiting for the episode start", "AgentNode.wait_for"),
                ("zenoh callback threads", "Thread.run"), ("zenoh callback threads", "Thread._bootstrap"))
ENV_PHASES = (("play: gather actions", "EnvServer.gather"), ("play: env.step", "timed_step"),
              ("play: other", "EnvServer.play_episode"), ("barrier", "EnvServer.barrier"),
              ("summarise", "Summary.summarise"), ("zenoh callback threads", "Thread.run"),
              ("zenoh callback threads", "Thread._bootstrap"))
OPS = (("torch: actor forward (act)", "Learner.act"), ("torch: gradient step", "Learner.update"),
       ("replay sample", "EpisodeReplay.sample"), ("consensus mix", "mix"),
       ("load vectors", "Learner.load_consensus_vectors"), ("flatten vectors", "Learner.consensus_vectors"),
       ("digest sketch", "Sketch.__call__"), ("msgpack encode", "encode"), ("msgpack decode", "decode"),
       ("msgpack decode", "decode_any_sender"), ("zenoh put (native)", "_Session.put"),
       ("zenoh get (native)", "Session.get"), ("thread start (get callback)", "Thread.start"),
       ("queue / condition wait", "Condition.wait"), ("queue / condition wait", "Queue.get"),
       ("env.step (task)", "timed_step"), ("stack observations", "stack_observations"),
       ("torch save (checkpoint)", "save"))


def executable() -> str | None:
    """py-spy on PATH, or next to this interpreter (a virtual environment that is not activated)."""
    beside = Path(sys.executable).parent / "py-spy"
    return shutil.which("py-spy") or (str(beside) if beside.exists() else None)


def available() -> bool:
    return executable() is not None


def start(pid: int, out: Path, duration_s: float, rate: int = 100, idle: bool = False) -> spawn.Popen:
    cmd = [executable() or "py-spy", "record", "--pid", str(pid), "--duration", str(max(1, int(duration_s))), "--rate", str(rate),
           "--format", "raw", "--nonblocking", "-o", str(out)]
    if idle:
        cmd.append("--idle")
    return spawn.start(cmd, stdout=spawn.DEVNULL)


def _short(frame: str) -> tuple[str, str]:
    m = FRAME.match(frame)
    if not m:
        return frame, ""
    path = m.group("file")
    root = str(ROOT) + "/"
    if path.startswith(root):
        path = path[len(root):]
    elif "site-packages/" in path:
        path = path.split("site-packages/", 1)[1]
    elif "/lib/python" in path:
        path = "stdlib/" + path.rsplit("/", 1)[-1]
    return m.group("func"), path


def _match(func: str, name: str) -> bool:
    return func == name or func.endswith("." + name)


def summarize(path: Path, phases=AGENT_PHASES, ops=OPS, top: int = 12) -> dict:
    """% of samples per iteration phase (outermost matching frame), per operation (innermost matching frame),
    and the top self (leaf) functions."""
    if not path.exists():
        return {"samples": 0}
    total = 0
    leaf, phase, op = Counter(), Counter(), Counter()
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        try:
            c = int(count)
        except ValueError:
            continue
        frames = [_short(f) for f in stack.split(";")]
        total += c
        func, file = frames[-1]
        leaf[f"{func} ({file})"] += c
        phase[next((label for fr, _ in frames for label, name in phases if _match(fr, name)), "other")] += c
        op[next((label for fr, _ in reversed(frames) for label, name in ops if _match(fr, name)), "other python")] += c
    pct = lambda c: round(100.0 * c / total, 1) if total else 0.0  # noqa: E731
    return {"samples": total, "phases_pct": {k: pct(v) for k, v in phase.most_common()},
            "ops_pct": {k: pct(v) for k, v in op.most_common()},
            "top_self_pct": {k: pct(v) for k, v in leaf.most_common(top)}}

"""The protocol's documentation against the wire: the README's key table and message signatures, and
docs/protocol.md's frame layouts and rejection reasons, are checked against ``swarm_proto``, so a client written
from them reaches the same keys and decodes the same bytes (issue 20: the README had drifted from the wire)."""
from __future__ import annotations

import re
import struct
from pathlib import Path

import pytest

from swarm_proto import keys
from swarm_proto import messages as m

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text()
PROTOCOL = (ROOT / "docs" / "protocol.md").read_text()   # the messages, frames and rejection reasons


def _section(title: str, text: str = README) -> str:
    start = text.index(title)
    end = text.find("\n## ", start + len(title))
    return text[start:end if end > 0 else None]


def _key_block() -> list[str]:
    block = _section("## Key expressions")
    return block[block.index("```\n") + 4:block.index("\n```", block.index("```\n") + 4)].splitlines()


def _doc_keys() -> dict[str, str]:
    """README key pattern (run R, agents i = 3 and j = 5, round k = 7) -> the rest of its line."""
    out = {}
    for line in _key_block():
        pattern, _, rest = line.partition(" ")
        concrete = pattern.replace("<run>", "R").replace("<i>", "3").replace("<j>", "5").replace("<k>", "7")
        if "{" in concrete:   # dpdac/R/alive/{env,topology,agent/3}
            head, alternatives = concrete.split("{")
            for alt in alternatives.rstrip("}").split(","):
                out[head + alt] = rest
        else:
            out[concrete] = rest
    return out


WIRE_KEYS = {
    "step": keys.agent_step("R", 3), "params": keys.agent_params("R", 3, 5), "verdict": keys.agent_verdict("R", 3, 5),
    "control": keys.agent_control("R", "*"), "agent wake": keys.agent_wake("R", 3),
    "action": keys.env_action("R", 3), "ready": keys.env_ready("R", 3), "env wake": keys.env_wake("R"),
    "spec": keys.env_spec("R"), "topology round": keys.topology_round("R", 7, 3),
    "topology control": keys.topology_control("R"), "alive env": keys.alive("R", "env"),
    "alive topology": keys.alive("R", "topology"), "alive agent": keys.alive("R", "agent", 3),
    "monitor env": keys.monitor("R", "env"), "monitor topology": keys.monitor("R", "topology"),
    "monitor agent": keys.monitor("R", "agent", 3),
}


@pytest.mark.parametrize("name", sorted(WIRE_KEYS))
def test_every_key_on_the_wire_is_in_the_readme_table(name):
    assert WIRE_KEYS[name] in _doc_keys(), f"{name}: {WIRE_KEYS[name]} is not in README's key table"


def test_the_readme_table_lists_no_key_the_wire_does_not_use():
    assert set(_doc_keys()) == set(WIRE_KEYS.values())


# the README's name for a field where its signature describes the value instead of naming it
SIGNATURE_NAMES = {("Params", 1): "tensors", ("Control", 0): "command"}


@pytest.mark.parametrize("cls", sorted(m.MESSAGE_TYPES.values(), key=lambda c: c.TYPE), ids=lambda c: c.TYPE)
def test_every_message_signature_in_the_key_table_names_its_fields_in_order(cls):
    lines = [rest for rest in _doc_keys().values() if re.search(rf"\b{cls.__name__}\(", rest)]
    assert lines, f"{cls.__name__} is on no line of README's key table"
    for rest in lines:
        args = rest[rest.index(cls.__name__ + "(") + len(cls.__name__) + 1:]
        depth, items, item = 0, [], ""
        for ch in args:   # split at top-level commas up to the closing parenthesis
            if ch in "({[":
                depth += 1
            elif ch in ")}]":
                if depth == 0:
                    break
                depth -= 1
            if ch == "," and depth == 0:
                items.append(item.strip())
                item = ""
            else:
                item += ch
        items.append(item.strip())
        named = [SIGNATURE_NAMES.get((cls.__name__, k), re.match(r"\w*", it).group(0)) for k, it in enumerate(items)]
        assert named == list(cls.FIELDS), (cls.__name__, named)


def test_the_rejection_table_is_the_reject_enum():
    table = _section("## Messages and validation", PROTOCOL)
    documented = re.findall(r"^\| `(\w+)` \|", table, flags=re.M)
    assert sorted(documented) == sorted(r.value for r in m.Reject)


TYPE_CODES = {"i": "i32", "q": "i64", "B": "u8", "d": "f64", "H": "u16", "I": "u32"}


def _frame_row(part: str) -> list[str]:
    table = _section("## Messages and validation", PROTOCOL)
    row = re.search(rf"^\| {part} \| (.*) \|$", table, flags=re.M)
    assert row, f"no frame row for {part}"
    return re.findall(r"\b(i32|i64|u8|u16|u32|f64)\b", row.group(1))


@pytest.mark.parametrize("part, fixed", [("header", "<3sBBB"), ("Step", m._STEP_FIXED.format),
                                         ("Action", m._ACTION_FIXED.format), ("Params", m._PARAMS_FIXED.format)])
def test_the_frame_tables_give_the_fixed_fields_of_the_wire_in_order(part, fixed):
    wire = [TYPE_CODES[c] for c in fixed.lstrip("<") if c in TYPE_CODES]
    documented = _frame_row(part)
    if part == "Params":
        documented = documented[:len(wire)]   # then the directory: name length u8, count u32 per group
        assert _frame_row(part)[len(wire):] == ["u8", "u32"]
    assert documented == wire
    assert struct.calcsize(fixed) == sum(int(t[1:]) // 8 for t in wire) + (3 if part == "header" else 0)


def test_the_documented_magic_and_version_are_the_wire_s():
    table = _section("## Messages and validation", PROTOCOL)
    assert f'`b"{m.FRAME_MAGIC.decode()}"`' in table
    assert f"version u8 ({m.SCHEMA_VERSION})" in table
    assert f'`{{"v": {m.SCHEMA_VERSION}, "type", "run", "src", "body"}}`' in table

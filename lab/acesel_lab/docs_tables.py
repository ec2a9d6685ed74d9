"""Tables of docs/reference.md made from the product's code, so that they cannot drift from it.

    python -m acesel_lab.docs_tables            # print the `--set` table
    python -m acesel_lab.docs_tables --write    # and write it into docs/reference.md

The `--set` table has one row per field `acesel-map --set FIELD=VALUE` accepts
(`cli/common.py`, `set_fields`): its default (the dataclass's), its meaning (the string below
the field in `core/config.py`) and its valid range (`core/config.py`, `BOUNDS`). It replaces
what lies between the markers SET_BEGIN and SET_END.
"""
from __future__ import annotations

import argparse
import ast
import inspect
import sys
from dataclasses import MISSING, fields
from pathlib import Path

from acesel_ros.cli.common import set_fields
from acesel_ros.core import config

REFERENCE = Path(__file__).resolve().parents[2] / "docs" / "reference.md"
SET_BEGIN, SET_END = "<!-- set-fields:begin -->", "<!-- set-fields:end -->"
CLASSES = {"": config.MappingConfig, **{f"{sub}.": cls for sub, cls in config.SUBCONFIGS.items()}}


def field_docs(cls) -> dict[str, str]:
    """Field name -> the string literal below it in the class body, on one line."""
    body = ast.parse(inspect.getsource(cls)).body[0].body
    out = {}
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):
            out[node.target.id] = " ".join(after.value.value.split())
    return out


def shown(value) -> str:
    """A default as --set would take it (JSON)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(f"{v:.3g}" for v in value) + "]"
    return str(value)


def set_fields_table() -> str:
    """The markdown table of every `--set` field, in `set_fields` order."""
    rows = ["| field | default | meaning | valid range |", "| --- | --- | --- | --- |"]
    for name in set_fields():
        prefix = name[: name.rfind(".") + 1]
        cls, short = CLASSES[prefix], name[len(prefix):]
        f = {f.name: f for f in fields(cls)}[short]
        default = f.default if f.default is not MISSING else f.default_factory()
        meaning = field_docs(cls).get(short)
        if meaning is None:
            raise ValueError(f"{cls.__name__}.{short} has no string below it in core/config.py")
        bound = config.BOUNDS.get(name)
        choices = {"memory_selection": config.MEMORY_SELECTIONS}.get(name)
        valid = (bound.text().split(" ", 1)[1] if bound else
                 f"one of {', '.join(choices)}" if choices else "not checked")
        rows.append(f"| `{name}` | `{shown(default)}` | {meaning.replace('|', chr(92) + '|')} | {valid} |")
    return "\n".join(rows)


def with_block(text: str, body: str, begin: str = SET_BEGIN, end: str = SET_END) -> str:
    """`text` with what lies between the lines `begin` and `end` replaced by `body`."""
    head, sep, rest = text.partition(begin + "\n")
    _, sep2, tail = rest.partition(end)
    if not sep or not sep2:
        raise ValueError(f"markers {begin} ... {end} not found")
    return f"{head}{begin}\n{body}\n{end}{tail}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--write", action="store_true", help=f"write the table into {REFERENCE}")
    args = p.parse_args(argv)
    table = set_fields_table()
    print(table)
    if args.write:
        REFERENCE.write_text(with_block(REFERENCE.read_text(), table))
    return 0


if __name__ == "__main__":
    sys.exit(main())

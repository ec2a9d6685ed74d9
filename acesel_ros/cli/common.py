"""What every command shares: exit codes (0 success, 2 bad usage or input, 1 anything
else; docs/reference.md, "Commands"), one-line errors,
`--set FIELD=VALUE` config overrides."""
from __future__ import annotations

import json
import os
import sys


from ..core.errors import ConfigError, InputError


def run_main(prog: str, fn, argv=None) -> int:
    """Run fn(argv) -> int; InputError -> exit 2, anything else -> exit 1, one line each."""
    try:
        return int(fn(argv) or 0)
    except InputError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - last resort: one line, status 1
        if os.environ.get("ACESEL_DEBUG"):
            raise
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"{prog}: internal error: {type(e).__name__}: {msg} (set ACESEL_DEBUG=1 for a traceback)",
              file=sys.stderr)
        return 1


def add_common(parser) -> None:
    parser.add_argument("--encoder", default=None, metavar="PATH",
                        help="encoder weights (.safetensors, or ACE's .pt); default: the shipped one")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def set_fields() -> list[str]:
    """The fields `--set` accepts, in the config's order: MappingConfig's, except the nested
    tables and those with a flag of their own (seed, heads, device, use_depth: --no-depth),
    then each nested table's `TABLE.FIELD` (not `sampling.strategy`: --sampling)."""
    from ..core.config import SUBCONFIGS, MappingConfig

    own_flag = {*SUBCONFIGS, "seed", "heads", "device", "use_depth"}
    return ([f for f in MappingConfig.__dataclass_fields__ if f not in own_flag]
            + [f"{sub}.{f}" for sub, cls in SUBCONFIGS.items() for f in cls.__dataclass_fields__
               if f"{sub}.{f}" != "sampling.strategy"])


def settings(args) -> dict:
    """--set FIELD=VALUE pairs (values parsed as JSON where they parse: numbers, true/false),
    FIELD one of `set_fields()`; `TABLE.FIELD` (sampling, loss, pose_depth) sets a field of a
    nested table and comes back as a nested dict: {"sampling": {FIELD: VALUE}}."""
    known = set(set_fields())
    out: dict = {}
    for item in getattr(args, "set", None) or []:
        key, sep, text = item.partition("=")
        if not sep or key not in known:
            raise InputError(f"--set {item!r}: expected FIELD=VALUE with FIELD one of {', '.join(sorted(known))}")
        try:
            value = json.loads(text)
        except ValueError:
            value = text
        group, dot, field = key.partition(".")
        if dot:
            out.setdefault(group, {})[field] = value
        else:
            out[key] = value
    return out


def merge_settings(base: dict, extra: dict) -> dict:
    """`base` config keyword arguments updated by `extra` (from `settings`); the nested
    `sampling` / `loss` dicts are merged field by field, `extra` winning."""
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def mapping_config(name: str, overrides: dict, flags: dict[str, str]):
    """`core.config.preset(name, **overrides)`, with a refused value's field named by the
    command's own flag: `flags` maps config fields to flags (e.g. {"heads": "--heads"});
    any other field came from `--set FIELD=...`."""
    from ..core.config import preset

    try:
        return preset(name, **overrides)
    except ConfigError as exc:
        flag = flags.get(exc.field, f"--set {exc.field}")
        raise InputError(f"{flag}: {exc.reason}") from None

"""Command-line options from a config dataclass (``erra-train-fine``, ``erra-dagger``).

argparse rather than draccus because the documented commands use dashed options, which draccus does
not parse; the help of each option is the field's comment, read as draccus reads it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing


def _bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


def _optional_str(text: str) -> str | None:
    return None if text.lower() in ("", "none", "null") else text


def _json_dict(text: str) -> dict:
    value = json.loads(text)
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def _parser_type(tp):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if args == [str]:
            return _optional_str
        return _parser_type(args[0])
    if origin is dict or tp is dict:
        return _json_dict
    return {bool: _bool, int: int, float: float, str: str}[tp]


def field_doc(config_class: type, name: str) -> str:
    """A config field's documentation: its inline comment, else the comment above it (draccus' rule)."""
    from draccus.wrappers.docstring import get_attribute_docstring

    doc = get_attribute_docstring(config_class, name)
    text = doc.comment_inline or doc.docstring_below or doc.comment_above
    return " ".join(text.split())


def config_parser(config_class: type, prog: str, description: str) -> argparse.ArgumentParser:
    """An argparse parser with one option per field of the dataclass ``config_class``.

    Each option is spelled dashed and underscored (``--n-steps``, ``--n_steps``); its help is the field's
    documentation and default; a bool option alone (``--resume``) means true.
    """
    parser = argparse.ArgumentParser(prog=prog, description=description)
    hints = typing.get_type_hints(config_class)
    for f in dataclasses.fields(config_class):
        dashed, under = f"--{f.name.replace('_', '-')}", f"--{f.name}"
        flags = [dashed] if dashed == under else [dashed, under]
        # the field's own default (the dataclass may refuse to build without required options)
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        tp = _parser_type(hints[f.name])
        doc = field_doc(config_class, f.name).replace("%", "%%")  # argparse formats help with %
        kwargs = {
            "type": tp,
            "default": default,
            "dest": f.name,
            "help": f"{doc} (default: {default!r})".lstrip(),
        }
        if tp is _bool:
            kwargs |= {"nargs": "?", "const": True}  # `--resume` alone means true
        parser.add_argument(*flags, **kwargs)
    return parser

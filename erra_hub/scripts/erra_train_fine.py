"""``erra-train-fine``: PPO training of the ``erra_fine`` motor-skill policy (paper III-B).

    erra-train-fine --envs 32 --total-steps 1000000 --lr 1e-4 --output-dir outputs/erra_fine_ppo \
        [--init outputs/erra_fine_bc/checkpoints/last/pretrained_model] [--resume]

Every field of ``erra_hub.rl.train.FinePPOConfig`` is an option (``--n-steps``, ``--env-kwargs '{...}'``,
``--use-tactile false``, ...); ``--help`` lists them with the config's field documentation (its comments,
read as draccus reads them). argparse rather than draccus because the documented command uses dashed
options, which draccus does not parse.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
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


def build_parser() -> argparse.ArgumentParser:
    from erra_hub.rl.train import FinePPOConfig

    parser = argparse.ArgumentParser(prog="erra-train-fine", description=__doc__.split("\n\n")[0])
    hints = typing.get_type_hints(FinePPOConfig)
    defaults = FinePPOConfig()
    for f in dataclasses.fields(FinePPOConfig):
        dashed, under = f"--{f.name.replace('_', '-')}", f"--{f.name}"
        flags = [dashed] if dashed == under else [dashed, under]
        default = getattr(defaults, f.name)
        tp = _parser_type(hints[f.name])
        doc = field_doc(FinePPOConfig, f.name).replace("%", "%%")  # argparse formats help with %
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


def main(argv: list[str] | None = None) -> int:
    # Heavy imports (torch, SB3, lerobot) stay inside main: SubprocVecEnv workers re-import this
    # module's __main__ and must stay light.
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from erra_hub.rl.train import FinePPOConfig, train

    cfg = FinePPOConfig(**vars(args))
    result = train(cfg)
    rate = "n/a" if result.success_rate is None else f"{result.success_rate:.3f}"
    print(
        f"erra-train-fine: {result.num_timesteps} env steps in {result.seconds:.1f} s "
        f"({result.env_steps_per_s:.1f} steps/s), success rate (last 100 episodes) {rate}; "
        f"checkpoint {result.checkpoint_dir}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

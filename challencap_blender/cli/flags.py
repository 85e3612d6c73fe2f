"""The capture options as command-line flags, generated from the options schema."""

from __future__ import annotations

import argparse


def add_option_flags(parser: argparse.ArgumentParser, only: tuple[str, ...] | None = None) -> None:
    """One flag per capture option, generated from the schema (core/pipeline/options.py), grouped as the
    schema groups them. Every flag defaults to 'not given', so only what the user typed overrides
    the defaults or ``--options-from``; values are checked by the schema, not by argparse."""
    from ..core.pipeline.options import CaptureOptions, option_leaves
    from ..core.util.schema import groups

    titles = {name: g["help"] for name, g in groups(CaptureOptions).items()}
    arg_groups = {"": parser.add_argument_group("capture options")}
    for leaf in option_leaves():
        if only is not None and leaf.key not in only:
            continue
        if leaf.group not in arg_groups:
            arg_groups[leaf.group] = parser.add_argument_group(f"{leaf.group} options", titles[leaf.group])
        flag = leaf.flag
        shown = leaf.default if not isinstance(leaf.default, tuple) else ",".join(leaf.default)
        help_text = f"{leaf.help} (default: {'none' if shown is None else shown})".replace(
            "%", "%%"
        )  # argparse formats it
        kwargs = dict(dest=leaf.key, default=argparse.SUPPRESS, help=help_text)
        if leaf.kind == "bool":
            arg_groups[leaf.group].add_argument(flag, action=argparse.BooleanOptionalAction, **kwargs)
        else:
            if leaf.meta["choices"] is not None and leaf.kind != "strs":
                kwargs["choices"] = leaf.meta["choices"]
            kwargs["metavar"] = leaf.meta["metavar"] or ("N" if leaf.kind in ("int", "float") else None)
            if kwargs["metavar"] is None:
                kwargs.pop("metavar")
            arg_groups[leaf.group].add_argument(flag, **kwargs)


def options_from_args(args: argparse.Namespace, base=None):
    """CaptureOptions from ``base`` (default: the defaults) and the option flags given on the
    command line."""
    from ..core.pipeline.options import CaptureOptions

    return CaptureOptions.from_dict(given_options(args), base=base)


def given_options(args: argparse.Namespace) -> dict:
    """{key: value} of the option flags given on the command line (the others are absent)."""
    from ..core.pipeline.options import option_leaves

    return {leaf.key: getattr(args, leaf.key) for leaf in option_leaves() if hasattr(args, leaf.key)}

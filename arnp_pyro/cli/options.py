"""Argument types of the ``arnp`` command, and options generated from the settings dataclasses.

:func:`add_settings` makes one option per field of a settings dataclass (``--history-s`` of
``history_s``), with the field's default shown in ``--help`` and its ``metadata["help"]`` as the
text; :func:`settings_from` builds the dataclass back from the parsed arguments. A field's type
comes from its ``metadata["range"]`` (declared with the field), else from :data:`FIELD_TYPES`
by name (devices, registry names, lists), else from its annotation. argparse lives in this
package only.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

__all__ = [
    "HelpFormatter",
    "add_settings",
    "settings_from",
    "POS_INT",
    "NONNEG_INT",
    "POS_FLOAT",
    "MAX_SCENARIOS",
    "check_out",
    "device_name",
    "in_range",
    "ranged",
    "json_object",
    "model_names",
    "real_folder",
]

REAL_I80 = "ngsim_i80_lane_change_kinematics"

#: upper bound of a list of sizes (a typo's extra zeros), refused before any work
MAX_SCENARIOS = 10_000_000


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each option's default, tuples as comma lists, and no "(default: None)"."""

    def _get_help_string(self, action):
        text = action.help or ""
        d = action.default
        flag_only = isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))
        empty = isinstance(d, (tuple, list)) and not d
        if "%(default)" in text or d is None or empty or flag_only or not action.option_strings:
            return text
        if d is argparse.SUPPRESS:
            return text
        if isinstance(d, (tuple, list)):
            d = ",".join(map(str, d))
        return f"{text} (default: {str(d).replace('%', '%%')})"


def real_folder(arg: str | None) -> Path | None:
    """The real I-80 kinematics folder: ``--real``, else ``$ARNP_DATA/ngsim_i80_...``."""
    if arg:
        p = Path(arg)
        if not p.exists():
            raise FileNotFoundError(f"--real {arg}: no such folder")
        return p
    root = os.environ.get("ARNP_DATA")
    if root and (Path(root) / REAL_I80).exists():
        return Path(root) / REAL_I80
    return None


def existing_path(text: str) -> str:
    """An argparse type: a path that exists, refused up front otherwise."""
    if not Path(text).exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file or folder")
    return text


def check_out(path, flag: str = "--out", want: str = "folder") -> None:
    """Refuse, before any work, an output path that cannot take what a command writes there:
    a file where a folder is wanted (``want="folder"``), a folder where a file is
    (``want="file"``), or a place that cannot be written (the nearest existing folder above
    it, or the folder itself, is not writable)."""
    p = Path(path)
    if want == "folder" and p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {p}: a file is there; a folder is needed")
    if want == "file" and p.is_dir():
        raise ValueError(f"{flag} {p}: a folder is there; a file name is needed")
    here = p if (want == "folder" and p.is_dir()) else p.absolute().parent
    parent = next((q for q in (here, *here.parents) if q.exists()), None)
    if parent is None or not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {p}: {parent} cannot be written")


def device_name(text: str) -> str:
    """An argparse type: a torch device this machine has (``cpu``, ``cuda``, ``cuda:N``,
    ``mps``), refused up front otherwise."""
    import argparse

    import torch

    try:
        d = torch.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a device (cpu, cuda, cuda:N, mps)"
        ) from None
    if d.type == "cuda":
        if not torch.cuda.is_available():
            raise argparse.ArgumentTypeError(f"{text!r}: no CUDA device on this machine")
        if d.index is not None and d.index >= torch.cuda.device_count():
            raise argparse.ArgumentTypeError(
                f"{text!r}: this machine has {torch.cuda.device_count()} CUDA device(s)"
            )
    elif d.type == "mps":
        if not torch.backends.mps.is_available():
            raise argparse.ArgumentTypeError(f"{text!r}: MPS is not available on this machine")
    elif d.type != "cpu":
        raise argparse.ArgumentTypeError(f"{text!r}: choose cpu, cuda, cuda:N or mps")
    return str(d)


def in_range(kind, lo=None, hi=None, what=""):
    """An argparse type: ``kind`` within [lo, hi], refused up front with the range named."""

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a {kind.__name__}") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
            raise argparse.ArgumentTypeError(f"{v} is out of range: {what or 'must be'} {rng}")
        return v

    return parse


def json_object(text: str) -> dict:
    """An argparse type: a JSON object (parsed as data), refused up front otherwise."""
    try:
        v = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"{text!r} is not JSON: {e}") from None
    if not isinstance(v, dict):
        raise argparse.ArgumentTypeError(f"{text!r} is not a JSON object")
    return v


POS_INT = in_range(int, 1)
NONNEG_INT = in_range(int, 0)
POS_FLOAT = in_range(float, 1e-12)


def model_names() -> list[str]:
    from arnp_pyro.models import REGISTRY

    return sorted(REGISTRY)


def _model_list(text: str) -> tuple:
    """An argparse type: comma-separated registry names, refused up front when one is unknown."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in model_names()]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown model(s) {unknown or [text]}; known: {', '.join(model_names())}"
        )
    return names


def _comma(kind=str, choices=None):
    """An argparse type: a comma-separated list of ``kind``, each in ``choices`` when given."""

    def parse(text: str) -> tuple:
        try:
            vals = tuple(kind(x.strip()) for x in text.split(",") if x.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: not {kind.__name__}s") from None
        if not vals:
            raise argparse.ArgumentTypeError(f"{text!r}: an empty list")
        bad = [v for v in vals if choices is not None and v not in choices]
        if bad:
            raise argparse.ArgumentTypeError(f"{bad}: expected of {', '.join(choices)}")
        return vals

    return parse


def _protocol_list(text: str) -> tuple:
    """An argparse type: comma-separated protocols of the task builder."""
    from arnp_pyro.data.tasks import PROTOCOLS

    return _comma(str, PROTOCOLS)(text)


#: the parser of a settings field, by name, where the kind is more than its annotation (devices,
#: registry names, lists). Ranges are not here: a field declares its own in its metadata
#: (``"range": (lo, hi)``), which the settings' own checks read too. TaskConfig's two, from the
#: data layer, keep theirs here: positive seconds.
FIELD_TYPES = {
    "seed": int,
    "history_s": POS_FLOAT,
    "horizon_s": POS_FLOAT,
    "device": device_name,
    "models": _model_list,
    "data_efficiency_models": _model_list,
    "few_shot_models": _model_list,
    "seeds": _comma(int),
    "sizes": _comma(in_range(int, 1, MAX_SCENARIOS)),
    "pretrain_sizes": _comma(in_range(int, 3, MAX_SCENARIOS)),
    "real_sizes": _comma(in_range(int, 3, MAX_SCENARIOS)),
    "floors": _model_list,
    "data_efficiency": _comma(int),
    "few_shot_points": _comma(int),
    "frames": _comma(str, ("road", "moving")),
    "sites": _comma(str),
    "protocols": _protocol_list,
}

#: earlier spellings of an option, still read and not shown in --help
ALIASES = {
    "num_samples": ("--samples",),
    "objective": ("--elbo",),  # its name before 2026-12-25
    "n_scenarios": ("--n-sim", "--sim-scenarios"),  # cross-site's and train's before 2026-12-25
    "sim2real_n_scenarios": ("--sim2real-n-sim",),
}


def ranged(kind, lo, hi):
    """An argparse type from a field's ``metadata["range"]``, by the rule the settings' own
    check applies (``inference.svi.in_declared_range``: integers [lo, hi], floats (lo, hi])."""
    from arnp_pyro.inference.svi import in_declared_range, range_text

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a {kind.__name__}") from None
        if not in_declared_range(v, kind.__name__, lo, hi):
            rule = range_text(kind.__name__, lo, hi)
            raise argparse.ArgumentTypeError(f"{v} is out of range: must be {rule}")
        return v

    return parse


def _type_of(f: dataclasses.Field):
    if "range" in f.metadata:  # declared with the field, as its own check reads it
        return ranged(int if str(f.type).startswith("int") else float, *f.metadata["range"])
    if f.name in FIELD_TYPES:
        return FIELD_TYPES[f.name]
    t = str(f.type)
    if t.startswith("dict"):
        return json_object
    if t.startswith("tuple"):
        return _comma(str)
    if t.startswith("int"):
        return int
    if t.startswith("float"):
        return float
    return str


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def add_settings(parser, cls, *, skip=(), only=None, helps=None, choices=None) -> tuple:
    """Options for the fields of dataclass ``cls`` (all, or ``only``, less ``skip``); returns the
    field names, for :func:`settings_from`."""
    helps, choices = helps or {}, choices or {}
    names = []
    for f in dataclasses.fields(cls):
        if f.name in skip or (only is not None and f.name not in only):
            continue
        flag = "--" + f.name.replace("_", "-")
        text = helps.get(f.name) or f.metadata.get("help") or f.name.replace("_", " ")
        d = _default(f)
        if str(f.type) == "bool":
            if d:
                parser.add_argument(
                    "--no-" + f.name.replace("_", "-"),
                    dest=f.name,
                    action="store_false",
                    help=f"do not: {text}",
                )
            else:
                parser.add_argument(flag, dest=f.name, action="store_true", help=text)
        else:
            kind = _type_of(f)
            # a tuple default is shown as the comma list that parses back to it; an empty one
            # stays () (argparse would parse "" as an option's value)
            shown = ",".join(map(str, d)) if isinstance(d, tuple) and d else d
            among = choices.get(f.name) or f.metadata.get("choices")
            parser.add_argument(
                flag,
                dest=f.name,
                type=kind,
                default=None if f.metadata.get("required") else shown,
                required=bool(f.metadata.get("required")),
                choices=list(among) if among is not None else None,
                help=text,
            )
            for old in ALIASES.get(f.name, ()):  # read, not shown: one name in --help
                parser.add_argument(old, dest=f.name, type=kind, choices=among,
                                    default=argparse.SUPPRESS, help=argparse.SUPPRESS)  # fmt: skip
        names.append(f.name)
    return tuple(names)


def settings_from(a: argparse.Namespace, cls, names, **extra):
    """``cls`` built from the parsed options ``names`` (and ``extra`` keywords)."""
    return cls(**{n: getattr(a, n) for n in names}, **extra)

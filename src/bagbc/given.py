"""Which fields of a command's arguments the user actually typed.

A value equal to its default may still have been given on purpose (``--resume R --seed 0`` on a
run trained with seed 7 must be refused, not read as "not given"). ``bagbc.cli`` records the
options of the command line on the parsed config with :func:`mark_given`; :func:`given_fields`
reads them back (None for a config made in code: then "differs from the default" stands in).
"""

from __future__ import annotations

import dataclasses

_ATTR = "_bagbc_given_fields"


def option_fields(cls, argv: list[str]) -> set[str]:
    """Dotted field paths (``seed``, ``model.pn_hidden``) that the options in ``argv`` set. A group
    whose flags carry no prefix (``tyro.conf.OmitArgPrefixes``: ``--lr`` sets ``optim.lr``) is
    passed through: its fields go by their own names (``lr``), as the flat saved form has them."""
    out: set[str] = set()
    for tok in argv:
        if not tok.startswith("--") or tok == "--":
            continue
        parts = tok[2:].split("=", 1)[0].replace("-", "_").split(".")
        t, path = cls, []
        for part in parts:
            if not (isinstance(t, type) and dataclasses.is_dataclass(t)):
                path = []
                break
            fields = _fields(t)
            if part not in fields and part.startswith("no_") and part[3:] in fields:
                part = part[3:]
            if part not in fields:
                path = []
                break
            path.append(part)
            t = fields[part]
        if path:
            out.add(".".join(path))
    return out


def _fields(cls) -> dict:
    """``cls``'s fields by name with their types, the fields of its unprefixed groups among them."""
    import typing

    import tyro

    try:
        hints = typing.get_type_hints(cls, include_extras=True)
    except Exception:
        hints = {}
    out = {}
    for f in dataclasses.fields(cls):
        hint = hints.get(f.name, f.type)
        inner = typing.get_args(hint)[0] if typing.get_origin(hint) is typing.Annotated else hint
        if typing.get_origin(hint) is typing.Annotated and tyro.conf.OmitArgPrefixes in hint.__metadata__ \
                and dataclasses.is_dataclass(inner):
            out.update(_fields(inner))
        else:
            out[f.name] = inner
    return out


def mark_given(cfg, argv: list[str]) -> None:
    if dataclasses.is_dataclass(cfg):
        object.__setattr__(cfg, _ATTR, frozenset(option_fields(type(cfg), argv)))


def given_fields(cfg) -> frozenset[str] | None:
    return getattr(cfg, _ATTR, None)

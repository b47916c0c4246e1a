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
    """Dotted field paths (``seed``, ``model.pn_hidden``) that the options in ``argv`` set."""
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
            fields = {f.name: f for f in dataclasses.fields(t)}
            if part not in fields and part.startswith("no_") and part[3:] in fields:
                part = part[3:]
            if part not in fields:
                path = []
                break
            path.append(part)
            ftype = fields[part].type
            t = ftype if isinstance(ftype, type) else _resolve(t, part)
        if path:
            out.add(".".join(path))
    return out


def _resolve(cls, name: str):
    import typing

    try:
        return typing.get_type_hints(cls).get(name)
    except Exception:
        return None


def mark_given(cfg, argv: list[str]) -> None:
    if dataclasses.is_dataclass(cfg):
        object.__setattr__(cfg, _ATTR, frozenset(option_fields(type(cfg), argv)))


def given_fields(cfg) -> frozenset[str] | None:
    return getattr(cfg, _ATTR, None)

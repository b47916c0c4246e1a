"""The `bagbc` command line: one subcommand per stage of the flow.

    collect -> convert -> inspect -> train -> assemble -> eval -> report; study runs them all

Every subcommand takes a dataclass of arguments (see `bagbc SUBCOMMAND --help`). A mistake in
the input prints one line, `bagbc: error: ...`, and exits with status 2.
"""

from __future__ import annotations

import sys
from typing import Callable

from bagbc.errors import UserError


def _commands() -> dict[str, tuple[type, Callable]]:
    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.data.summary import InspectConfig, inspect

    cmds: dict[str, tuple[type, Callable]] = {
        "collect": (CollectConfig, collect),
        "convert": (ConvertConfig, convert),
        "inspect": (InspectConfig, inspect),
    }
    for extra in ("bagbc.model.info", "bagbc.commands", "bagbc.train.distill", "bagbc.train.assemble",
                  "bagbc.report.cli", "bagbc.demo", "bagbc.scale.cli", "bagbc.experiments.cli",
                  "bagbc.experiments.gauge", "bagbc.doctor"):
        try:
            mod = __import__(extra, fromlist=["COMMANDS"])
        except ModuleNotFoundError as e:
            if e.name and e.name.startswith("bagbc"):
                continue
            raise
        cmds.update(mod.COMMANDS)
    return cmds


def one_line(message: str, limit: int = 400) -> str:
    """A message on one line: a multi-line one (a library's report) keeps its first lines, joined,
    and says how many more there were."""
    lines = [l.strip() for l in message.splitlines() if l.strip()]
    if len(lines) <= 1:
        return lines[0] if lines else message
    text = " ".join(lines[:2])
    if len(text) > limit:
        text = text[:limit] + "..."
    return text + (f" (and {len(lines) - 2} more lines)" if len(lines) > 2 else "")


def _sigterm_as_interrupt() -> None:
    """SIGTERM (a scheduler's stop, ``kill``) ends a command as Ctrl-C does: its clean-up runs."""
    import signal
    import threading

    def stop(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, stop)


def unwrap(doc: str) -> str:
    """A docstring as running text: its single line breaks joined, paragraphs and list items
    ("- " lines) kept."""
    import re

    paragraphs = re.split(r"\n\s*\n", doc.strip())
    out = []
    for para in paragraphs:
        lines = [line.strip() for line in para.splitlines()]
        joined = [lines[0]]
        for line in lines[1:]:
            if line.startswith("- "):
                joined.append(line)
            else:
                joined[-1] += " " + line
        out.append("\n".join(joined))
    return "\n\n".join(out)


def _wrap_tyro(module: str, name: str, wrap) -> None:
    """Replace tyro's ``module.name`` by ``wrap(original)``, once; a tyro without it keeps its own."""
    import importlib

    try:
        mod = importlib.import_module(f"tyro.{module}")
    except ImportError:
        return
    found = getattr(mod, name, None)
    if found is None or getattr(found, "bagbc_wrapped", False):
        return
    wrapped = wrap(found)
    wrapped.bagbc_wrapped = True
    setattr(mod, name, wrapped)


def _plain_field_help() -> None:
    """Field help from docstrings as running text. tyro joins a docstring's single line breaks only
    where the next line starts with a letter, and an attribute docstring's continuation lines start
    with their indentation, so its help would break wherever the source does."""

    def wrap(found):
        def field_docstring(*args, **kwargs):
            doc = found(*args, **kwargs)
            return unwrap(doc) if isinstance(doc, str) else doc
        return field_docstring

    _wrap_tyro("_docstrings", "get_field_docstring", wrap)


def _no_hint_where_help_says_default() -> None:
    """tyro ends every option's help with "(default: VALUE)"; where the help itself says what the
    default is (a None that means "measured", "the run's", "every arm"), that hint contradicts it,
    and an empty list's hint reads "(default: )", so it is left out there and kept everywhere else."""
    import dataclasses
    import re

    def wrap(made):
        def helptext(arg, lowered, *args, **kwargs):
            try:
                doc = arg.field.helptext() if callable(arg.field.helptext) else arg.field.helptext
                conf = arg.field.argconf
                says = isinstance(doc, str) and re.search(r"\bdefault\b", doc, re.IGNORECASE)
                from tyro import _singleton

                default = arg.field.default  # an empty or missing list's hint would read "(default: )"
                empty = (isinstance(default, (tuple, list)) and not default) or \
                    (_singleton.is_missing(default) and getattr(lowered, "nargs", None) in ("*", "+"))
                if (says or empty) and conf.help_behavior_hint is None:
                    field = dataclasses.replace(arg.field, argconf=dataclasses.replace(conf, help_behavior_hint=""))
                    arg = dataclasses.replace(arg, field=field)
            except Exception:  # tyro's internals moved: its own hint stays
                pass
            return made(arg, lowered, *args, **kwargs)
        return helptext

    _wrap_tyro("_arguments", "generate_argument_helptext", wrap)


def _no_none_in_metavars() -> None:
    """An option that may be left unset shows its value's form alone (``PATH``, not tyro's
    ``{None}|PATH``): its help says what leaving it out means, and nobody types ``None``."""
    import re

    def wrap(found):
        def apply_argconf(arg, lowered, *args, **kwargs):
            out = found(arg, lowered, *args, **kwargs)
            metavar = getattr(lowered, "metavar", None)
            found_none = re.fullmatch(r"(\[?)\{None\}\|(.+?)(\]?)", metavar) if isinstance(metavar, str) else None
            if found_none:
                before, form, after = found_none.groups()
                if form.startswith("{") and form.endswith("}") and "," not in form:  # {INT INT}: braces of the union
                    form = form[1:-1]
                lowered.metavar = before + form + after
            return out
        return apply_argconf

    _wrap_tyro("_arguments", "_rule_apply_argconf", wrap)


def main(argv: list[str] | None = None) -> int:
    import tyro

    argv = sys.argv[1:] if argv is None else argv
    _sigterm_as_interrupt()
    _plain_field_help()
    _no_hint_where_help_says_default()
    _no_none_in_metavars()
    cmds = _commands()
    if argv and argv[0] == "collect" and "--list" in argv:
        from bagbc.tasks import expert_env_ids

        print("\n".join(expert_env_ids()))
        return 0
    try:
        cfg = tyro.extras.subcommand_cli_from_dict(
            {name: cls for name, (cls, _) in cmds.items()},
            args=argv,
            prog="bagbc",
            description=__doc__,
        )
        from bagbc.given import mark_given

        mark_given(cfg, argv[1:])  # which options were typed (resume refuses a typed value that differs)
        for cls, fn in cmds.values():
            if type(cfg) is cls:
                fn(cfg)
                return 0
        raise AssertionError("unreachable: no handler for the parsed config")
    except UserError as e:
        print(f"bagbc: error: {one_line(str(e))}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("bagbc: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `bagbc ... --help | head`: the reader left; no traceback, nothing more to write
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the exit's flush must not fail again
        return 141  # what a shell reports for a writer killed by SIGPIPE


if __name__ == "__main__":
    sys.exit(main())

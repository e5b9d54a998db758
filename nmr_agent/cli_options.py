"""Command-line options derived from a config dataclass: one source for names, types, defaults.

:func:`config_options` turns the fields of a frozen dataclass (``TrainConfig``,
``CollectConfig``) into typer options of a command: the option's name is the field's
(``batch_size`` → ``--batch-size``), its type and default are the field's, and its help is the
field's line in the class docstring's ``Attributes:`` section. The command receives the values
as one dict and builds the dataclass from it, so that a default cannot drift between the
config and the CLI; the dataclass's own validation names a bad value.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import re
import typing
from collections.abc import Callable, Collection
from typing import Any

import typer


def field_help(cls: type) -> dict[str, str]:
    """Field name → its description in ``cls``'s Google-style ``Attributes:`` section."""
    doc = inspect.getdoc(cls) or ""
    _, _, section = doc.partition("Attributes:\n")
    helps: dict[str, str] = {}
    name = None
    for line in section.splitlines():
        entry = re.match(r"^    (\w+): (.*)$", line)
        if entry:
            name = entry.group(1)
            helps[name] = entry.group(2)
        elif name and line.startswith("        "):
            helps[name] += " " + line.strip()
        elif line.strip():
            break  # the next section
    return {k: re.sub(r"``|:\w+:`~?|`", "", v) for k, v in helps.items()}


def _variadic_item(hint: Any) -> type | None:
    """``T`` of a ``tuple[T, ...]`` annotation, else ``None``."""
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0]
    return None


def config_options(cls: type, skip: Collection[str] = ()) -> Callable[[Callable], Callable]:
    """Decorate a command ``fn(fields: dict, **own)`` with ``cls``'s fields as options.

    The command's signature becomes ``fn``'s own parameters (after the first) followed by one
    option per field of ``cls`` not in ``skip``; the wrapper gathers the fields' values into
    the dict ``fn`` receives first.
    """
    hints = typing.get_type_hints(cls)
    helps = field_help(cls)
    fields = [f for f in dataclasses.fields(cls) if f.name not in skip]

    def decorate(fn: Callable) -> Callable:
        own_hints = typing.get_type_hints(fn)
        own = [
            p.replace(annotation=own_hints.get(p.name, p.annotation))
            for p in list(inspect.signature(fn).parameters.values())[1:]
        ]
        taken = {p.name for p in own}
        params = list(own)
        lists: dict[str, type] = {}  # variadic tuple fields, given as comma-separated text
        for f in fields:
            if f.name in taken:
                raise TypeError(f"{fn.__name__}: {f.name!r} shadows a {cls.__name__} field")
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            hint, help_ = hints[f.name], helps.get(f.name, "")
            item = _variadic_item(hint)
            if item is not None:
                lists[f.name] = item
                hint, default = str, ",".join(str(v) for v in default)
                help_ += " (comma-separated)"
            params.append(
                inspect.Parameter(
                    f.name,
                    inspect.Parameter.KEYWORD_ONLY,
                    default=typer.Option(default, help=help_),
                    annotation=hint,
                )
            )
        names = [f.name for f in fields]

        @functools.wraps(fn)
        def command(**kwargs: Any) -> Any:
            values = {k: kwargs.pop(k) for k in names}
            for name, item in lists.items():
                try:
                    values[name] = tuple(item(v) for v in values[name].split(",") if v.strip())
                except ValueError:
                    raise typer.BadParameter(
                        f"expected comma-separated {item.__name__}s, got {values[name]!r}",
                        param_hint=f"--{name.replace('_', '-')}",
                    ) from None
            return fn(values, **kwargs)

        command.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        command.__annotations__ = {p.name: p.annotation for p in params}
        del command.__wrapped__  # typer reads the new signature, not fn's
        return command

    return decorate

"""One readable line from bad input: a pydantic ``ValidationError`` naming every bad field,
and the did-you-mean hint for an unknown name (a key, a preset, an option value)."""

from __future__ import annotations

import difflib
import types
import typing
from collections.abc import Iterable, Sequence
from typing import Any

from pydantic import BaseModel, ValidationError

__all__ = ["did_you_mean", "format_validation_error", "model_keys", "short_repr",
           "unknown_choice"]

#: Most names a hint suggests.
MAX_SUGGESTIONS = 3
#: A name is suggested when its difflib ratio is within this of the closest name's.
TIE_MARGIN = 0.1


#: The most characters of a value a message quotes.
MAX_QUOTED = 80


def short_repr(value: Any, limit: int = MAX_QUOTED) -> str:
    """``repr(value)``, cut to ``limit`` characters (``…`` marks the cut): a message
    quotes what was wrong, not a 100 MB value of it."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 1] + "…"


def did_you_mean(word: str, known: Iterable[str], *, list_known: bool = True) -> str:
    """The hint for the unknown name ``word``: the closest names of ``known``.

    Closeness is difflib's ratio (:func:`difflib.get_close_matches`, cutoff 0.6) on the
    lower-cased names: the closest name and those within :data:`TIE_MARGIN` of its
    ratio, best first, at most :data:`MAX_SUGGESTIONS`.

    Parameters
    ----------
    word
        The name that is not known.
    known
        The valid names.
    list_known
        When no name is close: list the known ones (else return ``""``).

    Returns
    -------
    str
        ``"did you mean 'sigma2' or 'sigma1'?"``; when no name is close, the known ones
        (``"known: a, b, c"``) or ``""``; ``""`` when ``known`` is empty.
    """
    names = list(dict.fromkeys(known))
    if not names:
        return ""
    by_lower: dict[str, str] = {}
    for name in names:
        by_lower.setdefault(name.lower(), name)
    target = word.lower()
    close = difflib.get_close_matches(target, list(by_lower), n=MAX_SUGGESTIONS)
    if close:  # the closest ones: within TIE_MARGIN of the best ratio
        ratio = [difflib.SequenceMatcher(None, target, c).ratio() for c in close]
        close = [c for c, r in zip(close, ratio, strict=True) if r >= ratio[0] - TIE_MARGIN]
    if not close:
        return "known: " + ", ".join(names) if list_known else ""
    quoted = [repr(by_lower[c]) for c in close]
    shown = quoted[0] if len(quoted) == 1 else ", ".join(quoted[:-1]) + " or " + quoted[-1]
    return f"did you mean {shown}?"


def unknown_choice(what: str, word: str, known: Iterable[str]) -> str:
    """``"unknown method 'dynamc', did you mean 'dynamic'? (one of dynamic, corrected)"``:
    the message for a value ``word`` of an enum-like input that is not one of ``known``
    (the hint of :func:`did_you_mean`, when a name is close)."""
    names = list(dict.fromkeys(known))
    hint = did_you_mean(word, names, list_known=False)
    return (f"unknown {what} {word!r}" + (f", {hint}" if hint else "")
            + f" (one of {', '.join(names)})")


def _nested_model(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside ``annotation`` (``M``, ``M | None``, ``list[M]`` ...)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin is None or origin is typing.Literal:
        return None
    if origin is typing.Annotated:
        return _nested_model(typing.get_args(annotation)[0])
    for arg in typing.get_args(annotation):
        if arg is not types.NoneType:
            found = _nested_model(arg)
            if found is not None:
                return found
    return None


def model_keys(model: type[BaseModel], loc: Sequence[int | str] = ()) -> list[str]:
    """The keys (field names and aliases) that ``model`` accepts at the location ``loc``
    of its input (``()``: the top level; ``("dynamic",)``: inside the field ``dynamic``).
    Empty when ``loc`` leads to no model."""
    current: type[BaseModel] | None = model
    for part in loc:
        if current is None:
            return []
        if isinstance(part, int):  # a list index: the element model is already current
            continue
        info = current.model_fields.get(part)
        current = None if info is None else _nested_model(info.annotation)
    if current is None:
        return []
    keys: list[str] = []
    for name, info in current.model_fields.items():
        keys.append(name)
        if isinstance(info.alias, str) and info.alias != name:
            keys.append(info.alias)
    return keys


def format_validation_error(err: ValidationError, default_loc: str = "(set)",
                            model: type[BaseModel] | None = None,
                            also_known: Iterable[str] = ()) -> str:
    """``"field: what is wrong (got value); other: ..."`` for every error in ``err``.

    Parameters
    ----------
    err
        The pydantic error.
    default_loc
        Name used for a model-level error that belongs to no single field.
    model
        The model that raised ``err``: an unknown key then gets the hint of
        :func:`did_you_mean` over the keys valid at its place (:func:`model_keys`).
    also_known
        Further keys the input may hold at the top level (handled before validation,
        e.g. a parameter file's ``base``, ``p`` and ``w``).
    """
    extra = list(also_known)
    parts = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"])[:MAX_QUOTED] or default_loc
        msg = e["msg"].removeprefix("Value error, ")
        got = e.get("input")
        shown = (
            f" (got {short_repr(got)})"
            if e["loc"] and got is not None and e["type"] != "missing"
            else ""
        )
        hint = ""
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
            if model is not None and e["loc"]:
                where = e["loc"][:-1]
                known = model_keys(model, where) + (extra if not where else [])
                hint = did_you_mean(str(e["loc"][-1]), known)
        parts.append(f"{loc}: {msg}{shown}" + (f", {hint}" if hint else ""))
    return "; ".join(parts)

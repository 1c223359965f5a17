"""One readable line from a pydantic ``ValidationError``, naming every bad field."""

from __future__ import annotations

from pydantic import ValidationError

__all__ = ["format_validation_error"]


def format_validation_error(err: ValidationError, default_loc: str = "(set)") -> str:
    """``"field: what is wrong (got value); other: ..."`` for every error in ``err``.

    Parameters
    ----------
    err
        The pydantic error.
    default_loc
        Name used for a model-level error that belongs to no single field.
    """
    parts = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or default_loc
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        got = e.get("input")
        shown = (
            f" (got {got!r})"
            if e["loc"] and got is not None and e["type"] != "missing"
            else ""
        )
        parts.append(f"{loc}: {msg}{shown}")
    return "; ".join(parts)

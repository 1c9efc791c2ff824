"""Reading one element's attributes: typed values with a warning (and the default) when bad,
and a warning for every attribute nobody read."""

from __future__ import annotations

from collections.abc import Callable

from lxml import etree

from bml.errors import CUSTOM_ATTRIBUTE_NOT_SUPPORTED, PARSING_FAILURE
from bml.names import attribute_name
from bml.quote import quote
from bml.syncref import parse_number

Warn = Callable[[str, str], None]


class Attrs:
    """The attributes of `element` under normalised names ('target', 'sbm:joint-range', ...)."""

    def __init__(self, element: etree._Element, what: str, warn: Warn) -> None:
        self.what = what
        self.warn = warn
        self.values: dict[str, str] = {}
        spelled: dict[str, str] = {}
        for qname, value in element.attrib.items():
            name = attribute_name(qname)
            if name not in self.values:
                self.values[name], spelled[name] = value, qname
                continue
            # Given twice (target and bml:target, or in two SmartBody namespaces): the spelling
            # without a namespace wins, as `element.get` (which reads ids) sees it; else the first.
            first = spelled[name]
            if first.startswith("{") and not qname.startswith("{"):
                self.values[name], spelled[name] = value, qname
            warn(
                PARSING_FAILURE,
                f"{what}: attribute {quote(name)} is given twice (as {quote(first)} and "
                f"{quote(qname)}); expected it once; using {quote(self.values[name])}",
            )
        self.used: set[str] = set()

    def has(self, name: str) -> bool:
        return name in self.values

    def text(self, name: str) -> str | None:
        self.used.add(name)
        return self.values.get(name)

    def ignore(self, *names: str) -> None:
        self.used.update(names)

    def number(
        self,
        name: str,
        *,
        minimum: float | None = None,
        maximum: float | None = None,
        positive: bool = False,
    ) -> float | None:
        """A finite number within the bounds; a warning naming the attribute, and None, if not."""
        raw = self.text(name)
        if raw is None:
            return None
        expected = _expected(minimum, maximum, positive)
        try:
            value = parse_number(raw, name)
        except ValueError:
            self.bad(name, raw, expected)
            return None
        if (
            (positive and value <= 0)
            or (minimum is not None and value < minimum)
            or (maximum is not None and value > maximum)
        ):
            self.bad(name, raw, expected)
            return None
        return value

    def numbers(self, name: str) -> list[float] | None:
        """Whitespace- or comma-separated finite numbers; a warning and None if any is bad."""
        raw = self.text(name)
        if raw is None:
            return None
        tokens = raw.replace(",", " ").split()
        try:
            values = [parse_number(t, name) for t in tokens]
        except ValueError:
            self.bad(name, raw, "numbers separated by spaces")
            return None
        if not tokens:  # (parse_number refuses non-finite values)
            self.bad(name, raw, "numbers separated by spaces")
            return None
        return values

    def bad(self, name: str, raw: str, expected: str, default: str = "the default") -> None:
        self.warn(
            PARSING_FAILURE,
            f"{self.what}: {name}={quote(raw)} is not valid; expected {expected}; using {default}",
        )

    def finish(self) -> None:
        """Warn once for each attribute that was not read."""
        for name in self.values:
            if name not in self.used and not name.startswith("{http://www.w3.org/"):
                self.warn(
                    CUSTOM_ATTRIBUTE_NOT_SUPPORTED,
                    f"{self.what}: attribute {quote(name)} is not supported and was ignored",
                )


def _expected(minimum: float | None, maximum: float | None, positive: bool) -> str:
    if positive:
        return "a number > 0"
    if minimum is not None and maximum is not None:
        return f"a number in [{minimum:g}, {maximum:g}]"
    if minimum is not None:
        return f"a number >= {minimum:g}"
    return "a number"

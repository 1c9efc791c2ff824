"""NVBG-style XSLT: abstract gaze requests and vrExpress messages -> SmartBody-dialect BML.

The rule stylesheets live in ``nvbg_xslt/`` (``nvbg.xsl`` includes the rest); they are
compiled once, when ``NVBG`` is built.  The transform runs under
``XSLTAccessControl.DENY_ALL`` (no ``document()``, no file or network access), and
``xsl:include`` / ``xsl:import`` resolve only to files inside the rules directory or the
extra rules directory given at start-up; anything else is refused with an ``NVBGError``.
Every ``*.xsl`` file of the extra directory is included over the shipped rules, so its
templates take precedence (import precedence) and can add styles of their own.
"""

from __future__ import annotations

import copy
import itertools
import re
from pathlib import Path
from urllib.parse import unquote, urlparse

from lxml import etree

import nvbg_xslt
from bml.errors import BMLError
from bml.parser import MAX_BML_BYTES
from bml.xmlsafe import decode, load

RULES_DIR = Path(nvbg_xslt.__file__).resolve().parent
MAIN_STYLESHEET = "nvbg.xsl"
_VREXPRESS = re.compile(r"^\s*vrExpress\s+(\S+)\s+(\S+)\s+(\S+)\s+(<.*)$", re.DOTALL)
_XSL = "http://www.w3.org/1999/XSL/Transform"


class NVBGError(ValueError):
    """A request the rules cannot expand, or a rules directory that cannot be used."""


class _RulesResolver(etree.Resolver):
    """Resolves stylesheet includes to files inside the allowed directories only."""

    def __init__(self, allowed: tuple[Path, ...]) -> None:
        super().__init__()
        self.allowed = allowed
        self.refused: list[str] = []

    def resolve(self, system_url: str, public_id: str, context: object) -> object:
        path = _local_path(system_url)
        if path is not None and any(path.is_relative_to(d) for d in self.allowed):
            return self.resolve_filename(str(path), context)
        dirs = ", ".join(str(d) for d in self.allowed)
        self.refused.append(f"include {system_url!r} refused: only files in {dirs} may be included")
        raise NVBGError(self.refused[-1])


def _local_path(url: str) -> Path | None:
    parsed = urlparse(url)
    if parsed.scheme not in ("", "file") or (parsed.scheme == "file" and parsed.netloc):
        return None
    return Path(unquote(parsed.path if parsed.scheme else url)).resolve()


class NVBG:
    """The compiled rule pipeline; one per server (compiling takes milliseconds, a call less)."""

    def __init__(self, extra_rules_dir: str | Path | None = None) -> None:
        dirs = [RULES_DIR]
        if extra_rules_dir is not None:
            extra = Path(extra_rules_dir).resolve()
            if not extra.is_dir():
                raise NVBGError(f"extra rules directory {extra} does not exist or is not a folder")
            dirs.append(extra)
        self.rules_dirs: tuple[Path, ...] = tuple(dirs)
        extras = sorted(dirs[1].glob("*.xsl")) if len(dirs) > 1 else []
        self._transform = self._compile(extras)
        self._counter = itertools.count(1)

    def _compile(self, extras: list[Path]) -> etree.XSLT:
        resolver = _RulesResolver(self.rules_dirs)
        parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False)
        parser.resolvers.add(resolver)
        root = etree.Element(f"{{{_XSL}}}stylesheet", nsmap={"xsl": _XSL}, version="1.0")
        etree.SubElement(root, f"{{{_XSL}}}import", href=(RULES_DIR / MAIN_STYLESHEET).as_uri())
        for path in extras:
            etree.SubElement(root, f"{{{_XSL}}}include", href=path.as_uri())
        try:
            doc = etree.fromstring(etree.tostring(root), parser, base_url=RULES_DIR.as_uri() + "/")
            return etree.XSLT(doc, access_control=etree.XSLTAccessControl.DENY_ALL)
        except (etree.XSLTParseError, etree.XMLSyntaxError, NVBGError) as exc:
            if resolver.refused:
                raise NVBGError(resolver.refused[0]) from None
            raise NVBGError(f"the rule stylesheets do not compile: {_first_error(exc)}") from None

    def expand(self, xml: str, character: str) -> str:
        """Concrete BML text for an abstract request (a ``<bml>`` block or a bare behaviour).

        Styled gazes (``style="GWT_..."``) are expanded; everything else is copied.  A block
        without an id gets ``nvbgN``; ``character`` becomes its characterId when it has none.
        NVBGError for bad XML, an unknown style (listing the styles that exist), or a rule
        that refuses the request.
        """
        return self._run(xml, character=character, block_id=f"nvbg{next(self._counter)}")

    def vrexpress(self, line: str) -> tuple[str, str, str]:
        """``vrExpress <speaker> <addressee> <msgId> <act>...</act>`` -> (speaker, msg_id, bml).

        The BML block has the message id as its id and the speaker as its characterId.
        """
        match = _VREXPRESS.match(line)
        if not match:
            raise NVBGError(
                "expected 'vrExpress <speaker> <addressee> <msgId> <act>...</act>', got "
                f"{line[:60]!r}"
            )
        speaker, addressee, msg_id, act = match.groups()
        return speaker, msg_id, self.expand_act(speaker, addressee, msg_id, act)

    def expand_act(self, speaker: str, addressee: str, msg_id: str, act: str) -> str:
        """The BML of a vrExpress message whose header is already read, as ``vrexpress`` gives."""
        return self._run(
            act, character=speaker, block_id=msg_id, speaker=speaker, addressee=addressee
        )

    def _run(self, xml: str, *, character: str, block_id: str, **extra: str) -> str:
        try:
            doc = load(decode(xml, MAX_BML_BYTES))
        except BMLError as exc:
            raise NVBGError(f"the request is not usable XML: {exc}") from None
        params = {"character": character or "", "block-id": block_id, **extra}
        quoted = {k.replace("_", "-"): etree.XSLT.strparam(v) for k, v in params.items()}
        try:
            # a copy, so that a wrapper xmlsafe may have added (undeclared sbm:) is not seen
            result = self._transform(etree.ElementTree(copy.deepcopy(doc)), **quoted)
        except etree.XSLTApplyError as exc:
            raise NVBGError(_first_error(exc, self._transform.error_log)) from None
        root = result.getroot()
        if root is None:
            raise NVBGError("the rules produced no BML for this request")
        return etree.tostring(root, encoding="unicode")


def _first_error(exc: Exception, log: etree._ListErrorLog | None = None) -> str:
    entries = [e.message.strip() for e in (log or []) if e.message.strip()]
    nvbg = [m for m in entries if m.startswith("NVBG: ")]
    if nvbg:
        return nvbg[0][len("NVBG: ") :]
    # lxml's exception text is the last, most specific entry ("read rights ... denied")
    return str(exc) or (entries[-1] if entries else type(exc).__name__)

"""The layout of a glTF JSON text (minified, or indented with tabs / N spaces / any per-depth
mix such as UnityGLTF's tab-and-two-spaces), so a document that must change is written back
the way it was authored. Key order is the document's own (``json.loads`` keeps it, the
writer edits in place and appends new keys)."""
from __future__ import annotations

import json
import re
from dataclasses import dataclass

_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]|\r?\n[ \t]*')
_COLON = re.compile(r'"(?:[^"\\]|\\.)*"(\s*:\s*)')
#: characters of JSON scanned for the indentation of each depth (enough for any glTF's
#: first accessor; the rest of the file is assumed to follow the same layout)
_SCAN = 1 << 16


@dataclass(frozen=True)
class JsonStyle:
    indents: tuple[str, ...] | None = ("", "  ")   # per depth; None: minified
    newline: str = "\n"
    colon: str = ": "
    trailing_newline: bool = True

    def indent(self, depth: int) -> str:
        ind = self.indents
        if depth < len(ind):
            return ind[depth]
        last = ind[-1]
        prev = ind[-2] if len(ind) > 1 else ""
        step = last[len(prev):] if last.startswith(prev) and len(last) > len(prev) else "  "
        return last + step * (depth - len(ind) + 1)


COMPACT = JsonStyle(indents=None, colon=":", trailing_newline=False)
PRETTY = JsonStyle()


def detect(raw) -> JsonStyle:
    """The style of the JSON text ``raw`` (bytes or str; a GLB chunk's padding ignored)."""
    if isinstance(raw, (bytes, bytearray, memoryview)):
        raw = bytes(raw).decode("utf-8-sig", errors="replace")
    full = raw.rstrip(" \0")
    trailing = full.endswith("\n")
    text = full[:_SCAN]
    m = _COLON.search(text)
    colon = m[1] if m else ": "
    if "\n" not in full.strip():
        return JsonStyle(indents=None, colon=colon, trailing_newline=trailing)
    newline = "\r\n" if "\r\n" in text else "\n"
    indents: dict[int, str] = {0: ""}
    depth = 0
    pending = None   # indentation of the line just started, for the next token's depth
    for tok in _TOKENS.finditer(text):
        t = tok[0]
        if t[0] in "\r\n":
            pending = t.lstrip("\r\n")
            continue
        if pending is not None:
            indents.setdefault(depth - 1 if t in "]}" else depth, pending)
            pending = None
        if t in "[{":
            depth += 1
        elif t in "]}":
            depth -= 1
    seq = []
    while len(seq) in indents:
        seq.append(indents[len(seq)])
    if len(seq) < 2:
        seq = ["", "  "]
    return JsonStyle(indents=tuple(seq), newline=newline, colon=colon,
                     trailing_newline=trailing)


def dumps(doc, style: JsonStyle) -> str:
    """``doc`` as JSON text in ``style``."""
    if style.indents is None:
        text = json.dumps(doc, separators=(",", style.colon), ensure_ascii=False)
        return text + (style.newline if style.trailing_newline else "")
    nl, colon = style.newline, style.colon
    parts: list[str] = []

    def enc(o, d):
        if type(o) is dict:
            if not o:
                parts.append("{}")
                return
            parts.append("{")
            inner = nl + style.indent(d + 1)
            for i, (k, v) in enumerate(o.items()):
                parts.append(("," if i else "") + inner + json.dumps(k, ensure_ascii=False)
                             + colon)
                enc(v, d + 1)
            parts.append(nl + style.indent(d) + "}")
        elif type(o) is list:
            if not o:
                parts.append("[]")
                return
            parts.append("[")
            inner = nl + style.indent(d + 1)
            for i, v in enumerate(o):
                parts.append(("," if i else "") + inner)
                enc(v, d + 1)
            parts.append(nl + style.indent(d) + "]")
        else:
            parts.append(json.dumps(o, ensure_ascii=False))

    enc(doc, 0)
    if style.trailing_newline:
        parts.append(nl)
    return "".join(parts)

"""Every config key with its default and what it does: ``docs/config_reference.md``, made from the schemas.

The schemas (typed dataclasses) are the one source: each section's docstring and each field's comments
(``#:`` lines above it, a ``#`` comment beside it and its ``#   `` continuation lines) become the
reference, so the document cannot list a key the code lacks or miss one it has; a test holds the
committed file to what this module writes. ``python -m localize.config_doc [--check] [OUT]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import io
import re
import sys
import tokenize
import typing
from pathlib import Path
from typing import Any, Iterator

DOC = Path(__file__).resolve().parents[1] / "docs" / "config_reference.md"
REQUIRED = object()
_FIELD = re.compile(r"^(\w+)\s*:")


def field_comments(cls: type) -> dict[str, str]:
    """Field name -> its comment text, from the class's source (and its dataclass bases')."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass is object:
            continue
        try:
            src = inspect.getsource(klass)
        except (OSError, TypeError):
            continue
        names = set(klass.__dataclass_fields__)
        pending: list[str] = []  # the comment block ('#:' or '#' lines) above the next field
        last = None
        for line, comment, in_string in _lines_with_comments(src):
            if in_string:  # the docstring (and any other string) holds no field
                pending, last = [], None
                continue
            code = line.split("#", 1)[0].strip() if comment is not None else line.strip()
            if not code:
                if comment is None:  # a blank line ends a comment block
                    pending, last = [], None
                    continue
                text = comment.lstrip("#")
                if last is not None and not pending and not comment.startswith("#:") and text.startswith("   "):
                    out[last] += " " + text.strip()  # '#   ' continues the comment beside the field above
                    continue
                pending.append(text.lstrip(":").strip() if comment.startswith("#:") else text.strip())
                last = None
                continue
            m = _FIELD.match(code)
            if m and m.group(1) in names and line.startswith("    ") and not line.startswith("        "):
                own = comment.lstrip("#").strip() if comment else ""
                text = " ".join(p for p in pending + [own] if p)
                if text or m.group(1) not in out:  # a subclass's new default keeps the base's comment
                    out[m.group(1)] = text
                pending, last = [], m.group(1)
            else:
                if line.startswith("    ") and code.startswith(("def ", "@")):  # the methods: no field after them
                    break
                pending, last = [], None
    return _join_runs(out, [f.name for f in dataclasses.fields(cls)])


def _join_runs(notes: dict[str, str], order: list[str]) -> dict[str, str]:
    """A sentence run on over the comments of consecutive fields (one ending in ',', ';', ':' or inside
    parentheses) is given whole to each of them."""
    out = dict(notes)
    i = 0
    while i < len(order):
        j = i
        text = notes.get(order[i], "")
        while (text and j + 1 < len(order) and notes.get(order[j + 1])
               and (text.rstrip()[-1] in ",;:(" or text.count("(") > text.count(")"))):
            j += 1
            text = f"{text} {notes[order[j]]}"
        if j > i:
            for k in range(i, j + 1):
                out[order[k]] = text
        i = j + 1
    return out


def _lines_with_comments(src: str) -> Iterator[tuple[str, str | None, bool]]:
    """(line, its comment or None, whether it lies in a string) for each line of a class's source
    (tokenize: a '#' in a string is no comment)."""
    comments: dict[int, str] = {}
    in_string: set[int] = set()
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string
        elif tok.type == tokenize.STRING and tok.end[0] > tok.start[0]:
            in_string.update(range(tok.start[0], tok.end[0] + 1))
    for i, line in enumerate(src.splitlines(), start=1):
        yield line, comments.get(i), i in in_string


def _default(f: dataclasses.Field, owner: Any) -> Any:
    if owner is not None:
        return getattr(owner, f.name)
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return REQUIRED


def _show(v: Any) -> str:
    if v is REQUIRED:
        return "**required**"
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_show(x)}" for k, x in v.items()) + "}" if v else "{}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    if dataclasses.is_dataclass(v):
        return "{" + ", ".join(f"{k}: {_show(x)}" for k, x in dataclasses.asdict(v).items()) + "}"
    return repr(v) if isinstance(v, str) else f"{v}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _type(f: dataclasses.Field) -> str:
    t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    return t.replace("typing.", "")


def section_rows(cls: type, owner: Any = None, prefix: str = "") -> Iterator[tuple[str, str, Any, str, Any]]:
    """(key, type, default, comment, nested section or None) of each field, in order. A nested section is
    an instance (its defaults), or a dataclass type for a required section or a list of sections."""
    notes = field_comments(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:  # derived, not a key (the schema refuses it, as to_dict leaves it out)
            continue
        v = _default(f, owner)
        hint = hints.get(f.name)
        nested = v if dataclasses.is_dataclass(v) else None
        if nested is None and isinstance(hint, type) and dataclasses.is_dataclass(hint):
            nested = hint  # a required section
        key = prefix + f.name
        if nested is None and typing.get_origin(hint) is list:
            (item,) = typing.get_args(hint) or (None,)
            if isinstance(item, type) and dataclasses.is_dataclass(item):
                yield key, _type(f), v, notes.get(f.name, ""), None
                key, nested = key + "[]", item  # each list item's keys
        yield key, _type(f), v, notes.get(f.name, ""), nested


def _doc(cls: type) -> str:
    d = cls.__dict__.get("__doc__") or ""
    if not d or d.startswith(cls.__name__ + "("):  # none, or the one dataclass() makes up from the fields
        return ""
    return "\n\n".join(" ".join(p.split()) for p in inspect.cleandoc(d).split("\n\n"))


def write_section(lines: list[str], title: str, cls: type, owner: Any = None, prefix: str = "", intro: str = "",
                  skip: tuple[str, ...] = ()) -> None:
    """Append the section of ``cls`` (its own keys, then each nested section), leaving out the nested
    sections named in ``skip`` (documented elsewhere)."""
    rows = list(section_rows(cls, owner, prefix))
    lines += ["", f"### `{prefix.rstrip('.') or title}`" if prefix else f"## {title}", ""]
    for text in (intro, _doc(cls)):
        if text:
            lines += [text, ""]
    flat = [r for r in rows if r[4] is None]
    if flat:
        lines += ["| key | type | default | what |", "|---|---|---|---|"]
        lines += [f"| `{k}` | {_cell(t)} | {_cell(_show(v))} | {_cell(c)} |" for k, t, v, c, _ in flat]
    for k, _, _, c, nested in rows:
        if nested is None or k in skip:
            continue
        if c:
            lines += ["", f"`{k}`: {_cell(c)}"]
        required = isinstance(nested, type)  # a section without defaults: its type
        write_section(lines, title, nested if required else type(nested), None if required else nested, k + ".")


def schemas() -> list[tuple[str, str, type]]:
    """(title, where it is used, schema) of every config a command reads."""
    from localize.auv.sim import AuvSimConfig
    from localize.swapf.config import LocalizeConfig

    out = [("Localizer", "`swapf localize --config`, `configs/localize/*.yaml`, and `localize:` in a pipeline config",
            LocalizeConfig),
           ("AUV simulation", "`swapf auv-sim --config`, `configs/auv/*.yaml`", AuvSimConfig)]
    try:
        from pipelines.config import PipelineConfig
        from seg.config import SegConfig
    except ImportError:  # without the seg extra: the core's configs only
        return out
    return out + [("Pipeline", "`swapf run --config`, `configs/pipeline/*.yaml` (its `localize:` section is the "
                   "localizer's, above)", PipelineConfig),
                  ("Segmentation training", "`swapf train --config`, `configs/seg/*.yaml`", SegConfig)]


def render() -> str:
    lines = ["# Config reference", "",
             "Every key of every config, with its default and what it does, written from the schemas by "
             "`python -m localize.config_doc` (do not edit by hand; `tests/test_configs.py` checks it is current). "
             "A key left out of a file keeps its default; an unknown key is an error. `--set KEY=VALUE` takes the "
             "dotted keys below. Configs are YAML 1.2 (only `true` / `false` are booleans)."]
    for title, used, cls in schemas():
        # a pipeline's localize section is the localizer's config, documented once, above
        write_section(lines, title, cls, intro=f"Read by {used}.",
                      skip=("localize",) if cls.__name__ == "PipelineConfig" else ())
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m localize.config_doc", description=__doc__.split("\n\n")[0])
    ap.add_argument("out", nargs="?", type=Path, default=DOC, help=f"where to write (default {DOC})")
    ap.add_argument("--check", action="store_true", help="exit 1 if OUT differs from what would be written")
    a = ap.parse_args(argv)
    text = render()
    if a.check:
        if not a.out.is_file() or a.out.read_text(encoding="utf-8") != text:
            print(f"{a.out} is not current: run python -m localize.config_doc", file=sys.stderr)
            return 1
        return 0
    from localize.formats import atomic_write_text

    atomic_write_text(a.out, text)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Flat YAML configs validated by typed dataclasses.

``load_config(Schema, path, overrides)`` reads a YAML mapping with a safe loader that follows YAML 1.2's core
schema (booleans only ``true`` / ``false``, so ``yes`` / ``on`` are strings; ``1e-3`` is a number; no octal,
sexagesimal or date literals; a key twice in one mapping is an error: :func:`safe_load`), applies
``key.path=value`` overrides, rejects unknown keys, checks every value against the dataclass field's
type, and runs the schema's ``validate()`` (cross-field checks). Every error names the file, the key
and what was expected. Supported field types: bool, int, float, str, Optional[...], Literal[...],
tuple/list of those, dict[str, ...], nested dataclasses and lists of them.
"""

from __future__ import annotations

import dataclasses
import os
import re
import types
import typing
from pathlib import Path
from typing import Any, Iterable, Literal, Optional, TypeVar, Union

import yaml

T = TypeVar("T")


class _SafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that reads floats as YAML 1.2 does: ``1e-3`` and ``6E2`` are numbers (YAML 1.1,
    PyYAML's default, wants a dot, ``1.0e-3``, and reads ``1e-3`` as a string), and refuses a key repeated
    in one mapping (PyYAML keeps the last: a section written twice would lose the first's settings without
    a word). Still only plain types."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":  # '<<': merged keys may be overridden
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.setdefault(key, key_node)
                except TypeError:  # an unhashable key: the base class reports it
                    continue
                if first is not key_node:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r} (first at line {first.start_mark.line + 1}; expected "
                        "each key once per mapping)", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


_SafeLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                   |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                   |[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                   |[-+]?\.(?:inf|Inf|INF)
                   |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


# YAML 1.2 core integers and booleans too. PyYAML's YAML 1.1 rules read camera.yaml's `width: 0640` as
# octal 416, `1:30` as base 60 (90), `2024-01-01` as a date, and `yes` / `no` / `on` / `off` (a class
# name, say) as booleans. Here an integer is decimal (leading zeros kept decimal), 0o octal or 0x hex,
# a boolean is true / false, and anything else is a string (for the schema to accept or refuse).
_SafeLoader.yaml_implicit_resolvers = {
    ch: [(tag, rx) for tag, rx in rs if tag not in ("tag:yaml.org,2002:bool", "tag:yaml.org,2002:int",
                                                    "tag:yaml.org,2002:timestamp")]
    for ch, rs in _SafeLoader.yaml_implicit_resolvers.items()}
_SafeLoader.add_implicit_resolver("tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"),
                                  list("tTfF"))
_SafeLoader.add_implicit_resolver("tag:yaml.org,2002:int", re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$"),
                                  list("-+0123456789"))


def _construct_int12(loader: yaml.SafeLoader, node: yaml.Node) -> int:
    text = loader.construct_scalar(node)
    if text.startswith("0o"):
        return int(text[2:], 8)
    if text.startswith("0x"):
        return int(text[2:], 16)
    return int(text, 10)


_SafeLoader.add_constructor("tag:yaml.org,2002:int", _construct_int12)


#: the most nodes a YAML document may hold with its aliases expanded: anchors nested a few levels deep make a
#: few hundred bytes stand for billions of values (a "billion laughs"), which a walk over the loaded value (an
#: error message's repr, a config's checks) would then expand; real configs hold a few hundred
MAX_YAML_NODES = 1_000_000


def _expanded_nodes(node: yaml.Node, memo: dict, path: set) -> int:
    """How many nodes ``node`` stands for with every alias expanded (each shared node counted per use)."""
    key = id(node)
    if key in memo:
        return memo[key]
    if key in path:  # an alias to a collection it lies in: a structure without end
        raise yaml.constructor.ConstructorError(None, None, "a recursive alias (an anchor used inside itself); "
                                                "expected plain nested values", node.start_mark)
    path.add(key)
    n = 1
    if isinstance(node, yaml.SequenceNode):
        n += sum(_expanded_nodes(c, memo, path) for c in node.value)
    elif isinstance(node, yaml.MappingNode):
        n += sum(_expanded_nodes(k, memo, path) + _expanded_nodes(v, memo, path) for k, v in node.value)
    path.discard(key)
    memo[key] = n
    return n


def safe_load(stream: Any) -> Any:
    """``yaml.safe_load`` with YAML 1.2 core numbers and booleans (``_SafeLoader``): every config, sidecar
    and override. A document whose aliases expand it beyond :data:`MAX_YAML_NODES` nodes is refused."""
    loader = _SafeLoader(stream)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        n = _expanded_nodes(node, {}, set())
        if n > MAX_YAML_NODES:
            raise yaml.constructor.ConstructorError(
                None, None, f"the document's aliases (anchors) expand it to {n:,} values, expected at most "
                f"{MAX_YAML_NODES:,} (a config, sidecar or camera file holds a few hundred)", node.start_mark)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def short_repr(value: Any) -> str:
    """``repr`` of a value for an error message, cut short (nested or long values, e.g. aliased YAML)."""
    import reprlib

    r = reprlib.Repr()
    r.maxlevel, r.maxlist, r.maxtuple, r.maxdict, r.maxset = 3, 8, 8, 8, 8
    r.maxstring, r.maxother, r.maxlong = 120, 120, 60
    text = r.repr(value)
    return text if len(text) <= 300 else text[:296] + " ..."


class ConfigError(ValueError):
    """A config file, key or value is wrong. The message names all three."""


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        inner = " or ".join(_type_name(a) for a in args)
        return f"{inner} or null" if len(args) < len(typing.get_args(tp)) else inner
    if origin in (list, tuple):
        args = typing.get_args(tp)
        return f"a list of {_type_name(args[0])}" if args else "a list"
    if origin is dict:
        return f"a mapping of str to {_type_name(typing.get_args(tp)[1])}"
    if dataclasses.is_dataclass(tp):
        return f"a mapping with keys {[f.name for f in dataclasses.fields(tp) if f.init]}"
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check ``value`` against type ``tp`` and return it in that type (ints accepted as floats)."""
    origin = typing.get_origin(tp)
    def bad() -> ConfigError:  # built only when raised, with the value shortened (an aliased YAML value's repr
        expected = _type_name(tp)  # can be gigabytes)
        hint = " (a list is written [a, b])" if isinstance(value, str) and "a list" in expected else ""
        return ConfigError(f"{where}: got {short_repr(value)}, expected {expected}{hint}")
    if tp is Any:
        return value
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise bad()
        return value
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None:
            if type(None) in args:
                return None
            raise bad()
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError:
                continue
        raise bad()
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise bad()
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{where}: got {len(value)} values, expected {len(args)}")
            out = [_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
        else:
            elem = args[0] if args else Any
            out = [_coerce(v, elem, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise bad()
        _, vt = typing.get_args(tp) or (str, Any)
        return {str(k): _coerce(v, vt, f"{where}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise bad()
        return _build(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise bad()
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad()
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad()
        try:
            value = float(value)
        except OverflowError:  # an integer of hundreds of digits
            raise ConfigError(f"{where}: got an integer too large for a number, expected a finite number") from None
        if value != value:  # NaN: never a meaningful setting, and it passes every range check
            raise ConfigError(f"{where}: got NaN, expected a number")
        if value in (float("inf"), float("-inf")):  # passes "> 0" checks, then breaks the arithmetic
            raise ConfigError(f"{where}: got {value}, expected a finite number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad()
        return value
    raise TypeError(f"unsupported config field type {tp!r} at {where}")


def _build(cls: type[T], data: dict, where: str) -> T:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields), key=str)  # keys of mixed types (1: and foo:) sort as text
    if unknown:
        at = f"{where}: " if where else ""
        raise ConfigError(f"{at}unknown key(s) {unknown}; expected keys from {sorted(fields)}")
    kwargs = {}
    for name, f in fields.items():
        key = f"{where}.{name}" if where else name
        if name in data:
            value = data[name]
            if isinstance(value, dict) and f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
                if dataclasses.is_dataclass(default):
                    # a partial section keeps the parent's defaults for the keys it does not name
                    value = _merge(to_dict(default), value)
            kwargs[name] = _coerce(value, hints[name], key)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{key}: missing required key, expected {_type_name(hints[name])}")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        try:
            validate()
        except ConfigError as e:
            raise ConfigError(f"{where}: {e}" if where and not str(e).startswith(where) else str(e)) from None
    return obj


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def from_dict(cls: type[T], data: Optional[dict], source: str = "<config>") -> T:
    """Build and validate dataclass ``cls`` from a mapping; errors are prefixed with ``source``."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of keys to values, got {type(data).__name__}")
    try:
        return _build(cls, data, "")
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """``'a.b=3'`` -> (['a', 'b'], 3); the value is parsed as YAML (so ``null``, ``[1, 2]`` work)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key.path=value")
    key, raw = text.split("=", 1)
    if not key.strip():
        raise ConfigError(f"override {text!r}: empty key")
    r = raw.strip()
    quoted = len(r) >= 2 and r[0] == r[-1] and r[0] in "'\""
    if re.search(r"(^|\s)#", raw) and not quoted:  # YAML would read the rest as a comment: 'my flight #1/...'
        return key.strip().split("."), r
    try:
        value = safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as e:
        msg = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(f"override {text!r}: the value {raw!r} is not valid YAML ({msg}); quote a string, "
                          "write a list as [1, 2]") from None
    return key.strip().split("."), value


def apply_overrides(data: dict, overrides: Iterable[str]) -> dict:
    """Return a copy of ``data`` with ``key.path=value`` overrides applied (list items by index)."""
    import copy

    out = copy.deepcopy(data)
    for text in overrides:
        path, value = parse_override(text)
        node: Any = out
        for k, part in enumerate(path[:-1]):
            nxt = path[k + 1]
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ConfigError(f"override {text!r}: {part!r} is not an item index of the list (length {len(node)})")
                node = node[int(part)]
                if not isinstance(node, (dict, list)):
                    raise ConfigError(f"override {text!r}: {'.'.join(path[:k + 1])!r} is a single value "
                                      f"({node!r}), not a section with keys")
            elif nxt.isdigit() and not isinstance(node.get(part), list):
                raise ConfigError(f"override {text!r}: {part!r} is not a list in the config file, so item {nxt} cannot "
                                  f"be overridden; write the list in the file")
            else:
                node = node.setdefault(part, {})
                if not isinstance(node, (dict, list)):
                    raise ConfigError(f"override {text!r}: {'.'.join(path[:k + 1])!r} is a single value "
                                      f"({node!r}), not a section with keys")
        last = path[-1]
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise ConfigError(f"override {text!r}: {last!r} is not an item index of the list (length {len(node)})")
            node[int(last)] = value
        else:
            node[last] = value
    return out


def read_yaml(path: str | os.PathLike) -> Any:
    """``yaml.safe_load`` a file, with a clear error for a missing or malformed file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: config file " + ("is a folder, expected a YAML file" if p.is_dir() else "not found"))
    try:
        with open(p, "r", encoding="utf-8") as fh:
            return safe_load(fh)
    except yaml.YAMLError as e:
        raise ConfigError(f"{p}: not valid YAML ({yaml_problem(e)})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not a UTF-8 text file ({e.reason} at byte {e.start}); expected a YAML config") from None


def yaml_problem(e: yaml.YAMLError) -> str:
    """A YAML error on one line: the problem and where (line, column; 1-based)."""
    mark = getattr(e, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    problem = getattr(e, "problem", None) or str(e).splitlines()[0]
    return f"{problem}{where}"


def load_config(cls: type[T], path: Optional[str | os.PathLike] = None, overrides: Iterable[str] = ()) -> T:
    """Load ``cls`` from a YAML file (or its defaults when ``path`` is None), with overrides."""
    data = read_yaml(path) if path is not None else {}
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys to values, got {type(data).__name__}")
    overrides = list(overrides)
    data = apply_overrides(data, overrides)
    source = str(path) if path is not None else "<defaults>"
    if overrides:  # the bad value may come from the command line rather than the file
        source += f" (with overrides {' '.join(overrides)})"
    return from_dict(cls, data, source)


def to_dict(obj: Any) -> Any:
    """Dataclass (possibly nested) -> plain dict/list structure suitable for ``yaml.safe_dump``."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}  # init=False: not a key
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def dump_config(obj: Any, path: str | os.PathLike) -> None:
    """Write the resolved config as YAML, atomically."""
    from localize.formats import atomic_write_text

    atomic_write_text(path, yaml.safe_dump(to_dict(obj), sort_keys=False))

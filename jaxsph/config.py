"""Typed, documented scene settings with units and ranges; ``--set key=value`` and TOML overrides.

Every field is declared with ``setting(default, units, lo, hi, doc, choices)``.  ``override(cfg, {k: v})``
returns a validated copy or raises ``ConfigError`` with one line naming the key, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import re
import typing
from dataclasses import dataclass, field


class ConfigError(ValueError):
    """Bad user input: one line naming the field, the value and the allowed range."""


def setting(default, units="", lo=None, hi=None, doc="", choices=None, lo_open=True):
    return field(default=default, metadata=dict(units=units, lo=lo, hi=hi, doc=doc, choices=choices,
                                                lo_open=lo_open))


def _allowed(meta, typ):
    if meta.get("choices"):
        return "one of " + ", ".join(str(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    op = ">" if meta.get("lo_open", True) else ">="
    if lo is not None and hi is not None:
        return f"a {typ} {op} {lo} and <= {hi}"
    if lo is not None:
        return f"a {typ} {op} {lo}"
    if hi is not None:
        return f"a {typ} <= {hi}"
    return f"a {typ}"


def _base_type(tp):
    if isinstance(tp, str):
        tp = {"float": float, "int": int, "str": str, "bool": bool}.get(tp.split("|")[0].strip(), str)
    args = typing.get_args(tp)
    if args:
        tp = [a for a in args if a is not type(None)][0]
    return tp


def field_types(cls):
    hints = typing.get_type_hints(cls)
    return {f.name: hints.get(f.name, str) for f in dataclasses.fields(cls)}


def parse_value(cls, key, raw):
    """Parse and check one value for field ``key`` of config class ``cls``."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if key not in fields:
        scene = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", cls.__name__.replace("Config", "")).lower()
        if key == "dim":
            raise ConfigError(f"dim: {scene} exists in one dimension only (it has no 'dim' setting); dim=3 is "
                              "allowed for the SPH scenes hydrostatic and dam_break (spheric2 is 3-D)")
        raise ConfigError(f"{key}: unknown setting for {scene}; known: {', '.join(sorted(fields))}")
    f = fields[key]
    tp = field_types(cls)[key]
    optional = type(None) in typing.get_args(tp)
    base = _base_type(tp)
    meta = f.metadata
    tname = {float: "number", int: "integer", str: "string", bool: "boolean"}.get(base, base.__name__)
    if optional and (raw is None or (isinstance(raw, str) and raw.lower() in ("none", "auto", ""))):
        return None
    try:
        if base is bool:
            if isinstance(raw, bool):
                val = raw
            elif isinstance(raw, str) and raw.lower() in ("true", "1", "yes", "on", "false", "0", "no", "off"):
                val = raw.lower() in ("true", "1", "yes", "on")
            else:
                raise ValueError
        elif base is float:
            if isinstance(raw, bool):
                raise ValueError
            val = float(raw)
            if val != val or val in (float("inf"), float("-inf")):
                raise ValueError
        elif base is int:
            if isinstance(raw, bool) or (isinstance(raw, float) and not raw.is_integer()):
                raise ValueError
            val = int(raw)
        else:
            if not isinstance(raw, str):
                raise ValueError
            val = raw
    except (TypeError, ValueError):
        raise ConfigError(f"{key}: invalid value {raw!r}, allowed: {_allowed(meta, tname)}") from None
    bad = False
    if meta.get("choices") and val not in meta["choices"]:
        bad = True
    lo, hi = meta.get("lo"), meta.get("hi")
    if base in (float, int):
        if lo is not None and (val <= lo if meta.get("lo_open", True) else val < lo):
            bad = True
        if hi is not None and val > hi:
            bad = True
    if bad:
        raise ConfigError(f"{key}: invalid value {raw!r}, allowed: {_allowed(meta, tname)}")
    return val


def override(cfg, values: dict):
    """A validated copy of dataclass ``cfg`` with ``values`` (strings or typed) applied."""
    parsed = {k: parse_value(type(cfg), k, v) for k, v in values.items()}
    new = dataclasses.replace(cfg, **parsed)
    check = getattr(new, "validate", None)
    if check is not None:
        check()
    return new


def parse_sets(items) -> dict:
    out = {}
    for it in items or []:
        if "=" not in it:
            raise ConfigError(f"--set: expected key=value, got {it!r}")
        k, v = it.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def describe(cls) -> list:
    """(name, default, units, allowed, doc) for every field: the CLI reference."""
    rows = []
    for f in dataclasses.fields(cls):
        tname = _base_type(field_types(cls)[f.name]).__name__
        rows.append((f.name, f.default, f.metadata.get("units", ""), _allowed(f.metadata, tname),
                     f.metadata.get("doc", "")))
    return rows


def to_dict(cfg) -> dict:
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}


def to_toml(cfg) -> str:
    lines = [f"# jaxsph resolved config: {type(cfg).__name__}"]
    for k, v in to_dict(cfg).items():
        if v is None:
            lines.append(f'{k} = "auto"')
        elif isinstance(v, bool):
            lines.append(f"{k} = {'true' if v else 'false'}")
        elif isinstance(v, (int, float)):
            lines.append(f"{k} = {v!r}")
        else:
            lines.append(f'{k} = "{v}"')
    return "\n".join(lines) + "\n"


__all__ = ["ConfigError", "setting", "override", "parse_sets", "describe", "to_dict", "to_toml", "dataclass"]

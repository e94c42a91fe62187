"""Typed settings: dataclass fields that declare their range next to their default, and the one loader.

A settings class is a dataclass whose fields are made by :func:`setting`::

    @dataclass
    class PoissonConfig:
        depth: int = setting(POISSON_DEPTH, check=int_in(1, 12))
        \"\"\"Octree depth.\"\"\"

:func:`build` turns a nested mapping (read from YAML, or overrides) into such a dataclass, and
:func:`validate` checks every field against its declared range, so that a bad value is refused with
``ValueError("setting poisson.depth: expected an integer in [1, 12], got 20")`` before any work starts.
YAML presets and ``key=value`` overrides only change values: every default lives in the dataclasses.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

Check = Callable[[Any], Any]
"""A field's check: returns the value as the field holds it, or raises ``ValueError(<what was expected>)``."""


def setting(default: Any, *, check: Check | None = None) -> Any:
    """A dataclass field with ``default`` (a tuple default is fine) and an optional ``check``."""
    return dataclasses.field(default=default, metadata={"check": check})


# ---- checks ---------------------------------------------------------------------------------------------


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _as_number(v: Any) -> float | None:
    if _is_number(v):
        return float(v)
    if isinstance(v, str):  # YAML 1.1 reads 1e-4 (no dot) as a string
        try:
            return float(v)
        except ValueError:
            return None
    return None


def int_in(lo: int, hi: float = math.inf) -> Check:
    """An integer in ``[lo, hi]``."""
    text = f"an integer >= {lo}" if hi == math.inf else f"an integer in [{lo}, {hi}]"

    def check(v):
        x = _as_number(v)
        if x is None or not math.isfinite(x) or not x.is_integer() or not lo <= x <= hi:
            raise ValueError(f"expected {text}")
        return int(x)

    check.expects = text
    return check


def number_in(lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False, hi_open: bool = False) -> Check:
    """A finite number in the interval ``lo..hi`` (open at an end with ``lo_open`` / ``hi_open``)."""
    parts = []
    if lo > -math.inf:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi < math.inf:
        parts.append(f"{'<' if hi_open else '<='} {hi:g}")
    text = "a finite number" + (" " + " and ".join(parts) if parts else "")

    def check(v):
        x = _as_number(v)
        ok = x is not None and math.isfinite(x) and (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
        if not ok:
            raise ValueError(f"expected {text}")
        return x

    check.expects = text
    return check


def one_of(*choices: Any) -> Check:
    """One of ``choices``."""
    text = "one of " + ", ".join(map(str, choices))

    def check(v):
        if v not in choices:
            raise ValueError(f"expected {text}")
        return v

    check.expects = text
    return check


def boolean(v: Any) -> bool:
    if not isinstance(v, bool):
        raise ValueError("expected true or false")
    return v


def numbers(item: Check, *, min_len: int = 1, same_len_as: str | None = None) -> Check:
    """A list of at least ``min_len`` values, each passing ``item``, held as a tuple."""

    def check(v):
        if isinstance(v, (str, bytes)) or not isinstance(v, Sequence):
            raise ValueError(f"expected a list of at least {min_len} values ({item.expects})")
        out = tuple(item(x) for x in v)
        if len(out) < min_len:
            raise ValueError(f"expected a list of at least {min_len} values ({item.expects})")
        return out

    return check


def text(v: Any) -> str:
    if not isinstance(v, str) or not v:
        raise ValueError("expected a non-empty name")
    return v


# ---- building and validating ----------------------------------------------------------------------------


def validate(obj: Any, where: str = "") -> Any:
    """Check (and normalise in place) every field of the dataclass ``obj`` and its nested dataclasses.

    Raises ``ValueError("setting <where>.<field>: <expected>, got <value>")`` for the first bad one.
    """
    for f in dataclasses.fields(obj):
        name = f"{where}.{f.name}" if where else f.name
        val = getattr(obj, f.name)
        if dataclasses.is_dataclass(val):
            validate(val, name)
            continue
        check = f.metadata.get("check")
        if check is None:
            continue
        try:
            new = check(val)
        except ValueError as exc:
            raise ValueError(f"setting {name}: {exc}, got {val!r}") from None
        object.__setattr__(obj, f.name, new)
    return obj


def build(cls: type, raw: Any, where: str = "") -> Any:
    """An instance of the settings dataclass ``cls`` from a nested mapping (unknown keys refused), validated."""
    return validate(_build(cls(), raw, where), where)


def _build(defaults: Any, raw: Any, where: str) -> Any:
    label = where or type(defaults).__name__
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ValueError(f"setting {label}: expected a mapping of settings, got {raw!r}")
    known = {f.name for f in dataclasses.fields(defaults)}
    extra = sorted(set(raw) - known)
    if extra:
        names = ", ".join(f"{where}.{e}" if where else str(e) for e in extra)
        raise ValueError(f"unknown setting {names}; expected one of {', '.join(sorted(known))}")
    kwargs = {}
    for name, val in raw.items():
        default = getattr(defaults, name)
        key = f"{where}.{name}" if where else name
        kwargs[name] = _build(default, val, key) if dataclasses.is_dataclass(default) else val
    return dataclasses.replace(defaults, **kwargs)


def to_dict(obj: Any) -> dict:
    """The dataclass ``obj`` as a nested dict of plain values (tuples as lists), as YAML and JSON hold it."""

    def plain(v):
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    return plain(dataclasses.asdict(obj))


def apply_assignments(raw: dict, assignments: Sequence[str]) -> dict:
    """``raw`` (a nested settings dict, changed in place and returned) with dotted ``key=value`` overrides,
    each value read as YAML (``poisson.depth=10``, ``orient.voxel_factors=[1.2,3]``)."""
    import yaml

    for a in assignments:
        if "=" not in a:
            raise ValueError(f"setting override: expected key=value, got {a!r}")
        key, val = a.split("=", 1)
        node = raw
        parts = key.split(".")
        for p in parts[:-1]:
            if not isinstance(node.get(p), dict):
                raise ValueError(f"unknown setting {key!r}")
            node = node[p]
        if parts[-1] not in node or isinstance(node[parts[-1]], dict):
            raise ValueError(f"unknown setting {key!r}")
        try:
            node[parts[-1]] = yaml.safe_load(val)
        except yaml.YAMLError as exc:
            raise ValueError(f"setting {key}: expected a YAML value, got {val!r} ({type(exc).__name__})") from None
    return raw


def read_yaml(path: str | Path) -> dict:
    """The mapping in a YAML settings file (empty file: ``{}``); ``ValueError`` for a missing or malformed file."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"settings file {path}: expected an existing YAML file, got no such file")
    try:
        raw = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"settings file {path}: expected valid YAML, got {first}") from None
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ValueError(f"settings file {path}: expected a mapping of settings, got {type(raw).__name__}")
    return raw

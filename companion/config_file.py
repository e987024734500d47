"""TOML files bound to frozen dataclasses, with errors that name file, line and key.

`tomllib` parses TOML but forgets where each key was written. Every file this project
reads (vehicle parameters, gains, daemon configuration) must reject an unknown or
mistyped key with the file, the line and the key, so this module keeps a small index
from dotted key to line number and binds tables onto dataclasses field by field.

Pure: works on text; `read_text_file` (and `load_toml_file` on it) is the one helper that reads a
path: at most MAX_TEXT_FILE_BYTES, UTF-8 only, every decode error with its line and byte offset.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Mapping, Protocol, TypeVar


class _Dataclass(Protocol):
    """What `dataclasses.fields` accepts (typeshed's DataclassInstance, without importing _typeshed)."""

    __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]


_D = TypeVar("_D", bound=_Dataclass)


@dataclass(frozen=True, slots=True)
class ConfigError(Exception):
    """A problem in a configuration file: where it is and what is wrong."""

    file: str
    line: int  # 1-based; 0 when the position is unknown
    key: str  # dotted key, e.g. "rotor.k_f"
    message: str

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}" if self.line else self.file
        return f"{where}: {self.key}: {self.message}" if self.key else f"{where}: {self.message}"


_TABLE_RE = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY_RE = re.compile(r"""^\s*((?:[A-Za-z0-9_-]+|"[^"]*"|'[^']*')(?:\s*\.\s*(?:[A-Za-z0-9_-]+|"[^"]*"|'[^']*'))*)\s*=""")


def _split_key(raw: str) -> list[str]:
    parts = re.findall(r"""[A-Za-z0-9_-]+|"[^"]*"|'[^']*'""", raw)
    return [p.strip("\"'") for p in parts]


def key_lines(text: str) -> dict[str, int]:
    """Map every dotted key (and table header) in TOML `text` to its 1-based line.

    A line scanner, not a parser: it is only used to point at lines, after
    `tomllib` has accepted the text. Multi-line strings and arrays are skipped
    by tracking open brackets and triple quotes well enough for config files.
    """
    lines: dict[str, int] = {}
    table: list[str] = []
    depth = 0
    in_multiline = False
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if in_multiline:
            if stripped.count('"""') % 2 == 1 or stripped.count("'''") % 2 == 1:
                in_multiline = False
            continue
        if depth > 0:
            depth += line.count("[") - line.count("]")
            continue
        if not stripped or stripped.startswith("#"):
            continue
        match = _TABLE_RE.match(line)
        if match and "=" not in line.split("#")[0]:
            table = _split_key(match.group(1))
            lines.setdefault(".".join(table), number)
            continue
        match = _KEY_RE.match(line)
        if match:
            full = ".".join(table + _split_key(match.group(1)))
            lines.setdefault(full, number)
            rest = line[match.end():]
            if rest.count('"""') % 2 == 1 or rest.count("'''") % 2 == 1:
                in_multiline = True
            depth = max(0, rest.split("#")[0].count("[") - rest.split("#")[0].count("]"))
    return lines


@dataclass(frozen=True, slots=True)
class TomlDocument:
    """Parsed TOML with the name it came from and the line of every key."""

    file: str
    data: Mapping[str, Any]
    lines: Mapping[str, int]

    def line_of(self, key: str) -> int:
        """Line of a dotted key, falling back to its nearest enclosing table."""
        while key:
            if key in self.lines:
                return self.lines[key]
            key = key.rpartition(".")[0]
        return 0

    def error(self, key: str, message: str) -> ConfigError:
        return ConfigError(self.file, self.line_of(key), key, message)

    def spelling(self, key: str) -> str:
        """How the file spells a dotted field key: `a.x_rad` may stand as `a.x_deg`."""
        degrees = re.sub(r"_rad(?=$|_)", "_deg", key)
        return degrees if degrees in self.lines and key not in self.lines else key


def parse_toml(text: str, file: str) -> TomlDocument:
    """Parse TOML text; a syntax error becomes a ConfigError with its line."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        match = re.search(r"line (\d+)", str(exc))
        raise ConfigError(file, int(match.group(1)) if match else 0, "", f"invalid TOML: {exc}") from None
    return TomlDocument(file, data, key_lines(text))


#: No file this project reads (configuration, vehicle, gains, world, overlay, mission) comes near
#: this; a larger one (or a device such as /dev/zero) is refused after reading this much + 1 byte.
MAX_TEXT_FILE_BYTES = 1 << 20


def decode_text(data: bytes, file: str) -> str:
    """UTF-8 ``data`` as text; anything else is a ConfigError with the line and byte offset of the
    first bad byte (and a hint for UTF-16, whose byte-order mark says what the file is)."""
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise ConfigError(file, 1, "", "UTF-16 text (byte-order mark at offset 0); save the file as UTF-8")
    nul = data.find(b"\0")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        start = exc.start if nul < 0 else min(exc.start, nul)
        line = data.count(b"\n", 0, start) + 1
        what = "a NUL byte: a binary file, not text" if start == nul else "not UTF-8 text"
        raise ConfigError(file, line, "", f"{what} (byte 0x{data[start]:02x} at offset {start}, line {line}); "
                                          "save the file as UTF-8") from None
    if nul >= 0:
        line = data.count(b"\n", 0, nul) + 1
        raise ConfigError(file, line, "", f"a NUL byte: a binary file, not text (offset {nul}, line {line})")
    return text.removeprefix("\ufeff")  # a UTF-8 byte-order mark is allowed and dropped


def read_text_file(path: str | Path, limit_bytes: int = MAX_TEXT_FILE_BYTES, limit_name: str = "MAX_TEXT_FILE_BYTES") -> str:
    """The UTF-8 text of a file of at most ``limit_bytes``; ConfigError (file, line) otherwise.

    Reads at most ``limit_bytes + 1`` bytes, so a huge file or a device never fills memory.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = f.read(limit_bytes + 1)
    except OSError as exc:
        raise ConfigError(str(path), 0, "", f"cannot read: {exc.strerror or exc}") from None
    if len(data) > limit_bytes:
        raise ConfigError(str(path), 0, "", f"larger than the limit of {limit_bytes} bytes "
                                            f"({limit_name}); is this the right file?")
    return decode_text(data, str(path))


def load_toml_file(path: str | Path) -> TomlDocument:
    """Read (``read_text_file``: size-limited, UTF-8) and parse a TOML file; any problem is a ConfigError."""
    return parse_toml(read_text_file(path), str(path))


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, doc: TomlDocument, key: str) -> Any:
    """Check `value` against the annotation `tp`; ints are accepted where floats are."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        errors = []
        for option in options:
            try:
                return _coerce(value, option, doc, key)
            except ConfigError as exc:
                errors.append(exc)
        raise errors[0]
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise doc.error(key, f"expected a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            raise doc.error(key, f"must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise doc.error(key, f"expected an integer, got {type(value).__name__} {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise doc.error(key, f"expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise doc.error(key, f"expected a string, got {type(value).__name__} {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise doc.error(key, f"expected an array, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], doc, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise doc.error(key, f"expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, doc, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise doc.error(key, f"expected a table, got {type(value).__name__}")
        return bind(tp, value, doc, key)
    raise TypeError(f"config_file cannot bind annotation {_type_name(tp)} at {key}")


def bind(cls: type[_D], table: Mapping[str, Any], doc: TomlDocument, prefix: str = "", base: _D | None = None) -> _D:
    """Build dataclass `cls` from a TOML table.

    Keys not in `table` keep the dataclass default (or the value in `base`, an
    instance of `cls`). A field `x_rad` (or `x_rad_s`) may be written `x_deg` (`x_deg_s`) in the file and is
    converted here, so degrees never travel past the edge. An unknown key is an error that suggests the closest
    known one; a value of the wrong type is an error naming the expected type.
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    # Files speak degrees (`*_deg`); the dataclasses hold radians (`*_rad`).
    edge_names = {n: n for n in fields}
    edge_names.update({re.sub(r"_rad(?=$|_)", "_deg", n): n for n in fields if re.search(r"_rad(?=$|_)", n)})
    values: dict[str, Any] = {}
    for file_name, value in table.items():
        key = f"{prefix}.{file_name}" if prefix else file_name
        name = edge_names.get(file_name)
        if name is None:
            close = difflib.get_close_matches(file_name, list(edge_names), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise doc.error(key, f"unknown key{hint}")
        if name != file_name:
            values[name] = math.radians(_coerce(value, float, doc, key))
            continue
        nested_base = getattr(base, name) if base is not None else None
        tp = hints[name]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp) and isinstance(value, dict):
            values[name] = bind(tp, value, doc, key, nested_base)
        else:
            values[name] = _coerce(value, tp, doc, key)
    if base is not None:
        return dataclasses.replace(base, **values)
    missing = [n for n, f in fields.items() if n not in values
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise doc.error(prefix, f"missing required key(s): {', '.join(missing)}")
    return cls(**values)

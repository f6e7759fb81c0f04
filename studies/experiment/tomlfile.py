"""The one reader and checker of the TOML files a user may receive: study, tuning, tuned-gains
and robustness files.

Every such file may come from someone else, so it is read with the limits of :data:`LIMITS`
(a regular file only, opened without blocking, so a FIFO or a device such as ``/dev/zero``
is refused at once; its size and its nesting checked before it is parsed, its integers
within 64 bits) and
checked key by key with one error style: one line naming the file, the table, the key, the
value and what is allowed, raised as the file kind's error (a :class:`TomlFileError`)::

    bad.toml: [study] draws = 0 is not allowed: must be an integer >= 1
"""

from __future__ import annotations

import datetime
import difflib
import math
import os
import stat
import tomllib
from pathlib import Path

__all__ = ["TomlFileError", "LIMITS", "read_toml", "read_regular", "Checker", "as_toml", "first_line",
           "stays_inside", "within"]

#: The limits of every file read: its size [bytes] and its nesting (tables, arrays, dotted-key
#: parts), both checked before parsing (a 500-level file exhausted the parser's recursion, a
#: 200 kB dotted key its memory), and the largest integer (a 64-bit signed one, as TOML specifies).
LIMITS = {"file_bytes": 1_000_000, "depth": 32, "integer": 2**63 - 1}


class TomlFileError(ValueError):
    """A file is invalid; the message is one line naming file, key, value and what is allowed."""


def read_toml(path, *, error: type = TomlFileError, what: str = "a file of this kind is a page of TOML") -> dict:
    """Read a TOML file within :data:`LIMITS`.

    Parameters
    ----------
    path : path-like
    error : type
        The :class:`TomlFileError` subclass raised.
    what : str
        What such a file is, for the size message.

    Raises
    ------
    TomlFileError
        One line: unreadable, not a regular file, too large, not UTF-8, nested too deep, not TOML.
    """
    path = Path(path)
    source, limit = path.name, LIMITS["file_bytes"]
    raw = read_regular(path, limit, error=error)
    if len(raw) > limit:
        raise error(f"{source}: is larger than {limit} bytes: {what}")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{source}: not valid TOML: {first_line(exc)}") from None
    depth = nesting(text)
    if depth > LIMITS["depth"]:
        raise error(f"{source}: is nested {depth} levels deep (tables, arrays, dotted keys): at most "
                    f"{LIMITS['depth']} are allowed")
    try:
        return tomllib.loads(text)
    except (ValueError, RecursionError, MemoryError) as exc:  # TOMLDecodeError is a ValueError
        raise error(f"{source}: not valid TOML: {first_line(exc) or type(exc).__name__}") from None


def read_regular(path, limit: int, *, error: type = TomlFileError) -> bytes:
    """At most ``limit + 1`` bytes of the regular file ``path`` (the caller compares with ``limit``).

    Opened without blocking, so a FIFO returns at once; a folder, FIFO or device (``/dev/zero``)
    is refused before anything is read.

    Raises
    ------
    TomlFileError
        (``error``) One line: cannot be opened or read, or not a regular file.
    """
    try:  # O_NONBLOCK: opening a FIFO returns at once (without it, it waits for a writer forever)
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise error(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise error(f"{path}: is not a regular file (a folder, FIFO or device): give a file")
    with os.fdopen(fd, "rb") as fh:
        try:
            return fh.read(limit + 1)  # never more: the size is checked before parsing
        except OSError as exc:
            raise error(f"{path}: cannot be read ({exc.strerror or exc})") from None


_TYPE_WORDS = {"str": "a string", "int": "an integer", "float": "a number", "bool": "true or false",
               "list[str]": "an array of strings", "table": "a table", "list[table]": "an array of tables"}


class Checker:
    """Checks the keys, types and values of a parsed file; every problem is one line.

    Parameters
    ----------
    source : str
        The file's name, first in every message.
    error : type
        The :class:`TomlFileError` subclass raised.
    """

    def __init__(self, source: str, error: type = TomlFileError):
        self.source = source
        self.error = error

    def fail(self, where: str, message: str):
        """Raise ``error`` with ``"<source>: <where> <message>"``."""
        raise self.error(f"{self.source}: {where} {message}".replace("  ", " "))

    def keys(self, where: str, table: dict, schema: dict):
        """Check ``table`` against ``schema`` (key -> (kind, required)): unknown keys, missing ones, types."""
        for key in table:
            if key not in schema:
                close = difflib.get_close_matches(key, list(schema), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                self.fail(where, f"unknown key {key!r}{hint}: allowed are {', '.join(schema)}")
        for key, (kind, required) in schema.items():
            if required and key not in table:
                self.fail(where, f"missing key {key!r} ({_TYPE_WORDS.get(kind, 'a value')})")
            if key in table:
                self.type(where, key, table[key], kind)

    def plain(self, where, key, value, depth=0):
        """Check a free-form value (gains, options): plain strings, finite numbers, booleans, arrays, tables."""
        if isinstance(value, (datetime.date, datetime.time)):
            self.fail(where, f"{key} = {as_toml(value)} has the wrong type: dates and times are not allowed")
        if isinstance(value, int) and not isinstance(value, bool) and abs(value) > LIMITS['integer']:
            self.fail(where, f"{key} = {as_toml(value)} is not allowed: integers must fit in 64 bits")
        if isinstance(value, float) and not math.isfinite(value):
            self.fail(where, f"{key} = {as_toml(value)} is not allowed: must be finite")
        if isinstance(value, list):
            for v in value:
                self.plain(where, key, v, depth + 1)
        elif isinstance(value, dict):
            for k, v in value.items():
                self.plain(where, f"{key}.{k}", v, depth + 1)

    def type(self, where, key, value, kind):
        """Check that ``value`` is of ``kind`` (a schema kind), integers within 64 bits, numbers finite."""
        ok = {"str": lambda v: isinstance(v, str),
              "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
              "float": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
              "bool": lambda v: isinstance(v, bool),
              "list[str]": lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
              "table": lambda v: isinstance(v, dict),
              "list[table]": lambda v: isinstance(v, list) and all(isinstance(x, dict) for x in v),
              "any": lambda v: True}[kind](value)
        if not ok:
            self.fail(where, f"{key} = {as_toml(value)} has the wrong type: expected {_TYPE_WORDS[kind]}")
        if kind in ("int", "float") and isinstance(value, int) and abs(value) > LIMITS['integer']:
            self.fail(where, f"{key} = {as_toml(value)} is not allowed: integers must fit in 64 bits")
        if kind == "float" and not math.isfinite(value):
            self.fail(where, f"{key} = {as_toml(value)} is not allowed: must be finite")

    def value(self, where, key, value, allowed):
        """Refuse ``key = value``, saying what is ``allowed``."""
        self.fail(where, f"{key} = {as_toml(value)} is not allowed: {allowed}")


def as_toml(v) -> str:
    """A value as a TOML file writes it (strings in double quotes, huge integers by their length), shortened."""
    if isinstance(v, str):
        text = repr(v).replace("'", '"') if '"' not in v else repr(v)
        return text if len(text) <= 80 else text[:60] + f"...({len(v)} characters)"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int) and abs(v) > LIMITS['integer']:
        return f"<integer of {len(str(abs(v)))} digits>"
    text = repr(v)
    return text if len(text) <= 80 else text[:60] + "..."


def nesting(text: str) -> int:
    """Deepest nesting of brackets, braces and dotted-key parts of a TOML text, strings and
    comments skipped; an over-estimate by at most one (a float's dot) and linear in time."""
    depth = dots = best = 0
    i, n = 0, len(text)
    while i < n:
        ch = text[i]
        if ch in "\"'":
            quote = text[i:i + 3] if text[i:i + 3] in ('"""', "'''") else ch
            j = i + len(quote)
            while j < n and not text.startswith(quote, j):
                j += 2 if quote[0] == '"' and text[j] == "\\" else 1
            i = j + len(quote)
            continue
        if ch == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        if ch in "[{":
            depth += 1
            dots = 0
        elif ch in "]}":
            depth -= 1
            dots = 0
        elif ch == ".":
            dots += 1
        elif ch in "=,\n":
            dots = 0
        best = max(best, depth + dots)
        i += 1
    return best


def first_line(msg: str) -> str:
    """A ValueError message from a dataclass check, reduced to ``key = value is not allowed: ...``."""
    return str(msg).splitlines()[0]


def stays_inside(text: str) -> bool:
    """Whether ``text``, a path that a file names relative to its own folder, stays inside that
    folder: not absolute, no ``~``, never above it through ``..``, no NUL (a file from someone else
    must not make a command write or read elsewhere; the command line may name any place)."""
    inside = os.path.normpath(text) if text and "\0" not in text else ".."
    return not (os.path.isabs(text) or text.startswith("~") or inside == ".." or inside.startswith(".." + os.sep))


def within(path, folder) -> bool:
    """Whether ``path`` is ``folder`` or lies inside it once both are resolved (symbolic links followed)."""
    try:
        Path(path).resolve().relative_to(Path(folder).resolve())
    except (ValueError, OSError):
        return False
    return True

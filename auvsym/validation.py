"""Validation of untrusted input: the one home of the grammars and checks.

Scenario and vehicle files are untrusted. Every value read from them is
checked here before it is used, and no text from them reaches generated C,
a Makefile, a path or a shell unless it matched `NAME_GRAMMAR` (names) or
went through an escape (`c_comment_text`). Error messages quote a value
through `short_repr`, so a huge or deeply nested value gives one short line.
"""

import math
import reprlib
import unicodedata

__all__ = ["NAME_MAX", "NAME_MAX_BYTES", "NAME_GRAMMAR", "check_name", "short_repr", "short_text", "printable", "c_comment_text",
           "is_number", "MAGNITUDE_MAX", "TableReader", "REQUIRED"]

#: Longest scenario or vehicle name, in characters.
NAME_MAX = 64
#: Longest scenario or vehicle name in UTF-8 bytes: a name is a path
#: component (``auvsym-out/<name>``), and file systems count those in bytes
#: (255 at most), not characters.
NAME_MAX_BYTES = 128
#: The documented grammar of scenario and vehicle names (README, docs).
NAME_GRAMMAR = (f"1 to {NAME_MAX} characters and at most {NAME_MAX_BYTES} bytes in UTF-8: letters or digits "
                "(any script, NFC), '_', '.' or '-', starting with a letter or digit")
#: Largest magnitude accepted for a physical number of a scenario or vehicle
#: file. Beyond it products of two such numbers overflow a double, so every
#: value above this is refused instead of turning into inf mid-computation.
MAGNITUDE_MAX = 1e12
_VALUE_CHARS = 200
_repr = reprlib.Repr()
_repr.maxlevel, _repr.maxlist, _repr.maxdict, _repr.maxstring, _repr.maxother = 3, 8, 8, 160, 160
_repr.maxlong = 40


def short_repr(value, limit=_VALUE_CHARS):
    """``repr(value)`` cut to at most `limit` characters, safe on huge or
    deeply nested values (never recurses past three levels)."""
    text = _repr.repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def printable(text, newlines=False):
    """`text` safe to print on a terminal: every control, format or
    separator character (ESC, CR, BEL, the bidirectional overrides such as
    U+202E, ...) written as its Python escape (``\\x1b``, ``\\u202e``);
    newlines kept with `newlines`."""
    return "".join(ch if (ch == "\n" and newlines) or unicodedata.category(ch) not in _UNPRINTABLE
                   else ascii(ch)[1:-1] for ch in str(text))


_UNPRINTABLE = ("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp")


def short_text(text, limit=_VALUE_CHARS):
    """`printable` text cut to at most `limit` characters (the middle elided)."""
    text = printable(text)
    return text if len(text) <= limit else text[:limit // 2 - 2] + "..." + text[-(limit // 2 - 1):]


def _name_char(ch):
    return ch in "_.-" or unicodedata.category(ch)[0] in "LN"


def check_name(value):
    """The reason `value` is not a valid name, or None if it is one.

    A valid name is safe as one path component (no separator, not ``.`` or
    ``..``, no leading dot or dash), in a C comment (no ``*``, ``/``,
    backslash, ``?`` or control character) and in a shell word.
    """
    if not isinstance(value, str):
        return "must be a string"
    if not 1 <= len(value) <= NAME_MAX:
        return f"must have 1 to {NAME_MAX} characters ({NAME_GRAMMAR})"
    if len(value.encode("utf-8", "surrogatepass")) > NAME_MAX_BYTES:
        return f"has {len(value.encode('utf-8', 'surrogatepass'))} bytes in UTF-8 ({NAME_GRAMMAR})"
    if unicodedata.normalize("NFC", value) != value:
        return f"must be in Unicode normal form NFC ({NAME_GRAMMAR})"
    if not all(_name_char(ch) for ch in value) or not unicodedata.category(value[0])[0] in "LN":
        return f"has a character outside the name grammar ({NAME_GRAMMAR})"
    return None


def c_comment_text(text):
    """`text` made safe inside a C block comment: printable ASCII kept,
    everything else written as ``U+XXXX``; ``*/``, ``/*``, backslashes and
    ``??`` (trigraphs) broken up."""
    out = []
    for ch in str(text):
        out.append(ch if " " <= ch <= "~" else f"U+{ord(ch):04X}")
    safe = "".join(out)
    for bad, good in (("\\", "U+005C"), ("*/", "* /"), ("/*", "/ *"), ("??", "? ?")):
        while bad in safe:
            safe = safe.replace(bad, good)
    return safe


def is_number(value):
    """True for an int or float of a TOML file (not a bool) that is a finite
    double (the magnitude bound is `TableReader`'s)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        x = float(value)
    except OverflowError:  # an integer literal beyond the double range
        return False
    return math.isfinite(x)


#: Marker of a required key (no default).
REQUIRED = object()


class TableReader:
    """Typed, validated access to one table of an untrusted TOML file.

    Tracks the dotted path of the table and the keys read, so that `finish`
    can reject unknown keys. Every failure raises ``error_cls(source, key,
    value, reason)`` (`auvsym.errors.ScenarioError` or ``VehicleError``).

    Parameters
    ----------
    src : str
        The file (or built-in name) the table came from.
    data : dict
        The parsed table.
    error_cls : type
        Exception class taking ``(source, key, value, reason)``.
    path : str
        Dotted prefix of the table's keys (``"gains."``).
    """

    def __init__(self, src, data, error_cls, path=""):
        self.src, self.data, self.error_cls, self.path, self.used = src, data, error_cls, path, set()

    def key(self, key):
        return f"{self.path}{key}"

    def error(self, key, value, reason):
        return self.error_cls(self.src, self.key(key), value, reason)

    def has(self, key):
        return key in self.data

    def raw(self, key, default=REQUIRED):
        self.used.add(key)
        if key not in self.data:
            if default is REQUIRED:
                raise self.error(key, None, "missing required key")
            return default
        return self.data[key]

    def _check_number(self, key, value, check, reason, maximum):
        if not is_number(value):
            raise self.error(key, value, "must be a finite number")
        if abs(float(value)) > maximum:
            raise self.error(key, value, f"must not exceed {maximum:g} in magnitude (supported range)")
        if check is not None and not check(float(value)):
            raise self.error(key, value, reason)
        return float(value)

    def number(self, key, default=REQUIRED, check=None, reason="", maximum=MAGNITUDE_MAX):
        """A finite number with ``|x| <= maximum`` and ``check(x)`` true."""
        return self._check_number(key, self.raw(key, default), check, reason, maximum)

    def integer(self, key, default=REQUIRED, minimum=0, maximum=2 ** 63 - 1):
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, value, "must be an integer")
        if not minimum <= value <= maximum:
            raise self.error(key, value, f"must be in {minimum}..{maximum}")
        return value

    def boolean(self, key, default=REQUIRED):
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, value, "must be true or false")
        return value

    def string(self, key, default=REQUIRED, choices=None, max_length=10_000):
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise self.error(key, value, "must be a string")
        if len(value) > max_length:
            raise self.error(key, value, f"must have at most {max_length} characters")
        if choices is not None and value not in choices:
            raise self.error(key, value, f"must be one of {', '.join(map(repr, choices))}")
        return value

    def name(self, key, default=REQUIRED):
        """A name of `NAME_GRAMMAR` (safe in paths and generated C)."""
        value = self.raw(key, default)
        reason = check_name(value)
        if reason:
            raise self.error(key, value, reason)
        return value

    def vector(self, key, n, default=REQUIRED, nonneg=False, maximum=MAGNITUDE_MAX):
        """A list of `n` finite numbers (each ``>= 0`` with `nonneg`)."""
        value = self.raw(key, default)
        if not isinstance(value, list) or len(value) != n:
            raise self.error(key, value, f"must be a list of {n} numbers")
        sub = TableReader(self.src, {}, self.error_cls, self.key(key))
        nonneg_check = (lambda x: x >= 0) if nonneg else None
        return tuple(sub._check_number(f"[{k}]", v, nonneg_check, "must be non-negative", maximum)
                     for k, v in enumerate(value))

    def table(self, key, required=False):
        value = self.raw(key, REQUIRED if required else {})
        if not isinstance(value, dict):
            raise self.error(key, value, "must be a table")
        return TableReader(self.src, value, self.error_cls, f"{self.key(key)}.")

    def tables(self, key, what):
        value = self.raw(key)
        if not isinstance(value, list) or not value or not all(isinstance(v, dict) for v in value):
            raise self.error(key, value, f"must be one or more [[{what}]] tables")
        return [TableReader(self.src, v, self.error_cls, f"{self.key(key)}[{k + 1}].")
                for k, v in enumerate(value)]

    def finish(self):
        """Reject any key of the table that was not read."""
        for key in self.data:
            if key not in self.used:
                raise self.error(key, self.data[key], "unknown key")

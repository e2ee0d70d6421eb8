"""Typed, bounded rules for the settings of human-edited JSON documents (study files,
marker-set files).

A schema is a dict ``{"dotted.key": Rule}``; :func:`validate` checks a nested document
against it and raises one :class:`~solver.trials.trial.TrialError` naming the file, the
dotted field, what was expected and (shortened) what was found. Rules also normalise
what they accept (``1e5`` for an integer setting becomes ``100000``), so code reading a
validated document can rely on the Python types. Every rule bounds its value: no
setting can ask for an unbounded amount of memory or time.
"""

from __future__ import annotations

import math
import numbers
import reprlib

import numpy as np

_repr = reprlib.Repr()
_repr.maxlevel, _repr.maxstring, _repr.maxother = 2, 60, 60
_repr.maxlist = _repr.maxtuple = _repr.maxdict = 6


def json_type(v):
    """The JSON name of a value's type, for messages."""
    if v is None:
        return "null"
    if isinstance(v, (bool, np.bool_)):
        return "a boolean"
    if isinstance(v, numbers.Number):
        return "a number"
    if isinstance(v, str):
        return "text"
    if isinstance(v, (list, tuple)):
        return "a list"
    if isinstance(v, dict):
        return "an object"
    return type(v).__name__


def short(v):
    """A short, bounded text of any value (a 10,000-level nested list included)."""
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e16:
        return f"{int(v)} (a number)"  # 1e7 read from JSON is shown as the integer it is
    return f"{_repr.repr(v)} ({json_type(v)})"


def _num(x):
    if isinstance(x, int) and abs(x) >= 10_000:
        return f"{x:,}"
    return f"{x:g}" if isinstance(x, float) else str(x)


class Invalid(ValueError):
    """A value a rule does not accept (``detail``: why, when more than the rule says)."""

    def __init__(self, detail=""):
        super().__init__(detail)
        self.detail = detail


class Rule:
    """One setting's type and range; ``expected`` is the text shown to the user."""

    expected = "a value"

    def __call__(self, v):
        """The normalised value; raises :class:`Invalid` when it is not accepted."""
        raise NotImplementedError


class Bool(Rule):
    expected = "true or false"

    def __call__(self, v):
        if not isinstance(v, (bool, np.bool_)):
            raise Invalid()
        return bool(v)


class Int(Rule):
    """An integer in ``lo..hi``; an integral number such as ``1e5`` is accepted."""

    def __init__(self, lo, hi):
        self.lo, self.hi = lo, hi
        self.expected = f"the integer {lo}" if lo == hi else f"an integer {_num(lo)}..{_num(hi)}"

    def __call__(self, v):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
            raise Invalid()
        if not isinstance(v, numbers.Integral):
            if not (math.isfinite(v) and float(v).is_integer()):
                raise Invalid()
        if not self.lo <= v <= self.hi:
            raise Invalid()
        return int(v)


class Real(Rule):
    """A finite number in an interval (``open`` ends excluded)."""

    def __init__(self, lo, hi, lo_open=False, hi_open=False, unit=""):
        self.lo, self.hi, self.lo_open, self.hi_open = lo, hi, lo_open, hi_open
        self.expected = (f"a number in {'(' if lo_open else '['}{_num(float(lo))}, "
                         f"{_num(float(hi))}{')' if hi_open else ']'}"
                         + (f" {unit}" if unit else ""))

    def __call__(self, v):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
            raise Invalid()
        v = float(v)
        if not math.isfinite(v):
            raise Invalid()
        if v < self.lo or (self.lo_open and v == self.lo) or v > self.hi or \
                (self.hi_open and v == self.hi):
            raise Invalid()
        return v


class Choice(Rule):
    def __init__(self, *values):
        self.values = values
        self.expected = "one of " + ", ".join("null" if x is None else f'"{x}"'
                                              for x in values)

    def __call__(self, v):
        if isinstance(v, (str, type(None))) and v in self.values:
            return v
        raise Invalid()


class Text(Rule):
    """Text of 1 (or 0 when ``empty``) to ``max_len`` characters."""

    def __init__(self, max_len, empty=False, what="text"):
        self.max_len, self.empty = max_len, empty
        self.expected = f"{what} of {0 if empty else 1}..{_num(max_len)} characters"

    def __call__(self, v):
        if not isinstance(v, str) or len(v) > self.max_len or (not v and not self.empty):
            raise Invalid()
        return v


class Nullable(Rule):
    def __init__(self, rule):
        self.rule = rule
        self.expected = f"null or {rule.expected}"

    def __call__(self, v):
        return None if v is None else self.rule(v)


class AnyOf(Rule):
    """The first of several rules that accepts the value."""

    def __init__(self, *rules, expected=None):
        self.rules = rules
        self.expected = expected or ", or ".join(r.expected for r in rules)

    def __call__(self, v):
        for r in self.rules:
            try:
                return r(v)
            except Invalid:
                continue
        raise Invalid()


class ListOf(Rule):
    """A list of ``lo..hi`` items, each accepted by ``item``; optionally unique."""

    def __init__(self, item, lo, hi, unique=False, what=None):
        self.item, self.lo, self.hi, self.unique = item, lo, hi, unique
        self.expected = what or (f"a list of {_num(lo)}..{_num(hi)}{' distinct' if unique else ''}"
                                 f" items, each {item.expected}")

    def __call__(self, v):
        if not isinstance(v, (list, tuple)) or not self.lo <= len(v) <= self.hi:
            raise Invalid()
        out = []
        for k, x in enumerate(v):
            try:
                out.append(self.item(x))
            except Invalid as err:
                raise Invalid(f"item {k + 1} is {short(x)}" + (f": {err.detail}"
                                                               if err.detail else "")) from None
        if self.unique and len(set(map(repr, out))) != len(out):
            dup = next(x for k, x in enumerate(out) if x in out[:k])
            raise Invalid(f"{short(dup)} is given twice")
        return out


class Tuple(Rule):
    """A list of fixed length whose items follow one rule each."""

    def __init__(self, *items, what=None):
        self.items = items
        self.expected = what or ("[" + ", ".join(r.expected for r in items) + "]")

    def __call__(self, v):
        if not isinstance(v, (list, tuple)) or len(v) != len(self.items):
            raise Invalid()
        return [r(x) for r, x in zip(self.items, v)]


class Custom(Rule):
    """A rule given as a function raising ValueError (its text becomes the detail)."""

    def __init__(self, fn, expected):
        self.fn, self.expected = fn, expected

    def __call__(self, v):
        try:
            return self.fn(v)
        except Invalid:
            raise
        except (ValueError, TypeError, KeyError) as err:
            raise Invalid(str(err)) from None


def validate(doc, schema, file, sections=(), prefix=""):
    """Check ``doc`` against ``schema`` in place (values replaced by their normal form).

    Parameters
    ----------
    doc : dict
        The nested document; keys of ``schema`` missing from it are skipped.
    schema : dict
        ``{"a.b": Rule}`` or ``{"a.b": (Rule, why)}``, in the order the checks run.
    file : str
        Named in the error.
    sections : iterable of str
        Dotted keys that must hold objects (checked first).
    prefix : str
        Prepended to the dotted field in messages.

    Raises
    ------
    TrialError
        ``"<file> [<prefix><field>]: expected ..., got ..."`` for the first bad value.
    """
    from .trials.trial import TrialError

    if not isinstance(doc, dict):
        raise TrialError(file, prefix.rstrip(".") or "", f"expected an object, got {short(doc)}")
    for key in sections:
        parent, v = _walk(doc, key)
        if parent is not None and not isinstance(v, dict):
            raise TrialError(file, prefix + key, f"expected an object, got {short(v)}")
    for key, rule in schema.items():
        rule = rule[0] if isinstance(rule, tuple) else rule
        parent, v = _walk(doc, key)
        if parent is None:
            continue
        try:
            parent[key.rsplit(".", 1)[-1]] = rule(v)
        except Invalid as err:
            raise TrialError(file, prefix + key, f"expected {rule.expected}, got {short(v)}"
                             + (f" ({err.detail})" if err.detail else "")) from None
    return doc


def _walk(doc, key):
    """(parent dict, value) of a dotted key, or (None, None) when it is absent."""
    *path, last = key.split(".")
    d = doc
    for p in path:
        if not isinstance(d, dict) or p not in d:
            return None, None
        d = d[p]
    if not isinstance(d, dict) or last not in d:
        return None, None
    return d, d[last]


def schema_table(schema):
    """The schema as a Markdown table (setting, expected, why), for documentation."""
    rows = ["| setting | expected | why these bounds |", "|---|---|---|"]
    for k, r in schema.items():
        rule, why = r if isinstance(r, tuple) else (r, "")
        rows.append(f"| `{k}` | {rule.expected} | {why} |")
    return "\n".join(rows)
